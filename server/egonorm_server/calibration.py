"""Live calibration: the stored calibration frames and the control token file.

Files live beside the configuration file ``<dir>/<name>.toml``:

- ``<name>.toml.calibration.json``: ``{"version": 1, "performers": {NAME: {"joints": [...],
  "rotations": [[w, x, y, z], ...], "translations": [[x, y, z], ...] (metres),
  "seq": N, "saved_at": ISO time}}}``, written atomically (temporary file + rename) at every
  calibration and read at start-up; an entry whose joint names no longer match the
  performer's skeleton is ignored with a warning.
- ``<name>.toml.control-token``: the per-run control token when no ``[server] token`` is
  configured (mode 0600, created at start, removed at shutdown). ``egonorm calibrate``
  reads it; only loopback peers may use it.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import secrets
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egonorm_core.character import Character, character_from_motion
from egonorm_core.skeleton import Motion

from .errors import ConfigError

log = logging.getLogger("egonorm.calibration")

CALIBRATION_SUFFIX = ".calibration.json"
TOKEN_SUFFIX = ".control-token"


def calibration_path(config_path: Path) -> Path:
    """Where the calibrations of the configuration at ``config_path`` are stored."""
    return config_path.with_name(config_path.name + CALIBRATION_SUFFIX)


def token_path(config_path: Path) -> Path:
    """Where the per-run control token of that configuration is written."""
    return config_path.with_name(config_path.name + TOKEN_SUFFIX)


@dataclass(frozen=True, slots=True, eq=False)
class CalibrationFrame:
    """One stored calibration pose: joint names, (J, 4) rotations, (J, 3) translations [m]."""

    joints: tuple[str, ...]
    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    seq: int = -1


def load_calibrations(path: Path) -> dict[str, CalibrationFrame]:
    """The stored calibrations (empty when the file does not exist).

    Raises:
        ConfigError: the file exists but is not a valid calibration file.
    """
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: not a readable calibration file ({e}); delete it to "
                          "start uncalibrated") from None
    out: dict[str, CalibrationFrame] = {}
    perf = doc.get("performers") if isinstance(doc, dict) else None
    if not isinstance(perf, dict):
        raise ConfigError(f"{path}: performers: expected a JSON object")
    for name, entry in perf.items():
        try:
            joints = tuple(str(j) for j in entry["joints"])
            rot = np.asarray(entry["rotations"], dtype=np.float64)
            trans = np.asarray(entry["translations"], dtype=np.float64)
            seq = int(entry.get("seq", -1))
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"{path}: performers.{name}: expected joints, rotations and "
                              f"translations ({err})") from None
        n = len(joints)
        if rot.shape != (n, 4) or trans.shape != (n, 3) or not (
                np.all(np.isfinite(rot)) and np.all(np.isfinite(trans))):
            raise ConfigError(f"{path}: performers.{name}: expected ({n}, 4) rotations and "
                              f"({n}, 3) translations of finite numbers")
        out[str(name)] = CalibrationFrame(joints, rot, trans, seq)
    return out


def save_calibration(path: Path, performer: str, frame: CalibrationFrame) -> None:
    """Store (or replace) one performer's calibration, atomically."""
    try:
        existing = json.loads(path.read_text(encoding="utf-8"))
        perf = existing.get("performers", {}) if isinstance(existing, dict) else {}
        if not isinstance(perf, dict):
            perf = {}
    except (OSError, ValueError):
        perf = {}
    perf[performer] = {
        "joints": list(frame.joints), "rotations": frame.rotations.tolist(),
        "translations": frame.translations.tolist(), "seq": int(frame.seq),
        "saved_at": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}
    text = json.dumps({"version": 1, "performers": perf}, indent=1) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def calibrated(base: Character, frame: CalibrationFrame) -> Character:
    """``base`` with ``frame`` as its calibration (rest) pose: the same skeleton, humanoid
    map, units, rotation orders and body overrides (a fitted performer body stays); the
    body model is derived again from the new pose.

    Raises:
        ValueError: the frame's joints are not the character's.
    """
    sk = base.skeleton
    if frame.joints != sk.names:
        raise ValueError(f"calibration of {base.name!r} was stored for other joints "
                         f"({len(frame.joints)} vs {sk.num_joints})")
    motion = Motion(sk, frame.rotations[None].copy(), frame.translations[None].copy(), 1.0)
    return character_from_motion(base.name, motion, base.unit_scale, 0,
                                 base.humanoid.names(sk), base.body.overrides,
                                 base.rotation_orders,
                                 base.description)


def new_token() -> str:
    """A random URL-safe token (256 bits)."""
    return secrets.token_urlsafe(32)


def write_token_file(path: Path, token: str) -> bool:
    """Write the token readable by the owner only; False when the folder is not writable."""
    try:
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(token + "\n")
        return True
    except OSError as e:
        log.warning("cannot write the control token to %s: %s", path, e)
        return False


def read_token_file(path: Path) -> str | None:
    """The token stored at ``path``, or None."""
    try:
        return path.read_text(encoding="ascii").strip() or None
    except (OSError, UnicodeDecodeError):
        return None
