"""The server's side of the NATS scale-out: subjects, and the publisher that never blocks.

Rules of this module (the relay side is :mod:`egonorm_server.relay`):

- Subjects under a prefix ``P`` (``[cluster] subject_prefix``, default ``egonorm``):
  ``P.frames.<performer>`` carries each frame's ``poses`` bundle of every stream of that
  performer (the bytes a WebSocket client subscribed to everything gets, ``t_send``
  included); ``P.hello`` the ``hello`` message whenever it changes (a calibration);
  ``P.hello.get`` answers a request with the current ``hello`` (relays that join late or
  reconnect ask it). A performer name is made a subject token by replacing every character
  other than ``A-Z a-z 0-9 _ -`` with ``_``.
- Publishing never blocks the frame: the hub's frame listener only puts the bundle into a
  latest-wins slot per subject; one task writes the slots to the connection. While NATS is
  unreachable, frames are dropped (``egonorm_frames_dropped_total{reason="nats_down"}``),
  never buffered to arrive late; a bundle replaced in its slot before the task wrote it is
  ``nats_slow``. The connection retries for ever (nats-py reconnects; a first connection
  that fails is retried every ``reconnect_wait_s``).
"""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import Callable
from typing import Any

from .errors import ConfigError
from .metrics import Metrics
from .tasks import cancel_and_wait

log = logging.getLogger("egonorm.nats")

DEFAULT_PREFIX = "egonorm"
_TOKEN = re.compile(r"[^A-Za-z0-9_-]")
#: a valid subject prefix: dot-separated tokens
PREFIX_RE = re.compile(r"^[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*$")


def subject_token(name: str) -> str:
    """``name`` as one subject token (see the module rules)."""
    return _TOKEN.sub("_", name) or "_"


def frames_subject(prefix: str, performer: str) -> str:
    """The subject of a performer's frame bundles."""
    return f"{prefix}.frames.{subject_token(performer)}"


def frames_wildcard(prefix: str) -> str:
    """The subject every performer's frames match."""
    return f"{prefix}.frames.*"


def hello_subject(prefix: str) -> str:
    """Where a changed ``hello`` is published."""
    return f"{prefix}.hello"


def hello_request_subject(prefix: str) -> str:
    """Where the current ``hello`` is asked for (request/reply)."""
    return f"{prefix}.hello.get"


def connect_options(name: str, reconnect_wait_s: float) -> dict[str, Any]:
    """nats-py ``connect`` options shared by the publisher and the relays: reconnect for
    ever, small outbound buffer (a stalled link drops instead of queueing)."""
    return {"name": name, "allow_reconnect": True, "max_reconnect_attempts": -1,
            "reconnect_time_wait": reconnect_wait_s, "connect_timeout": 2,
            "ping_interval": 5, "max_outstanding_pings": 2, "pending_size": 2 * 2**20}


async def connect_retrying(url: str, name: str, reconnect_wait_s: float,
                           **callbacks: Any) -> Any:
    """A nats-py connection to ``url`` (comma-separated servers) with
    :func:`connect_options`, retried every ``reconnect_wait_s`` until it succeeds (each
    failure logged); ``callbacks`` are nats-py's ``error_cb``, ``disconnected_cb``, ...."""
    import nats

    while True:
        try:
            return await nats.connect(url.split(","), **callbacks,
                                      **connect_options(name, reconnect_wait_s))
        except Exception as e:  # nats-py raises several types; retry them all
            log.warning("NATS %s: cannot connect (%s); retrying", url, e)
            await asyncio.sleep(reconnect_wait_s)


class NatsPublisher:
    """Publishes the hub's frame bundles and the ``hello`` to NATS (see the module rules).

    Args:
        url: NATS server URL(s), comma-separated (``nats://host:4222``).
        prefix: subject prefix.
        metrics: drop counters.
        hello: returns the current ``hello`` message.
        reconnect_wait_s: seconds between connection attempts.
    """

    def __init__(self, url: str, prefix: str, metrics: Metrics, hello: Callable[[], bytes],
                 reconnect_wait_s: float = 0.5) -> None:
        self.url, self.prefix = url, prefix
        self.metrics = metrics
        self.hello = hello
        self.reconnect_wait_s = reconnect_wait_s
        self.published = 0
        self.nc: Any = None
        self._slots: dict[str, bytes] = {}
        self._event = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def connected(self) -> bool:
        """Whether the connection is up now."""
        return self.nc is not None and bool(self.nc.is_connected)

    def offer_frame(self, performer: str, bundle: bytes) -> None:
        """The hub's frame listener: a frame's bundle of every stream (never blocks)."""
        if not self.connected:
            self.metrics.frames_dropped.inc("nats_down")
            return
        subject = frames_subject(self.prefix, performer)
        if subject in self._slots:
            self.metrics.frames_dropped.inc("nats_slow")
        self._slots[subject] = bundle
        self._event.set()

    def hello_changed(self) -> None:
        """Publish the new ``hello`` (after a calibration) to the relays."""
        if self.connected:
            self._slots[hello_subject(self.prefix)] = self.hello()
            self._event.set()

    async def start(self) -> None:
        """Start connecting (in the background) and the writer task.

        Raises:
            ConfigError: nats-py is not installed.
        """
        try:
            import nats  # noqa: F401
        except ImportError:
            raise ConfigError("[cluster] nats is set but nats-py is not installed: "
                              "pip install 'egonorm[cluster]'") from None
        self._tasks.append(asyncio.create_task(self._connect(), name="nats-connect"))
        self._tasks.append(asyncio.create_task(self._write(), name="nats-publish"))

    async def _connect(self) -> None:

        async def on_error(e: Exception) -> None:
            log.warning("NATS %s: %s", self.url, e)

        async def on_disconnect() -> None:
            log.warning("NATS %s: disconnected; frames are dropped until it is back",
                        self.url)

        async def on_reconnect() -> None:
            log.info("NATS %s: reconnected", self.url)

        nc = await connect_retrying(self.url, "egonorm-server", self.reconnect_wait_s,
                                    error_cb=on_error, disconnected_cb=on_disconnect,
                                    reconnected_cb=on_reconnect)

        async def reply(msg: Any) -> None:
            if msg.reply:
                await nc.publish(msg.reply, self.hello())

        await nc.subscribe(hello_request_subject(self.prefix), cb=reply)
        self.nc = nc
        log.info("NATS %s: publishing under %s.*", self.url, self.prefix)

    async def _write(self) -> None:
        while True:
            await self._event.wait()
            self._event.clear()
            while self._slots:
                subject = next(iter(self._slots))
                data = self._slots.pop(subject)
                if not self.connected:
                    self.metrics.frames_dropped.inc("nats_down")
                    continue
                try:
                    await self.nc.publish(subject, data)
                    self.published += 1
                except Exception as e:  # a reconnecting client raises; drop the frame
                    self.metrics.frames_dropped.inc("nats_down")
                    log.debug("NATS publish failed: %s", e)

    async def stop(self) -> None:
        """Stop the tasks and close the connection."""
        await cancel_and_wait(self._tasks)
        self._tasks.clear()
        if self.nc is not None:
            try:
                await asyncio.wait_for(self.nc.close(), 5)
            except Exception as e:  # closing a broken link may fail; nothing to keep
                log.debug("NATS close: %s", e)
            self.nc = None

    def health(self) -> dict[str, Any]:
        """For ``/healthz``."""
        return {"url": self.url, "prefix": self.prefix, "connected": self.connected,
                "published": self.published}
