"""Rate limits for repeated log lines (a flood of the same error must not fill the disk).

When file descriptors run out, asyncio logs one traceback per failed ``accept`` (thousands
per second); a sender of bad frames could do the same through any per-event warning. The
:class:`RepeatFilter` lets each kind of line (logger, level, message template) through at
most ``burst`` times per ``interval`` seconds and says how many it held back on the next
line it lets through. :func:`loop_exception_handler` does the same for the event loop's
exception handler (asyncio's own errors), keyed by the context's message.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from typing import Any

Clock = Callable[[], float]


class RepeatFilter(logging.Filter):
    """A :class:`logging.Filter` passing each kind of record ``burst`` times per window.

    Args:
        interval: window length [s].
        burst: records of one kind let through per window.
        clock: monotonic seconds.
        max_kinds: kinds remembered at most (the table is cleared beyond it).
    """

    def __init__(self, interval: float = 10.0, burst: int = 5, clock: Clock = time.monotonic,
                 max_kinds: int = 1024) -> None:
        super().__init__()
        self.interval, self.burst, self.clock = float(interval), int(burst), clock
        self.max_kinds = int(max_kinds)
        self._seen: dict[tuple[str, int, str], list[float]] = {}  # [window start, n, held]

    def allow(self, kind: tuple[str, int, str]) -> int | None:
        """None to hold the line back, else how many of its kind were held back before."""
        now = self.clock()
        st = self._seen.get(kind)
        if st is None or now - st[0] >= self.interval:
            if st is None and len(self._seen) >= self.max_kinds:
                self._seen.clear()
            held = int(st[2]) if st is not None else 0
            self._seen[kind] = [now, 1.0, 0.0]
            return held
        if st[1] < self.burst:
            st[1] += 1
            return 0
        st[2] += 1
        return None

    def filter(self, record: logging.LogRecord) -> bool:
        """Hold back a record over the budget; annotate the next one let through."""
        text = record.msg if isinstance(record.msg, str) else type(record.msg).__name__
        held = self.allow((record.name, record.levelno, text.split("\n", 1)[0][:120]))
        if held is None:
            return False
        if held:
            record.msg = f"{text} ({held} similar line(s) suppressed in the last " \
                         f"{self.interval:g} s)"
        return True


def install(handler: logging.Handler, interval: float = 10.0, burst: int = 5) -> RepeatFilter:
    """Add a :class:`RepeatFilter` to ``handler`` (the server's log handler)."""
    f = RepeatFilter(interval, burst)
    handler.addFilter(f)
    return f


def loop_exception_handler(interval: float = 10.0, burst: int = 5,
                           clock: Clock = time.monotonic
                           ) -> Callable[[asyncio.AbstractEventLoop, dict[str, Any]], None]:
    """An event-loop exception handler logging each kind of context message ``burst`` times
    per ``interval`` seconds (the rest are counted and reported with the next one)."""
    limiter = RepeatFilter(interval, burst, clock)

    def handle(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        message = str(context.get("message", "event loop error"))
        exc = context.get("exception")
        kind = ("asyncio", logging.ERROR, f"{message[:80]} {type(exc).__name__}")
        held = limiter.allow(kind)
        if held is None:
            return
        if held:
            context = dict(context, message=f"{message} ({held} similar error(s) "
                                            f"suppressed in the last {interval:g} s)")
        loop.default_exception_handler(context)

    return handle
