"""The processes of the end-to-end benchmark (:mod:`benchmarks.e2e`): the server under
test, the client processes, the paced UDP sender, and readings of their CPU use from /proc.
"""

from __future__ import annotations

import os
import queue
import re
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import msgpack
import numpy as np
from egonorm_server.config import resolve_path
from egonorm_server.ingest.native import encode_frame

from egonorm_core.bvh import clip_to_motion, read_bvh

REPO = Path(__file__).resolve().parents[1]
SKELETON = "package:egonorm_core/data/cmu_143_35_macarena.bvh"
AVATARS: tuple[str, ...] = ("child", "ogre", "longarms", "giant")
PERFORMER = "p"
RATE_HZ = 120.0
#: unmeasured frames before each setting's measured ones [s]
WARMUP_S = 0.5
#: connections per client process at most (and at least one process per usable CPU)
CLIENTS_PER_PROCESS = 32


def cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system) a process has used so far [s], or None if unknown.

    psutil when it is installed, else ``/proc/<pid>/stat`` (Linux); the process's own
    threads are included, its children are not.
    """
    try:
        import psutil  # type: ignore[import-untyped]
    except ImportError:
        psutil = None
    if psutil is not None:
        try:
            t = psutil.Process(pid).cpu_times()
            return float(t.user + t.system)
        except (psutil.Error, OSError):
            return None
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rfind(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def runqueue_wait_seconds(pid: int) -> float | None:
    """Time the process's main thread spent runnable but waiting for a CPU so far [s]
    (``/proc/<pid>/schedstat``, Linux; None elsewhere). For the server that thread runs the
    event loop: this is how much other processes delayed it."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return None


def udp_drops(port: int) -> int | None:
    """Datagrams the kernel dropped so far on the UDP socket bound to ``port`` (its receive
    buffer was full), from ``/proc/net/udp``; None when unknown."""
    want = f"{port:04X}"
    for proc_file in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(proc_file).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 12 and f[1].rsplit(":", 1)[-1] == want:
                return int(f[-1])
    return None


class _Lines:
    """A background reader of a text stream, so waiting for a line can time out."""

    def __init__(self, stream: IO[str]) -> None:
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def expect(self, pattern: str, timeout: float, what: str) -> re.Match[str]:
        """The first further line matching ``pattern`` (RuntimeError on EOF or timeout)."""
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                raise RuntimeError(f"{what}: the process ended; its output was: "
                                   + " | ".join(self.seen[-10:]))
            self.seen.append(line)
            m = rx.search(line)
            if m:
                return m


def stop_process(proc: subprocess.Popen[Any], grace_s: float = 15.0) -> None:
    """End a child process: SIGTERM, then SIGKILL after ``grace_s`` seconds."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _child_env() -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("EGONORM_HOST", None)  # loopback, no token: the generated config decides
    env.pop("EGONORM_TOKEN", None)
    env.pop("EGONORM_PORT", None)  # the generated config's port 0
    env.pop("EGONORM_NATS", None)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


def write_config(directory: Path, avatars: Sequence[str] = AVATARS,
                 method: str = "egonorm", nats_url: str | None = None) -> Path:
    """The server configuration of the benchmark (see the module docstring); with
    ``nats_url`` it publishes to that NATS server (``[cluster]``)."""
    lines = ["[server]", 'host = "127.0.0.1"', "port = 0", 'retarget_place = "auto"',
             "max_clients = 1024", "",  # the settings go up to 128 clients (default cap 64)
             *(["[cluster]", f'nats = "{nats_url}"', ""] if nats_url else []),
             "[[performers]]", f'name = "{PERFORMER}"', f'skeleton = "{SKELETON}"',
             "calibration_frame = 0", 'units = "auto"',
             'source = { type = "udp", host = "127.0.0.1", port = 0, format = "native" }', ""]
    for a in avatars:
        lines += ["[[avatars]]", f'name = "{a}"', f'character = "{a}"', f'method = "{method}"',
                  f'performer = "{PERFORMER}"', ""]
    path = directory / "e2e.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


class ServerProcess:
    """``egonorm serve`` on a generated configuration, as a subprocess.

    Attributes:
        port: the WebSocket/HTTP port; udp: the ingest (host, port); pid: its process id.
    """

    def __init__(self, config: Path, startup_timeout: float = 600.0) -> None:
        self.stderr_path = config.with_suffix(".stderr.txt")
        self._stderr = self.stderr_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "egonorm_cli", "serve", "--config", str(config),
             "--log-level", "warning"], stdout=subprocess.PIPE, stderr=self._stderr,
            stdin=subprocess.DEVNULL, text=True, env=_child_env(), cwd=str(config.parent),
            start_new_session=True)
        assert self.proc.stdout is not None
        self._out = _Lines(self.proc.stdout)
        try:
            m = self._out.expect(r"viewer at http://127\.0\.0\.1:(\d+)/", startup_timeout,
                                 "the server to listen")
            self.port = int(m.group(1))
            m = self._out.expect(r"listening on udp ([\d.]+):(\d+)", 30.0,
                                 "the server's UDP source")
            self.udp = (m.group(1), int(m.group(2)))
        except RuntimeError as e:
            self.stop()
            raise RuntimeError(f"{e}; stderr: {self.stderr_path.read_text()[-2000:]}") from None
        self.pid = self.proc.pid

    @property
    def ws_url(self) -> str:
        """The WebSocket endpoint."""
        return f"ws://127.0.0.1:{self.port}/ws"

    def get(self, path: str) -> str:
        """GET an HTTP path of the server (``/metrics``, ``/healthz``)."""
        url = f"http://127.0.0.1:{self.port}{path}"
        with urllib.request.urlopen(url, timeout=30) as resp:  # noqa: S310 (loopback)
            return str(resp.read().decode())

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 15 s."""
        stop_process(self.proc)
        self._stderr.close()


