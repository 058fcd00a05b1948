"""The "frames arriving" / "no frame for" log lines: state changes only, and from a live
server fed over a real UDP socket."""

from __future__ import annotations

import asyncio
import logging
import socket
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from egonorm_server.ingest._stats import IngestStats
from egonorm_server.ingest.native import encode_frame
from egonorm_server.source_watch import transitions
from live_helpers import demo_motion, started, udp_config


@dataclass
class FakeSource:
    name: str = "udp:p"
    stale_after: float = 1.0
    stale: bool = True
    stats: IngestStats = field(default_factory=IngestStats)


def test_only_changes_are_logged() -> None:
    src = FakeSource()
    live: dict[str, bool] = {}
    assert transitions({"p": src}, live) == []          # stale from the start: nothing
    src.stale, src.stats.frames = False, 12
    assert transitions({"p": src}, live) == ["performer p: frames arriving (udp:p, 12 so far)"]
    assert transitions({"p": src}, live) == []
    src.stale = True
    assert transitions({"p": src}, live) == ["performer p: no frame for 1 s (udp:p)"]
    assert transitions({"p": src}, live) == []


def test_live_server_logs_the_first_frames(tmp_path: Path,
                                           caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="egonorm.sources")
    motion = demo_motion(20)
    port = 0

    async def go() -> None:
        nonlocal port
        app = await started(udp_config(tmp_path, avatars=[
            {"name": "child", "character": "child", "method": "copy"}]))
        try:
            host, port = app.source_addresses["p"]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(motion.num_frames):
                    s.sendto(encode_frame("p", motion.skeleton, motion.rotations[i],
                                          motion.translations[i], seq=i), (host, port))
                    await asyncio.sleep(0.01)
            for _ in range(100):
                if any("frames arriving" in r.getMessage() for r in caplog.records):
                    break
                await asyncio.sleep(0.05)
        finally:
            await app.stop()

    asyncio.run(go())
    lines = [r.getMessage() for r in caplog.records if r.name == "egonorm.sources"]
    assert lines and lines[0].startswith(f"performer p: frames arriving (udp://127.0.0.1:{port},")
