"""``egonorm serve`` as a user runs it: a subprocess replaying the demo clip and recording BVH,
stopped by SIGTERM / SIGINT; and live calibration through the control request, persisted
across a restart."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import msgpack
import numpy as np
import pytest
from egonorm_cli import cmd_calibrate
from egonorm_server.app import App
from egonorm_server.calibration import calibration_path, token_path
from egonorm_server.config import load_config
from egonorm_server.ingest.native import encode_frame
from process_helpers import reaped
from websockets.asyncio.client import connect

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.retarget import Retargeter

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"


def serve_config(tmp_path: Path) -> Path:
    cfg = tmp_path / "live.toml"
    cfg.write_text("""
[server]
port = 0

[[performers]]
name = "cmu"
calibration_frame = 0
source = { type = "replay", file = "package:egonorm_core/data/cmu_143_35_macarena.bvh", rate = 2.0 }

[[avatars]]
name = "child"
character = "child"
method = "copy"

[[avatars]]
name = "ogre"
character = "ogre"
method = "copy"

[[outputs]]
type = "bvh"
avatar = "ogre"
path = "takes/ogre.bvh"
""", encoding="utf-8")
    return cfg


def start_server(cfg: Path) -> tuple[subprocess.Popen[str], int]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("EGONORM_HOST", None)
    proc = subprocess.Popen([sys.executable, "-m", "egonorm_cli", "serve", "--config",
                             str(cfg), "--log-level", "warning"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=str(cfg.parent))
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if "viewer at" not in line:
        proc.kill()
        raise AssertionError(f"unexpected first line {line!r}: {proc.stderr.read()}")  # type: ignore[union-attr]
    port = int(line.rsplit(":", 1)[1].strip().rstrip("/"))
    assert line.strip() == f"egonorm: viewer at http://127.0.0.1:{port}/"
    return proc, port


def healthz(port: int) -> dict[str, object]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
        return json.loads(r.read())  # type: ignore[no-any-return]


async def first_pose(port: int) -> dict[str, object]:
    async with connect(f"ws://127.0.0.1:{port}/ws") as ws:
        hello = msgpack.unpackb(await asyncio.wait_for(ws.recv(), 10))
        assert hello["type"] == "hello"
        while True:
            msg = msgpack.unpackb(await asyncio.wait_for(ws.recv(), 10))
            if msg["type"] == "pose" and msg["avatar"] == "ogre":
                return msg  # type: ignore[no-any-return]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_during_recording_leaves_a_complete_bvh(tmp_path: Path, sig: int) -> None:
    cfg = serve_config(tmp_path)
    proc, port = start_server(cfg)
    with reaped(proc):   # ended even when an assertion fails half-way
        try:
            pose = asyncio.run(first_pose(port))
            rot = np.frombuffer(pose["rot"], "<f4").reshape(-1, 4)  # type: ignore[call-overload]
            np.testing.assert_allclose(np.linalg.norm(rot, axis=1), 1.0, atol=1e-5)
            deadline = time.monotonic() + 30
            while healthz(port)["recordings"][0]["frames"] < 10:  # type: ignore[index]
                assert time.monotonic() < deadline
                time.sleep(0.05)
        finally:
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.strip().endswith("egonorm: stopped")
    take = tmp_path / "takes" / "ogre.bvh"
    clip = read_bvh(take)                              # strict: Frames must match the lines
    lines = [ln for ln in take.read_text().splitlines()[-clip.num_frames:] if ln.strip()]
    assert clip.num_frames >= 10 and len(lines) == clip.num_frames
    assert clip.names[0] == "hips" and clip.channels[0][:3] == ("Xposition", "Yposition",
                                                               "Zposition")
    assert not (tmp_path / "live.toml.control-token").exists()


def test_kill_9_leaves_a_parseable_bvh(tmp_path: Path) -> None:
    """The Frames: count is rewritten in place after every frame line, so even a file cut
    by SIGKILL (no shutdown at all) parses, with every frame written so far."""
    proc, port = start_server(serve_config(tmp_path))
    try:
        deadline = time.monotonic() + 30
        while healthz(port)["recordings"][0]["frames"] < 20:  # type: ignore[index]
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    clip = read_bvh(tmp_path / "takes" / "ogre.bvh")
    assert clip.num_frames >= 20


# ----------------------------------------------------------------------------- calibration

def calib_config(tmp_path: Path) -> Path:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp_port = s.getsockname()[1]
    cfg = tmp_path / "studio.toml"
    cfg.write_text(f"""
