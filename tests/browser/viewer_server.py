"""Helpers of the browser tests: the server subprocess and where Chromium is.

Chromium is Debian's (``/usr/bin/chromium``), driven by Python playwright with
``executable_path`` (``playwright install`` is never needed). When either is missing the
tests skip with the reason, except under ``CI=true``, where that is a failure.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLIP = REPO / "tests" / "data" / "cmu_74_12_thinker.bvh"
#: (stream name, character, method) of the test server's avatars
AVATARS = (("ogre-copy", "ogre", "copy"), ("ogre", "ogre", "egonorm"),
           ("child", "child", "egonorm"))
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
START_TIMEOUT_S = 240.0


def missing(reason: str) -> None:
    """Skip, or fail under ``CI=true``."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(reason + " (CI=true: browser tests must run)")
    pytest.skip(reason)


def chromium_path() -> str:
    """Debian's Chromium, or skip/fail."""
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file():
            return candidate
    missing("Chromium not found (apt-get install chromium)")
    raise AssertionError("unreachable")


def write_config(path: Path, port: int = 0) -> Path:
    """A server configuration replaying the thinker clip in a loop onto :data:`AVATARS`."""
    lines = ["[server]", 'host = "127.0.0.1"', f"port = {port}", "",
             "[[performers]]", 'name = "thinker"',
             f'source = {{ type = "replay", file = "{CLIP.as_posix()}", rate = 1.0, '
             "loop = true }", ""]
    for name, character, method in AVATARS:
        lines += ["[[avatars]]", f'name = "{name}"', f'character = "{character}"',
                  f'method = "{method}"', 'performer = "thinker"', ""]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _pump(stream: Iterable[str], lines: queue.Queue[str]) -> None:
    for line in stream:
        lines.put(line)


class ServerProcess:
    """``egonorm serve`` as a subprocess; ``url`` (the viewer) and ``port`` once listening."""

    def __init__(self, config: Path, port: int | None = None) -> None:
        self.log = config.with_suffix(f".{port or 0}.log")
        self._err = open(self.log, "w", encoding="utf-8")  # closed in stop()
        cmd = [sys.executable, "-m", "egonorm_cli", "serve", "--config", str(config)]
        if port is not None:
            cmd += ["--port", str(port)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._err, text=True,
                                     cwd=config.parent)
        lines: queue.Queue[str] = queue.Queue()
        assert self.proc.stdout is not None
        out = self.proc.stdout
        threading.Thread(target=_pump, args=(out, lines), daemon=True).start()
        deadline = time.monotonic() + START_TIMEOUT_S
        self.url = ""
        while not self.url:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                self.stop()
                pytest.fail(f"server did not start in {START_TIMEOUT_S} s:\n{self.tail()}")
            if "viewer at " in line:
                self.url = line.split("viewer at ", 1)[1].strip()
            elif self.proc.poll() is not None:
                pytest.fail(f"server exited with {self.proc.returncode}:\n{self.tail()}")
        self.port = int(self.url.rstrip("/").rsplit(":", 1)[1])

    def tail(self) -> str:
        """The end of the server's log."""
        self._err.flush()
        return self.log.read_text(encoding="utf-8")[-3000:]

    def stop(self) -> None:
        """SIGINT, then wait (kill after 20 s)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._err.closed:
            self._err.close()
