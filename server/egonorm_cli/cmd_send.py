"""``egonorm send``: a traffic generator that plays a BVH file as live mocap over UDP.

The wire formats are made by :mod:`egonorm_cli.send_encoders`. With ``--config`` (the
server's configuration) the destination, the format and the performer name come from the
performer the config names (``--performer``, else its only UDP performer), a native send
checks that the file has that performer's joints, and after the first second of sending
the server's ``/healthz`` is asked how many of the frames it took: when it took none, the
sender says so loudly (and exits 1 at the end), naming the decode errors the server
counted. Without ``--config`` a native send under a defaulted performer name warns that a
server drops frames of a performer it does not know.

Frames are paced on ``time.monotonic`` at the file's frame rate times ``--rate``
(``--rate 0``: as fast as possible).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import socket
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

from egonorm_server.config import TOKEN_ENV, Config, UdpSourceConfig, load_config
from egonorm_server.errors import UserError

from egonorm_core.bvh import clip_to_motion, read_bvh, write_bvh
from egonorm_core.skeleton import Motion

from . import send_encoders as E
from .send_encoders import Encoder

NAME = "send"
HELP = "Play a BVH file as live mocap traffic over UDP (native, Axis Neuron or VMC format)."
FORMATS = ("native", "axis-bin", "axis-str", "vmc")
#: seconds of sending after which the server is asked whether it took the frames
VERIFY_AFTER_S = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``egonorm send``."""
    parser.add_argument("file", metavar="FILE.bvh", help="the motion to play")
    parser.add_argument("--to", metavar="udp://HOST:PORT",
                        help="destination (only udp:// URLs; default: from --config)")
    parser.add_argument("--config", "-c", type=Path, metavar="SERVER.toml",
                        help="the server's configuration: destination, format and performer "
                             "from it, and a check that the server takes the frames")
    parser.add_argument("--format", choices=FORMATS, default=None,
                        help="wire format (default: the config's, else native)")
    parser.add_argument("--rate", type=float, default=1.0, metavar="R",
                        help="playback speed factor (default 1; 0 sends as fast as possible)")
    parser.add_argument("--loop", action="store_true", help="restart at the end of the file")
    parser.add_argument("--performer", metavar="NAME",
                        help="performer name (default: the config's, else the file's stem)")
    parser.add_argument("--frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--units", default="auto",
                        help="BVH units: m, cm, mm, inch, auto or metres per unit (default auto)")
    parser.add_argument("--axis-order", default="YXZ", metavar="ORDER",
                        help="Axis formats: rotation order (default YXZ)")
    parser.add_argument("--with-displacement", action="store_true",
                        help="Axis formats: send every joint's translation (354 values)")


