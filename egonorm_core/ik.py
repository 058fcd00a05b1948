"""Analytic two-bone IK with the performer's swivel, and the relaxations (METHOD.md §4).

A limb is three joints: root ``ju`` (upper arm / upper leg), middle ``jl`` (lower arm /
lower leg) and end ``je`` (hand / foot). The solver keeps the bend plane of the current
(rotation-copied) pose, i.e. the performer's swivel, rotated by an optional extra swivel
angle; the end's world orientation is kept; twist is preserved because each bone is carried
by the rotation that maps its (bone direction, bend axis) frame onto the new one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._jit import njit, njit_inline
from .quat import qmul_s, qnormalize_s, qrot_s

_TINY = 1e-12


@njit
def fk_from(start: int, parents: NDArray[np.int32], rot: NDArray[np.float64],
            trans: NDArray[np.float64], G: NDArray[np.float64], P: NDArray[np.float64],
            stop: int = -1) -> None:
    """Recompute world rotations/positions of joints ``start..J-1`` (topological order means
    every joint whose chain changed at ``start`` or later is among them)."""
    end = parents.shape[0] if stop < 0 else stop
    for j in range(start, end):
        p = parents[j]
        if p < 0:
            for k in range(4):
                G[j, k] = rot[j, k]
            for k in range(3):
                P[j, k] = trans[j, k]
            continue
        w, x, y, z = qmul_s(G[p, 0], G[p, 1], G[p, 2], G[p, 3],
                            rot[j, 0], rot[j, 1], rot[j, 2], rot[j, 3])
        G[j, 0] = w
        G[j, 1] = x
        G[j, 2] = y
        G[j, 3] = z
        tx, ty, tz = qrot_s(G[p, 0], G[p, 1], G[p, 2], G[p, 3],
                            trans[j, 0], trans[j, 1], trans[j, 2])
        P[j, 0] = P[p, 0] + tx
        P[j, 1] = P[p, 1] + ty
        P[j, 2] = P[p, 2] + tz


@njit_inline
def quat_from_frames(u0x: float, u0y: float, u0z: float, n0x: float, n0y: float, n0z: float,
                     u1x: float, u1y: float, u1z: float, n1x: float, n1y: float, n1z: float
                     ) -> tuple[float, float, float, float]:
    """Rotation carrying the orthonormal pair (u0, n0) onto (u1, n1) (R = F1 F0^T)."""
    b0x = u0y * n0z - u0z * n0y
    b0y = u0z * n0x - u0x * n0z
    b0z = u0x * n0y - u0y * n0x
    b1x = u1y * n1z - u1z * n1y
    b1y = u1z * n1x - u1x * n1z
    b1z = u1x * n1y - u1y * n1x
    m00 = u1x * u0x + n1x * n0x + b1x * b0x
    m01 = u1x * u0y + n1x * n0y + b1x * b0y
    m02 = u1x * u0z + n1x * n0z + b1x * b0z
    m10 = u1y * u0x + n1y * n0x + b1y * b0x
    m11 = u1y * u0y + n1y * n0y + b1y * b0y
    m12 = u1y * u0z + n1y * n0z + b1y * b0z
    m20 = u1z * u0x + n1z * n0x + b1z * b0x
    m21 = u1z * u0y + n1z * n0y + b1z * b0y
    m22 = u1z * u0z + n1z * n0z + b1z * b0z
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return qnormalize_s(0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, _TINY))
        return qnormalize_s((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, _TINY))
        return qnormalize_s((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, _TINY))
    return qnormalize_s((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


@njit_inline
def _unit(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    n = math.sqrt(x * x + y * y + z * z)
    if n < _TINY:
        return 0.0, 0.0, 0.0, 0.0
    return x / n, y / n, z / n, n


@njit
def limb_plane(G: NDArray[np.float64], P: NDArray[np.float64], ju: int, jl: int, je: int
               ) -> tuple[float, float, float, float, float, float]:
    """Current reach direction d (root -> end) and unit pole p (perpendicular to d, towards
    the middle joint). A straight limb takes its pole from the root joint's frame."""
    dx, dy, dz, dn = _unit(P[je, 0] - P[ju, 0], P[je, 1] - P[ju, 1], P[je, 2] - P[ju, 2])
    if dn == 0.0:
        dx, dy, dz = qrot_s(G[ju, 0], G[ju, 1], G[ju, 2], G[ju, 3], 0.0, -1.0, 0.0)
    mx, my, mz = P[jl, 0] - P[ju, 0], P[jl, 1] - P[ju, 1], P[jl, 2] - P[ju, 2]
    k = mx * dx + my * dy + mz * dz
    px, py, pz, pn = _unit(mx - k * dx, my - k * dy, mz - k * dz)
    lu = math.sqrt(mx * mx + my * my + mz * mz)
    if pn < 1e-6 * max(lu, _TINY):
        # straight: a perpendicular from the root joint's frame (least aligned axis)
        ax, ay, az = qrot_s(G[ju, 0], G[ju, 1], G[ju, 2], G[ju, 3], 0.0, 0.0, 1.0)
        if abs(ax * dx + ay * dy + az * dz) > 0.9:
            ax, ay, az = qrot_s(G[ju, 0], G[ju, 1], G[ju, 2], G[ju, 3], 1.0, 0.0, 0.0)
        k = ax * dx + ay * dy + az * dz
        px, py, pz, pn = _unit(ax - k * dx, ay - k * dy, az - k * dz)
    return dx, dy, dz, px, py, pz


