"""The WebSocket clients of the end-to-end benchmark, run as their own process.

``python -m benchmarks.e2e_client --url ws://127.0.0.1:PORT/ws --clients N --out FILE.npz``
opens ``N`` real WebSocket connections, reads each ``hello``, then records every ``pose``
it receives (a ``poses`` bundle is decoded and each pose in it recorded). Two
implementations (``--kind``), both the websockets library's protocol code, both decoding
every message they count:

- ``lite`` (default): :class:`benchmarks.e2e_wsclient.Connection`s (websockets' sans-I/O
  ``ClientProtocol`` on non-blocking sockets) served by one selector loop;
- ``asyncio``: ``websockets.asyncio.client`` connections, one task each, one asyncio loop.

Conversation with the orchestrator (:mod:`benchmarks.e2e`) over the standard streams, one
line each:

- the process prints ``ready`` once every connection has its ``hello``;
- the orchestrator writes ``stop SEQ``: each connection keeps receiving until it has seen a
  pose with ``seq >= SEQ`` on every stream it is subscribed to (the last frame is never
  superseded, so it always arrives) or ``--drain-timeout`` seconds have passed; then all
  connections close, the records are written to ``--out`` and the process prints ``done``.

A record is one received pose: ``client, stream, seq, t_recv, t_capture, t_ingest,
t_retarget, t_send, t_kernel`` (float64). ``t_recv`` is ``time.monotonic()`` when the
library handed over the complete WebSocket message (``recv()`` returned), before decoding;
``t_kernel`` is when the kernel queued its bytes on the socket (``lite`` only, NaN with
``asyncio``; see :mod:`benchmarks.e2e_wsclient`); ``t_capture`` is the sender's
``time.monotonic()`` carried in the frame. On Linux ``time.monotonic`` is
``CLOCK_MONOTONIC``, one clock for every process of the machine, so ``t_recv - t_capture``
is a true cross-process latency (the server's ``t_ingest``/``t_send`` are on the same
clock).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import math
import selectors
import sys
import time
from array import array
from collections.abc import Sequence

import msgpack
import numpy as np
from websockets.asyncio.client import ClientConnection, connect

from benchmarks.e2e_wsclient import Connection

_unpack = msgpack.unpackb
#: the client implementations (``--kind``)
CLIENT_KINDS: tuple[str, ...] = ("lite", "asyncio")
#: columns of a record, in order
COLUMNS: tuple[str, ...] = ("client", "stream", "seq", "t_recv", "t_capture", "t_ingest",
                            "t_retarget", "t_send", "t_kernel")


def hello_streams(hello: dict[str, object]) -> list[str]:
    """Every stream name a ``hello`` offers (avatars, then performers)."""
    names: list[str] = []
    for key in ("avatars", "performers"):
        entries = hello.get(key)
        if isinstance(entries, list):
            names += [str(e["name"]) for e in entries if isinstance(e, dict)]
    return names


class Recorder:
    """The poses one connection received, as flat float64 rows of :data:`COLUMNS`.

    Args:
        client: the connection's index (global over all client processes).
        streams: the stream names in the order of the ``stream`` column.
        subscribed: the streams this connection receives (for the drain condition).
    """

    def __init__(self, client: int, streams: Sequence[str], subscribed: Sequence[str]) -> None:
        self.client = float(client)
        self.index = {s: float(i) for i, s in enumerate(streams)}
        self.rows = array("d")
        self.last_seq = {s: -1 for s in subscribed}
        self.bad = 0

    def add(self, data: bytes | str, t_recv: float, t_kernel: float = math.nan) -> None:
        """Record one received message (non-pose messages are ignored, junk counted); a
        ``poses`` bundle records each pose it carries."""
        try:
            msg = _unpack(data)
            kind = msg.get("type")
        except (ValueError, TypeError, AttributeError, msgpack.UnpackException):
            self.bad += 1
            return
        if kind == "poses":
            inner = msg.get("poses")
            if not isinstance(inner, list):
                self.bad += 1
                return
        elif kind == "pose":
            inner = [data]
        else:
            return
        rows, index, last, client = self.rows, self.index, self.last_seq, self.client
        for raw in inner:
            try:
                m = msg if kind == "pose" else _unpack(raw)
                if m.get("type") != "pose":
                    continue
                stream = m["avatar"]
                seq = int(m["seq"])
                t_capture = m["t_capture"]
                row = (client, index[stream], float(seq), t_recv,
                       math.nan if t_capture is None else float(t_capture),
                       float(m["t_ingest"]), float(m["t_retarget"]), float(m["t_send"]),
                       t_kernel)
            except (ValueError, KeyError, TypeError, AttributeError, msgpack.UnpackException):
                self.bad += 1
                continue
            rows.extend(row)
            if seq > last.get(stream, seq):
                last[stream] = seq

    def reached(self, seq: int) -> bool:
        """Whether every subscribed stream has delivered a pose with sequence number >= seq."""
        return all(s >= seq for s in self.last_seq.values())

    def array(self) -> np.ndarray:
        """The records as an ``(n, len(COLUMNS))`` array."""
        return np.frombuffer(self.rows, dtype=np.float64).reshape(-1, len(COLUMNS)).copy()


async def _receive(ws: ClientConnection, rec: Recorder, stop_seq: list[int],
                   done: asyncio.Event) -> None:
    clock = time.monotonic
    async for data in ws:
        rec.add(data, clock())
        if stop_seq and rec.reached(stop_seq[0]):
            break
    done.set()


async def _main_asyncio(args: argparse.Namespace) -> int:
    url = args.url
    subscribe = [s for s in (args.subscribe or "").split(",") if s]
    conns: list[ClientConnection] = []
    recorders: list[Recorder] = []
    streams: list[str] = []
    for i in range(args.clients):
        ws = await connect(url, compression=None, max_size=2**26, open_timeout=60,
                           ping_interval=None)
        hello = msgpack.unpackb(await ws.recv(), raw=False)
        if not isinstance(hello, dict) or hello.get("type") != "hello":
            print(f"error: first message is not a hello: {str(hello)[:80]}", flush=True)
            return 1
        streams = hello_streams(hello)
        if subscribe:
            unknown = [s for s in subscribe if s not in streams]
            if unknown:
                print(f"error: the server offers no stream {unknown[0]!r}", flush=True)
                return 1
        if subscribe or args.bundle:
            await ws.send(msgpack.packb({"type": "subscribe", "avatars": subscribe or streams,
                                         "bundle": bool(args.bundle)}))
        conns.append(ws)
        recorders.append(Recorder(args.first + i, streams, subscribe or streams))
    gc.collect()
    gc.disable()  # no collector pauses inside the measurement (rows are flat arrays)
    stop_seq: list[int] = []
    events = [asyncio.Event() for _ in conns]
    tasks = [asyncio.create_task(_receive(ws, rec, stop_seq, ev))
             for ws, rec, ev in zip(conns, recorders, events, strict=True)]
    print("ready", flush=True)
    stop_seq.append(_stop_seq(await asyncio.to_thread(sys.stdin.readline)))
    for rec, ev in zip(recorders, events, strict=True):
        if rec.reached(stop_seq[0]):
            ev.set()
    try:
        await asyncio.wait_for(asyncio.gather(*(ev.wait() for ev in events)),
                               args.drain_timeout)
    except TimeoutError:
        pass
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    await asyncio.gather(*(ws.close() for ws in conns), return_exceptions=True)
    gc.enable()
    _save(args.out, recorders, streams, stop_seq[0])
    return 0


def _save(out: str, recorders: Sequence[Recorder], streams: Sequence[str], stop: int) -> None:
    rows = np.concatenate([r.array() for r in recorders]) if recorders else np.zeros(
        (0, len(COLUMNS)))
    np.savez(out, rows=rows, streams=np.array(list(streams)),
             bad=np.array([r.bad for r in recorders]),
             reached=np.array([r.reached(stop) for r in recorders]))
    print("done", flush=True)


def _stop_seq(line: str) -> int:
    parts = line.split()
    return int(parts[1]) if len(parts) == 2 and parts[0] == "stop" else -1


def _main_lite(args: argparse.Namespace) -> int:
    """The same conversation and records with :class:`benchmarks.e2e_wsclient.Connection`s
    in one selector loop (``--kind lite``)."""
    subscribe = [s for s in (args.subscribe or "").split(",") if s]
    conns: list[Connection] = []
    recorders: list[Recorder] = []
    streams: list[str] = []
    for i in range(args.clients):
        c = Connection(args.url, max_size=2**26, timeout=60.0)
        got = list(c.early)
        while not got and not c.closed:
            got += c.read()
        hello = msgpack.unpackb(got[0][0], raw=False) if got else None
        if not isinstance(hello, dict) or hello.get("type") != "hello":
            print(f"error: first message is not a hello: {str(hello)[:80]}", flush=True)
            return 1
        streams = hello_streams(hello)
        unknown = [s for s in subscribe if s not in streams]
        if unknown:
            print(f"error: the server offers no stream {unknown[0]!r}", flush=True)
            return 1
        if subscribe or args.bundle:
            c.send(msgpack.packb({"type": "subscribe", "avatars": subscribe or streams,
                                  "bundle": bool(args.bundle)}))
        rec = Recorder(args.first + i, streams, subscribe or streams)
        for data, t_recv, t_kernel in got[1:]:
            rec.add(data, t_recv, t_kernel)
        conns.append(c)
        recorders.append(rec)
    sel = selectors.DefaultSelector()
    for i, c in enumerate(conns):
        c.setblocking(False)
        sel.register(c.sock, selectors.EVENT_READ, i)
    sel.register(sys.stdin, selectors.EVENT_READ, -1)
    gc.collect()
    gc.disable()  # no collector pauses inside the measurement (rows are flat arrays)
    print("ready", flush=True)
    stop: int | None = None
    deadline = math.inf
    active = set(range(len(conns)))
    while active and time.monotonic() < deadline:
        for key, _ in sel.select(timeout=min(1.0, max(0.0, deadline - time.monotonic()))):
            i = key.data
            if i < 0:
                stop = _stop_seq(sys.stdin.readline())
                deadline = time.monotonic() + args.drain_timeout
                sel.unregister(sys.stdin)
                done = [j for j in active if recorders[j].reached(stop)]
            else:
                rec = recorders[i]
                for data, t_recv, t_kernel in conns[i].read():
                    rec.add(data, t_recv, t_kernel)
                done = [i] if conns[i].closed or (stop is not None and rec.reached(stop)) \
                    else []
            for j in done:
                sel.unregister(conns[j].sock)
                active.discard(j)
    sel.close()
    gc.enable()
    _close_all(conns)
    _save(args.out, recorders, streams, -1 if stop is None else stop)
    return 0


def _close_all(conns: Sequence[Connection], timeout: float = 5.0) -> None:
    """The closing handshake on every connection (at most ``timeout`` seconds in all)."""
    for c in conns:
        c.start_close()
    end = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        for i, c in enumerate(conns):
            if not c.closed:
                sel.register(c.sock, selectors.EVENT_READ, i)
        left = len(sel.get_map())
        while left and time.monotonic() < end:
            for key, _ in sel.select(timeout=max(0.0, end - time.monotonic())):
                c = conns[key.data]
                c.read()
                if c.closed:
                    sel.unregister(c.sock)
                    left -= 1
    for c in conns:
        c.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the options and run the clients."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.e2e_client",
                                description="WebSocket clients of `egonorm bench e2e`.")
    p.add_argument("--url", required=True, help="ws://127.0.0.1:PORT/ws")
    p.add_argument("--clients", type=int, required=True, help="connections to open")
    p.add_argument("--first", type=int, default=0, help="index of the first connection")
    p.add_argument("--out", required=True, help="where to write the records (.npz)")
    p.add_argument("--subscribe", default="", help="comma-separated streams (default: all)")
    p.add_argument("--bundle", action="store_true",
                   help="ask for `poses` bundles (all pending streams in one message)")
    p.add_argument("--drain-timeout", type=float, default=15.0,
                   help="seconds to wait for the last frame after `stop`")
    p.add_argument("--kind", choices=CLIENT_KINDS, default="lite",
                   help="lite: websockets' sans-I/O protocol in one selector loop (records "
                        "t_kernel too); asyncio: websockets' asyncio client")
    args = p.parse_args(argv)
    if args.kind == "asyncio":
        return asyncio.run(_main_asyncio(args))
    return _main_lite(args)


if __name__ == "__main__":
    sys.exit(main())
