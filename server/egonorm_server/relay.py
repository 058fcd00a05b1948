"""A relay: the server's WebSocket protocol for its own clients, fed over NATS.

Rules of this module (subjects and the publisher: :mod:`egonorm_server.nats_link`):

- A relay subscribes to every performer's frame bundles and to ``hello`` changes, and asks
  for the current ``hello`` (request/reply) when it connects and after every reconnect;
  until it has one it accepts no WebSocket client (503) and drops frames.
- It serves the same protocol as the server (``hello``, ``subscribe`` with ``bundle`` and
  ``max_fps``, ``pose``/``poses``, latest wins per client) through the same
  :class:`~egonorm_server.broadcast.Hub`: the pose messages are the origin server's bytes,
  ``t_send`` included, so a client subscribed to everything gets exactly the server's
  bundle.
- Losing NATS makes the relay *stale*: every client is sent ``{type: "status", stale:
  true}`` (and so is a client connecting meanwhile); after the reconnect and a fresh
  ``hello`` (sent first to the clients when it changed) they get ``stale: false`` and poses
  again. Frames that arrive while stale are dropped (``reason="relay_stale"``).
- A slow relay drops, it never slows the publisher: the frame subscription's pending limit
  is small (nats-py discards beyond it, ``reason="nats_slow_consumer"``), and each client
  has the hub's latest-wins slots, so memory is bounded whatever the clients do.
- HTTP on the same port as the server's: ``/healthz`` (``role: "relay"``, ``stale``, the
  NATS link, clients), ``/metrics``, the viewer. Off loopback a token is required, as for
  the server.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
from websockets.asyncio.server import Server, ServerConnection
from websockets.http11 import Request, Response

from .broadcast import ClientSession, Hub, start_server
from .httpd import HttpRoutes, response
from .metrics import Metrics
from .nats_link import connect_retrying, frames_wildcard, hello_request_subject, hello_subject
from .protocol import encode_status, hello_stream_names
from .tasks import cancel_and_wait

log = logging.getLogger("egonorm.relay")

Clock = Callable[[], float]


class Relay:
    """One relay process's state (see the module rules).

    Args:
        url: NATS server URL(s), comma-separated.
        host, port: where to listen (port 0: a free one).
        prefix: NATS subject prefix (the server's ``[cluster] subject_prefix``).
        token: WebSocket/HTTP token (required off loopback).
        web_root: the viewer's directory.
        allowed_origins: extra browser origins.
        max_message_bytes: largest message a client may send.
        pending_frames: frames nats-py may hold for this relay before it discards.
        reconnect_wait_s: seconds between NATS connection attempts.
        max_clients: WebSocket clients served at once (more are refused, as by the server).
        clock: monotonic seconds.
    """

    def __init__(self, url: str, *, host: str = "127.0.0.1", port: int = 8766,
                 prefix: str = "egonorm", token: str | None = None,
                 web_root: Path | None = None, allowed_origins: tuple[str, ...] = (),
                 max_message_bytes: int = 65536, pending_frames: int = 64,
                 reconnect_wait_s: float = 0.5, max_clients: int = 64,
                 clock: Clock = time.monotonic) -> None:
        from .config import ServerConfig

        self.url, self.prefix = url, prefix
        self.host, self.port = host, port
        self.token = token
        self.web_root = web_root if web_root is not None else ServerConfig().web_root
        self.allowed_origins = allowed_origins
        self.max_message_bytes = max_message_bytes
        self.pending_frames = pending_frames
        self.reconnect_wait_s = reconnect_wait_s
        self.clock = clock
        self.metrics = Metrics()
        self.hub = Hub(self.metrics, clock, max_clients=max_clients)
        self.hub.on_connect = self._greet
        self.stale = True
        self.frames = 0
        self.hellos = 0
        self.nc: Any = None
        self.server: Server | None = None
        self.routes: HttpRoutes | None = None
        self.started_at = clock()
        self._tasks: list[asyncio.Task[None]] = []
        self._refreshing: asyncio.Task[None] | None = None

    # ------------------------------------------------------------------ running
    async def start(self) -> None:
        """Listen, and start connecting to NATS (returns once listening)."""
        self.routes = HttpRoutes(web_root=self.web_root, metrics=self.metrics,
                                 health=self.health, control=self._no_control,
                                 host=self.host, ws_token=self.token,
                                 control_token=secrets.token_hex(16),
                                 control_loopback_only=True,
                                 allowed_origins=self.allowed_origins,
                                 max_clients=self.hub.max_clients,
                                 clients=lambda: len(self.hub.clients))
        self.server = await start_server(self.hub, self.host, self.port,
                                         self.max_message_bytes, self._process_request)
        self.port = int(next(iter(self.server.sockets)).getsockname()[1])
        self.routes.set_port(self.port)
        self._tasks.append(asyncio.create_task(self._connect(), name="relay-nats"))

    async def stop(self) -> None:
        """Stop serving and close the NATS connection (idempotent)."""
        tasks = self._tasks + ([self._refreshing] if self._refreshing else [])
        await cancel_and_wait(tasks)
        self._tasks.clear()
        self._refreshing = None
        if self.nc is not None:
            try:
                await asyncio.wait_for(self.nc.close(), 5)
            except Exception as e:  # a broken link may fail to close; nothing to keep
                log.debug("NATS close: %s", e)
            self.nc = None
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()
            self.server = None

    @property
    def url_ws(self) -> str:
        """The relay's WebSocket endpoint (loopback form for wildcard binds)."""
        from .app import url_host

        return f"ws://{url_host(self.host)}:{self.port}/ws"

    async def _process_request(self, connection: ServerConnection, request: Request
                               ) -> Response | None:
        assert self.routes is not None
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if upgrade and not self.hub.hello:
            return response(503, "the relay has no hello from the server yet\n")
        return await self.routes.process_request(connection, request)

    async def _no_control(self, performer: str) -> dict[str, Any]:
        raise KeyError("a relay has no performers: calibrate on the server")

    # ------------------------------------------------------------------ NATS
    async def _connect(self) -> None:

        async def on_error(e: Exception) -> None:
            if type(e).__name__ == "SlowConsumerError":
                self.metrics.frames_dropped.inc("nats_slow_consumer")
            else:
                log.warning("NATS %s: %s", self.url, e)

        async def on_disconnect() -> None:
            log.warning("NATS %s: disconnected; clients are told the relay is stale",
                        self.url)
            self._set_stale(True)

        async def on_reconnect() -> None:
            log.info("NATS %s: reconnected; asking for the hello", self.url)
            self._refresh()

        nc = await connect_retrying(self.url, "egonorm-relay", self.reconnect_wait_s,
                                    error_cb=on_error, disconnected_cb=on_disconnect,
                                    reconnected_cb=on_reconnect)
        self.nc = nc
        await nc.subscribe(frames_wildcard(self.prefix), cb=self._on_frame,
                           pending_msgs_limit=self.pending_frames,
                           pending_bytes_limit=self.pending_frames * 2**16)
        await nc.subscribe(hello_subject(self.prefix), cb=self._on_hello)
        self._refresh()

    def _refresh(self) -> None:
        if self._refreshing is None or self._refreshing.done():
            self._refreshing = asyncio.create_task(self._request_hello(), name="relay-hello")

    async def _request_hello(self) -> None:
        """Ask for the hello until one comes (the server may start after the relay)."""
        while True:
            nc = self.nc
            if nc is not None and nc.is_connected:
                try:
                    msg = await nc.request(hello_request_subject(self.prefix), b"",
                                           timeout=2.0)
                    self._install_hello(msg.data)
                    self._set_stale(False)
                    return
                except Exception as e:  # no responder yet, timeout, disconnect: retry
                    log.debug("hello request: %s", e)
            await asyncio.sleep(self.reconnect_wait_s)

    def _install_hello(self, data: bytes) -> None:
        streams = hello_stream_names(data)
        if data != self.hub.hello:
            self.hellos += 1
            self.hub.set_hello(data, streams, resend=bool(self.hub.hello))

    async def _on_hello(self, msg: Any) -> None:
        try:
            self._install_hello(msg.data)
        except ValueError as e:
            log.warning("ignored a bad hello from NATS: %s", e)

    async def _on_frame(self, msg: Any) -> None:
        if self.stale or not self.hub.hello:
            self.metrics.frames_dropped.inc("relay_stale")
            return
        try:
            bundle = msgpack.unpackb(msg.data, raw=False)
            entries = []
            for data in bundle["poses"]:
                pose = msgpack.unpackb(data, raw=False)
                entries.append((str(pose["avatar"]), bytes(data)))
        except (ValueError, KeyError, TypeError, msgpack.UnpackException) as e:
            self.metrics.frames_dropped.inc("bad_frame")
            log.warning("ignored a bad frame bundle on %s: %s", msg.subject, e)
            return
        hub = self.hub
        for stream, data in entries:
            # t_ingest is on the origin's clock (another machine's, maybe): no "total" stage
            hub.publish_encoded(stream, data)
        self.frames += 1
        hub.flush()

    # ------------------------------------------------------------------ clients
    def _set_stale(self, stale: bool) -> None:
        if stale == self.stale:
            return
        self.stale = stale
        self.hub.broadcast_control(encode_status(stale), "status")

    def _greet(self, session: ClientSession) -> None:
        if self.stale:
            session.offer_control(encode_status(True), "status")

    def health(self) -> dict[str, Any]:
        """The ``/healthz`` body."""
        nc = self.nc
        return {"status": "ok", "role": "relay", "uptime_s": self.clock() - self.started_at,
                "stale": self.stale,
                "nats": {"url": self.url, "prefix": self.prefix,
                         "connected": bool(nc is not None and nc.is_connected),
                         "frames": self.frames, "hellos": self.hellos},
                "clients": self.hub.snapshot()}