@njit_inline
def solve_middle(sx: float, sy: float, sz: float, l1: float, l2: float,
                 tx: float, ty: float, tz: float, px: float, py: float, pz: float,
                 swivel: float) -> tuple[float, float, float, float, float, float]:
    """Middle-joint position and reached end position for a target t.

    Args:
        s: root position [m]; l1, l2: bone lengths [m]; t: target [m];
        p: unit pole (perpendicular-ish to s->t); swivel: extra rotation of the bend plane
            about s->t [rad].

    Returns:
        (middle x, y, z, end x, y, z): the end equals t when within reach, else the
        nearest reachable point on the line s->t (reach relaxation).
    """
    dx, dy, dz, L = _unit(tx - sx, ty - sy, tz - sz)
    if L == 0.0:
        dx, dy, dz = -py, px, pz  # any direction; L clamps below
    lo = abs(l1 - l2) + 1e-9
    hi = (l1 + l2) * (1.0 - 1e-12)
    L = min(max(L, lo), hi)
    # pole perpendicular to d, then the swivel about d
    k = px * dx + py * dy + pz * dz
    ux, uy, uz, un = _unit(px - k * dx, py - k * dy, pz - k * dz)
    if un == 0.0:
        ux, uy, uz, un = _unit(dy, -dx, 0.0) if abs(dz) < 0.9 else _unit(0.0, dz, -dy)
    if swivel != 0.0:
        c, s = math.cos(swivel), math.sin(swivel)
        bx = dy * uz - dz * uy
        by = dz * ux - dx * uz
        bz = dx * uy - dy * ux
        ux, uy, uz = c * ux + s * bx, c * uy + s * by, c * uz + s * bz
    ca = (l1 * l1 + L * L - l2 * l2) / (2.0 * l1 * L) if l1 * L > _TINY else 1.0
    ca = min(max(ca, -1.0), 1.0)
    sa = math.sqrt(max(0.0, 1.0 - ca * ca))
    mx = sx + l1 * (ca * dx + sa * ux)
    my = sy + l1 * (ca * dy + sa * uy)
    mz = sz + l1 * (ca * dz + sa * uz)
    return mx, my, mz, sx + L * dx, sy + L * dy, sz + L * dz


@njit_inline
def _set_world(j: int, gw: float, gx: float, gy: float, gz: float,
               parents: NDArray[np.int32], rot: NDArray[np.float64],
               G: NDArray[np.float64]) -> None:
    p = parents[j]
    if p < 0:
        w, x, y, z = gw, gx, gy, gz
    else:
        w, x, y, z = qmul_s(G[p, 0], -G[p, 1], -G[p, 2], -G[p, 3], gw, gx, gy, gz)
    w, x, y, z = qnormalize_s(w, x, y, z)
    rot[j, 0] = w
    rot[j, 1] = x
    rot[j, 2] = y
    rot[j, 3] = z