def parse_udp_url(text: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); anything else is a UserError."""
    parts = urlsplit(text)
    if parts.scheme != "udp":
        raise UserError(f"--to {text!r}: only udp://HOST:PORT destinations are supported")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536 or parts.path not in ("",
                                                                                       "/"):
        raise UserError(f"--to {text!r}: expected udp://HOST:PORT with a port in 1-65535")
    return parts.hostname, port


@dataclasses.dataclass(frozen=True)
class Target:
    """Where and what to send: host, port, format, performer, and the server's HTTP base
    URL to verify with (None without ``--config``)."""

    host: str
    port: int
    fmt: str
    performer: str
    verify_url: str | None = None


def _connect_host(host: str) -> str:
    return {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(host, host)


def target_from_config(cfg: Config, args: argparse.Namespace) -> Target:
    """The performer ``--performer`` names (else the only UDP one) of a server config."""
    where = cfg.path or "the config"
    udp = [p for p in cfg.performers if isinstance(p.source, UdpSourceConfig)]
    if args.performer:
        chosen = [p for p in cfg.performers if p.name == args.performer]
        if not chosen:
            raise UserError(f"--performer {args.performer!r}: {where} has no such performer; "
                            f"it has {', '.join(p.name for p in cfg.performers)}")
        if not isinstance(chosen[0].source, UdpSourceConfig):
            raise UserError(f"--performer {args.performer!r}: in {where} its source is "
                            f"{chosen[0].source.type}, not udp")
    elif len(udp) == 1:
        chosen = udp
    else:
        raise UserError(f"{where}: {len(udp)} UDP performers "
                        f"({', '.join(p.name for p in udp) or 'none'}); name one with "
                        "--performer")
    perf = chosen[0]
    src = perf.source
    assert isinstance(src, UdpSourceConfig)
    if src.port == 0:
        raise UserError(f"{where}: performer {perf.name} listens on port 0 (a free port "
                        "chosen at start): pass --to with the port the server printed")
    fmt = args.format or src.format
    if fmt != src.format:
        raise UserError(f"--format {fmt}: performer {perf.name} in {where} reads "
                        f"{src.format}")
    host, port = _connect_host(src.host), src.port
    if args.to:
        host, port = parse_udp_url(args.to)
    srv = cfg.server
    return Target(host, port, fmt, perf.name,
                  f"http://{_connect_host(srv.host)}:{srv.port}" if srv.port else None)


def check_skeleton(cfg: Config, performer: str, motion: Motion, file: str) -> None:
    """A native send must carry the configured performer skeleton's joints."""
    want = read_bvh(cfg.performer(performer).skeleton).names
    got = motion.skeleton.names
    if tuple(want) != tuple(got):
        missing = [n for n in want if n not in got][:5]
        extra = [n for n in got if n not in want][:5]
        raise UserError(f"{file}: its joints differ from performer {performer}'s skeleton "
                        f"{cfg.performer(performer).skeleton} (missing {missing or '-'}, "
                        f"extra {extra or '-'}): the server would drop every frame")


def server_counts(url: str, performer: str, timeout: float = 2.0
                  ) -> tuple[int, int] | None:
    """(frames, decode errors) ``/healthz`` shows for the performer's source, or None when
    the server does not answer or does not show them."""
    req = urllib.request.Request(f"{url}/healthz")
    token = os.environ.get(TOKEN_ENV)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:  # noqa: S310
            doc = json.loads(resp.read())
        src = doc["sources"][performer]
        return int(src["frames"]), int(src["decode_errors"])
    except (OSError, ValueError, KeyError, TypeError, urllib.error.URLError):
        return None


def run(args: argparse.Namespace) -> int:
    """Send the file; prints one status line (updated in place on a terminal)."""
    if args.rate < 0:
        raise UserError(f"--rate must be >= 0, got {args.rate}")
    if args.frames is not None and args.frames < 0:
        raise UserError(f"--frames must be >= 0, got {args.frames}")
    cfg = load_config(args.config) if args.config else None
    if cfg is not None:
        tgt = target_from_config(cfg, args)
    elif args.to:
        host, port = parse_udp_url(args.to)
        tgt = Target(host, port, args.format or "native",
                     args.performer or Path(args.file).stem)
    else:
        raise UserError("give the destination: --to udp://HOST:PORT, or --config with the "
                        "server's configuration")
    clip = read_bvh(args.file)
    try:
        motion, scale, _ = clip_to_motion(clip, args.units)
    except ValueError as exc:
        raise UserError(f"--units: {exc}") from None
    if motion.num_frames == 0:
        raise UserError(f"{args.file}: the file has no frames to send")
    fmt = tgt.fmt
    if fmt == "native":
        if cfg is not None:
            check_skeleton(cfg, tgt.performer, motion, args.file)
        elif not args.performer:
            print(f"egonorm send: sending as performer {tgt.performer!r} (the file's name); "
                  "a server drops native frames of a performer it does not know: pass "
                  "--performer NAME, or --config with the server's configuration",
                  file=sys.stderr)
        header = write_bvh(dataclasses.replace(clip, values=clip.values[:0]))
        enc = E.native(motion, tgt.performer, header, scale)
    elif fmt in ("axis-bin", "axis-str"):
        try:
            enc, how = E.axis(motion, tgt.performer, fmt == "axis-bin", args.axis_order,
                              args.with_displacement, args.file)
        except ValueError as exc:
            raise UserError(f"--axis-order: {exc}") from None
        print(f"egonorm send: {args.file} is {how}", file=sys.stderr)
    else:
        enc = E.vmc(motion)
    limit = args.frames
    if not args.loop:
        limit = motion.num_frames if limit is None else min(limit, motion.num_frames)
    to = f"udp://{tgt.host}:{tgt.port}"
    verify = None
    if tgt.verify_url is not None:
        verify = Verifier(tgt.verify_url, tgt.performer)
    status = _pace(enc, motion, tgt.host, tgt.port, args.rate, limit, f"{fmt} -> {to}",
                   verify)
    if verify is not None and verify.ok is False:
        return 1
    return status


