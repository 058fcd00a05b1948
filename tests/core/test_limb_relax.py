"""The forearm clearance relaxations (egonorm_core.limb_relax) on a closed box mesh, checked
against a plain-numpy signed distance to the box (closed form)."""

from __future__ import annotations

import numpy as np
import pytest

from egonorm_core import geometry as geo
from egonorm_core.ik import solve_middle
from egonorm_core.limb_relax import clearance, swivel_relax, target_relax

#: the box: x in [-0.15, 0.15], y in [0.8, 1.2], z in [-0.1, 0.1] (a torso, metres)
LO = np.array([-0.15, 0.8, -0.1])
HI = np.array([0.15, 1.2, 0.1])
RADIUS = 0.03


def _box() -> tuple[np.ndarray, ...]:
    corners = np.array([[x, y, z] for x in (LO[0], HI[0]) for y in (LO[1], HI[1])
                        for z in (LO[2], HI[2])], dtype=np.float64)
    # outward triangles of the 6 faces (vertex index = 4 x + 2 y + z)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
             (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))],
                    dtype=np.int32)
    spheres = np.empty((tris.shape[0], 4))
    geo.triangle_spheres_into(corners, tris, spheres)
    normals = np.empty((8, 3))
    geo.vertex_normals_into(corners, tris, normals)
    bounds = np.empty(6)
    geo.bounds_into(corners, bounds)
    return corners, tris, bounds, spheres, normals, geo.triangle_neighbors(tris)


def _box_sd(p: np.ndarray) -> float:
    """Signed distance to the box (closed form)."""
    q = np.abs(p - 0.5 * (LO + HI)) - 0.5 * (HI - LO)
    return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))


def _forearm_clearance(m: np.ndarray, w: np.ndarray) -> float:
    return min(_box_sd(m + f * (w - m)) - RADIUS for f in (0.0, 0.25, 0.5, 0.75))


MESH = _box()
S = np.array([0.0, 1.45, 0.02])     # the shoulder, above the box
L1 = L2 = 0.3
POLE = (0.0, 0.0, -1.0)


def test_box_mesh_distance_matches_the_closed_form() -> None:
    verts, tris, bounds, spheres, normals, nbr = MESH
    rng = np.random.default_rng(1)
    for p in rng.uniform(-0.4, 1.5, size=(50, 3)):
        got = geo.mesh_signed_distance(verts, tris, spheres, normals, nbr, *p)[0]
        assert got == pytest.approx(_box_sd(p), abs=1e-9)


def test_a_straight_arm_through_the_box_is_moved_out() -> None:
    """The target straight below the shoulder beyond reach: the arm runs through the box's
    front face, no swivel can help; the target relaxation clears it by ``need``."""
    t = np.array([0.0, 0.6, 0.12])          # 0.85 m away: beyond the 0.6 m reach
    sol = solve_middle(*S, L1, L2, *t, *POLE, 0.0)
    c0 = _forearm_clearance(np.array(sol[:3]), np.array(sol[3:]))
    assert c0 < -0.01
    need = -0.001
    m = swivel_relax(*MESH, RADIUS, *S, L1, L2, *t, *POLE, c0, need, 6, 0.25)
    assert m[6] < need                       # a straight arm: the swivel cannot clear
    out = target_relax(*MESH, RADIUS, *S, L1, L2, *t, *POLE, m[7], need, m[:6])
    mid, end = np.array(out[:3]), np.array(out[3:6])
    assert _forearm_clearance(mid, end) >= need - 2e-3
    assert clearance(*MESH, RADIUS, *mid, *end) >= need - 2e-3
    # the arm keeps its bone lengths and the hand moved forward, out of the front face
    assert np.linalg.norm(mid - S) == pytest.approx(L1, abs=1e-9)
    assert np.linalg.norm(end - mid) == pytest.approx(L2, abs=1e-9)
    assert end[2] > sol[5]


def test_a_clear_arm_is_left_alone() -> None:
    t = np.array([0.0, 1.0, 0.45])           # in front of the box, reachable
    sol = solve_middle(*S, L1, L2, *t, *POLE, 0.0)
    assert _forearm_clearance(np.array(sol[:3]), np.array(sol[3:])) > 0.0
    out = target_relax(*MESH, RADIUS, *S, L1, L2, *t, *POLE, 0.0, -0.001, sol)
    assert np.allclose(out[:6], sol, atol=0.0) and np.allclose(out[6:], t, atol=0.0)


def test_the_relaxed_hand_moves_continuously_with_the_target() -> None:
    """Sweep the target from clear into the box in 1 mm steps: the relaxed hand never
    jumps (each step moves it by at most a few times the target's step)."""
    need = -0.001
    prev = None
    for z in np.linspace(0.35, 0.05, 301):
        t = np.array([0.0, 0.7, z])
        sol = solve_middle(*S, L1, L2, *t, *POLE, 0.0)
        out = target_relax(*MESH, RADIUS, *S, L1, L2, *t, *POLE, 0.0, need, sol)
        end = np.array(out[3:6])
        if prev is not None:
            assert np.linalg.norm(end - prev) < 5e-3
        prev = end
