"""The only I/O of ingest: UDP, serial and BVH replay sources around the sans-I/O decoders.

Every source stamps the frames it delivers: ``ingest_time`` from its injected clock
(seconds, monotonic), ``performer`` from its configuration when the wire carries none, and
``seq`` from a per-performer counter when the wire carries none. It exposes ``stats`` (the
decoder's :class:`IngestStats` plus its own counters) and ``stale`` for ``/metrics``, and
logs decode errors at most once per ``log_interval`` seconds (the last error's text and how
many there were since the previous line).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

import serial

from egonorm_core.skeleton import Motion

from ..frames import Frame
from ._bounds import FrameBounds
from ._stats import IngestStats

log = logging.getLogger("egonorm.ingest")

Clock = Callable[[], float]
FrameCallback = Callable[[Frame], None]


class Decoder(Protocol):
    """What a source needs from a decoder."""

    stats: IngestStats

    def feed(self, data: bytes) -> list[Frame]: ...


class _Source:
    def __init__(self, name: str, stats: IngestStats, on_frame: FrameCallback, clock: Clock,
                 performer: str | None, stale_after: float, log_interval: float,
                 bounds: FrameBounds | None = None) -> None:
        self.name = name
        self.stats = stats
        self.on_frame = on_frame
        self.clock = clock
        self.performer = performer
        self.stale_after = float(stale_after)
        self.log_interval = float(log_interval)
        self.last_frame_time: float | None = None
        #: the physical range a frame must lie in (dropped and counted otherwise)
        self.bounds = bounds if bounds is not None else FrameBounds()
        self._seq: dict[str | None, int] = {}
        self._last_log = -float("inf")

    @property
    def stale(self) -> bool:
        """True when no frame arrived for more than ``stale_after`` seconds (or ever)."""
        last = self.last_frame_time
        return last is None or self.clock() - last > self.stale_after

    def _stamp(self, frames: list[Frame], now: float | None = None) -> list[Frame]:
        """Fill performer, seq and ``ingest_time`` (the receive time, taken before
        decoding when the caller passes it, so the decode stage includes the decoder)."""
        if now is None:
            now = self.clock()
        out = []
        for f in frames:
            performer = f.performer if f.performer is not None else self.performer
            seq = f.seq
            if seq is None:
                if performer not in self._seq and len(self._seq) >= 1024:
                    self._seq.clear()  # names come off the wire: bound the table
                seq = self._seq.get(performer, 0)
                self._seq[performer] = seq + 1
            out.append(dataclasses.replace(f, performer=performer, seq=seq, ingest_time=now))
        if out:
            self.last_frame_time = now
        return out

    def _emit(self, frames: list[Frame]) -> None:
        for f in frames:
            bad = self.bounds.check(f.rotations, f.translations)
            if bad is not None:
                self.stats.error(*bad)
                self.stats.frames -= 1  # produced by the decoder, not delivered
                continue
            try:
                self.on_frame(f)
            except Exception:
                self.stats.counters["callback_errors"] += 1
                log.exception("%s: frame callback failed", self.name)

    def _maybe_log(self) -> None:
        st = self.stats
        if st.errors_since_log and self.clock() - self._last_log >= self.log_interval:
            log.warning("%s: %d input error(s) dropped since the last report; last: %s",
                        self.name, st.errors_since_log, st.last_error)
            st.errors_since_log = 0
            self._last_log = self.clock()


class UdpSource(_Source):
    """Datagrams on ``host:port`` into a decoder (asyncio DatagramProtocol).

    Args:
        decoder: a datagram decoder (native, Axis binary/string, VMC); it enforces its own
            maximum datagram size.
        host, port: where to bind (default loopback; port 0 picks a free one).
        on_frame: called on the event loop with each stamped frame.
        clock: seconds, monotonic (ingest_time, staleness, log rate).
        performer: performer for frames whose format carries none.
        stale_after: seconds without a frame before ``stale`` is True.
        log_interval: seconds between two error log lines.
        bounds: the range check of every frame (default :class:`FrameBounds`'s).
    """

    def __init__(self, decoder: Decoder, *, on_frame: FrameCallback, host: str = "127.0.0.1",
                 port: int = 0, clock: Clock = time.monotonic, performer: str | None = None,
                 stale_after: float = 1.0, log_interval: float = 5.0,
                 name: str | None = None, bounds: FrameBounds | None = None) -> None:
        super().__init__(name or f"udp://{host}:{port}", decoder.stats, on_frame, clock,
                         performer, stale_after, log_interval, bounds)
        self.decoder = decoder
        self.host, self.port = host, int(port)
        self._transport: asyncio.DatagramTransport | None = None
        self._sock: socket.socket | None = None
        #: datagrams read per wake-up beyond the first (bounded so the loop stays fair)
        self.max_drain = 256

    async def start(self) -> tuple[str, int]:
        """Bind and start receiving; returns the bound (host, port)."""
        loop = asyncio.get_running_loop()
        source = self

        class _Protocol(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                source.datagram_received(data)

            def error_received(self, exc: Exception) -> None:
                source.stats.counters["socket_errors"] += 1

        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((self.host, self.port))
        except OSError:
            sock.close()
            raise
        self._sock = sock
        transport, _ = await loop.create_datagram_endpoint(_Protocol, sock=sock)
        self._transport = transport
        host, port = transport.get_extra_info("sockname")[:2]
        self.port = int(port)
        self.name = f"udp://{host}:{port}"
        return host, self.port

    def datagram_received(self, data: bytes) -> None:
        """Feed one datagram (the protocol calls this; tests may too), then drain what
        else is already waiting in the socket: asyncio reads one datagram per loop
        iteration, so behind a busy loop frames would queue in the kernel and arrive late;
        drained, they reach the latest-frame slot together and the stale ones are dropped
        there (counted as superseded)."""
        self._feed(data)
        sock = self._sock
        if sock is None:
            return
        for _ in range(self.max_drain):
            try:
                more = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.stats.counters["socket_errors"] += 1
                break
            self.stats.counters["drained"] += 1
            self._feed(more)

    def _feed(self, data: bytes) -> None:
        received = self.clock()
        self.stats.counters["datagrams"] += 1
        self.stats.counters["bytes"] += len(data)
        self._emit(self._stamp(self.decoder.feed(data), received))
        self._maybe_log()

    def close(self) -> None:
        """Stop receiving and release the socket."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self._sock = None


class SerialLike(Protocol):
    """The part of ``serial.Serial`` a SerialSource uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def close(self) -> None: ...


def _open_serial(port: str, baudrate: int, timeout: float) -> SerialLike:
    dev: SerialLike = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout)
    return dev


class SerialSource(_Source):
    """A serial device (pyserial) read in a thread; reconnects with exponential backoff.

    Args:
        decoder: a stream decoder (BVH lines, Axis string, Axis binary in stream mode); its
            ``reset()`` (if any) is called on every (re)connect.
        port: device path or pyserial URL (``/dev/ttyUSB0``, ``loop://``).
        baudrate: bits per second.
        on_frame: called with each stamped frame: on ``loop`` (thread-safe hand-over) when
            :meth:`start` got one, else in the reader thread.
        backoff_initial, backoff_max: seconds before reopening after a loss or a failed
            open; doubles after each failure, back to the initial value once open.
        read_timeout: seconds a read blocks at most (bounds the reaction to :meth:`stop`);
            bytes are handed to the decoder as soon as they arrive.
        open_port: ``(port, baudrate, timeout) -> serial-like`` (tests inject failures).
        wait: ``(seconds) -> stopped?`` used for backoff delays (default: the stop event).

    Counters: ``connects``, ``disconnects`` (an open port lost), ``open_failures``, ``bytes``.
    """

    def __init__(self, decoder: Decoder, port: str, *, on_frame: FrameCallback,
                 baudrate: int = 115200, clock: Clock = time.monotonic,
                 performer: str | None = None, stale_after: float = 1.0,
                 log_interval: float = 5.0, backoff_initial: float = 0.1,
                 backoff_max: float = 5.0, read_timeout: float = 0.1, read_size: int = 4096,
                 open_port: Callable[[str, int, float], SerialLike] = _open_serial,
                 wait: Callable[[float], bool] | None = None,
                 bounds: FrameBounds | None = None) -> None:
        super().__init__(f"serial:{port}", decoder.stats, on_frame, clock, performer,
                         stale_after, log_interval, bounds)
        self.decoder = decoder
        self.port, self.baudrate = port, int(baudrate)
        self.backoff_initial, self.backoff_max = float(backoff_initial), float(backoff_max)
        self.read_timeout, self.read_size = float(read_timeout), int(read_size)
        self.open_port = open_port
        self._stop = threading.Event()
        self.wait = wait or self._stop.wait
        self.connected = False
        self.delays: deque[float] = deque(maxlen=32)  # recent backoff delays, seconds
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_open_log = -float("inf")

    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        """Start the reader thread (frames are handed to ``loop`` when given)."""
        self._loop = loop
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Ask the reader thread to finish and wait up to ``timeout`` seconds."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def _backoff(self, delay: float) -> tuple[bool, float]:
        self.delays.append(delay)
        return self.wait(delay), min(delay * 2.0, self.backoff_max)

    def _run(self) -> None:
        delay = self.backoff_initial
        while not self._stop.is_set():
            try:
                dev = self.open_port(self.port, self.baudrate, self.read_timeout)
            except (OSError, serial.SerialException, ValueError) as exc:
                self.stats.counters["open_failures"] += 1
                if self.clock() - self._last_open_log >= self.log_interval:
                    log.warning("%s: cannot open (%s); retrying in %.1f s", self.name, exc, delay)
                    self._last_open_log = self.clock()
                stopped, delay = self._backoff(delay)
                if stopped:
                    break
                continue
            self.connected = True
            self.stats.counters["connects"] += 1
            delay = self.backoff_initial
            reset = getattr(self.decoder, "reset", None)
            if callable(reset):
                reset()
            try:
                while not self._stop.is_set():
                    # block for the first byte only (read(n) waits for n bytes or the
                    # timeout), then take what is already buffered: no added latency
                    data = dev.read(1)
                    if data:
                        waiting = dev.in_waiting
                        if waiting:
                            data += dev.read(min(waiting, self.read_size))
                        self._received(data)
            except (OSError, serial.SerialException) as exc:
                self.stats.counters["disconnects"] += 1
                log.warning("%s: device lost (%s); reconnecting", self.name, exc)
            finally:
                self.connected = False
                try:
                    dev.close()
                except (OSError, serial.SerialException):
                    pass
            if self._stop.is_set():
                break
            stopped, delay = self._backoff(delay)
            if stopped:
                break

    def _received(self, data: bytes) -> None:
        self.stats.counters["bytes"] += len(data)
        frames = self._stamp(self.decoder.feed(data))
        if frames:
            if self._loop is not None:
                self._loop.call_soon_threadsafe(self._emit, frames)
            else:
                self._emit(frames)
        self._maybe_log()


class BvhReplaySource(_Source):
    """Plays a motion as a live performer at its frame rate times ``rate``.

    Frame ``k`` of a pass is due at ``start + k * frame_time / rate`` on ``clock``; each
    wake-up emits the latest due frame (frames overtaken by a late wake-up are counted in
    ``counters["skipped"]``, not sent late). With ``loop`` the motion restarts after its last
    frame (``counters["loops"]``); without, :meth:`run` returns. seq counts emitted frames
    across loops; capture_time is the frame's due time on ``clock``.

    Args:
        motion: the clip (any skeleton).
        on_frame: called with each frame.
        performer: performer name of the frames.
        rate: playback speed factor (> 0; 2.0 plays twice as fast).
        loop: restart at the end.
        clock: seconds, monotonic.
        sleep: ``async (seconds) -> None`` (tests pass one that advances a fake clock).
    """

    def __init__(self, motion: Motion, *, on_frame: FrameCallback, performer: str = "replay",
                 rate: float = 1.0, loop: bool = True, clock: Clock = time.monotonic,
                 sleep: Callable[[float], Awaitable[object]] = asyncio.sleep,
                 stale_after: float = 1.0, log_interval: float = 5.0,
                 bounds: FrameBounds | None = None) -> None:
        if not rate > 0:
            raise ValueError(f"replay rate must be positive, got {rate!r}")
        super().__init__(f"replay:{performer}", IngestStats(), on_frame, clock, performer,
                         stale_after, log_interval, bounds)
        self.motion = motion
        self.rate = float(rate)
        #: shortest sleep between two wake-ups [s], whatever the rate and frame time: the
        #: loop always gets time for I/O and a stop request
        self.min_sleep = 1e-3
        self.loop = loop
        self.sleep = sleep
        self._stopped = False

    def stop(self) -> None:
        """Make :meth:`run` return at its next wake-up."""
        self._stopped = True

    async def run(self) -> None:
        """Emit frames until stopped (or, without ``loop``, until the last frame)."""
        self._stopped = False
        nf = self.motion.num_frames
        if nf == 0:
            return
        period = self.motion.frame_time / self.rate
        base = self.clock()
        last = -1
        seq = 0
        while not self._stopped:
            now = self.clock()
            due = int((now - base) / period + 1e-9)
            if due >= nf:
                if not self.loop:
                    return
                passes = due // nf
                self.stats.counters["loops"] += passes
                base += passes * nf * period
                last = -1
                continue
            if due > last:
                self.stats.counters["skipped"] += due - last - 1
                frame = Frame(self.performer, seq, base + due * period,
                              self.motion.rotations[due].copy(),
                              self.motion.translations[due].copy(), ingest_time=now)
                seq += 1
                last = due
                self.stats.frames += 1
                self.last_frame_time = now
                self._emit([frame])
                if self._stopped:
                    return
            await self.sleep(max(self.min_sleep, base + (last + 1) * period - self.clock()))
