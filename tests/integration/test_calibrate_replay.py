"""``egonorm calibrate`` against a replayed source (the demo) calibrates the running server
only: nothing is stored, later starts use the configured calibration frame, and the command
says how to undo. A calibration stored for a replayed performer earlier is ignored."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from egonorm_cli import cmd_calibrate
from egonorm_server.app import App
from egonorm_server.calibration import calibration_path
from egonorm_server.config import load_config

from egonorm_core.bvh import read_bvh

CONFIG = """
[server]
port = 0

[[performers]]
name = "cmu"
calibration_frame = 0
source = { type = "replay", file = "package:egonorm_core/data/cmu_143_35_macarena.bvh", rate = 4.0 }

[[avatars]]
name = "ogre"
character = "ogre"
method = "copy"
"""


async def _run(cfg: Path, calibrate: bool) -> tuple[np.ndarray, np.ndarray]:
    """(rest rotations before, after) of the performer in one server run."""
    app = App(load_config(cfg, env={}))
    await app.start()
    try:
        rt = app.pipeline.performers["cmu"]  # type: ignore[union-attr]
        before = rt.character.rest_rotations.copy()
        if calibrate:
            for _ in range(200):
                if rt.last_frame is not None and rt.last_seq > 30:
                    break
                await asyncio.sleep(0.05)
            args = argparse.Namespace(performer="cmu", url=f"http://127.0.0.1:{app.port}",
                                      token=None, config=cfg, timeout=20.0)
            assert await asyncio.to_thread(cmd_calibrate.run, args) == 0
            for _ in range(200):   # the swap happens at the performer's next frame
                if not np.array_equal(rt.character.rest_rotations, before):
                    break
                await asyncio.sleep(0.05)
        return before, rt.character.rest_rotations.copy()
    finally:
        await app.stop()


def test_calibrating_a_replay_is_for_this_run_only(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "demo.toml"
    cfg.write_text(CONFIG)
    before, after = asyncio.run(_run(cfg, calibrate=True))
    assert not np.allclose(before, after)          # the running server was calibrated
    out = capsys.readouterr().out
    assert "calibrated performer cmu from frame" in out
    assert "for this run only" in out and "restart the server to undo" in out
    assert not calibration_path(cfg).exists()
    again, _ = asyncio.run(_run(cfg, calibrate=False))
    np.testing.assert_array_equal(again, before)    # the next start is as configured


def test_a_stored_calibration_of_a_replay_is_ignored(tmp_path: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    cfg = tmp_path / "demo.toml"
    cfg.write_text(CONFIG)
    clean, _ = asyncio.run(_run(cfg, calibrate=False))
    names = read_bvh(load_config(cfg, env={}).performers[0].skeleton).names
    rot = np.tile([0.0, 1.0, 0.0, 0.0], (len(names), 1))        # a half turn everywhere
    calibration_path(cfg).write_text(json.dumps({"performers": {"cmu": {
        "joints": list(names), "rotations": rot.tolist(),
        "translations": np.zeros((len(names), 3)).tolist()}}}))
    caplog.set_level(logging.WARNING, logger="egonorm.app")
    loaded, _ = asyncio.run(_run(cfg, calibrate=False))
    np.testing.assert_array_equal(loaded, clean)
    assert any("is ignored: a replayed source" in r.getMessage() for r in caplog.records)
