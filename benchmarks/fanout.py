"""The two per-message costs of the end-to-end fan-out, measured apart from the rest:

- **server**: the CPU time of :meth:`egonorm_server.broadcast.Hub.flush` per client per
  frame, on the real hub and its websockets server on 127.0.0.1, with ``N`` light
  clients (:class:`benchmarks.e2e_wsclient.Connection`, in one process of their own) reading
  and decoding every message. Each frame is 5 encoded poses of the bundled CMU skeleton's
  size (31 joints), sent as one bundle per client or, with ``--no-bundle``, as 5 messages;
  frames are paced at 120 Hz. The flush's thread CPU time (``time.thread_time``, system
  calls included) and wall time per frame are reported; the client process's CPU per
  message too.
- **client**: the CPU time one client spends on one bundle once its bytes are read, in a
  hot loop: websockets' frame parser (``ClientProtocol.receive_data``) and the
  benchmark's decoding and recording of the 5 poses (:class:`benchmarks.e2e_client.Recorder`).

``python -m benchmarks.fanout [--clients 32 128] [--frames 600] [--no-bundle] [--json F]``.
Never asserts a time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from egonorm_server.broadcast import Hub, binary_frame, start_server
from egonorm_server.metrics import Metrics

from benchmarks.e2e_procs import REPO, cpu_seconds

STREAMS = ("child", "ogre", "longarms", "giant", "performer:p")
JOINTS = 31

#: the reader process: N connections, subscribe, decode every message until killed
_READER = r"""
import selectors, sys, msgpack
from benchmarks.e2e_wsclient import Connection
url, n, bundle, streams = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4]
conns = []
for _ in range(n):
    c = Connection(url)
    got = list(c.early)
    while not got and not c.closed:
        got += c.read()
    c.send(msgpack.packb({"type": "subscribe", "avatars": streams.split(","),
                          "bundle": bundle}))
    conns.append(c)
sel = selectors.DefaultSelector()
for c in conns:
    c.setblocking(False)
    sel.register(c.sock, selectors.EVENT_READ, c)
print("ready", flush=True)
while True:
    for key, _ in sel.select():
        for data, _, _ in key.data.read():
            m = msgpack.unpackb(data)
            for p in m.get("poses", ()):
                msgpack.unpackb(p)
        if key.data.closed:
            sys.exit(0)
