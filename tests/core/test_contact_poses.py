"""Constructed self-contact poses keep their contact on avatars of other proportions and
thickness with ``egonorm``, where rotation copy does not."""

from __future__ import annotations

import numpy as np
import pytest
from egonorm_server.characters import load_character
from helpers_body import penetration, region_distance
from poses import lay_hand, reach, region_surface_point, relaxed_arms, set_world_rotation, world

from egonorm_core import body as B
from egonorm_core import quat
from egonorm_core.retarget import Retargeter


@pytest.fixture(scope="module")
def performer():
    return load_character("adult")


def _pose(perf, case: str):
    """(rotations, translations, [(hand, region)]) of a constructed contact pose."""
    r_h = perf.body.hand_radius
    rot, trans = relaxed_arms(perf)
    if case == "hand_on_head":
        c, n = region_surface_point(perf, B.HEAD, np.array([0.0, 1.0, 0.0]))
        reach(perf, rot, trans, "right", c + n * r_h)
        lay_hand(perf, rot, trans, "right", n)
        return rot, trans, [("rightHand", B.HEAD)]
    if case == "palm_on_belly":
        c, n = region_surface_point(perf, B.BELLY, np.array([0.0, 0.0, 1.0]))
        reach(perf, rot, trans, "right", c + n * r_h)
        lay_hand(perf, rot, trans, "right", n)
        return rot, trans, [("rightHand", B.BELLY)]
    if case == "hands_on_hips":
        for side, lat in (("left", 1.0), ("right", -1.0)):
            c, n = region_surface_point(perf, B.PELVIS, np.array([lat, 0.0, 0.0]))
            reach(perf, rot, trans, side, c + n * r_h)
            lay_hand(perf, rot, trans, side, n)
        return rot, trans, [("leftHand", B.PELVIS), ("rightHand", B.PELVIS)]
    if case == "arms_crossed":
        for side, lat in (("left", -1.0), ("right", 1.0)):
            c, n = region_surface_point(perf, B.CHEST, np.array([0.0, 0.0, 1.0]), lateral=lat)
            reach(perf, rot, trans, side, c + n * r_h)
            lay_hand(perf, rot, trans, side, n)
        return rot, trans, [("leftHand", B.CHEST), ("rightHand", B.CHEST)]
    if case == "hand_on_forearm":
        # left forearm across the belly, right hand resting on top of it
        c, n = region_surface_point(perf, B.BELLY, np.array([0.0, 0.0, 1.0]))
        reach(perf, rot, trans, "left", c + n * r_h + np.array([-0.10, 0.0, 0.22]))
        _, p = world(perf, rot, trans)
        h = perf.humanoid
        lo, hand = p[h.index("leftLowerArm")], p[h.index("leftHand")]
        cap = list(perf.body.cap_region).index(B.LEFT_LOWER_ARM)
        axis = (hand - lo) / np.linalg.norm(hand - lo)
        up = np.array([0.0, 1.0, 0.0])
        radial = up - np.dot(up, axis) * axis
        radial /= np.linalg.norm(radial)
        top = 0.5 * (lo + hand) + radial * (perf.body.cap_radius[cap] + r_h)
        reach(perf, rot, trans, "right", top)
        # the palm along the top of the forearm
        lay_hand(perf, rot, trans, "right", radial, along=axis)
        return rot, trans, [("rightHand", B.LEFT_LOWER_ARM)]
    if case == "hand_on_knee":
        # seated (thighs forward, shins down; no chair), the left hand resting on the left knee
        h = perf.humanoid
        x_axis = np.array([1.0, 0.0, 0.0])
        for side in ("left", "right"):
            for joint, angle in ((side + "UpperLeg", -90.0), (side + "LowerLeg", 90.0)):
                g, _ = world(perf, rot, trans)
                j = h.index(joint)
                turn = quat.from_axis_angle(x_axis, np.radians(angle))
                set_world_rotation(perf, rot, trans, j, quat.mul(turn, g[j]))
        # leaning forward, so that the hand reaches the knee
        g, _ = world(perf, rot, trans)
        j = h.index("spine")
        set_world_rotation(perf, rot, trans, j,
                           quat.mul(quat.from_axis_angle(x_axis, np.radians(40.0)), g[j]))
        _, p = world(perf, rot, trans)
        cap = list(perf.body.cap_region).index(B.LEFT_UPPER_LEG)
        knee = p[h.index("leftLowerLeg")]
        up = np.array([0.0, 1.0, 0.0])
        # on top of the thigh just behind the knee, where a palm rests
        thigh = p[h.index("leftUpperLeg")]
        axis = (knee - thigh) / np.linalg.norm(knee - thigh)
        spot = knee - 0.25 * perf.body.params.hand_length * axis
        reach(perf, rot, trans, "left", spot + up * (perf.body.cap_radius[cap] + r_h))
        lay_hand(perf, rot, trans, "left", up, along=axis)
        return rot, trans, [("leftHand", B.LEFT_UPPER_LEG)]
    raise ValueError(case)


