"""The frame-end fan-out over real sockets: clients that receive the same streams get the
same bytes (each frame encoded once per group), ``max_fps`` decimates, and a frame's
listeners get the bundle of every stream."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path
from typing import Any

import msgpack
import pytest
from egonorm_server.app import App
from egonorm_server.broadcast import ClientSession
from egonorm_server.ingest.native import encode_frame
from egonorm_server.metrics import Metrics
from egonorm_server.protocol import MAX_FPS_LIMIT, Subscribe, parse_subscribe
from live_helpers import FakeClock, demo_motion, started, udp_config, wait_for, ws_connect
from websockets.asyncio.client import ClientConnection

MOTION = demo_motion(60)
STREAMS = ["performer:p", "child", "ogre"]


def run(coro: Any) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 60))


def send(app: App, frame: int) -> None:
    sk = app.pipeline.performers["p"].character.skeleton  # type: ignore[union-attr]
    data = encode_frame("p", sk, MOTION.rotations[frame], MOTION.translations[frame],
                        seq=frame + 1, capture_time=frame / 120.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, app.source_addresses["p"])


async def subscribe(ws: ClientConnection, streams: list[str] | None = None,
                    **extra: object) -> None:
    await ws.recv()  # hello
    await ws.send(msgpack.packb({"type": "subscribe", "avatars": streams or STREAMS,
                                 **extra}))


async def raw(ws: ClientConnection, timeout: float = 10.0) -> bytes:
    data = await asyncio.wait_for(ws.recv(), timeout)
    assert isinstance(data, bytes)
    return data


def test_same_group_same_bytes_and_single_streams_are_the_bundles_poses(
        tmp_path: Path) -> None:
    n = 10

    async def main() -> tuple[list[bytes], list[bytes], list[bytes], list[bytes]]:
        app = await started(udp_config(tmp_path))
        listened: list[bytes] = []
        app.hub.frame_listeners.append(lambda performer, data: listened.append(data)
                                       if performer == "p" else None)
        try:
            async with (await ws_connect(app.port) as a, await ws_connect(app.port) as b,
                        await ws_connect(app.port) as c):
                await subscribe(a, bundle=True)
                await subscribe(b, bundle=True)
                await subscribe(c, ["child"])
                await wait_for(lambda: sum(1 for s in app.hub.clients
                                           if s.subscribed is not None) == 3)
                got_a, got_b, got_c = [], [], []
                for f in range(n):
                    send(app, f)
                    got_a.append(await raw(a))
                    got_b.append(await raw(b))
                    got_c.append(await raw(c))
                return got_a, got_b, got_c, listened
        finally:
            await app.stop()

    got_a, got_b, got_c, listened = run(main())
    assert got_a == got_b                    # one encoding per group
    assert listened == got_a                 # the listeners' bundle: every stream, same bytes
    for bundle, single in zip(got_a, got_c, strict=True):
        msg = msgpack.unpackb(bundle)
        assert msg["type"] == "poses"
        inner = [msgpack.unpackb(p) for p in msg["poses"]]
        assert [p["avatar"] for p in inner] == STREAMS
        assert len({p["t_send"] for p in inner}) == 1      # one t_send per frame
        assert single == msg["poses"][1]                    # "child": the same pose bytes
    seqs = [msgpack.unpackb(msgpack.unpackb(b)["poses"][0])["seq"] for b in got_a]
    assert seqs == list(range(1, n + 1))


def test_max_fps_sends_every_kth_frame(tmp_path: Path) -> None:
    """120 Hz frames on a fake clock: ``max_fps`` 30 gets every 4th, 40 every 3rd; the
    unlimited client gets all of them (and marks each frame's fan-out)."""
    clock = FakeClock()
    n = 24

    async def main() -> tuple[list[int], list[int], list[int], dict[str, Any]]:
        app = await started(udp_config(tmp_path), clock=clock)
        try:
            async with (await ws_connect(app.port) as full, await ws_connect(app.port) as q30,
                        await ws_connect(app.port) as q40):
                await subscribe(full, ["child"])
                await subscribe(q30, ["child"], max_fps=30)
                await subscribe(q40, ["child"], max_fps=40.0)
                await wait_for(lambda: sum(1 for s in app.hub.clients
                                           if s.subscribed is not None) == 3)
                seen: dict[str, list[int]] = {"full": [], "q30": [], "q40": []}
                for f in range(n):
                    clock.advance(1 / 120)
                    send(app, f)
                    seen["full"].append(msgpack.unpackb(await raw(full))["seq"])
                send(app, n)  # a last frame to drain the decimated ones behind
                await raw(full)
                for name, ws in (("q30", q30), ("q40", q40)):
                    while True:
                        try:
                            msg = msgpack.unpackb(await raw(ws, timeout=0.5))
                        except TimeoutError:
                            break
                        seen[name].append(msg["seq"])
                health = app.health()
                return seen["full"], seen["q30"], seen["q40"], health
        finally:
            await app.stop()

    full, q30, q40, health = run(main())
    assert full == list(range(1, n + 1))
    assert [s for s in q30 if s <= n] == list(range(1, n + 1, 4))
    assert [s for s in q40 if s <= n] == list(range(1, n + 1, 3))
    by_fps = {c["max_fps"]: c for c in health["clients"]}
    assert by_fps[30.0]["decimated"] >= n - n // 4 and by_fps[30.0]["dropped"] == 0


def test_due_tolerates_jitter() -> None:
    c = ClientSession(1, "x", Metrics(), lambda: 0.0)
    c.max_fps = 30.0
    period = 1 / 120
    jitter = [0.0, 0.0012, -0.0010, 0.0008, -0.0015, 0.0011]
    sent = [k for k in range(120) if c.due(k * period + jitter[k % len(jitter)])]
    assert sent == list(range(0, 120, 4))


@pytest.mark.parametrize("fps, ok", [(30, True), (0.5, True), (MAX_FPS_LIMIT, True),
                                     (0, False), (-1, False), (float("nan"), False),
                                     (float("inf"), False), (True, False), ("30", False),
                                     (MAX_FPS_LIMIT + 1, False)])
def test_subscribe_max_fps_validation(fps: object, ok: bool) -> None:
    kind, sub = parse_subscribe(msgpack.packb({"type": "subscribe", "avatars": ["a"],
                                               "max_fps": fps}))
    if ok:
        assert kind == "subscribe" and sub == Subscribe(("a",), False, float(fps))  # type: ignore[arg-type]
    else:
        assert (kind, sub) == ("junk", None)


def test_a_frame_is_one_write_per_client_in_the_order_of_the_streams(tmp_path: Path) -> None:
    """Without bundles a client gets one WebSocket message per stream, all of a frame's in
    one ``transport.write`` (counted by wrapping the real transport's write)."""
    n = 5

    async def main() -> tuple[list[dict[str, Any]], list[int]]:
        app = await started(udp_config(tmp_path))
        try:
            async with await ws_connect(app.port) as ws:
                await subscribe(ws)
                await wait_for(lambda: any(s.subscribed is not None for s in app.hub.clients))
                session = next(iter(app.hub.clients))
                tr = session._transport
                assert tr is not None
                real = tr.write
                sizes: list[int] = []

                def counted(data: bytes | bytearray | memoryview) -> None:
                    sizes.append(len(data))
                    real(data)

                tr.write = counted  # type: ignore[method-assign]
                got = []
                for f in range(n):
                    send(app, f)
                    got += [msgpack.unpackb(await raw(ws)) for _ in STREAMS]
                return got, list(sizes)  # before the closing handshake's own write
        finally:
            await app.stop()

    got, sizes = run(main())
    assert [m["avatar"] for m in got] == STREAMS * n
    assert [m["seq"] for m in got] == [f + 1 for f in range(n) for _ in STREAMS]
    assert len(sizes) == n, sizes  # one write per frame, carrying the 3 messages
    assert all(size > 3 * 1000 for size in sizes)
