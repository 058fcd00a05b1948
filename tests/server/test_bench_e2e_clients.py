"""The end-to-end benchmark's WebSocket clients (benchmarks/e2e_wsclient.py and
benchmarks/e2e_client.py) against a real websockets server on 127.0.0.1: the light
client's handshake, reads, fragments, pings and closing handshake; its kernel receive
stamps are ordered with the sender's and its own clocks; both client kinds record the same
rows from the same server. No time bound is asserted."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import msgpack
import numpy as np
import pytest
from websockets.sync.server import ServerConnection, serve

from benchmarks import e2e
from benchmarks.e2e_client import COLUMNS
from benchmarks.e2e_procs import REPO
from benchmarks.e2e_wsclient import Connection

STREAMS = ["child", "performer:p"]


@contextmanager
def ws_server(handler: Callable[[ServerConnection], None]) -> Iterator[str]:
    """A websockets (sync) server on 127.0.0.1 in a thread; yields its URL."""
    with serve(handler, "127.0.0.1", 0, compression=None, max_size=2**20) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            yield f"ws://127.0.0.1:{server.socket.getsockname()[1]}/ws"
        finally:
            server.shutdown()
            thread.join(10)


def _pose(stream: str, seq: int) -> bytes:
    t = 100.0 + seq
    return msgpack.packb({"type": "pose", "avatar": stream, "seq": seq, "t_capture": t,
                          "t_ingest": t + 1e-4, "t_retarget": t + 2e-4,
                          "rot": bytes(16), "trans": bytes(12), "pos": bytes(12),
                          "t_send": t + 3e-4})


def _hello() -> bytes:
    return msgpack.packb({"type": "hello", "protocol": 1,
                          "avatars": [{"name": "child"}],
                          "performers": [{"name": "performer:p"}]})


def test_light_connection_handshake_reads_fragments_pings_and_close() -> None:
    seen: dict[str, object] = {}

    def handler(ws: ServerConnection) -> None:
        ws.send(b"h" * 300_000)  # larger than one read
        ws.send([b"frag", b"ment", b"ed"])  # one message in three frames
        seen["pong"] = ws.ping().wait(10)
        ws.send(msgpack.packb(time.monotonic()))  # when it was written, monotonic
        seen["echo"] = ws.recv(10)
        try:
            ws.recv(10)
        except Exception:  # ConnectionClosedOK after the client's close frame
            pass
        seen["code"] = ws.close_code

    with ws_server(handler) as url:
        c = Connection(url)
        got = list(c.early)
        while len(got) < 3 and not c.closed:
            got += c.read()
        c.send(b"echo me")
        c.start_close()
        c.setblocking(True)
        while not c.closed:
            c.read()
        c.close()
    assert [g[0] for g in got[:2]] == [b"h" * 300_000, b"fragmented"]
    data, t_recv, t_kernel = got[2]
    t_send = msgpack.unpackb(data)
    assert t_send <= t_recv
    if c.kernel_stamps:  # the kernel stamp falls between the write and the read
        assert math.isfinite(t_kernel)
        assert t_send - 1e-3 <= t_kernel <= t_recv + 1e-3  # 1 ms: realtime->monotonic
    assert seen["pong"] is True and seen["echo"] == b"echo me" and seen["code"] == 1000


def test_light_connection_refused_handshake_is_one_clear_error() -> None:
    def handler(ws: ServerConnection) -> None:  # never reached: the request is refused
        pass

    with serve(handler, "127.0.0.1", 0,
               process_request=lambda ws, req: ws.respond(403, "no\n")) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        url = f"ws://127.0.0.1:{server.socket.getsockname()[1]}/ws"
        with pytest.raises(ConnectionError, match="closed during the handshake.*403"):
            Connection(url, timeout=10)
        server.shutdown()
        thread.join(10)


def _client_rows(url: str, kind: str, tmp_path: Path, last: int) -> np.ndarray:
    out = tmp_path / f"{kind}.npz"
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.e2e_client", "--url", url, "--clients", "2",
         "--out", str(out), "--bundle", "--kind", kind, "--drain-timeout", "20"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=str(REPO))
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().strip() == "ready"
        proc.stdin.write(f"stop {last}\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "done"
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with np.load(out) as z:
        assert list(z["streams"]) == STREAMS and list(z["reached"]) == [True, True]
        assert list(z["bad"]) == [0, 0]
        return z["rows"]


def test_both_client_kinds_record_the_same_rows(tmp_path: Path) -> None:
    last = 12

    def handler(ws: ServerConnection) -> None:
        ws.send(_hello())
        sub = msgpack.unpackb(ws.recv(10))
        assert sub == {"type": "subscribe", "avatars": STREAMS, "bundle": True}
        for seq in range(1, last + 1):
            ws.send(msgpack.packb({"type": "poses",
                                   "poses": [_pose(s, seq) for s in STREAMS]}))
            if seq == 3:
                ws.send(msgpack.packb({"type": "status", "stale": False}))  # not a pose
        try:
            ws.recv(30)
        except Exception:
            pass

    with ws_server(handler) as url:
        rows = {kind: _client_rows(url, kind, tmp_path, last) for kind in ("lite", "asyncio")}
    c = {n: i for i, n in enumerate(COLUMNS)}
    same = [c[k] for k in ("client", "stream", "seq", "t_capture", "t_ingest", "t_retarget",
                           "t_send")]

    def key(r: np.ndarray) -> np.ndarray:
        r = r[:, same]
        return r[np.lexsort(r.T[::-1])]

    assert rows["lite"].shape == (2 * len(STREAMS) * last, len(COLUMNS))
    np.testing.assert_array_equal(key(rows["lite"]), key(rows["asyncio"]))
    assert np.all(rows["asyncio"][:, c["t_kernel"]] != rows["asyncio"][:, c["t_kernel"]])  # NaN
    lite = rows["lite"]
    assert np.all(lite[:, c["t_recv"]] > 0)
    stamped = np.isfinite(lite[:, c["t_kernel"]])
    if sys.platform.startswith("linux"):
        assert stamped.all()
        assert np.all(lite[:, c["t_kernel"]] <= lite[:, c["t_recv"]] + 1e-3)


def test_kernel_split_of_synthetic_records() -> None:
    c = {n: i for i, n in enumerate(COLUMNS)}
    rows = np.zeros((4, len(COLUMNS)))
    # two frames, two clients: the second client's bytes arrive 300 / 500 us after the first
    for i, (client, seq, dk) in enumerate([(0, 1, 0.0), (1, 1, 3e-4), (0, 2, 0.0),
                                           (1, 2, 5e-4)]):
        t = 10.0 + seq
        rows[i, [c["client"], c["seq"], c["t_capture"], c["t_send"]]] = client, seq, t, t + 1e-3
        rows[i, c["t_kernel"]] = t + 1e-3 + 1e-4 + dk
        rows[i, c["t_recv"]] = rows[i, c["t_kernel"]] + 2e-4
    k = e2e.kernel_split(rows)
    assert k["fanout_span_p50_us"] == pytest.approx(400.0)
    assert k["kernel_to_recv_p50_us"] == pytest.approx(200.0)
    assert k["kernel_to_recv_p99_us"] == pytest.approx(200.0)
    assert k["send_to_kernel_p50_us"] == pytest.approx(100.0 + np.median([0, 300, 0, 500]))
    assert k["kernel_p50_ms"] == pytest.approx(1.1 + np.median([0, 0.3, 0, 0.5]))
    rows[:, c["t_kernel"]] = np.nan  # a client without stamps
    assert all(math.isnan(v) for v in e2e.kernel_split(rows).values())


def test_realtime_diagnostic_sets_fifo_on_every_thread_or_says_why() -> None:
    from benchmarks import e2e_sched

    if not Path(f"/proc/{os.getpid()}/task").is_dir():
        pytest.skip("no /proc/<pid>/task here (Linux only)")
    proc = subprocess.Popen([sys.executable, "-c", "import threading, time\n"
                             "threading.Thread(target=time.sleep, args=(60,)).start()\n"
                             "time.sleep(60)"])
    try:
        end = time.monotonic() + 60  # until it runs its second thread (nothing is timed)
        while len(os.listdir(f"/proc/{proc.pid}/task")) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        try:
            changed = e2e_sched.set_fifo(proc.pid, 1)
        except RuntimeError as e:
            assert "CAP_SYS_NICE" in str(e) or "cannot list" in str(e)
            pytest.skip(f"not permitted here: {e}")
        assert changed >= 2
        assert e2e_sched.policy(proc.pid) == "fifo"
    finally:
        proc.kill()
        proc.wait()
    with pytest.raises(RuntimeError, match="cannot list the threads of process"):
        e2e_sched.set_fifo(proc.pid, 1)
