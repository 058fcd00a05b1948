"""Server -> NATS -> relay -> client, with a real nats-server on 127.0.0.1 (started and ended
here) and real WebSocket connections: the relayed bytes equal the direct ones, a late relay
gets the hello (and a changed one), a NATS crash makes relays stale and then live again
while the server's own clients go on, and a client that never reads stays bounded."""

from __future__ import annotations

import asyncio
import dataclasses
import socket
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import msgpack
import pytest
from egonorm_server.app import App
from egonorm_server.config_cluster import ClusterConfig
from egonorm_server.ingest.native import encode_frame
from egonorm_server.relay import Relay
from live_helpers import demo_motion, started, udp_config, wait_for, ws_connect
from nats_helpers import nats_server as make_nats_server
from websockets.asyncio.client import ClientConnection

from benchmarks.e2e_nats import NatsServer

MOTION = demo_motion(120)
HANDSHAKE = (b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
             b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
             b"Sec-WebSocket-Version: 13\r\n\r\n")


def run(coro: Any, timeout: float = 120) -> Any:
    return asyncio.run(asyncio.wait_for(coro, timeout))


@pytest.fixture
def nats_server(tmp_path: Path) -> Iterator[NatsServer]:
    srv = make_nats_server(tmp_path)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def send(app: App, seq: int) -> None:
    sk = app.pipeline.performers["p"].character.skeleton  # type: ignore[union-attr]
    f = seq % len(MOTION.rotations)
    data = encode_frame("p", sk, MOTION.rotations[f], MOTION.translations[f], seq=seq,
                        capture_time=seq / 120.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, app.source_addresses["p"])


async def server_with_nats(tmp_path: Path, url: str) -> App:
    cfg = dataclasses.replace(udp_config(tmp_path), cluster=ClusterConfig(url))
    app = await started(cfg)
    await wait_for(lambda: app.nats is not None and app.nats.connected, timeout=30)
    return app


@asynccontextmanager
async def relay_running(url: str) -> AsyncIterator[Relay]:
    r = Relay(url, port=0)
    await r.start()
    try:
        await wait_for(lambda: not r.stale and bool(r.hub.hello), timeout=30)
        yield r
    finally:
        await r.stop()


async def raw(ws: ClientConnection, timeout: float = 10.0) -> bytes:
    data = await asyncio.wait_for(ws.recv(), timeout)
    assert isinstance(data, bytes)
    return data


async def subscribe_all(ws: ClientConnection, bundle: bool = True,
                        streams: list[str] | None = None) -> bytes:
    hello = await raw(ws)
    h = msgpack.unpackb(hello)
    names = [s["name"] for s in h["avatars"] + h["performers"]]
    await ws.send(msgpack.packb({"type": "subscribe", "avatars": streams or names,
                                 "bundle": bundle}))
    return hello


async def next_of(ws: ClientConnection, kind: str, timeout: float = 10.0) -> dict[str, Any]:
    while True:
        msg = msgpack.unpackb(await raw(ws, timeout))
        if msg["type"] == kind:
            return msg


def subscribed(hub: Any, n: int) -> Any:
    return lambda: sum(1 for c in hub.clients if c.subscribed is not None) == n


def test_relayed_poses_equal_the_direct_ones_bit_for_bit(tmp_path: Path,
                                                         nats_server: NatsServer) -> None:
    n = 20

    async def main() -> tuple[bytes, bytes, list[bytes], list[bytes], list[bytes]]:
        app = await server_with_nats(tmp_path, nats_server.url)
        try:
            async with relay_running(nats_server.url) as relay:
                async with (await ws_connect(app.port) as direct,
                            await ws_connect(relay.port) as via,
                            await ws_connect(relay.port) as child):
                    h_direct = await subscribe_all(direct)
                    h_via = await subscribe_all(via)
                    await subscribe_all(child, bundle=False, streams=["child"])
                    await wait_for(subscribed(app.hub, 1))
                    await wait_for(subscribed(relay.hub, 2))
                    got_d, got_v, got_c = [], [], []
                    for seq in range(1, n + 1):
                        send(app, seq)
                        got_d.append(await raw(direct))
                        got_v.append(await raw(via))
                        got_c.append(await raw(child))
                    return h_direct, h_via, got_d, got_v, got_c
        finally:
            await app.stop()

    h_direct, h_via, got_d, got_v, got_c = run(main())
    assert h_via == h_direct
    assert got_v == got_d                                  # bit for bit
    for bundle, single in zip(got_d, got_c, strict=True):
        poses = msgpack.unpackb(bundle)["poses"]
        assert single == next(p for p in poses if msgpack.unpackb(p)["avatar"] == "child")
    seqs = [msgpack.unpackb(msgpack.unpackb(b)["poses"][0])["seq"] for b in got_v]
    assert seqs == list(range(1, n + 1))


