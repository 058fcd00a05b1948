"""What ``egonorm serve --check`` verifies beyond the config file's own validation.

:func:`~egonorm_server.config.load_config` checks the file's keys and values and stops at the
first error. :func:`check_config` then checks what the server would meet when it starts and
collects every problem, each one line naming the key (``performers[0].skeleton``) and what
is wrong:

- files: every performer skeleton and replayed file reads as BVH and has a humanoid (and a
  performer's ``body`` file reads and was fitted on that skeleton); the
  replayed file has the skeleton's joints and at least one frame; the viewer's folder holds
  ``index.html``; a BVH output's folder can be created and written;
- ports: the server's TCP port and every UDP source port can be bound now, and no two
  sources share one; a VMC output does not send into one of the server's own UDP sources;
- characters: every avatar's character loads (its humanoid map and body model);
- settings: a VMC output's host resolves.

Notes are facts that do not stop the server but that a performer should know: a serial
device not plugged in yet (the server waits for it), a stored calibration that replaces the
configured calibration frame.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from egonorm_core.bvh import BvhError, read_bvh
from egonorm_core.bvh_clip import BvhClip
from egonorm_core.character import CharacterError
from egonorm_core.humanoid import HumanoidMapError
from egonorm_core.skeleton import SkeletonError

from . import calibration as calib
from .body_file import apply_body_file
from .characters import CharacterFileError, load_character, performer_from_clip
from .config import (
    BvhOutputConfig,
    Config,
    ReplaySourceConfig,
    SerialSourceConfig,
    UdpSourceConfig,
    VmcOutputConfig,
    is_loopback,
)
from .errors import UserError

#: errors loading a file or character may raise (reported as one line each)
_LOAD_ERRORS = (OSError, UnicodeDecodeError, BvhError, HumanoidMapError, SkeletonError,
                CharacterError, CharacterFileError, UserError, ValueError, KeyError)
#: pyserial URL schemes (not device paths)
_SERIAL_URL = ("loop://", "socket://", "rfc2217://", "spy://", "hwgrep://", "alt://", "cp2110://")


@dataclass
class CheckResult:
    """Problems (the server would not start or not work as configured) and notes."""

    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when there is no problem."""
        return not self.problems


def first_line(exc: BaseException) -> str:
    """The exception's message on one line (multi-line messages keep their first line)."""
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
    return text.splitlines()[0]


