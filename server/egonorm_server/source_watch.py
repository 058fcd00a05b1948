"""One log line when a source's frames start arriving, and one when they stop.

A performer setting up a suit watches the server's log: ``performer neuron: frames
arriving (udp:neuron, 60 so far)`` says the wiring is right; ``performer neuron: no frame
for 1.0 s`` says it stopped. The watcher polls each source's ``stale`` flag (a source is
stale after ``stale_after_s`` without a frame) every ``interval`` seconds, on the loop.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Mapping
from typing import Protocol

from .ingest._stats import IngestStats

log = logging.getLogger("egonorm.sources")


class Watched(Protocol):
    """What the watcher reads of a source."""

    name: str
    stale_after: float
    stats: IngestStats

    @property
    def stale(self) -> bool: ...


def transitions(sources: Mapping[str, Watched], live: dict[str, bool]) -> list[str]:
    """The log lines for sources whose state changed since ``live`` (updated in place)."""
    lines = []
    for performer, src in sources.items():
        now_live = not src.stale
        if now_live == live.get(performer, False):
            continue
        live[performer] = now_live
        if now_live:
            lines.append(f"performer {performer}: frames arriving ({src.name}, "
                         f"{src.stats.frames} so far)")
        else:
            lines.append(f"performer {performer}: no frame for {src.stale_after:g} s "
                         f"({src.name})")
    return lines


async def watch(sources: Mapping[str, Watched], interval: float = 0.5,
                sleep: Callable[[float], Awaitable[object]] = asyncio.sleep) -> None:
    """Log :func:`transitions` every ``interval`` seconds until cancelled."""
    live: dict[str, bool] = {}
    while True:
        for line in transitions(sources, live):
            log.info("%s", line)
        await sleep(interval)