def test_a_late_relay_gets_the_hello_and_its_changes(tmp_path: Path,
                                                     nats_server: NatsServer) -> None:
    async def main() -> tuple[bytes, bytes, bytes, bytes, dict[str, Any]]:
        app = await server_with_nats(tmp_path, nats_server.url)
        try:
            async with await ws_connect(app.port) as direct:
                h0 = await subscribe_all(direct)
                for seq in range(1, 6):  # the show is on before the relay joins
                    send(app, seq)
                    await raw(direct)
                async with relay_running(nats_server.url) as relay:
                    async with await ws_connect(relay.port) as via:
                        h_via = await subscribe_all(via)
                        await wait_for(subscribed(relay.hub, 1))
                        await app.calibrate("p")  # a new rest pose: a new hello
                        h1 = await next_of(direct, "hello")
                        h1_via = await next_of(via, "hello")
                        send(app, 6)
                        await next_of(via, "poses")
                        return h0, h_via, msgpack.packb(h1), msgpack.packb(h1_via), \
                            relay.health()
        finally:
            await app.stop()

    h0, h_via, h1, h1_via, health = run(main())
    assert h_via == h0
    assert h1_via == h1 and h1 != h0
    assert health["role"] == "relay" and health["stale"] is False
    assert health["nats"]["hellos"] == 2


def test_nats_crash_relays_go_stale_then_live_server_clients_never_stall(
        tmp_path: Path, nats_server: NatsServer) -> None:
    async def main() -> tuple[list[int], list[dict[str, Any]], list[int], int]:
        app = await server_with_nats(tmp_path, nats_server.url)
        try:
            async with relay_running(nats_server.url) as relay:
                async with (await ws_connect(app.port) as direct,
                            await ws_connect(relay.port) as via):
                    await subscribe_all(direct)
                    await subscribe_all(via)
                    await wait_for(subscribed(app.hub, 1))
                    await wait_for(subscribed(relay.hub, 1))
                    direct_seqs: list[int] = []
                    seq = 0

                    async def frame() -> None:
                        nonlocal seq
                        seq += 1
                        send(app, seq)
                        msg = msgpack.unpackb(await raw(direct))
                        direct_seqs.append(msgpack.unpackb(msg["poses"][0])["seq"])

                    for _ in range(5):
                        await frame()
                        await next_of(via, "poses")
                    await asyncio.to_thread(nats_server.kill)
                    statuses = [await next_of(via, "status")]
                    outage_first = seq + 1
                    for _ in range(30):  # the server's own client goes on during the outage
                        await frame()
                        await asyncio.sleep(0.01)
                    outage_last = seq
                    await asyncio.to_thread(nats_server.start)
                    statuses.append(await next_of(via, "status", timeout=30))
                    after: list[int] = []
                    while len(after) < 5:
                        await frame()
                        msg = msgpack.unpackb(await raw(via))
                        if msg["type"] == "poses":
                            after.append(msgpack.unpackb(msg["poses"][0])["seq"])
                    assert all(s > outage_last for s in after), (after, outage_first)
                    return direct_seqs, statuses, after, outage_last
        finally:
            await app.stop()

    direct_seqs, statuses, after, outage_last = run(main())
    assert direct_seqs == list(range(1, len(direct_seqs) + 1))   # every frame, in order
    assert [s["stale"] for s in statuses] == [True, False]
    assert after == sorted(after) and after[0] > outage_last


class SlowClient:
    """A WebSocket client that completes the handshake and then never reads."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall(HANDSHAKE)
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101")

    def close(self) -> None:
        self.sock.close()


def test_a_relay_client_that_never_reads_stays_bounded(tmp_path: Path,
                                                       nats_server: NatsServer) -> None:
    n = 300

    async def main() -> tuple[list[int], int, int, int, int, int]:
        app = await server_with_nats(tmp_path, nats_server.url)
        try:
            async with relay_running(nats_server.url) as relay:
                slow = await asyncio.to_thread(SlowClient, relay.port)
                async with await ws_connect(relay.port) as fast:
                    await subscribe_all(fast)
                    # both connected and the fast one's subscribe applied: the other is slow
                    await wait_for(lambda: len(relay.hub.clients) == 2
                                   and subscribed(relay.hub, 1)())
                    slow_s = next(c for c in relay.hub.clients if c.subscribed is None)
                    assert slow_s.connection is not None
                    slow_s.connection.transport.get_extra_info("socket").setsockopt(
                        socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
                    seqs, peak_pending, peak_buffer = [], 0, 0
                    for seq in range(1, n + 1):
                        send(app, seq)
                        msg = msgpack.unpackb(await raw(fast))
                        seqs.append(msgpack.unpackb(msg["poses"][0])["seq"])
                        peak_pending = max(peak_pending, slow_s.pending)
                        peak_buffer = max(peak_buffer, slow_s.write_buffer_size())
                    biggest = max(len(m.data) for m in slow_s._slots.values()) \
                        if slow_s.pending else 0
                    stats = (slow_s.sent, slow_s.dropped)
                slow.close()
                return seqs, peak_pending, peak_buffer, biggest, *stats
        finally:
            await app.stop()

    seqs, pending, buffered, biggest, slow_sent, slow_dropped = run(main())
    assert seqs == list(range(1, n + 1))      # the fast relay client got every frame
    streams = 3                                # performer:p, child, ogre
    assert pending <= streams                  # one slot per stream, nothing queued
    assert buffered <= 2**15 + 8192            # write_limit + one message
    assert slow_dropped > 0 and slow_sent + slow_dropped <= streams * n
    assert biggest < 8192
