"""The WebSocket hub: a ``hello`` on connect, then ``pose`` messages, latest-wins per client.

Rules of this module (message formats: :mod:`egonorm_server.protocol`):

- Each pose is encoded once per frame and stream (:func:`~.protocol.encode_pose_prefix`);
  a client gets that prefix plus its own 9-byte ``t_send``.
- Every client has one slot per stream and one sender task. Publishing only writes the
  slot (O(1), never awaits); when the slot still holds an unsent pose, that pose is dropped
  and counted (per client and as ``egonorm_frames_dropped_total{reason="client_slow"}``).
  The sender awaits ``send`` for its own client only, so a slow client loses frames and
  never slows the others; its memory is bounded by one pose per stream plus the
  connection's write buffer (``write_limit``). A client that stops reading entirely is
  closed by the keep-alive ping timeout.
- permessage-deflate is off: compressing per connection would cost CPU per client per
  frame and defeat the shared encoding (poses are float bytes, which barely compress).
- Clients may only ``subscribe``; other messages and junk are counted and ignored;
  messages over ``max_message_bytes`` close the connection (code 1009, websockets'
  ``max_size``).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request
from websockets.protocol import State

from .metrics import Metrics
from .pipeline import StreamPose
from .protocol import (
    encode_bundle,
    encode_pose_prefix,
    pack_t_send,
    parse_client_message,
    wants_bundles,
)

log = logging.getLogger("egonorm.broadcast")

Clock = Callable[[], float]


@dataclass(slots=True)
class _Pending:
    prefix: bytes
    t_published: float
    t_ingest: float


def binary_frame(data: bytes) -> bytes:
    """A final, unmasked WebSocket binary frame carrying ``data`` (RFC 6455 §5.2)."""
    n = len(data)
    if n < 126:
        head = bytes((0x82, n))
    elif n < 1 << 16:
        head = bytes((0x82, 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x82, 127)) + n.to_bytes(8, "big")
    return head + data


class ClientSession:
    """One connected client: its subscription, its per-stream slots and its counters.

    Attributes:
        ident: connection number (for logs and ``/healthz``).
        remote: peer address text.
        subscribed: stream names it wants, None for all.
        sent: poses written to the connection.
        dropped: poses overwritten in a slot before they could be sent.
    """

    def __init__(self, ident: int, remote: str, metrics: Metrics, clock: Clock) -> None:
        self.ident, self.remote = ident, remote
        self.metrics, self.clock = metrics, clock
        self.subscribed: frozenset[str] | None = None
        #: the client asked for ``poses`` bundles (several streams per WebSocket message)
        self.bundle = False
        self.sent = 0
        self.dropped = 0
        self._slots: dict[str, _Pending] = {}
        self._control: list[bytes] = []  # messages sent before any pose (a new hello)
        self._event = asyncio.Event()
        self.connection: ServerConnection | None = None

    @property
    def pending(self) -> int:
        """Poses waiting in the slots (at most one per stream)."""
        return len(self._slots)

    def write_buffer_size(self) -> int:
        """Bytes waiting in the connection's write buffer (bounded by ``write_limit`` plus
        one message, since the sender awaits ``send``)."""
        c = self.connection
        return 0 if c is None else int(c.transport.get_write_buffer_size())

    def wants(self, stream: str) -> bool:
        """Whether poses of ``stream`` go to this client."""
        return self.subscribed is None or stream in self.subscribed

    def subscribe(self, streams: Iterable[str]) -> None:
        """Receive only these streams from now on (pending poses of others are discarded)."""
        self.subscribed = frozenset(streams)
        for s in [s for s in self._slots if s not in self.subscribed]:
            del self._slots[s]

    def offer(self, stream: str, prefix: bytes, t_published: float, t_ingest: float,
              wake: bool = True) -> None:
        """Put a pose into the stream's slot (replacing and counting an unsent one);
        ``wake`` False leaves the sending to the end-of-frame :meth:`flush_now`."""
        if stream in self._slots:
            self.dropped += 1
            self.metrics.frames_dropped.inc("client_slow")
            del self._slots[stream]  # re-insert at the end: streams are sent oldest first
        self._slots[stream] = _Pending(prefix, t_published, t_ingest)
        if wake:
            self._event.set()

    async def _send(self, ws: ServerConnection, data: bytes) -> None:
        """Send one binary message. Fast path: while the connection is open and its write
        buffer is below the limit, the frame (server frames are unmasked) is written to the
        transport in one call, skipping ``send``'s per-message Python work; otherwise
        ``send`` waits for the buffer to drain (backpressure: poses then pile up in the
        latest-wins slots, never in memory)."""
        tr = ws.transport
        if (ws.protocol.state is State.OPEN and not tr.is_closing()
                and tr.get_write_buffer_size() < tr.get_write_buffer_limits()[1]):
            tr.write(binary_frame(data))
            return
        await ws.send(data)

    def flush_now(self) -> bool:
        """Write every pending pose now, as one bundle on the fast path, if the client asked
        for bundles and its connection can take it without waiting; the hub calls this at
        the end of each frame, which spares a task switch per client. Returns whether it
        wrote (else the sender task sends as usual)."""
        ws = self.connection
        if not self._slots:
            return False
        if ws is None or not self.bundle or self._control:
            self._event.set()  # the sender task takes it
            return False
        tr = ws.transport
        if (ws.protocol.state is not State.OPEN or tr.is_closing()
                or tr.get_write_buffer_size() >= tr.get_write_buffer_limits()[1]):
            self._event.set()
            return False
        items = list(self._slots.values())
        self._slots.clear()
        t = pack_t_send(self.clock())
        data = items[0].prefix + t if len(items) == 1 else encode_bundle(
            [p.prefix + t for p in items])
        tr.write(binary_frame(data))
        self.sent += len(items)
        now = self.clock()
        stage = self.metrics.stage
        for p in items:
            stage.observe(now - p.t_published, "send")
            if p.t_ingest:
                stage.observe(now - p.t_ingest, "total")
        return True

    def offer_control(self, message: bytes) -> None:
        """Queue a message that goes out before the next pose (at most a few: a new hello
        after a calibration replaces an unsent one)."""
        self._control = [message]
        self._event.set()

    async def send_loop(self, ws: ServerConnection) -> None:
        """Send the slots' poses as they come until the connection closes."""
        stage = self.metrics.stage
        while True:
            await self._event.wait()
            self._event.clear()
            while self._control:
                await ws.send(self._control.pop(0))
            while self._slots:
                if self.bundle and len(self._slots) > 1:
                    # one WebSocket message for every pending stream: the per-message cost
                    # (about 20 us of server CPU) is what limits the fan-out
                    items = list(self._slots.values())
                    self._slots.clear()
                    t = pack_t_send(self.clock())
                    await self._send(ws, encode_bundle([p.prefix + t for p in items]))
                else:
                    stream = next(iter(self._slots))
                    items = [self._slots.pop(stream)]
                    await self._send(ws, items[0].prefix + pack_t_send(self.clock()))
                self.sent += len(items)
                now = self.clock()
                for p in items:
                    stage.observe(now - p.t_published, "send")
                    if p.t_ingest:
                        stage.observe(now - p.t_ingest, "total")


