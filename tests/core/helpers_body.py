"""Plain-numpy body geometry for tests: distances to regions and penetration depths."""

from __future__ import annotations

import numpy as np

from egonorm_core import body as B
from egonorm_core import body_reference as R
from egonorm_core.character import Character

OWN_CHAIN = {
    "leftHand": (B.LEFT_UPPER_ARM, B.LEFT_LOWER_ARM),
    "rightHand": (B.RIGHT_UPPER_ARM, B.RIGHT_LOWER_ARM),
    "leftFoot": (B.LEFT_UPPER_LEG, B.LEFT_LOWER_LEG),
    "rightFoot": (B.RIGHT_UPPER_LEG, B.RIGHT_LOWER_LEG),
}


def _capsule_distance(P: np.ndarray, b: B.BodyModel, c: int, point: np.ndarray) -> float:
    a0, a1 = P[b.cap_j0[c]], P[b.cap_j1[c]]
    d = a1 - a0
    t = float(np.clip((point - a0) @ d / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(point - (a0 + t * d)) - b.cap_radius[c])


def region_distance(ch: Character, verts: np.ndarray, P: np.ndarray, point: np.ndarray,
                    region: int) -> float:
    """Unsigned distance [m] from ``point`` to the surface of one body region."""
    b = ch.body
    best = np.inf
    for t, tri in enumerate(b.tris):
        if b.tri_region[t] == region:
            best = min(best, R.point_triangle_distance(point, *verts[tri]))
    for c in range(len(b.cap_j0)):
        if b.cap_region[c] == region:
            best = min(best, _capsule_distance(P, b, c, point))
    return float(best)


def penetration(ch: Character, verts: np.ndarray, P: np.ndarray, effector: str,
                floor: bool = False) -> float:
    """Depth [m] by which the effector sphere (wrist/ankle + radius) enters the body: the
    head/torso mesh (inside by winding number), capsules off its own chain, the floor.

    Inside the overlap of the head and torso parts (winding number 2) the depth to the
    nearest triangle underestimates the way out: see :func:`inside_overlap`."""
    b = ch.body
    r = b.hand_radius if effector.endswith("Hand") else b.foot_radius
    p = P[ch.humanoid.index(effector)]
    dist = min(R.point_triangle_distance(p, *verts[tri]) for tri in b.tris)
    sd = -dist if R.winding_number(verts, b.tris, p) > 0.5 else dist
    depth = max(0.0, r - sd)
    for c in range(len(b.cap_j0)):
        if b.cap_region[c] not in OWN_CHAIN[effector]:
            depth = max(depth, r - _capsule_distance(P, b, c, p))
    if floor:
        depth = max(depth, b.floor_height + r - p[1])
    return float(depth)


def inside_overlap(ch: Character, verts: np.ndarray, P: np.ndarray, effector: str) -> bool:
    """Whether the effector joint lies inside both closed parts (head blob and torso)."""
    p = P[ch.humanoid.index(effector)]
    return R.winding_number(verts, ch.body.tris, p) > 1.5
