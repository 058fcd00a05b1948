"""A clip retargeted onto a VRM/glTF avatar, written as BVH (``egonorm retarget --target``)
and sent as VMC over a real UDP socket, reads back in the avatar's own conventions.

VMC is decoded with python-osc and replayed the way a Unity receiver with the same model
does (UniVRM's import: VRM 1.0 glTF ``(x, y, z)`` -> Unity ``(-x, y, z)``, VRM 0.x ->
``(x, y, -z)``; normalized bones: each bone's rest offset in world axes, turned by its
parent's world rotation, the Hips at the sent position): the joint positions it gets are
egonorm's pose in the file's frame.
"""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest
from avatar_builder import write_avatar
from egonorm_cli.cli import main
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.metrics import Metrics
from egonorm_server.outputs import UNITY_BONES, VmcBones, VmcSender
from egonorm_server.pipeline import StreamPose
from live_helpers import DATA_DIR, FakeClock
from pythonosc.osc_bundle import OscBundle

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.fk import forward
from egonorm_core.humanoid import find_humanoid_map
from egonorm_core.mesh_body import AvatarCharacter
from egonorm_core.retarget import Retargeter

CLIP = DATA_DIR / "cmu_74_12_thinker.bvh"


def unity_from_file(kind: str, v: np.ndarray) -> np.ndarray:
    """UniVRM's glTF -> Unity position conversion for the file's kind."""
    v = np.array(v, dtype=np.float64)
    if kind == "vrm0":
        v[..., 2] *= -1.0
    else:
        v[..., 0] *= -1.0
    return v


@pytest.mark.parametrize("kind,name", [("vrm1", "me.vrm"), ("gltf", "me.glb")])
def test_bvh_in_the_avatars_joint_names(tmp_path: Path, kind: str, name: str) -> None:
    avatar_file = write_avatar(tmp_path / name, kind)
    out = tmp_path / "out.bvh"
    assert main(["retarget", str(CLIP), "--target", str(avatar_file), "-o", str(out),
                 "--quiet", "--performer-body", "typical"]) == 0
    avatar = load_character(avatar_file)
    assert isinstance(avatar, AvatarCharacter) and avatar.mesh is not None
    written = read_bvh(out)
    motion, scale, _ = clip_to_motion(written, "m")
    assert motion.skeleton.names == avatar.skeleton.names
    # egonorm finds the same humanoid in its own output
    again = find_humanoid_map(motion.skeleton)
    assert again.names(motion.skeleton) == avatar.humanoid.names(avatar.skeleton)
    # the file's frames are the in-memory retargeting, through FK
    clip = read_bvh(CLIP)
    src, _, _ = clip_to_motion(clip)
    ref = Retargeter(performer_from_clip(clip), avatar).run(src)
    _, p_ref = forward(ref)
    _, p_out = forward(motion)
    np.testing.assert_allclose(p_out, p_ref, atol=1e-4)


def _receive(sender: VmcSender, pose: StreamPose, rx: socket.socket) -> dict[str, list[float]]:
    sender(pose)
    got: dict[str, list[float]] = {}
    done = False
    while not done:
        dg = rx.recv(65536)
        assert len(dg) <= 1200
        for m in OscBundle(dg):
            if m.address == "/VMC/Ext/Bone/Pos":
                got[m.params[0]] = list(m.params[1:])
            done = done or m.address == "/VMC/Ext/OK"
    return got


@pytest.mark.parametrize("kind", ["vrm1", "vrm0"])
def test_vmc_replayed_by_a_unity_receiver(tmp_path: Path, kind: str) -> None:
    avatar_file = write_avatar(tmp_path / "me.vrm", kind)
    avatar = load_character(avatar_file)
    clip = read_bvh(CLIP)
    src, _, _ = clip_to_motion(clip)
    rt = Retargeter(performer_from_clip(clip), avatar)
    f = 200
    p = rt.step(src.rotations[f], src.translations[f])
    pose = StreamPose("me", f, None, 0.0, 0.0, p.rotations.copy(), p.translations.copy(),
                      p.world_rotations.copy(), p.world_positions.copy())
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    sender = VmcSender("me", avatar, "127.0.0.1", rx.getsockname()[1], Metrics(), FakeClock())
    try:
        got = _receive(sender, pose, rx)
    finally:
        rx.close()
        sender.close()
    bones = VmcBones(avatar)
    assert list(got) == [UNITY_BONES[c] for c in bones.canonical]
    turn = np.diag([-1.0, 1.0, -1.0]) if kind == "vrm0" else np.eye(3)
    _, P0 = avatar.rest_world()
    U0 = unity_from_file(kind, P0 @ turn)                 # the model's rest pose in Unity
    want = unity_from_file(kind, pose.world_positions @ turn)
    world: dict[int, np.ndarray] = {}
    pos: dict[int, np.ndarray] = {}
    for i, c in enumerate(bones.canonical):
        v = got[UNITY_BONES[c]]
        x, y, z, w = v[3:]
        local = np.array([w, x, y, z])
        par = int(bones.parent[i])
        j = int(bones.joint[i])
        if par < 0:
            world[i], pos[i] = local, np.array(v[:3])
        else:
            jp = int(bones.joint[par])
            world[i] = quat.mul(world[par], local)
            pos[i] = pos[par] + quat.rotate(world[par], U0[j] - U0[jp])
        np.testing.assert_allclose(pos[i], want[j], atol=2e-5, err_msg=c)


def test_vmc_origin_follows_a_recalibration(tmp_path: Path) -> None:
    """With the default ``origin = "calibration"`` a receiver sees the avatar at its origin
    when the performer stands where they calibrated, wherever that is in the volume."""
    import asyncio

    from egonorm_server.ingest.native import encode_frame
    from live_helpers import demo_motion, started, udp_config

    avatar_file = write_avatar(tmp_path / "me.vrm", "vrm1")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(10.0)
    cfg = udp_config(tmp_path, avatars=[{"name": "me", "character": str(avatar_file),
                                         "method": "copy"}],
                     outputs=[{"type": "vmc", "avatar": "me", "host": "127.0.0.1",
                               "port": rx.getsockname()[1]}])
    motion = demo_motion(1)
    rot, trans = motion.rotations[0], motion.translations[0].copy()
    trans[0, 0] += 1.5                         # the performer steps 1.5 m to the side

    def hips() -> np.ndarray:
        got: dict[str, list[float]] = {}
        done = False
        while not done:
            for m in OscBundle(rx.recv(65536)):
                if m.address == "/VMC/Ext/Bone/Pos":
                    got[m.params[0]] = m.params[1:]
                done = done or m.address == "/VMC/Ext/OK"
        return np.array(got["Hips"][:3])

    async def main() -> tuple[np.ndarray, np.ndarray]:
        app = await started(cfg)
        try:
            sk = app.pipeline.performers["p"].character.skeleton  # type: ignore[union-attr]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(encode_frame("p", sk, rot, trans, seq=1), app.source_addresses["p"])
                before = await asyncio.to_thread(hips)
                await app.calibrate("p")
                s.sendto(encode_frame("p", sk, rot, trans, seq=2), app.source_addresses["p"])
                after = await asyncio.to_thread(hips)
            return before, after
        finally:
            await app.stop()

    try:
        before, after = asyncio.run(main())
    finally:
        rx.close()
    # calibrated at frame 0's place: the step shows (Unity X is egonorm -X), scaled to the
    # avatar; calibrated here: the avatar is back at the origin, its hips at their height
    assert before[0] < -1.0 and abs(before[2]) < 0.3, before
    assert np.hypot(after[0], after[2]) < 1e-3 and after[1] > 0.8, after
