"""Far from the body the avatar keeps the performer's limb directions (METHOD.md §4,
``far_start``/``far_end``): the T-pose frame of the bundled clip and arms-raised poses land
within 3 degrees of the performer's limb directions on every shipped avatar; and the
blend into the copy pose is continuous in the hand's distance from the body."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import list_characters, load_character, performer_from_clip
from poses import world

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.retarget import Retargeter

CLIP = Path(__file__).resolve().parents[2] / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"
# the arms: nothing is near them in these poses (the feet stand on the floor, a component)
LIMBS = [(side + a, side + b) for side in ("left", "right")
         for a, b in (("UpperArm", "LowerArm"), ("LowerArm", "Hand"))]


def _directions(ch, P: np.ndarray) -> np.ndarray:
    h = ch.humanoid
    d = np.array([P[h.index(b)] - P[h.index(a)] for a, b in LIMBS])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _worst_angle_deg(perf, tgt, rot, trans) -> tuple[float, str]:
    _, p_src = world(perf, rot, trans)
    pose = Retargeter(perf, tgt, "egonorm").step(rot, trans)
    a = _directions(perf, p_src)
    b = _directions(tgt, pose.world_positions)
    ang = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))
    return float(ang.max()), LIMBS[int(ang.argmax())][0]


@pytest.fixture(scope="module")
def macarena():
    clip = read_bvh(CLIP)
    motion, _, _ = clip_to_motion(clip)
    return motion, performer_from_clip(clip, "auto", None, name="macarena")


def _arms_raised(perf, rot, trans, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """The T-pose with both arms lifted ``degrees`` above the horizontal, elbows straight."""
    rot, trans = rot.copy(), trans.copy()
    g, p = world(perf, rot, trans)
    h = perf.humanoid
    for side in ("left", "right"):
        ua = h.index(side + "UpperArm")
        out = p[h.index(side + "LowerArm")] - p[ua]
        out[1] = 0.0
        out /= np.linalg.norm(out)
        axis = np.cross(out, [0.0, 1.0, 0.0])
        q = quat.from_axis_angle(axis / np.linalg.norm(axis), np.radians(degrees))
        parent = perf.skeleton.parents[ua]
        rot[ua] = quat.mul(quat.mul(quat.conj(g[parent]), q), g[ua])
        g, p = world(perf, rot, trans)
    return rot, trans


@pytest.mark.parametrize("avatar", list_characters())
def test_t_pose_keeps_limb_directions(macarena, avatar: str) -> None:
    motion, perf = macarena
    tgt = load_character(avatar)
    worst, limb = _worst_angle_deg(perf, tgt, motion.rotations[0], motion.translations[0])
    assert worst <= 3.0, f"T-pose onto {avatar}: {limb} off by {worst:.1f} deg"


@pytest.mark.parametrize("avatar", list_characters())
@pytest.mark.parametrize("degrees", [45.0, 80.0])
def test_arms_raised_keep_limb_directions(macarena, avatar: str, degrees: float) -> None:
    motion, perf = macarena
    rot, trans = _arms_raised(perf, motion.rotations[0], motion.translations[0], degrees)
    worst, limb = _worst_angle_deg(perf, load_character(avatar), rot, trans)
    assert worst <= 3.0, f"arms raised {degrees} deg onto {avatar}: {limb} off by {worst:.1f}"


def test_blend_is_continuous_as_the_hand_leaves_the_body(macarena) -> None:
    """Sweep an arm from the side of the body to the T-pose in small steps: the avatar's
    wrist moves by a bounded amount per step (no jump where the blend starts or ends)."""
    motion, perf = macarena
    tgt = load_character("longarms")
    rot0, trans0 = motion.rotations[0], motion.translations[0]
    rt = Retargeter(perf, tgt, "egonorm")
    hand = tgt.humanoid.index("rightHand")
    prev = None
    steps = []
    for deg in np.linspace(-80.0, 0.0, 161):
        rot, trans = _arms_raised(perf, rot0, trans0, float(deg))
        p = rt.step(rot, trans).world_positions[hand].copy()
        if prev is not None:
            steps.append(float(np.linalg.norm(p - prev)))
        prev = p
    steps_a = np.array(steps)
    # 0.5 degree of shoulder rotation moves a ~0.8 m arm by ~7 mm: allow 4x that, anywhere
    assert steps_a.max() <= 4.0 * np.median(steps_a) + 1e-3, steps_a.max()
