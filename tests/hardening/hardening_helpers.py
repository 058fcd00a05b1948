"""Helpers of the hardening suite: configs written to files, ``egonorm serve`` subprocesses
and the live-server helpers of tests/server (real sockets on 127.0.0.1, ephemeral ports)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEMO_BVH = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"

REPLAY_TOML = """
[server]
port = {port}
{server}

[[performers]]
name = "cmu"
calibration_frame = 0
source = {{ type = "replay", file = "{file}", rate = {rate} }}

[[avatars]]
name = "child"
character = "child"
method = "copy"
{extra}
"""


def replay_config(tmp: Path, *, port: int = 0, server: str = "", rate: float = 1.0,
                  file: str = "package:egonorm_core/data/cmu_143_35_macarena.bvh",
                  extra: str = "", name: str = "live.toml") -> Path:
    """A replay configuration file (one performer, one ``copy`` avatar)."""
    path = tmp / name
    path.write_text(REPLAY_TOML.format(port=port, server=server, rate=rate, file=file,
                                       extra=extra), encoding="utf-8")
    return path


def serve(cfg: Path, *extra: str, preexec: Callable[[], None] | None = None,
          stderr: int | None = subprocess.PIPE) -> tuple[subprocess.Popen[str], int]:
    """``egonorm serve --config cfg`` started; returns the process and its port (the caller
    ends it)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("EGONORM_HOST", None)
    env.pop("EGONORM_TOKEN", None)
    proc = subprocess.Popen([sys.executable, "-m", "egonorm_cli", "serve", "--config",
                             str(cfg), *extra], stdout=subprocess.PIPE, stderr=stderr,
                            text=True, env=env, cwd=str(cfg.parent), preexec_fn=preexec)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "viewer at" not in line:
        proc.kill()
        err = proc.stderr.read() if proc.stderr is not None else ""
        proc.wait()
        raise AssertionError(f"unexpected first line {line!r}: {err}")
    return proc, int(line.rsplit(":", 1)[1].strip().rstrip("/"))


def end(proc: subprocess.Popen[str]) -> None:
    """Kill ``proc`` if it still runs and reap it."""
    if proc.poll() is None:
        proc.kill()
    proc.wait()
