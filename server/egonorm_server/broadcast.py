"""The WebSocket hub: a ``hello`` on connect, then ``pose`` messages, latest-wins per client.

Rules of this module (message formats: :mod:`egonorm_server.protocol`):

- A frame's poses are collected as they are published and fanned out once, at the frame's
  end (:meth:`Hub.flush`, the pipeline's frame-done hook). Each pose is encoded once; the
  frame gets one ``t_send`` (the time of the fan-out) appended to every pose, so all
  clients get the same bytes. Clients are grouped by what they receive (subscribed streams,
  bundles or not): each group's message(s) and WebSocket frame(s) are built once, joined
  into one byte string, and the per-client cost is one ``transport.write`` of it (one
  ``send`` system call) after a few attribute checks.
- Every client has one slot per message key (a stream, or a bundle's streams) and one
  sender task. While its connection takes writes without waiting (buffer below
  ``write_limit``, nothing pending) the fan-out writes the prepared frame to the transport
  itself; otherwise it puts the message into the slot (replacing, and counting as dropped,
  an unsent one: per client and as ``egonorm_frames_dropped_total{reason="client_slow"}``)
  and wakes the sender, which awaits ``send`` for its own client only. So a slow client
  loses frames and never slows the others; its memory is bounded by one message per key
  plus the connection's write buffer. A client that stops reading entirely is closed by
  the keep-alive ping timeout.
- ``max_fps`` in a subscribe decimates: the client gets a frame only when at least
  ``1/max_fps`` (less a fifth of that, for jitter) passed since the last one it got;
  skipped frames are counted as ``decimated``, not as drops.
- Frame listeners (the NATS publisher) get each frame's bundle of every stream, the same
  bytes a client subscribed to everything receives.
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
from dataclasses import dataclass, field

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
    parse_subscribe,
)

log = logging.getLogger("egonorm.broadcast")

Clock = Callable[[], float]
#: ``listener(performer, bundle)``: a frame's bundle of every stream (see the module rules)
FrameListener = Callable[[str, bytes], None]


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


@dataclass(slots=True)
class Message:
    """One prepared message of a frame, shared by every client that gets it.

    Attributes:
        data: the msgpack message (a ``pose`` or a ``poses`` bundle).
        poses: how many poses it carries.
        wire: ``data`` as a WebSocket binary frame (built on first use).
    """

    data: bytes
    poses: int
    wire: bytes = b""

    def frame(self) -> bytes:
        """The WebSocket frame (built once)."""
        if not self.wire:
            self.wire = binary_frame(self.data)
        return self.wire


@dataclass(slots=True)
class Batch:
    """What one client group gets of a frame.

    Attributes:
        items: (slot key, message) pairs, for the latest-wins slots.
        wire: every message's WebSocket frame, concatenated (the fast path's one write).
        poses: how many poses they carry.
    """

    items: list[tuple[object, Message]]
    wire: bytes
    poses: int

    @classmethod
    def of(cls, items: list[tuple[object, Message]]) -> Batch:
        """The batch of these messages (their frames built here, once)."""
        return cls(items, b"".join(m.frame() for _, m in items), sum(m.poses for _, m in items))


@dataclass(slots=True)
class _Entry:
    stream: str
    prefix: bytes  # complete message when ``final``, else waiting for the frame's t_send
    final: bool
    t_published: float
    t_ingest: float


@dataclass(slots=True)
class _Frame:
    entries: list[_Entry] = field(default_factory=list)


class ClientSession:
    """One connected client: its subscription, its slots and its counters.

    Attributes:
        ident: connection number (for logs and ``/healthz``).
        remote: peer address text.
        subscribed: stream names it wants, None for all.
        bundle: it asked for ``poses`` bundles (several streams per WebSocket message).
        max_fps: at most this many frames per second (None: every frame).
        sent: poses written to the connection.
        dropped: poses replaced in a slot before they could be sent.
        decimated: poses skipped because of ``max_fps``.
    """

    def __init__(self, ident: int, remote: str, metrics: Metrics, clock: Clock) -> None:
        self.ident, self.remote = ident, remote
        self.metrics, self.clock = metrics, clock
        self.subscribed: frozenset[str] | None = None
        self.bundle = False
        self.max_fps: float | None = None
        self.sent = 0
        self.dropped = 0
        self.decimated = 0
        self._next_due = -float("inf")
        self._slots: dict[object, Message] = {}
        #: messages sent before any pose, by kind (a new hello, a relay's status)
        self._control: dict[str, bytes] = {}
        self._event = asyncio.Event()
        self.connection: ServerConnection | None = None
        self._group: tuple[frozenset[str] | None, bool] = (None, False)
        self._transport: asyncio.WriteTransport | None = None
        self._high = 0

    def attach(self, ws: ServerConnection) -> None:
        """Serve this connection (its transport and write-buffer limit are kept for the
        fan-out's fast path)."""
        self.connection = ws
        tr = ws.transport
        self._transport = tr
        self._high = int(tr.get_write_buffer_limits()[1])

    @property
    def group(self) -> tuple[frozenset[str] | None, bool]:
        """What decides the bytes this client gets (clients with equal groups share them)."""
        return self._group

    @property
    def pending(self) -> int:
        """Messages waiting in the slots (at most one per key)."""
        return len(self._slots)

    def write_buffer_size(self) -> int:
        """Bytes waiting in the connection's write buffer (bounded by ``write_limit`` plus
        one message, since the sender awaits ``send``)."""
        c = self.connection
        return 0 if c is None else int(c.transport.get_write_buffer_size())

    def wants(self, stream: str) -> bool:
        """Whether poses of ``stream`` go to this client."""
        return self.subscribed is None or stream in self.subscribed

    def subscribe(self, streams: Iterable[str], bundle: bool = False,
                  max_fps: float | None = None) -> None:
        """Receive only these streams from now on (pending messages are discarded)."""
        self.subscribed = frozenset(streams)
        self.bundle = bundle
        self.max_fps = max_fps
        self._group = (self.subscribed, bundle)
        self._slots.clear()

    def due(self, now: float) -> bool:
        """Whether this frame goes to the client (``max_fps``); advances its schedule."""
        if self.max_fps is None:
            return True
        interval = 1.0 / self.max_fps
        if now < self._next_due - 0.2 * interval:
            return False
        self._next_due = max(self._next_due, now) + interval
        return True

    def deliver(self, batch: Batch) -> None:
        """This frame's messages for the client's group: written now in one
        ``transport.write`` while the connection is open and takes writes without waiting
        (nothing pending, buffer below the limit), else into the slots for the sender task
        (latest wins per key)."""
        tr = self._transport
        if (tr is not None and not self._slots and not self._control
                and tr.get_write_buffer_size() < self._high and not tr.is_closing()
                and self.connection is not None
                and self.connection.protocol.state is State.OPEN):
            tr.write(batch.wire)
            self.sent += batch.poses
            return
        for key, m in batch.items:
            old = self._slots.pop(key, None)  # re-inserted at the end: oldest sent first
            if old is not None:
                self.dropped += old.poses
                self.metrics.frames_dropped.inc("client_slow", amount=old.poses)
            self._slots[key] = m
        self._event.set()

    async def _send(self, ws: ServerConnection, m: Message) -> None:
        """Send one message: written to the transport in one call while the connection is
        open and its write buffer below the limit, else ``send`` waits for the buffer to
        drain (backpressure: messages then pile up in the latest-wins slots)."""
        tr = ws.transport
        if (ws.protocol.state is State.OPEN and not tr.is_closing()
                and tr.get_write_buffer_size() < tr.get_write_buffer_limits()[1]):
            tr.write(m.frame())
            return
        await ws.send(m.data)

    def offer_control(self, message: bytes, kind: str = "hello") -> None:
        """Queue a message that goes out before the next pose: at most one per ``kind``
        (a new hello replaces an unsent one), in the order offered."""
        self._control.pop(kind, None)
        self._control[kind] = message
        self._event.set()

    async def send_loop(self, ws: ServerConnection) -> None:
        """Send control messages and the slots' messages as they come until the
        connection closes."""
        while True:
            await self._event.wait()
            self._event.clear()
            while self._control:
                kind = next(iter(self._control))
                await ws.send(self._control.pop(kind))
            while self._slots:
                key = next(iter(self._slots))
                m = self._slots.pop(key)
                await self._send(ws, m)
                self.sent += m.poses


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
        self.hello = b""
        self.streams: frozenset[str] = frozenset()
        #: clients served at once; the HTTP check refuses beyond it with 503, and a
        #: handshake that raced past that check is closed here (1013, try again later)
        self.max_clients = max_clients
        #: get every frame's bundle of all streams (e.g. the NATS publisher)
        self.frame_listeners: list[FrameListener] = []
        #: called with each new client after its hello (a relay sends its status)
        self.on_connect: Callable[[ClientSession], None] | None = None
        self._frame = _Frame()
        self._ids = itertools.count(1)

    def broadcast_control(self, message: bytes, kind: str) -> None:
        """Offer a control message to every connected client (see ``offer_control``)."""
        for c in self.clients:
            c.offer_control(message, kind)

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
        """Add a pose to the current frame (a pipeline sink; sent by :meth:`flush`)."""
        self._frame.entries.append(_Entry(pose.stream, encode_pose_prefix(pose), False,
                                          self.clock(), pose.t_ingest))

    def publish_encoded(self, stream: str, message: bytes, t_ingest: float = 0.0) -> None:
        """Add a complete ``pose`` message (``t_send`` included: a relay passes the origin
        server's bytes on unchanged) to the current frame."""
        self._frame.entries.append(_Entry(stream, message, True, self.clock(), t_ingest))

    def flush(self) -> None:
        """End of a frame: build each client group's messages once and deliver them (a
        pipeline frame-done hook)."""
        frame, self._frame = self._frame, _Frame()
        entries = frame.entries
        if not entries:
            return
        now = self.clock()
        tail = pack_t_send(now)
        poses = [(e.stream, e.prefix if e.final else e.prefix + tail) for e in entries]
        if self.frame_listeners:
            stream0 = poses[0][0]
            performer = stream0.split(":", 1)[1] if ":" in stream0 else stream0
            everything = encode_bundle([m for _, m in poses])
            for listener in self.frame_listeners:
                try:
                    listener(performer, everything)
                except Exception:  # a broken listener must not stop the fan-out
                    log.exception("frame listener failed")
        groups: dict[tuple[frozenset[str] | None, bool], Batch | None] = {}
        for c in self.clients:
            if c.max_fps is not None and not c.due(now):
                c.decimated += len(poses) if c.subscribed is None else sum(
                    1 for s, _ in poses if s in c.subscribed)
                continue
            key = c.group
            if key in groups:
                batch = groups[key]
            else:
                msgs = self._messages(poses, *key)
                batch = groups[key] = Batch.of(msgs) if msgs else None
            if batch is not None:
                c.deliver(batch)
        end = self.clock()
        stage = self.metrics.stage
        for e in entries:
            stage.observe(end - e.t_published, "send")
            if e.t_ingest:
                stage.observe(end - e.t_ingest, "total")

    @staticmethod
    def _messages(poses: list[tuple[str, bytes]], subscribed: frozenset[str] | None,
                  bundle: bool) -> list[tuple[object, Message]]:
        wanted = poses if subscribed is None else [p for p in poses if p[0] in subscribed]
        if bundle and len(wanted) > 1:
            return [(tuple(s for s, _ in wanted),
                     Message(encode_bundle([m for _, m in wanted]), len(wanted)))]
        return [(s, Message(m, 1)) for s, m in wanted]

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
        session.attach(ws)
        sender: asyncio.Task[None] | None = None
        try:
            await ws.send(self.hello)
            self.clients.add(session)
            self._update_gauge()
            if self.on_connect is not None:
                self.on_connect(session)
            sender = asyncio.create_task(session.send_loop(ws), name=f"ws-send-{session.ident}")
            async for message in ws:
                kind, sub = parse_subscribe(message)
                self.metrics.client_messages.inc(kind)
                if sub is not None:
                    session.subscribe((n for n in sub.streams if n in self.streams),
                                      sub.bundle, sub.max_fps)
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
                 "decimated": c.decimated, "max_fps": c.max_fps,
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