class ClientProcess:
    """One :mod:`benchmarks.e2e_client` process holding ``count`` connections of ``kind``
    (``lite`` or ``asyncio``)."""

    def __init__(self, url: str, count: int, first: int, out: Path,
                 subscribe: Sequence[str] = (), bundle: bool = True,
                 kind: str = "lite") -> None:
        self.out = out
        self.stderr_path = out.with_suffix(".stderr.txt")
        self._stderr = self.stderr_path.open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.e2e_client", "--url", url, "--clients",
             str(count), "--first", str(first), "--out", str(out),
             "--subscribe", ",".join(subscribe), "--kind", kind]
            + (["--bundle"] if bundle else []),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, text=True,
            env=_child_env(), start_new_session=True)
        assert self.proc.stdout is not None
        self._out = _Lines(self.proc.stdout)
        self.pid = self.proc.pid

    def _fail(self, e: RuntimeError) -> RuntimeError:
        return RuntimeError(f"client process: {e}; stderr: "
                            f"{self.stderr_path.read_text()[-2000:]}")

    def wait_ready(self, timeout: float = 120.0) -> None:
        """Until every connection has its ``hello``."""
        try:
            self._out.expect(r"^ready$", timeout, "the clients to connect")
        except RuntimeError as e:
            raise self._fail(e) from None

    def stop(self, last_seq: int) -> None:
        """Ask the clients to drain up to ``last_seq`` and exit."""
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(f"stop {last_seq}\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def result(self, timeout: float = 120.0) -> dict[str, np.ndarray]:
        """The records the process wrote (after :meth:`stop`)."""
        try:
            self._out.expect(r"^done$", timeout, "the clients to finish")
        except RuntimeError as e:
            raise self._fail(e) from None
        self.proc.wait(30)
        self._stderr.close()
        with np.load(self.out) as z:
            return {k: z[k] for k in z.files}

    def kill(self) -> None:
        """End the process if it is still running."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if not self._stderr.closed:
            self._stderr.close()


# ----------------------------------------------------------------------------- sender

class Sender:
    """Native frames of the demo clip over UDP, paced on ``time.monotonic``.

    The sequence number keeps counting across settings (the server drops a sequence number
    that goes back). Each datagram is encoded in advance with ``t = 0.0``; the 8 bytes of
    that msgpack float64 are overwritten with ``time.monotonic()`` just before ``sendto``.
    """

    def __init__(self, addr: tuple[str, int]) -> None:
        self.addr = addr
        self.motion, _, _ = clip_to_motion(read_bvh(resolve_path(SKELETON, REPO)), "auto")
        self.seq = 0
        self.late = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def _encode(self, seq: int) -> tuple[bytearray, int]:
        m = self.motion
        k = seq % m.num_frames
        buf = bytearray(encode_frame(PERFORMER, m.skeleton, m.rotations[k], m.translations[k],
                                     seq=seq, capture_time=0.0))
        off = buf.find(b"\xa1t\xcb")  # the key "t" and the float64 marker
        if off < 0:
            raise RuntimeError("encode_frame output has no float64 't' field to stamp")
        return buf, off + 3

    def send(self, count: int, rate_hz: float,
             at: Callable[[int], None] | None = None) -> tuple[int, int]:
        """Send ``count`` frames at ``rate_hz``; ``at(i)`` runs before frame ``i`` is sent
        (and ``at(count)`` after the last). Returns the (first, last) sequence numbers."""
        frames = [self._encode(self.seq + i) for i in range(count)]
        period = 1.0 / rate_hz
        clock, sleep, pack, sendto = time.monotonic, time.sleep, struct.pack_into, \
            self.sock.sendto
        first = self.seq
        start = clock() + 0.01
        for i, (buf, off) in enumerate(frames):
            if at is not None:
                at(i)
            delay = start + i * period - clock()
            if delay > 0:
                sleep(delay)
            elif delay < -period:
                self.late += 1
            pack(">d", buf, off, clock())
            sendto(buf, self.addr)
        if at is not None:
            at(count)
        if frames:
            check = msgpack.unpackb(bytes(frames[0][0]), raw=False)
            if not (check["seq"] == first and check["t"] > 0):
                raise RuntimeError("the stamped frame does not decode to its seq and time")
        self.seq += count
        return first, self.seq - 1

    def close(self) -> None:
        """Release the socket."""
        self.sock.close()


# ----------------------------------------------------------------------------- metrics
