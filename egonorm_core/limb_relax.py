"""Lower-limb clearance relaxations of the per-frame kernel (METHOD.md §4): the forearm kept
out of the avatar's torso beyond the performer's own clearance.

After the analytic IK has placed the middle joint m and the end w of an arm, the forearm (a
capsule of radius r from m to w) may pass through the torso mesh although the performer's
did not. Two remedies, in this order:

- :func:`swivel_relax`: rotate the bend plane about the root->target axis (the elbow's
  swivel) until the forearm clears, the smallest such angle by bisection (continuous in
  the pose); where no angle clears, the angle of the largest clearance;
- :func:`target_relax`: where the swivel cannot clear (a straight arm has no swivel: the
  whole arm runs from the shoulder to the target), move the target along the outward
  normals at the forearm samples short of it, by the largest shortfall over the sample's
  lever (its distance from the root over the target's), pulled back onto the reach sphere,
  and solve again (:func:`clearance_push`); three passes. The hand gives up some of its
  relation to the body rather than the arm passing through it.

Both compare with ``need``: the performer's own clearance scaled by the height ratio (at
most 0) less 1 mm x the ratio, so the performer's own skeleton is never changed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._jit import njit
from .geometry import box_distance, mesh_signed_distance
from .ik import solve_middle

#: axial fractions (elbow -> wrist) at which the forearm's clearance is sampled
_SAMPLES = (0.0, 0.25, 0.5, 0.75)


@njit
def clearance(verts: NDArray[np.float64], tris: NDArray[np.int32], bounds: NDArray[np.float64],
              spheres: NDArray[np.float64], vnormals: NDArray[np.float64],
              nbr: NDArray[np.int32], radius: float,
              mx: float, my: float, mz: float, wx: float, wy: float, wz: float) -> float:
    """Smallest clearance [m] of the lower bone (a capsule of ``radius`` from the middle
    joint m to the end w) from the mesh, sampled at 0, 1/4, 1/2 and 3/4 of its length:
    signed mesh distance minus the radius (a point outside the mesh's bounds counts with its
    distance to the bounds, a lower bound that is enough to tell it is clear)."""
    out = 1e300
    for f in _SAMPLES:
        x, y, z = mx + f * (wx - mx), my + f * (wy - my), mz + f * (wz - mz)
        d = box_distance(bounds, x, y, z)
        if d <= radius:
            d = mesh_signed_distance(verts, tris, spheres, vnormals, nbr, x, y, z)[0]
        out = min(out, d - radius)
    return out


@njit
def clearance_push(verts: NDArray[np.float64], tris: NDArray[np.int32],
                   bounds: NDArray[np.float64], spheres: NDArray[np.float64],
                   vnormals: NDArray[np.float64], nbr: NDArray[np.int32], radius: float,
                   need: float, sx: float, sy: float, sz: float,
                   mx: float, my: float, mz: float, wx: float, wy: float, wz: float
                   ) -> tuple[float, float, float, float]:
    """How to move the end w of the limb s-m-w so its forearm clears the mesh by ``need``:
    (unit direction (3), distance [m]), distance 0 when it clears. The direction is the
    mean of the outward normals at the forearm samples short of ``need``, weighted by the
    shortfall; the distance the largest shortfall over the sample's lever (its distance
    from the root s over w's). Both are continuous in the pose."""
    ax = ay = az = 0.0
    dist = 0.0
    dw = np.sqrt((wx - sx) ** 2 + (wy - sy) ** 2 + (wz - sz) ** 2)
    for f in _SAMPLES:
        x, y, z = mx + f * (wx - mx), my + f * (wy - my), mz + f * (wz - mz)
        if box_distance(bounds, x, y, z) > radius + max(need, 0.0):
            continue
        d, qx, qy, qz, _t = mesh_signed_distance(verts, tris, spheres, vnormals, nbr, x, y, z)
        short = need - (d - radius)
        if short <= 0.0:
            continue
        gx, gy, gz = x - qx, y - qy, z - qz
        gn = np.sqrt(gx * gx + gy * gy + gz * gz)
        if gn < 1e-12:
            continue
        sgn = short / gn if d >= 0.0 else -short / gn
        ax, ay, az = ax + sgn * gx, ay + sgn * gy, az + sgn * gz
        dq = np.sqrt((x - sx) ** 2 + (y - sy) ** 2 + (z - sz) ** 2)
        lever = max(dq / dw, 0.3) if dw > 1e-9 else 1.0
        dist = max(dist, short / lever)
    an = np.sqrt(ax * ax + ay * ay + az * az)
    if an < 1e-12:
        return 0.0, 0.0, 0.0, 0.0
    return ax / an, ay / an, az / an, dist