@njit
def apply_limb(parents: NDArray[np.int32], rot: NDArray[np.float64],
               trans: NDArray[np.float64], G: NDArray[np.float64], P: NDArray[np.float64],
               ju: int, jl: int, je: int,
               mx: float, my: float, mz: float, wx: float, wy: float, wz: float,
               sub_end: NDArray[np.int32]) -> None:
    """Rotate the limb so that the middle joint is at m and the end at w (both reachable,
    from :func:`solve_middle`), keeping the end's world orientation and the bone twists.
    ``sub_end`` (J,) bounds each joint's subtree for the partial FKs (see
    :func:`subtree_ends`)."""
    ew, ex, ey, ez = G[je, 0], G[je, 1], G[je, 2], G[je, 3]
    sx, sy, sz = P[ju, 0], P[ju, 1], P[ju, 2]
    # old frames
    u0x, u0y, u0z, _ = _unit(P[jl, 0] - sx, P[jl, 1] - sy, P[jl, 2] - sz)
    f0x, f0y, f0z, _ = _unit(P[je, 0] - P[jl, 0], P[je, 1] - P[jl, 1], P[je, 2] - P[jl, 2])
    dx, dy, dz, px, py, pz = limb_plane(G, P, ju, jl, je)
    n0x, n0y, n0z, _ = _unit(py * dz - pz * dy, pz * dx - px * dz, px * dy - py * dx)
    # new frames
    u1x, u1y, u1z, _ = _unit(mx - sx, my - sy, mz - sz)
    f1x, f1y, f1z, _ = _unit(wx - mx, wy - my, wz - mz)
    d1x, d1y, d1z, _ = _unit(wx - sx, wy - sy, wz - sz)
    k = (mx - sx) * d1x + (my - sy) * d1y + (mz - sz) * d1z
    q1x, q1y, q1z, qn = _unit(mx - sx - k * d1x, my - sy - k * d1y, mz - sz - k * d1z)
    if qn == 0.0:
        q1x, q1y, q1z = px, py, pz
    n1x, n1y, n1z, _ = _unit(q1y * d1z - q1z * d1y, q1z * d1x - q1x * d1z,
                             q1x * d1y - q1y * d1x)
    # the bend axis must be orthogonal to each bone for the frame pairs
    kk = n0x * u0x + n0y * u0y + n0z * u0z
    a0x, a0y, a0z, _ = _unit(n0x - kk * u0x, n0y - kk * u0y, n0z - kk * u0z)
    kk = n1x * u1x + n1y * u1y + n1z * u1z
    a1x, a1y, a1z, _ = _unit(n1x - kk * u1x, n1y - kk * u1y, n1z - kk * u1z)
    rw, rx, ry, rz = quat_from_frames(u0x, u0y, u0z, a0x, a0y, a0z,
                                      u1x, u1y, u1z, a1x, a1y, a1z)
    gw, gx, gy, gz = qmul_s(rw, rx, ry, rz, G[ju, 0], G[ju, 1], G[ju, 2], G[ju, 3])
    kk = n0x * f0x + n0y * f0y + n0z * f0z
    a0x, a0y, a0z, _ = _unit(n0x - kk * f0x, n0y - kk * f0y, n0z - kk * f0z)
    kk = n1x * f1x + n1y * f1y + n1z * f1z
    a1x, a1y, a1z, _ = _unit(n1x - kk * f1x, n1y - kk * f1y, n1z - kk * f1z)
    rw, rx, ry, rz = quat_from_frames(f0x, f0y, f0z, a0x, a0y, a0z,
                                      f1x, f1y, f1z, a1x, a1y, a1z)
    hw, hx, hy, hz = qmul_s(rw, rx, ry, rz, G[jl, 0], G[jl, 1], G[jl, 2], G[jl, 3])
    _set_world(ju, gw, gx, gy, gz, parents, rot, G)
    fk_from(ju, parents, rot, trans, G, P, sub_end[ju])
    _set_world(jl, hw, hx, hy, hz, parents, rot, G)
    fk_from(jl, parents, rot, trans, G, P, sub_end[jl])
    _set_world(je, ew, ex, ey, ez, parents, rot, G)
    fk_from(je, parents, rot, trans, G, P, sub_end[je])


def subtree_ends(parents: NDArray[np.int32]) -> NDArray[np.int32]:
    """For each joint, one past the last index of its subtree when the subtree occupies the
    contiguous range starting at the joint (depth-first order, as in BVH files); else J
    (the FK then runs to the end, which is always correct). Set-up only."""
    n = len(parents)
    last = np.arange(n)
    size = np.ones(n, dtype=np.int64)
    for j in range(n - 1, 0, -1):
        p = int(parents[j])
        last[p] = max(last[p], last[j])
        size[p] += size[j]
    out = np.where(last + 1 - np.arange(n) == size, last + 1, n)
    return out.astype(np.int32)


def two_bone_ik(parents: NDArray[np.int32], rot: NDArray[np.float64],
                trans: NDArray[np.float64], G: NDArray[np.float64], P: NDArray[np.float64],
                ju: int, jl: int, je: int, target: NDArray[np.float64],
                swivel: float = 0.0) -> None:
    """Solve one limb in place towards ``target`` (3,) [m] (set-up/test convenience)."""
    l1 = float(np.linalg.norm(P[jl] - P[ju]))
    l2 = float(np.linalg.norm(P[je] - P[jl]))
    _, _, _, px, py, pz = limb_plane(G, P, ju, jl, je)
    m = solve_middle(P[ju, 0], P[ju, 1], P[ju, 2], l1, l2, float(target[0]),
                     float(target[1]), float(target[2]), px, py, pz, swivel)
    apply_limb(parents, rot, trans, G, P, ju, jl, je, *m, subtree_ends(parents))