class Verifier:
    """Asks the server, once, whether the frames sent so far arrived (see the module
    docstring); :attr:`ok` is None until it knows."""

    def __init__(self, url: str, performer: str,
                 counts: Callable[[str, str], tuple[int, int] | None] = server_counts) -> None:
        self.url, self.performer, self.counts = url, performer, counts
        self.before = counts(url, performer)
        self.ok: bool | None = None
        self.done = False
        if self.before is None:
            self.done = True
            print(f"egonorm send: cannot read performer {performer!r}'s frame count at "
                  f"{url}/healthz (no server there, or it wants ${TOKEN_ENV}); sending "
                  "without checking", file=sys.stderr)

    def check(self, sent: int) -> None:
        """Compare the server's counts with the frames sent (called once)."""
        self.done = True
        after = self.counts(self.url, self.performer)
        if after is None or self.before is None:
            return
        frames, errors = after[0] - self.before[0], after[1] - self.before[1]
        self.ok = frames > 0
        if self.ok:
            print(f"egonorm send: the server took {frames} of the first {sent} frames for "
                  f"performer {self.performer!r}", file=sys.stderr)
        else:
            print(f"egonorm send: THE SERVER DROPPED ALL {sent} FRAMES sent so far for "
                  f"performer {self.performer!r} ({errors} decode errors counted; see "
                  f"{self.url}/metrics, egonorm_decode_errors_total)", file=sys.stderr)


def _pace(enc: Encoder, motion: Motion, host: str, port: int, rate: float,
          limit: int | None, label: str, verify: Verifier | None = None) -> int:
    period = motion.frame_time / rate if rate > 0 else 0.0
    tty = sys.stderr.isatty()
    sent = datagrams = nbytes = 0
    start = last_status = time.monotonic()
    try:
        addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except OSError as exc:
        raise UserError(f"cannot resolve {host!r}: {exc}") from None
    with socket.socket(addr[0], socket.SOCK_DGRAM) as sock:
        while limit is None or sent < limit:
            if period:
                delay = start + sent * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            for dgram in enc(sent % motion.num_frames, sent):
                try:
                    sock.sendto(dgram, addr[4])
                except OSError as exc:
                    raise UserError(f"sending to {host}:{port} failed: {exc}") from None
                datagrams += 1
                nbytes += len(dgram)
            sent += 1
            now = time.monotonic()
            if verify is not None and not verify.done and (
                    now - start >= VERIFY_AFTER_S or sent == limit):
                time.sleep(0.1)  # the last datagrams reach the server's counters
                verify.check(sent)
            if tty and now - last_status >= 0.25:
                last_status = now
                sys.stderr.write(f"\r{label}: {sent} frames, {nbytes / 1024:.0f} KiB ")
                sys.stderr.flush()
    if tty:
        sys.stderr.write("\r")
    took = time.monotonic() - start
    print(f"{label}: sent {sent} frames in {datagrams} datagrams ({nbytes} bytes) "
          f"in {took:.2f} s")
    return 0