@njit
def swivel_relax(verts: NDArray[np.float64], tris: NDArray[np.int32],
                 bounds: NDArray[np.float64], spheres: NDArray[np.float64],
                 vnormals: NDArray[np.float64], nbr: NDArray[np.int32], radius: float,
                 sx: float, sy: float, sz: float, l1: float, l2: float,
                 tx: float, ty: float, tz: float, px: float, py: float, pz: float,
                 c0: float, need: float, steps: int, step: float
                 ) -> tuple[float, float, float, float, float, float, float, float]:
    """The swivel (module docstring) for root s, bone lengths l1, l2 [m], target t, pole p
    and the clearance ``c0`` of the unrotated solution: (middle (3), end (3), clearance [m],
    swivel angle [rad]). Angles up to ``steps`` x ``step`` [rad] either way are searched."""
    bm = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, 0.0)
    best = c0
    best_a = 0.0
    bm_a = 0.0
    bm_c = c0
    for s in range(1, steps + 1):
        for sign in (1.0, -1.0):
            ang = sign * s * step
            cand = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, ang)
            c = clearance(verts, tris, bounds, spheres, vnormals, nbr, radius,
                          cand[0], cand[1], cand[2], cand[3], cand[4], cand[5])
            if c > best:
                best = c
                best_a = ang
                bm, bm_a, bm_c = cand, ang, c
            if c >= need + 1e-3:
                # the smallest swivel that clears, by bisection between the last angle
                # that did not and this one: it moves continuously with the pose
                lo, hi = sign * (s - 1) * step, ang
                bm, bm_a, bm_c = cand, ang, c
                for _ in range(8):
                    mid = 0.5 * (lo + hi)
                    cm = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, mid)
                    c = clearance(verts, tris, bounds, spheres, vnormals, nbr, radius,
                                  cm[0], cm[1], cm[2], cm[3], cm[4], cm[5])
                    if c >= need:
                        hi = mid
                        bm, bm_a, bm_c = cm, mid, c
                    else:
                        lo = mid
                return bm[0], bm[1], bm[2], bm[3], bm[4], bm[5], bm_c, bm_a
    # nothing clears: the best swivel near the best angle tried, by ternary search over
    # one step either side (else it jumps by whole steps)
    lo = max(best_a - step, -steps * step)
    hi = min(best_a + step, steps * step)
    for _ in range(10):
        a1 = lo + (hi - lo) / 3.0
        a2 = hi - (hi - lo) / 3.0
        m1 = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, a1)
        m2 = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, a2)
        c1 = clearance(verts, tris, bounds, spheres, vnormals, nbr, radius,
                       m1[0], m1[1], m1[2], m1[3], m1[4], m1[5])
        c2 = clearance(verts, tris, bounds, spheres, vnormals, nbr, radius,
                       m2[0], m2[1], m2[2], m2[3], m2[4], m2[5])
        if c1 < c2:
            lo = a1
        else:
            hi = a2
    am = 0.5 * (lo + hi)
    cm = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, am)
    c = clearance(verts, tris, bounds, spheres, vnormals, nbr, radius,
                  cm[0], cm[1], cm[2], cm[3], cm[4], cm[5])
    if c >= bm_c:
        bm, bm_a, bm_c = cm, am, c
    return bm[0], bm[1], bm[2], bm[3], bm[4], bm[5], bm_c, bm_a


@njit
def target_relax(verts: NDArray[np.float64], tris: NDArray[np.int32],
                 bounds: NDArray[np.float64], spheres: NDArray[np.float64],
                 vnormals: NDArray[np.float64], nbr: NDArray[np.int32], radius: float,
                 sx: float, sy: float, sz: float, l1: float, l2: float,
                 tx: float, ty: float, tz: float, px: float, py: float, pz: float,
                 swivel: float, need: float,
                 sol: tuple[float, float, float, float, float, float]
                 ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Move the target until the forearm of the solution ``sol`` (middle, end) clears the
    mesh by ``need`` [m] (module docstring): (middle (3), end (3), target (3))."""
    mx, my, mz, wx, wy, wz = sol
    reach = (l1 + l2) * (1.0 - 1e-9)
    for _ in range(3):
        nx, ny, nz, mv = clearance_push(verts, tris, bounds, spheres, vnormals, nbr, radius,
                                        need, sx, sy, sz, mx, my, mz, wx, wy, wz)
        if mv <= 0.0:
            break
        tx, ty, tz = tx + mv * nx, ty + mv * ny, tz + mv * nz
        dx, dy, dz = tx - sx, ty - sy, tz - sz
        dn = np.sqrt(dx * dx + dy * dy + dz * dz)
        if dn > reach:
            tx, ty, tz = sx + dx * reach / dn, sy + dy * reach / dn, sz + dz * reach / dn
        mx, my, mz, wx, wy, wz = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz,
                                              swivel)
    return mx, my, mz, wx, wy, wz, tx, ty, tz