class Hub:
    """The set of connected clients and what they are sent.

    Args:
        metrics: counters and histograms.
        clock: server monotonic clock [s] (``t_send``).
        max_clients: clients served at once (see :attr:`max_clients`).
    """

    def __init__(self, metrics: Metrics, clock: Clock, max_clients: int = 64) -> None:
        self.metrics = metrics
        self.clock = clock
        self.clients: set[ClientSession] = set()
        #: set when the pipeline calls :meth:`flush` after each frame: bundle clients are
        #: then written at the frame's end instead of waking one sender task each
        self.flush_each_frame = False
        self.hello = b""
        self.streams: frozenset[str] = frozenset()
        #: clients served at once; the HTTP check refuses beyond it with 503, and a
        #: handshake that raced past that check is closed here (1013, try again later)
        self.max_clients = max_clients
        self._ids = itertools.count(1)

    def set_hello(self, hello: bytes, streams: Iterable[str], resend: bool = False) -> None:
        """The ``hello`` message new clients get and the stream names they may subscribe to;
        with ``resend`` connected clients get it too (after a calibration changed a
        performer's rest pose and body model), before their next pose."""
        self.hello = hello
        self.streams = frozenset(streams)
        if resend:
            for c in self.clients:
                c.offer_control(hello)

    def publish(self, pose: StreamPose) -> None:
        """Offer a pose to every client that wants its stream (a pipeline sink)."""
        targets = [c for c in self.clients if c.wants(pose.stream)]
        if not targets:
            return
        prefix = encode_pose_prefix(pose)
        now = self.clock()
        for c in targets:
            c.offer(pose.stream, prefix, now, pose.t_ingest,
                    wake=not (self.flush_each_frame and c.bundle))

    def flush(self) -> None:
        """End of a frame: write the pending bundles of the clients that can take them
        (a pipeline frame-done hook)."""
        for c in self.clients:
            c.flush_now()

    def _update_gauge(self) -> None:
        self.metrics.clients.set(len(self.clients))

    async def handler(self, ws: ServerConnection) -> None:
        """The websockets connection handler (after the HTTP checks of ``process_request``)."""
        remote = ws.remote_address
        if len(self.clients) >= self.max_clients:
            self.metrics.refused.inc("max_clients")
            await ws.close(1013, "server full (max_clients)")
            return
        session = ClientSession(next(self._ids), f"{remote[0]}:{remote[1]}" if remote else "?",
                                self.metrics, self.clock)
        session.connection = ws
        self.clients.add(session)
        self._update_gauge()
        sender: asyncio.Task[None] | None = None
        try:
            await ws.send(self.hello)
            sender = asyncio.create_task(session.send_loop(ws), name=f"ws-send-{session.ident}")
            async for message in ws:
                kind, names = parse_client_message(message)
                self.metrics.client_messages.inc(kind)
                if kind == "subscribe" and names is not None:
                    session.subscribe(n for n in names if n in self.streams)
                    session.bundle = isinstance(message, bytes) and wants_bundles(message)
        except ConnectionClosed:
            pass
        finally:
            self.clients.discard(session)
            self._update_gauge()
            if sender is not None:
                sender.cancel()
                try:
                    await sender
                except (asyncio.CancelledError, ConnectionClosed):
                    pass
            log.info("client %d (%s) left: sent %d, dropped %d", session.ident, session.remote,
                     session.sent, session.dropped)

    def snapshot(self) -> list[dict[str, object]]:
        """Per-client counters (for ``/healthz``)."""
        return [{"id": c.ident, "remote": c.remote, "sent": c.sent, "dropped": c.dropped,
                 "subscribed": None if c.subscribed is None else sorted(c.subscribed)}
                for c in sorted(self.clients, key=lambda c: c.ident)]


async def start_server(hub: Hub, host: str, port: int, max_message_bytes: int,
                       process_request: Callable[[ServerConnection, Request],
                                                 object] | None = None,
                       write_limit: int = 2**15) -> Server:
    """Listen for WebSocket and HTTP on ``host:port`` (0: a free port).

    Args:
        hub: the connection handler's owner.
        max_message_bytes: the largest message a client may send (websockets ``max_size``).
        process_request: the HTTP hook (``/healthz``, ``/metrics``, static files, checks).
        write_limit: high-water mark of each connection's write buffer [bytes].
    """
    return await serve(hub.handler, host, port, process_request=process_request,  # type: ignore[arg-type]
                       max_size=max_message_bytes, compression=None, write_limit=write_limit,
                       max_queue=16, ping_interval=20.0, ping_timeout=20.0, close_timeout=2.0)
