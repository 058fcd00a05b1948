"""Constructed performer poses with known self-contacts (test helper, plain numpy)."""

from __future__ import annotations

import numpy as np

from egonorm_core import body as bodymod
from egonorm_core import quat
from egonorm_core.character import Character
from egonorm_core.fk import fk_into
from egonorm_core.ik import two_bone_ik


def world(ch: Character, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    g = np.empty((ch.skeleton.num_joints, 4))
    p = np.empty((ch.skeleton.num_joints, 3))
    fk_into(ch.skeleton.parents, rot, trans, g, p)
    return g, p


def set_world_rotation(ch: Character, rot: np.ndarray, trans: np.ndarray, joint: int,
                       g_new: np.ndarray) -> None:
    g, _ = world(ch, rot, trans)
    parent = ch.skeleton.parents[joint]
    rot[joint] = quat.mul(quat.conj(g[parent]), g_new) if parent >= 0 else g_new


def relaxed_arms(ch: Character) -> tuple[np.ndarray, np.ndarray]:
    """Rest pose with both arms lowered 60 degrees and elbows bent 60 degrees forward."""
    rot = ch.rest_rotations.copy()
    trans = ch.rest_translations.copy()
    h = ch.humanoid
    for side, sign in (("left", 1.0), ("right", -1.0)):
        ua = h.index(side + "UpperArm")
        la = h.index(side + "LowerArm")
        g, _ = world(ch, rot, trans)
        down = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), -sign * np.radians(60))
        set_world_rotation(ch, rot, trans, ua, quat.mul(down, g[ua]))
        g, _ = world(ch, rot, trans)
        bend = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), -sign * np.radians(60))
        set_world_rotation(ch, rot, trans, la, quat.mul(bend, g[la]))
    return rot, trans


def reach(ch: Character, rot: np.ndarray, trans: np.ndarray, side: str,
          target: np.ndarray) -> None:
    """Solve ``side``'s arm so that the wrist is at ``target`` (in place)."""
    h = ch.humanoid
    g, p = world(ch, rot, trans)
    two_bone_ik(ch.skeleton.parents, rot, trans, g, p, h.index(side + "UpperArm"),
                h.index(side + "LowerArm"), h.index(side + "Hand"), target)


def region_surface_point(ch: Character, region: int, direction: np.ndarray,
                         lateral: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and outward normal of the rest-pose triangle of ``region`` whose normal is
    most aligned with ``direction`` (optionally on the side x*lateral > 0)."""
    g, p = ch.rest_world()
    verts = bodymod.body_world(ch.body, g, p)
    best = None
    for t, tri in enumerate(ch.body.tris):
        if ch.body.tri_region[t] != region:
            continue
        a, b, c = verts[tri]
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        cen = (a + b + c) / 3
        if lateral is not None and cen[0] * lateral <= 0.02:
            continue
        score = n @ direction
        if best is None or score > best[0]:
            best = (score, cen, n)
    assert best is not None
    return best[1], best[2]


def lay_hand(ch: Character, rot: np.ndarray, trans: np.ndarray, side: str,
             normal: np.ndarray, along: np.ndarray | None = None) -> None:
    """Turn ``side``'s hand (in place, world rotation about the wrist) so that its segment
    (``BodyModel.eff_dir_local``) lies in the plane orthogonal to ``normal``: a palm flat on
    a surface whose outward normal is ``normal``, rather than fingers poking into it."""
    e = 0 if side == "left" else 1
    j = ch.humanoid.index(side + "Hand")
    g, _ = world(ch, rot, trans)
    d = quat.rotate(g[j], ch.body.eff_dir_local[e])
    n = normal / np.linalg.norm(normal)
    want = d if along is None else along
    t = want - np.dot(want, n) * n
    if np.linalg.norm(t) < 1e-6:
        return
    turn = np.array(quat.qbetween_s(*d, *(t / np.linalg.norm(t))))
    set_world_rotation(ch, rot, trans, j, quat.mul(turn, g[j]))