[server]
port = 0
[[performers]]
name = "alice"
skeleton = "{DEMO}"
calibration_frame = 0
source = {{ type = "udp", port = {udp_port}, format = "native" }}
[[avatars]]
name = "ogre"
character = "ogre"
method = "copy"
""", encoding="utf-8")
    return cfg


MOTION = clip_to_motion(read_bvh(DEMO), "auto")[0]


async def pose_for(app: App, ws: object, frame: int, seq: int,
                   hellos: list[dict] | None = None) -> np.ndarray:
    sk = app.pipeline.performers["alice"].character.skeleton  # type: ignore[union-attr]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(encode_frame("alice", sk, MOTION.rotations[frame], MOTION.translations[frame],
                              seq=seq), app.source_addresses["alice"])
    while True:
        msg = msgpack.unpackb(await asyncio.wait_for(ws.recv(), 10))  # type: ignore[attr-defined]
        if msg["type"] == "hello" and hellos is not None:
            hellos.append(msg)
        if msg["type"] == "pose" and msg["avatar"] == "ogre" and msg["seq"] == seq:
            return np.frombuffer(msg["rot"], "<f4").reshape(-1, 4)


def test_calibration_changes_the_output_and_survives_a_restart(tmp_path: Path) -> None:
    cfg_path = calib_config(tmp_path)
    calib_frame, probe = 400, 700

    hellos: list[dict] = []

    async def session(calibrate: bool) -> tuple[np.ndarray, np.ndarray, App]:
        app = App(load_config(cfg_path, env={}))
        await app.start()
        try:
            async with connect(f"ws://127.0.0.1:{app.port}/ws") as ws:
                hellos.append(msgpack.unpackb(await ws.recv()))
                before = await pose_for(app, ws, probe, seq=1)
                if calibrate:
                    await pose_for(app, ws, calib_frame, seq=2)
                    args = argparse.Namespace(performer="alice", url=f"http://127.0.0.1:{app.port}",
                                              token=None, config=cfg_path, timeout=20.0)
                    assert token_path(cfg_path).exists()
                    assert await asyncio.to_thread(cmd_calibrate.run, args) == 0
                after = await pose_for(app, ws, probe, seq=3, hellos=hellos)
        finally:
            await app.stop()
        return before, after, app

    before, after, app = asyncio.run(session(calibrate=True))
    assert not np.allclose(before, after, atol=1e-3)        # the calibration changed the output
    # the connected client got a new hello with the performer's new rest pose
    assert len(hellos) == 2

    def performer_rest(h: dict) -> bytes:
        return next(s for s in h["performers"] if s["name"] == "performer:alice")["rest"]["rot"]

    assert performer_rest(hellos[0]) != performer_rest(hellos[1])
    # ... to exactly what offline retargeting from the calibrated performer gives
    calibrated = app.pipeline.performers["alice"].character  # type: ignore[union-attr]
    f = MOTION.rotations[calib_frame].astype("<f4").astype(float)
    np.testing.assert_allclose(np.abs(np.sum(calibrated.rest_rotations * f /
                                             np.linalg.norm(f, axis=1, keepdims=True), axis=1)),
                               1.0, atol=1e-6)
    ref = Retargeter(calibrated, app._avatars["ogre"], "copy")
    probe_rot = MOTION.rotations[probe].astype("<f4").astype(float)
    probe_tr = MOTION.translations[probe].copy()
    probe_tr[0] = MOTION.translations[probe][0].astype("<f4")
    expect = ref.step(probe_rot / np.linalg.norm(probe_rot, axis=1, keepdims=True), probe_tr)
    np.testing.assert_allclose(after, expect.rotations, atol=1e-5)
    stored = json.loads(calibration_path(cfg_path).read_text())
    assert list(stored["performers"]) == ["alice"] and stored["performers"]["alice"]["seq"] == 2
    assert not token_path(cfg_path).exists()

    # restart: the stored calibration is loaded, the output stays calibrated
    before2, after2, _ = asyncio.run(session(calibrate=False))
    np.testing.assert_array_equal(before2, after)
    np.testing.assert_array_equal(after2, after)
