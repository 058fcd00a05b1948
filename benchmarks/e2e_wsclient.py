"""A light WebSocket client connection for the end-to-end benchmark: websockets' sans-I/O
protocol on a plain socket, many connections served by one selector loop.

The protocol work is the library's own (:class:`websockets.client.ClientProtocol`: the
opening handshake and its checks, frame parsing and size limits, ping replies, the closing
handshake); this module only moves bytes between it and a non-blocking TCP socket. It
leaves out what the asyncio client (``websockets.asyncio.client``) adds around the same
code for every message (a transport callback, the message assembler, a future and a task
switch per ``recv``), which is most of that client's CPU per message here (see
docs/performance.md, "End-to-end latency").

Times of a message (both ``CLOCK_MONOTONIC`` seconds, comparable with the server's stamps):

- ``t_recv``: ``time.monotonic()`` when the protocol hands over the complete message, before
  it is decoded: the application has it (the asyncio client's ``recv()`` returning);
- ``t_kernel``: when the kernel queued the data on this socket, from the ``SO_TIMESTAMPNS``
  receive timestamp of the read that completed the message (on loopback that is inside the
  server's ``send``). The kernel stamps ``CLOCK_REALTIME``; it is moved onto the monotonic
  clock with the two clocks' offset read right after the read. NaN where the platform has
  no such timestamp. When one read completes several messages they share the read's stamp
  (the last segment's).
"""

from __future__ import annotations

import math
import socket
import struct
import sys
import time

from websockets.client import ClientProtocol
from websockets.frames import Opcode
from websockets.http11 import Response
from websockets.protocol import State
from websockets.uri import parse_uri

#: ``SO_TIMESTAMPNS`` (= its control-message type) of Linux's asm-generic/socket.h; the
#: payload is a ``struct timespec`` of two native longs
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")
_ANC_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0
#: bytes one read takes at most
READ_BYTES = 1 << 18

#: (message, t_recv, t_kernel)
Received = tuple[bytes, float, float]


class Connection:
    """One client connection: opened, handshaken and ready to read.

    Args:
        url: ``ws://host:port/path``.
        max_size: the largest message accepted [bytes] (larger ones fail the connection,
            as in websockets).
        timeout: seconds for connecting and the handshake.

    Raises:
        OSError: the TCP connection failed.
        ConnectionError: the server closed the connection or refused the handshake.
    """

    def __init__(self, url: str, max_size: int = 2**26, timeout: float = 60.0) -> None:
        uri = parse_uri(url)
        self.sock = socket.create_connection((uri.host, uri.port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.kernel_stamps = False
        if sys.platform.startswith("linux") and _ANC_BYTES:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.kernel_stamps = True
            except OSError:
                pass
        self._buf = bytearray(READ_BYTES)
        self._view = memoryview(self._buf)
        self._parts: list[bytes] = []
        self.closed = False
        self.protocol = ClientProtocol(uri, max_size=max_size)
        self.protocol.send_request(self.protocol.connect())
        self._flush()
        self.early: list[Received] = []  # messages that came with the handshake response
        while self.protocol.state is State.CONNECTING:
            self.early += self.read()
            if self.closed:
                raise ConnectionError(f"{url}: closed during the handshake "
                                      f"({self.protocol.handshake_exc})")

    def fileno(self) -> int:
        """The socket's file descriptor (for selectors)."""
        return self.sock.fileno()

    def setblocking(self, flag: bool) -> None:
        """Blocking reads (setup) or non-blocking ones (the selector loop)."""
        self.sock.setblocking(flag)

    def _flush(self) -> None:
        for chunk in self.protocol.data_to_send():
            if chunk:
                self.sock.sendall(chunk)
            else:  # the protocol asks to half-close
                try:
                    self.sock.shutdown(socket.SHUT_WR)
                except OSError:
                    pass

    def read(self) -> list[Received]:
        """One read from the socket: the messages it completed (possibly none).

        A non-blocking socket with nothing to read returns no message; end of stream
        or a failed protocol sets :attr:`closed`.
        """
        try:
            n, anc, _, _ = self.sock.recvmsg_into((self._view,), _ANC_BYTES)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            n, anc = 0, []
        t_kernel = math.nan
        if anc:
            ns = time.time_ns() - time.monotonic_ns()  # realtime - monotonic, now
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    t_kernel = (sec * 1_000_000_000 + nsec - ns) * 1e-9
        p = self.protocol
        if n == 0:
            p.receive_eof()
            self.closed = True
        else:
            p.receive_data(self._buf[:n])
        out: list[Received] = []
        clock = time.monotonic
        for ev in p.events_received():
            if isinstance(ev, Response):
                if p.handshake_exc is not None:
                    self.closed = True
                continue
            op = ev.opcode
            if op is Opcode.BINARY or op is Opcode.TEXT or op is Opcode.CONT:
                if not ev.fin:
                    self._parts.append(bytes(ev.data))
                    continue
                data = bytes(ev.data)
                if self._parts:
                    data = b"".join(self._parts) + data
                    self._parts.clear()
                out.append((data, clock(), t_kernel))
        self._flush()  # pongs, the closing handshake
        if p.state is State.CLOSED:
            self.closed = True
        return out

    def send(self, data: bytes) -> None:
        """Send one binary message (blocking until the kernel took it)."""
        self.protocol.send_binary(data)
        blocking = self.sock.getblocking()
        self.sock.setblocking(True)
        try:
            self._flush()
        finally:
            self.sock.setblocking(blocking)

    def start_close(self) -> None:
        """Send the close frame (code 1000); the server's answer ends the stream."""
        if self.protocol.state is State.OPEN:
            self.protocol.send_close(1000)
            self.sock.setblocking(True)
            try:
                self._flush()
            except OSError:
                self.closed = True
            finally:
                self.sock.setblocking(False)

    def close(self) -> None:
        """Release the socket."""
        self.closed = True
        self.sock.close()
