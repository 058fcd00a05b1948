"""Rotation copy (the baseline and every method's initial pose) on real clips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import load_character, performer_from_clip

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import character_from_motion
from egonorm_core.retarget import Retargeter, world_positions
from egonorm_core.skeleton import Motion

DATA = Path(__file__).resolve().parents[1] / "data"
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "mocap"
CLIPS = [DATA / "cmu_74_12_thinker.bvh", DATA / "cmu_141_18_peekaboo.bvh"]
CLIPS += [SHARED / n for n in ("bn1_bow_old_001.bvh", "cmucc_02_03_run.bvh",
                               "cmudaz_09_01_run.bvh", "cmumax_131_01_mj_walk.bvh",
                               "cmuraw_16_01_jump_WRONG_FPS.bvh") if (SHARED / n).exists()]


@pytest.mark.parametrize("path", CLIPS, ids=[p.name for p in CLIPS])
def test_copy_onto_own_skeleton_reproduces_every_joint(path: Path) -> None:
    clip = read_bvh(path)
    motion, _, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", None, name=path.stem)
    out = Retargeter(perf, perf, "copy").run(motion)
    assert np.abs(world_positions(out) - world_positions(motion)).max() <= 1e-6


@pytest.mark.parametrize("k", [0.5, 1.3, 2.0])
@pytest.mark.parametrize("path", CLIPS[:2], ids=[p.name for p in CLIPS[:2]])
def test_copy_onto_scaled_skeleton_scales_positions(path: Path, k: float) -> None:
    clip = read_bvh(path)
    motion, scale, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", 0, name=path.stem)
    frame0 = Motion(motion.skeleton.scaled(k), motion.rotations[:1],
                    motion.translations[:1] * k, motion.frame_time)
    big = character_from_motion("scaled", frame0, scale * k, 0)
    out = Retargeter(perf, big, "copy").run(motion)
    assert np.abs(world_positions(out) - k * world_positions(motion)).max() <= 1e-9 * k


def test_copy_keeps_world_bone_directions_across_rest_poses() -> None:
    """Onto an avatar with another rest pose and other proportions, each mapped bone points
    where the performer's points (rest alignment)."""
    clip = read_bvh(DATA / "cmu_74_12_thinker.bvh")
    motion, _, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", None, name="thinker")
    ogre = load_character("ogre")
    out = world_positions(Retargeter(perf, ogre, "copy").run(motion))
    src = world_positions(motion)
    hs, ht = perf.humanoid, ogre.humanoid
    for a, b in [("leftUpperArm", "leftLowerArm"), ("rightLowerArm", "rightHand"),
                 ("leftUpperLeg", "leftLowerLeg"), ("rightLowerLeg", "rightFoot")]:
        ds = src[:, hs.index(b)] - src[:, hs.index(a)]
        dt = out[:, ht.index(b)] - out[:, ht.index(a)]
        cos = np.sum(ds * dt, 1) / np.linalg.norm(ds, axis=1) / np.linalg.norm(dt, axis=1)
        assert cos.min() > 1 - 1e-9, (a, b)


@pytest.mark.parametrize("avatar", ["adult", "ogre", "longarms"])
def test_copy_keeps_the_hand_segment_direction_across_rest_poses(avatar: str) -> None:
    """The hand has no mapped child bone: its rest alignment uses the body model's hand
    segment (wrist towards the fingers). The performer calibrated on a thinker frame with
    the arms down, the avatars in a T-pose: on every frame the avatar's hand segment points
    where the performer's does (a world-delta alignment would keep the avatar's hand in its
    T-pose orientation in the performer's calibration pose: tens of degrees off)."""
    from egonorm_core import quat
    from egonorm_core.fk import forward
    clip = read_bvh(DATA / "cmu_74_12_thinker.bvh")
    motion, _, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", 40, name="thinker")
    tgt = load_character(avatar)
    G0, P0 = perf.rest_world()
    hs, ht = perf.humanoid, tgt.humanoid
    fa = P0[hs.index("leftHand")] - P0[hs.index("leftLowerArm")]
    assert abs(fa[1]) / np.linalg.norm(fa) > 0.5       # the arms are down, not a T-pose
    out = Retargeter(perf, tgt, "copy").run(motion)
    Gs, _ = forward(motion)
    Gt, _ = forward(out)
    for e, name in enumerate(("leftHand", "rightHand")):
        ds = quat.rotate(Gs[:, hs.index(name)], perf.body.eff_dir_local[e])
        dt = quat.rotate(Gt[:, ht.index(name)], tgt.body.eff_dir_local[e])
        assert np.sum(ds * dt, axis=1).min() > 1 - 1e-9, name