def bind_problem(host: str, port: int, kind: int) -> str | None:
    """Why ``host:port`` cannot be bound now for ``kind`` (SOCK_STREAM / SOCK_DGRAM), or None.

    TCP is bound with ``SO_REUSEADDR`` as asyncio's server does, so a port in TIME_WAIT
    after a previous run counts as free.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=kind, flags=socket.AI_PASSIVE)
    except OSError as e:
        return f"cannot resolve {host!r}: {first_line(e)}"
    family, _, _, _, addr = infos[0]
    with socket.socket(family, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as e:
            why = "in use (is another server or app listening?)" if e.errno == 98 else \
                first_line(e)
            return f"cannot bind {host}:{port}: {why}"
    return None


def _writable_dir(path: Path) -> str | None:
    """Why files cannot be created in ``path`` (created if missing, as the recorder does)."""
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable"
    return None


def check_config(cfg: Config, bind: Callable[[str, int, int], str | None] = bind_problem
                 ) -> CheckResult:
    """Check a loaded configuration (see the module docstring); never raises on bad input.

    Args:
        cfg: the validated configuration (``load_config`` output, overrides applied).
        bind: how a port is tried (tests may pass their own); returns the problem or None.
    """
    res = CheckResult()
    problem, note = res.problems.append, res.notes.append
    srv = cfg.server

    if not (srv.web_root / "index.html").is_file():
        problem(f"server.web_root: {srv.web_root} has no index.html, so there is no viewer "
                "(run from the checkout, or set EGONORM_HOME to the folder holding clients/)")
    if srv.port != 0 and (why := bind(srv.host, srv.port, socket.SOCK_STREAM)):
        problem(f"server.port: {why}")

    udp_seen: dict[tuple[str, int], str] = {}
    clips: dict[str, BvhClip] = {}
    for i, p in enumerate(cfg.performers):
        key = f"performers[{i}]"
        perf = None
        try:
            clip = clips[p.name] = read_bvh(p.skeleton)
            perf = performer_from_clip(clip, p.units, p.calibration_frame, name=p.name)
        except _LOAD_ERRORS as e:
            problem(f"{key}.skeleton: {p.skeleton}: {first_line(e)}")
        if p.body is not None and perf is not None:
            try:
                apply_body_file(perf, p.body)
            except UserError as e:
                problem(f"{key}.body: {first_line(e)}")
        s = p.source
        if isinstance(s, ReplaySourceConfig) and s.file != p.skeleton:
            try:
                replayed = read_bvh(s.file)
            except _LOAD_ERRORS as e:
                problem(f"{key}.source.file: {s.file}: {first_line(e)}")
            else:
                if p.name in clips and replayed.names != clips[p.name].names:
                    problem(f"{key}.source.file: {s.file} has other joints than the "
                            f"skeleton {p.skeleton}")
                elif replayed.num_frames == 0:
                    problem(f"{key}.source.file: {s.file} has no frames")
        elif isinstance(s, ReplaySourceConfig) and p.name in clips and \
                clips[p.name].num_frames == 0:
            problem(f"{key}.source.file: {s.file} has no frames")
        elif isinstance(s, UdpSourceConfig) and s.port != 0:
            other = udp_seen.get((s.host, s.port))
            if other is not None:
                problem(f"{key}.source.port: {s.host}:{s.port} is also the source of "
                        f"performer {other!r}")
            elif why := bind(s.host, s.port, socket.SOCK_DGRAM):
                problem(f"{key}.source.port: {why}")
            udp_seen[(s.host, s.port)] = p.name
        elif isinstance(s, SerialSourceConfig) and not s.device.startswith(_SERIAL_URL) \
                and not Path(s.device).exists():
            note(f"{key}.source.device: {s.device} is not there now; the server starts "
                 "anyway and opens it when it appears")

    if cfg.path is not None:
        cal_file = calib.calibration_path(cfg.path)
        try:
            stored = calib.load_calibrations(cal_file)
        except UserError as e:
            problem(f"calibrations: {first_line(e)}")
            stored = {}
        for p in cfg.performers:
            if p.name not in stored:
                continue
            if isinstance(p.source, ReplaySourceConfig):
                note(f"performer {p.name}: the calibration stored in {cal_file} is ignored "
                     "(a replayed source is calibrated for one run only; delete the file)")
            else:
                note(f"performer {p.name}: the calibration stored in {cal_file} is used "
                     "instead of calibration_frame (delete that file to go back)")

    for i, a in enumerate(cfg.avatars):
        try:
            load_character(a.character)
        except _LOAD_ERRORS as e:
            problem(f"avatars[{i}].character: {a.character}: {first_line(e)}")

    for i, o in enumerate(cfg.outputs):
        key = f"outputs[{i}]"
        if isinstance(o, BvhOutputConfig):
            if why := _writable_dir(o.path.parent):
                problem(f"{key}.path: {o.path}: {why}")
        elif isinstance(o, VmcOutputConfig):
            try:
                socket.getaddrinfo(o.host, o.port, type=socket.SOCK_DGRAM)
            except OSError as e:
                problem(f"{key}.host: cannot resolve {o.host!r}: {first_line(e)}")
                continue
            for (host, port), name in udp_seen.items():
                same_host = host == o.host or (is_loopback(o.host) and (
                    is_loopback(host) or host in ("0.0.0.0", "::")))
                if port == o.port and same_host:
                    problem(f"{key}.port: {o.host}:{o.port} is the UDP source of performer "
                            f"{name!r}: the server would send its output into its own input")
    return res