"""


def pose_message(stream: str, seq: int) -> bytes:
    """A ``pose`` message of the benchmark's size (the protocol's fields, zero arrays)."""
    z = bytes(4 * JOINTS)
    return msgpack.packb({"type": "pose", "avatar": stream, "seq": seq, "t_capture": 1.0,
                          "t_ingest": 1.0, "t_retarget": 1.0, "rot": z * 4, "trans": z * 3,
                          "pos": z * 3, "t_send": 1.0})


async def _server_cost(n: int, bundle: bool, frames: int, rate_hz: float) -> dict[str, Any]:
    hub = Hub(Metrics(), time.monotonic, max_clients=n + 1)
    hub.set_hello(msgpack.packb({"type": "hello", "avatars": [], "performers": []}), STREAMS)
    server = await start_server(hub, "127.0.0.1", 0, 2**16)
    port = server.sockets[0].getsockname()[1]
    reader = subprocess.Popen(
        [sys.executable, "-c", _READER, f"ws://127.0.0.1:{port}/ws", str(n),
         "1" if bundle else "0", ",".join(STREAMS)],
        stdout=subprocess.PIPE, text=True, cwd=str(REPO), start_new_session=True)
    try:
        assert reader.stdout is not None
        line = await asyncio.to_thread(reader.stdout.readline)
        if line.strip() != "ready":
            raise RuntimeError(f"the reader process did not start: {line!r}")
        while sum(1 for c in hub.clients if c.subscribed is not None) < n:
            await asyncio.sleep(0.01)
        poses = [pose_message(s, 0) for s in STREAMS]
        skip = min(frames // 10, 60)
        wall, cpu = [], []
        c0: float | None = None
        period, due = 1.0 / rate_hz, time.monotonic()
        for f in range(frames):
            if f == skip:
                c0 = cpu_seconds(reader.pid)
            due += period
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            for s, m in zip(STREAMS, poses, strict=True):
                hub.publish_encoded(s, m)
            t0, w0 = time.thread_time(), time.perf_counter()
            hub.flush()
            wall.append(time.perf_counter() - w0)
            cpu.append(time.thread_time() - t0)
        c1 = cpu_seconds(reader.pid)
        sent = sum(c.sent for c in hub.clients)
        dropped = sum(c.dropped for c in hub.clients)
    finally:
        reader.kill()
        reader.wait()
        server.close()
    w, c = np.array(wall[skip:]) * 1e6, np.array(cpu[skip:]) * 1e6
    messages = (frames - skip) * n * (1 if bundle else len(STREAMS))
    return {"kind": "fanout", "clients": n, "bundle": bundle, "frames": frames - skip,
            "flush_wall_p50_us": float(np.median(w)), "flush_wall_p99_us":
            float(np.percentile(w, 99)), "flush_cpu_p50_us": float(np.median(c)),
            "flush_cpu_us_per_client": float(np.median(c)) / n,
            "reader_cpu_us_per_message": ((c1 - c0) / messages * 1e6
                                          if c0 is not None and c1 is not None else
                                          float("nan")),
            "poses_sent": sent, "poses_dropped": dropped}


def client_cost(repeats: int = 20000) -> dict[str, float]:
    """CPU µs per bundle of websockets' parser and of the benchmark's decode + record."""
    from websockets.client import ClientProtocol
    from websockets.protocol import State
    from websockets.uri import parse_uri

    from benchmarks.e2e_client import Recorder

    bundle = msgpack.packb({"type": "poses", "poses": [pose_message(s, 1) for s in STREAMS]})
    wire = binary_frame(bundle)
    protocol = ClientProtocol(parse_uri("ws://127.0.0.1:1/"), state=State.OPEN)
    rec = Recorder(0, STREAMS, STREAMS)
    t0 = time.process_time()
    for _ in range(repeats):
        protocol.receive_data(wire)
        protocol.events_received()
        protocol.data_to_send()
    t1 = time.process_time()
    for _ in range(repeats):
        rec.add(bundle, 1.0, 1.0)
    t2 = time.process_time()
    return {"bundle_bytes": float(len(bundle)), "parse_us": (t1 - t0) / repeats * 1e6,
            "decode_record_us": (t2 - t1) / repeats * 1e6}


def main(argv: Sequence[str] | None = None) -> int:
    """Run both measurements and print them (``--json``: also write them)."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.fanout", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--clients", type=int, nargs="+", default=[32, 128])
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--no-bundle", action="store_true", help="5 messages per frame")
    p.add_argument("--json", metavar="FILE")
    a = p.parse_args(argv)
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() \
        else []
    cost = client_cost()
    print(f"client, per {cost['bundle_bytes']:.0f}-byte bundle: websockets parse "
          f"{cost['parse_us']:.1f} us, decode + record of its 5 poses "
          f"{cost['decode_record_us']:.1f} us (hot loop)")
    records: list[dict[str, Any]] = [{"kind": "client_cost", **cost, "loadavg": load}]
    for n in a.clients:
        r = asyncio.run(_server_cost(n, not a.no_bundle, a.frames, a.rate))
        r["loadavg"] = load
        records.append(r)
        print(f"server, {n} clients, {'bundles' if r['bundle'] else '5 messages'}: flush CPU "
              f"p50 {r['flush_cpu_p50_us']:.0f} us = {r['flush_cpu_us_per_client']:.1f} us "
              f"per client; wall p50 {r['flush_wall_p50_us']:.0f} / p99 "
              f"{r['flush_wall_p99_us']:.0f} us; reader CPU "
              f"{r['reader_cpu_us_per_message']:.1f} us per message; "
              f"{r['poses_dropped']} poses dropped")
    print(f"load average before: {' '.join(load)}")
    if a.json:
        Path(a.json).write_text(json.dumps(records, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
