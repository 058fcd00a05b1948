"""A tiny progress bar on stderr for long offline work (no dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Call with (done, total); draws ``label [#####.....] 50% 640/1280`` at most 10x/s.

    Silent when the stream is not a terminal unless ``force`` is set (then it prints a line
    at each 10 %), so logs and CI output stay readable.
    """

    def __init__(self, label: str, stream: TextIO | None = None, force: bool = False) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.force = force
        self._last = 0.0
        self._last_decile = -1

    def __call__(self, done: int, total: int) -> None:
        frac = done / total if total else 1.0
        if self.tty:
            now = time.monotonic()
            if now - self._last < 0.1 and done < total:
                return
            self._last = now
            bar = "#" * int(frac * 30)
            self.stream.write(f"\r{self.label} [{bar:<30}] {frac:4.0%} {done}/{total}")
            if done >= total:
                self.stream.write("\n")
            self.stream.flush()
        elif self.force:
            dec = int(frac * 10)
            if dec != self._last_decile:
                self._last_decile = dec
                self.stream.write(f"{self.label}: {frac:.0%} ({done}/{total})\n")
