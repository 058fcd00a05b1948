"""``egonorm client URL [--record DIR] [--avatars ...] [--frames N] [--duration S]``.

Subscribes to a running server (:mod:`egonorm_client.client`), shows a live one-line status
on a terminal (rate, latency, dropped frames) and optionally records every chosen stream to
BVH (:mod:`egonorm_client.recorder`). Ctrl-C or SIGTERM stops it cleanly: the recordings
are complete and the summary is printed, also when the parent ignores SIGINT.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import signal
import sys
import threading
import time
from typing import Any, TextIO

from egonorm_client.client import ClientError, Session
from egonorm_client.client import run as run_client
from egonorm_server.config import TOKEN_ENV
from egonorm_server.errors import UserError

NAME = "client"
HELP = "subscribe to a running server: live status, record avatars to BVH"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("url", nargs="?", default="ws://127.0.0.1:8765/ws",
                   help="server address: ws://HOST:PORT/ws, http://HOST:PORT or HOST:PORT "
                        "(default ws://127.0.0.1:8765/ws)")
    p.add_argument("--record", "-r", metavar="DIR",
                   help="record each stream to DIR/<stream>.bvh (+ .frames.tsv, .json)")
    p.add_argument("--avatars", "-a", nargs="+", metavar="NAME",
                   help="streams to subscribe to (avatar names, performer:<name>); "
                        "default all")
    p.add_argument("--frames", "-n", type=int, metavar="N",
                   help="stop once every stream has received N poses")
    p.add_argument("--duration", "-d", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--idle", type=float, metavar="S",
                   help="stop when no pose arrived for S seconds (once poses arrived)")
    p.add_argument("--fps", type=float, help="frame rate written to the BVH files "
                   "(default: measured from the poses' timestamps)")
    p.add_argument("--token", help=f"access token (default: ${TOKEN_ENV})")
    p.add_argument("--no-reconnect", action="store_true",
                   help="exit when the connection drops instead of reconnecting")
    p.add_argument("--quiet", "-q", action="store_true", help="no live status line")


class _StatusLine:
    """Redraws one line on a terminal; silent otherwise."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.tty = stream.isatty()
        self.drawn = False

    def __call__(self, text: str) -> None:
        if not self.tty:
            return
        width = shutil.get_terminal_size((100, 20)).columns - 1
        self.stream.write("\r" + text[:width].ljust(width))
        self.stream.flush()
        self.drawn = True

    def end(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()


def _check(args: argparse.Namespace) -> None:
    for key in ("frames", "duration", "idle", "fps"):
        v = getattr(args, key)
        if v is not None and not v > 0:
            raise UserError(f"--{key} must be positive, got {v}")


class _Terminated:
    """SIGTERM handler: stop like Ctrl-C does (the recordings are closed and the summary
    printed), remembering that it was SIGTERM."""

    def __init__(self) -> None:
        self.seen = False

    def __call__(self, signum: int, frame: object) -> None:
        self.seen = True
        signal.raise_signal(signal.SIGINT)


def _stop_on_signals() -> tuple[_Terminated, dict[signal.Signals, Any]]:
    """Ctrl-C works even when the parent started us with SIGINT ignored (a shell's
    background job, some test runners): Python then never installs its own handler, so
    install it; SIGTERM goes the same way. Returns the SIGTERM handler and the handlers
    to restore (none off the main thread, where signals cannot be handled)."""
    term = _Terminated()
    if threading.current_thread() is not threading.main_thread():
        return term, {}
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, term)
    return term, old


def run(args: argparse.Namespace) -> int:
    """Run the client until a stop condition, Ctrl-C or SIGTERM; prints a summary."""
    _check(args)
    session = Session()
    status = _StatusLine(sys.stderr)
    term, old_handlers = _stop_on_signals()
    try:
        asyncio.run(run_client(
            args.url, session, streams=args.avatars, record=args.record, frames=args.frames,
            duration=args.duration, idle=args.idle, fps=args.fps,
            token=args.token or os.environ.get(TOKEN_ENV) or None,
            reconnect=not args.no_reconnect, on_status=None if args.quiet else status))
    except ClientError as e:
        status.end()
        raise UserError(str(e)) from None
    except KeyboardInterrupt:   # the usual way to stop: the recordings are closed already
        session.stop_reason = "terminated (SIGTERM)" if term.seen else "interrupted"
    finally:
        for signum, handler in old_handlers.items():
            signal.signal(signum, handler)
    status.end()
    print(session.status(time.monotonic()))
    for path in session.files:
        print(f"wrote {path}")
    if session.stop_reason:
        print(f"stopped: {session.stop_reason}", file=sys.stderr)
    return 0
