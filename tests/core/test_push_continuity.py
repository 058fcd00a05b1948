"""The penetration relaxation sets in smoothly (``push_soft``): the push and the target's
velocity start from zero, so a hand entering a body part does not get a velocity kink."""

from __future__ import annotations

import numpy as np
import pytest

from egonorm_core.egocentric import COMP_CAP
from egonorm_core.pair import _push_out, _soft_push

CAP_R = 0.05
HAND_R = 0.04


def _push_through_capsule(xs: np.ndarray, soft: float) -> np.ndarray:
    """Distance from the axis of a capsule (along Y, radius CAP_R) of a hand point moving
    along X at distances ``xs`` [m], after the relaxation (allowed gap 0)."""
    P = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    G = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    ncomp = np.array([1, 0, 0, 0], dtype=np.int32)
    ctype = np.full((4, 1), COMP_CAP, dtype=np.int32)
    cidx = np.zeros((4, 1), dtype=np.int32)
    j0, j1 = np.array([0], dtype=np.int32), np.array([1], dtype=np.int32)
    out = []
    for x in xs:
        px, _, _ = _push_out(0, float(x), 0.5, 0.0, HAND_R, 1, G, np.zeros((4, 4)),
                             np.zeros((4, 1, 2)), P, np.zeros((0, 3)),
                             np.zeros((0, 3), dtype=np.int32), j0, j1, np.array([CAP_R]),
                             np.zeros((1, 4)), -10.0, ncomp, ctype, cidx, np.zeros(6),
                             np.zeros((0, 4)),
                             np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32),
                             np.zeros((4, 1)), np.full(4, 1e300), np.zeros(4), 0.05, 1.0,
                             True, soft, False, 0.0)
        out.append(px)
    return np.asarray(out)


@pytest.mark.parametrize("w", [0.003, 0.01])
def test_soft_push_is_c1_and_bounded(w: float) -> None:
    d = np.linspace(-0.02, 0.05, 7001)
    f = np.array([_soft_push(float(x), w) for x in d])
    assert np.all(f[d <= 0] == 0.0)
    assert np.all(f <= np.maximum(d, 0.0) + 1e-15)            # never pushed past the surface
    assert np.all(np.maximum(d, 0.0) - f <= 0.5 * w + 1e-15)  # at most w/2 left inside
    slope = np.diff(f) / np.diff(d)
    assert np.max(np.abs(np.diff(slope))) < 2.0 * (d[1] - d[0]) / w   # no jump in the slope
    assert slope[0] == 0.0 and abs(slope[-1] - 1.0) < 1e-9


def test_hard_push_is_the_projection() -> None:
    assert _soft_push(0.02, 0.0) == 0.02
    assert _soft_push(-0.01, 0.0) == 0.0


def test_target_entering_a_capsule_keeps_a_continuous_velocity() -> None:
    step = 1e-4
    xs = np.arange(0.12, 0.06, -step)        # the surface (gap 0) is at CAP_R + HAND_R = 0.09
    hard = _push_through_capsule(xs, 0.0)
    soft = _push_through_capsule(xs, 0.006)
    acc_hard = np.abs(np.diff(hard, 2)).max()
    acc_soft = np.abs(np.diff(soft, 2)).max()
    assert acc_hard > 0.5 * step                 # the projection: a velocity kink, O(step)
    # soft: O(step^2 / w) (the onset's curvature 1/w, compounded over the 3 passes)
    assert acc_soft < 3.0 * step * step / 0.006
    assert acc_hard > 10.0 * acc_soft
    # the same outside, and deep inside it ends within w/2 of the surface, not deeper
    assert np.allclose(soft[xs > 0.0901], xs[xs > 0.0901])
    deep = xs < 0.07
    assert np.all(soft[deep] >= 0.09 - 0.003 - 1e-12) and np.all(soft[deep] <= 0.09 + 1e-12)