# (case, avatars): avatars whose arms can reach the contact at all (the short-armed avatar
# cannot reach the top of its head: reach relaxation clamps there, tested elsewhere)
CASES = [
    ("hand_on_head", ["child", "ogre", "giant", "longarms"]),
    ("palm_on_belly", ["child", "ogre", "giant", "longarms", "shortarms", "slim"]),
    ("hands_on_hips", ["ogre", "child", "longarms", "shortarms", "slim"]),
    ("arms_crossed", ["child", "ogre", "giant", "longarms", "shortarms", "slim"]),
    ("hand_on_forearm", ["child", "ogre", "giant", "longarms", "slim"]),
    ("hand_on_knee", ["child", "ogre", "giant", "longarms", "shortarms", "slim"]),
]


def _hand_samples(ch, G, P, hand: str) -> list[np.ndarray]:
    """Points along the hand's capsule (wrist to tip): the hand touches with any of them."""
    j = ch.humanoid.index(hand)
    e = 0 if hand == "leftHand" else 1
    tip = P[j] + quat.rotate(G[j], ch.body.eff_dir_local[e]) * ch.body.eff_length[e]
    return [P[j] + f * (tip - P[j]) for f in (0.0, 0.25, 0.5, 0.75, 1.0)]


def _evaluate(perf, avatar_name: str, method: str, rot, trans, checks):
    tgt = load_character(avatar_name)
    pose = Retargeter(perf, tgt, method).step(rot, trans)
    G, P = pose.world_rotations, pose.world_positions
    verts = B.body_world(tgt.body, G, P)
    # the contact is made by the hand (its capsule, wrist to tip), as in the evaluation's
    # metric: the gap of its closest sample is at most the bar; and the wrist is not sunk
    gaps = [min(region_distance(tgt, verts, P, x, reg) for x in _hand_samples(tgt, G, P, h))
            - tgt.body.hand_radius for h, reg in checks]
    wrist_gaps = [region_distance(tgt, verts, P, P[tgt.humanoid.index(h)], reg)
                  - tgt.body.hand_radius for h, reg in checks]
    # the whole hand (its capsule), not only the wrist, stays out of a mesh region; a hand
    # on a forearm keeps the copy's world orientation while that forearm is re-solved, so
    # its fingers may dip into a thicker or longer forearm (docs/method.md, known limits)
    hand_gaps = [min(region_distance(tgt, verts, P, x, reg)
                     for x in _hand_samples(tgt, G, P, h)) - tgt.body.hand_radius
                 for h, reg in checks if reg in (B.HEAD, B.CHEST, B.BELLY, B.PELVIS)]
    depth = max(penetration(tgt, verts, P, h) for h, _ in checks)
    bar = 0.015 * tgt.body.height / perf.body.height
    ok = all(g <= bar for g in gaps) and all(g >= -bar for g in wrist_gaps) and \
        depth <= 0.005 and all(g >= -bar for g in hand_gaps)
    return ok, gaps, depth


@pytest.mark.parametrize("case,avatars", CASES, ids=[c for c, _ in CASES])
def test_contact_kept_by_egonorm_and_lost_by_copy(performer, case: str, avatars) -> None:
    rot, trans, checks = _pose(performer, case)
    # the constructed pose really is a contact on the performer
    g, p = world(performer, rot, trans)
    v = B.body_world(performer.body, g, p)
    for h, reg in checks:
        gap = region_distance(performer, v, p, p[performer.humanoid.index(h)], reg)
        assert abs(gap - performer.body.hand_radius) < 2e-3
        # and the rest of the hand lies on the surface, not inside it
        deepest = min(region_distance(performer, v, p, x, reg)
                      for x in _hand_samples(performer, g, p, h))
        assert deepest - performer.body.hand_radius > -5e-3
    copy_failures = 0
    for name in avatars:
        ok, gaps, depth = _evaluate(performer, name, "egonorm", rot, trans, checks)
        assert ok, f"{case} on {name}: gaps {np.round(gaps, 4)} m, penetration {depth:.4f} m"
        ok_copy, _, _ = _evaluate(performer, name, "copy", rot, trans, checks)
        copy_failures += not ok_copy
    # rotation copy misses the same bar on most of these avatars
    assert copy_failures >= len(avatars) - 1, f"copy kept {case} on too many avatars"
