"""Geometry kernels on the body model: closest points, triangle frames, mesh distances.

Scalar-style numba kernels (no temporaries); every division is guarded.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._jit import njit, njit_inline
from .quat import qrot_s

_TINY = 1e-12


@njit_inline
def closest_on_triangle(px: float, py: float, pz: float,
                        ax: float, ay: float, az: float,
                        bx: float, by: float, bz: float,
                        cx: float, cy: float, cz: float) -> tuple[float, float, float]:
    """Barycentric (u, v, w) of the point of triangle abc closest to p (u a + v b + w c)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        den = d1 - d3
        v = d1 / den if den > _TINY else 0.0
        return 1.0 - v, v, 0.0
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        den = d2 - d6
        w = d2 / den if den > _TINY else 0.0
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den > _TINY else 0.0
        return 0.0, 1.0 - w, w
    den = va + vb + vc
    if abs(den) < _TINY:
        return 1.0, 0.0, 0.0
    v = vb / den
    w = vc / den
    return 1.0 - v - w, v, w


@njit_inline
def triangle_cross(verts: NDArray[np.float64], tris: NDArray[np.int32], t: int
                   ) -> tuple[float, float, float, float, float, float]:
    """Edge ab and the unnormalized normal (b - a) x (c - a) of triangle t (twice its area,
    outward for counter-clockwise winding seen from outside)."""
    a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
    e1x = verts[b, 0] - verts[a, 0]
    e1y = verts[b, 1] - verts[a, 1]
    e1z = verts[b, 2] - verts[a, 2]
    fx = verts[c, 0] - verts[a, 0]
    fy = verts[c, 1] - verts[a, 1]
    fz = verts[c, 2] - verts[a, 2]
    return (e1x, e1y, e1z, e1y * fz - e1z * fy, e1z * fx - e1x * fz, e1x * fy - e1y * fx)


@njit_inline
def triangle_frame(verts: NDArray[np.float64], tris: NDArray[np.int32], t: int
                   ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Orthonormal frame (e1, e2, n) of triangle t: e1 along edge ab, n the outward normal."""
    e1x, e1y, e1z, nx, ny, nz = triangle_cross(verts, tris, t)
    return frame_of_cross(e1x, e1y, e1z, nx, ny, nz)


@njit_inline
def frame_of_cross(e1x: float, e1y: float, e1z: float, nx: float, ny: float, nz: float
                   ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """The frame (e1, e2, n) of :func:`triangle_frame` from :func:`triangle_cross`'s edge
    and normal (the identity for a degenerate triangle)."""
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    ne = math.sqrt(e1x * e1x + e1y * e1y + e1z * e1z)
    if nn < _TINY or ne < _TINY:
        return 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    nx /= nn
    ny /= nn
    nz /= nn
    e1x /= ne
    e1y /= ne
    e1z /= ne
    e2x = ny * e1z - nz * e1y
    e2y = nz * e1x - nx * e1z
    e2z = nx * e1y - ny * e1x
    return e1x, e1y, e1z, e2x, e2y, e2z, nx, ny, nz


@njit
def triangle_frames_into(verts: NDArray[np.float64], tris: NDArray[np.int32],
                         out: NDArray[np.float64]) -> None:
    """Frames (T, 9) = (e1, e2, n) of every triangle (see :func:`triangle_frame`)."""
    for t in range(tris.shape[0]):
        f = triangle_frame(verts, tris, t)
        for i in range(9):
            out[t, i] = f[i]


@njit_inline
def capsule_point(P: NDArray[np.float64], j0: int, j1: int, px: float, py: float, pz: float
                  ) -> tuple[float, float, float, float]:
    """Axial parameter t in [0, 1] and axis point of the segment P[j0]->P[j1] closest to p."""
    ax, ay, az = P[j0, 0], P[j0, 1], P[j0, 2]
    dx, dy, dz = P[j1, 0] - ax, P[j1, 1] - ay, P[j1, 2] - az
    dd = dx * dx + dy * dy + dz * dz
    t = 0.0
    if dd > _TINY:
        t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / dd
        t = min(max(t, 0.0), 1.0)
    return t, ax + t * dx, ay + t * dy, az + t * dz


@njit
def capsule_ends(G: NDArray[np.float64], P: NDArray[np.float64], j0: int, j1: int,
                 off: NDArray[np.float64], i: int
                 ) -> tuple[float, float, float, float, float, float]:
    """Axis end points (a, b) [m] of capsule ``i`` from joint j0: b is joint j1, or with a
    positive length in ``off`` (K, 4: unit direction in j0's frame, length) the point that
    far from j0 along that direction (a hand's capsule: wrist to fingertips)."""
    ax, ay, az = P[j0, 0], P[j0, 1], P[j0, 2]
    ln = off[i, 3]
    if ln > 0.0:
        rx, ry, rz = qrot_s(G[j0, 0], G[j0, 1], G[j0, 2], G[j0, 3], off[i, 0], off[i, 1],
                            off[i, 2])
        return ax, ay, az, ax + ln * rx, ay + ln * ry, az + ln * rz
    return ax, ay, az, P[j1, 0], P[j1, 1], P[j1, 2]


@njit
def segment_point(ax: float, ay: float, az: float, bx: float, by: float, bz: float,
                  px: float, py: float, pz: float) -> tuple[float, float, float, float]:
    """Axial parameter t in [0, 1] and point of the segment a->b closest to p."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    dd = dx * dx + dy * dy + dz * dz
    t = 0.0
    if dd > _TINY:
        t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / dd
        t = min(max(t, 0.0), 1.0)
    return t, ax + t * dx, ay + t * dy, az + t * dz


@njit
def _pair_cost(rx: float, ry: float, rz: float, ux: float, uy: float, uz: float,
               ex: float, ey: float, ez: float, ms: float, mt: float, s: float, t: float
               ) -> float:
    dx, dy, dz = rx + s * ux - t * ex, ry + s * uy - t * ey, rz + s * uz - t * ez
    return dx * dx + dy * dy + dz * dz + ms * (s - 0.5) ** 2 + mt * (t - 0.5) ** 2


@njit
def segment_pair_param(wx: float, wy: float, wz: float, ux: float, uy: float, uz: float,
                       ax: float, ay: float, az: float, bx: float, by: float, bz: float,
                       kappa: float) -> float:
    """Parameter s in [0, 1] of the point w + s u of one segment in the pair (s, t) that
    minimises |w + s u - a - t (b - a)|^2 + (kappa |u|)^2 (s - 1/2)^2
    + (kappa |b - a|)^2 (t - 1/2)^2 over the unit square: the closest points of the two
    segments, made unique (and continuous in the segments) where they are parallel by the
    small pull towards their middles."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    rx, ry, rz = wx - ax, wy - ay, wz - az
    uu = ux * ux + uy * uy + uz * uz
    ee = ex * ex + ey * ey + ez * ez
    ue = ux * ex + uy * ey + uz * ez
    ur = ux * rx + uy * ry + uz * rz
    er = ex * rx + ey * ry + ez * rz
    ms = kappa * kappa * uu
    mt = kappa * kappa * ee
    a11, a22 = uu + ms, ee + mt
    b1, b2 = -ur + 0.5 * ms, er + 0.5 * mt
    det = a11 * a22 - ue * ue
    if det > _TINY:
        s = (b1 * a22 + ue * b2) / det
        t = (a11 * b2 + ue * b1) / det
        if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
            return s
    # on the square's boundary: the best of the four edges (each a clamped 1-D minimum)
    best_s, best_c = 0.5, 1e300
    for k in range(4):
        if k < 2:
            t = float(k)
            s = (b1 + ue * t) / a11 if a11 > _TINY else 0.5
            s = min(max(s, 0.0), 1.0)
        else:
            s = float(k - 2)
            t = (b2 + ue * s) / a22 if a22 > _TINY else 0.5
            t = min(max(t, 0.0), 1.0)
        c = _pair_cost(rx, ry, rz, ux, uy, uz, ex, ey, ez, ms, mt, s, t)
        if c < best_c:
            best_c, best_s = c, s
    return best_s


@njit
def triangle_spheres_into(verts: NDArray[np.float64], tris: NDArray[np.int32],
                          out: NDArray[np.float64]) -> None:
    """Bounding spheres (T, 4) = (centroid x, y, z, radius) of the triangles [m]."""
    for t in range(tris.shape[0]):
        out[t, 0], out[t, 1], out[t, 2], out[t, 3] = triangle_sphere(verts, tris, t)


@njit_inline
def triangle_sphere(verts: NDArray[np.float64], tris: NDArray[np.int32], t: int
                    ) -> tuple[float, float, float, float]:
    """Bounding sphere (centroid x, y, z, radius) [m] of triangle t."""
    a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
    cx = (verts[a, 0] + verts[b, 0] + verts[c, 0]) / 3.0
    cy = (verts[a, 1] + verts[b, 1] + verts[c, 1]) / 3.0
    cz = (verts[a, 2] + verts[b, 2] + verts[c, 2]) / 3.0
    r2 = 0.0
    for v in (a, b, c):
        d2 = (verts[v, 0] - cx) ** 2 + (verts[v, 1] - cy) ** 2 + (verts[v, 2] - cz) ** 2
        r2 = max(r2, d2)
    return cx, cy, cz, math.sqrt(r2)


def triangle_neighbors(tris: NDArray[np.int32]) -> NDArray[np.int32]:
    """For each triangle (a, b, c) the triangle across edge ab, bc and ca: (T, 3) int32
    (-1 where an edge is open). Set-up only."""
    edge_owner: dict[tuple[int, int], list[int]] = {}
    for t, (a, b, c) in enumerate(np.asarray(tris).tolist()):
        for u, v in ((a, b), (b, c), (c, a)):
            edge_owner.setdefault((min(u, v), max(u, v)), []).append(t)
    out = np.full((len(tris), 3), -1, dtype=np.int32)
    for t, (a, b, c) in enumerate(np.asarray(tris).tolist()):
        for k, (u, v) in enumerate(((a, b), (b, c), (c, a))):
            others = [o for o in edge_owner[(min(u, v), max(u, v))] if o != t]
            if others:
                out[t, k] = others[0]
    return out


@njit
def vertex_normals_into(verts: NDArray[np.float64], tris: NDArray[np.int32],
                        out: NDArray[np.float64]) -> None:
    """Area-weighted unit vertex normals (V, 3) of the (posed) mesh, for the inside test
    of a point whose closest feature is a vertex."""
    for i in range(out.shape[0]):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
        out[i, 2] = 0.0
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        nx, ny, nz = triangle_cross(verts, tris, t)[3:6]
        for v in (a, b, c):
            out[v, 0] += nx
            out[v, 1] += ny
            out[v, 2] += nz
    _normalize_rows(out)


@njit_inline
def _normalize_rows(out: NDArray[np.float64]) -> None:
    """Each row (N, 3) scaled to unit length (rows shorter than 1e-12 left as they are)."""
    for i in range(out.shape[0]):
        n = math.sqrt(out[i, 0] ** 2 + out[i, 1] ** 2 + out[i, 2] ** 2)
        if n > _TINY:
            out[i, 0] /= n
            out[i, 1] /= n
            out[i, 2] /= n


@njit
def mesh_signed_distance(verts: NDArray[np.float64], tris: NDArray[np.int32],
                         spheres: NDArray[np.float64], vnormals: NDArray[np.float64],
                         nbr: NDArray[np.int32], px: float, py: float, pz: float
                         ) -> tuple[float, float, float, float, int]:
    """Signed distance [m] of p to the closed mesh (negative inside), with the closest point
    and triangle index.

    The sign compares p - q with the pseudo-normal of the closest feature: the face normal
    inside a face, the sum of the two face normals on an edge (``nbr`` from
    :func:`triangle_neighbors`), the vertex normal at a vertex (``vnormals`` from
    :func:`vertex_normals_into`). The face normal alone is wrong near edges and vertices (a
    point 14 cm outside an ogre's pelvis was once judged inside). ``spheres`` (T, 4) from
    :func:`triangle_spheres_into` let triangles that cannot be closer than the best so far
    be skipped (exact: the result is the same)."""
    best = 1e300
    bestd = 1e150
    bx = by = bz = 0.0
    bu = bv = bw = 0.0
    bt = -1
    for t in range(tris.shape[0]):
        ddx = px - spheres[t, 0]
        ddy = py - spheres[t, 1]
        ddz = pz - spheres[t, 2]
        lim = bestd + spheres[t, 3]
        if ddx * ddx + ddy * ddy + ddz * ddz > lim * lim:
            continue
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        u, v, w = closest_on_triangle(px, py, pz, verts[a, 0], verts[a, 1], verts[a, 2],
                                      verts[b, 0], verts[b, 1], verts[b, 2],
                                      verts[c, 0], verts[c, 1], verts[c, 2])
        qx = u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0]
        qy = u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1]
        qz = u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2]
        d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
        if d2 < best:
            best = d2
            bestd = math.sqrt(d2)
            bx, by, bz, bt = qx, qy, qz, t
            bu, bv, bw = u, v, w
    if bt < 0:
        return 1e300, px, py, pz, -1
    d = bestd
    nx, ny, nz = triangle_frame(verts, tris, bt)[6:9]
    zeros = (bu == 0.0) + (bv == 0.0) + (bw == 0.0)
    if zeros == 1:
        k = 0 if bw == 0.0 else (1 if bu == 0.0 else 2)  # edge ab, bc or ca
        o = nbr[bt, k]
        if o >= 0:
            mx, my, mz = triangle_frame(verts, tris, o)[6:9]
            nx, ny, nz = nx + mx, ny + my, nz + mz
    elif zeros == 2:
        vtx = tris[bt, 0] if bu != 0.0 else (tris[bt, 1] if bv != 0.0 else tris[bt, 2])
        nx, ny, nz = vnormals[vtx, 0], vnormals[vtx, 1], vnormals[vtx, 2]
    s = (px - bx) * nx + (py - by) * ny + (pz - bz) * nz
    return (-d if s < 0.0 else d), bx, by, bz, bt


@njit
def bounds_into(verts: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """Axis-aligned bounds (6,) = (min x, y, z, max x, y, z) of the vertices [m]."""
    for k in range(3):
        out[k] = 1e300
        out[3 + k] = -1e300
    for i in range(verts.shape[0]):
        for k in range(3):
            v = verts[i, k]
            if v < out[k]:
                out[k] = v
            if v > out[3 + k]:
                out[3 + k] = v


@njit_inline
def box_distance(b: NDArray[np.float64], px: float, py: float, pz: float) -> float:
    """Distance [m] from p to the box ``b`` (0 inside): a lower bound of the distance to
    anything inside the box."""
    dx = max(b[0] - px, 0.0, px - b[3])
    dy = max(b[1] - py, 0.0, py - b[4])
    dz = max(b[2] - pz, 0.0, pz - b[5])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit
def mesh_tables_into(verts: NDArray[np.float64], tris: NDArray[np.int32],
                     bounds: NDArray[np.float64], spheres: NDArray[np.float64],
                     vnormals: NDArray[np.float64], frames: NDArray[np.float64]) -> None:
    """The per-frame tables of a posed mesh in one pass over its triangles: ``bounds`` (6,)
    (:func:`bounds_into`), ``spheres`` (T, 4) (:func:`triangle_spheres_into`), ``vnormals``
    (V, 3) (:func:`vertex_normals_into`) and ``frames`` (T, 9)
    (:func:`triangle_frames_into`); the same values as those functions, each triangle's
    cross product computed once."""
    bounds_into(verts, bounds)
    for i in range(vnormals.shape[0]):
        vnormals[i, 0] = 0.0
        vnormals[i, 1] = 0.0
        vnormals[i, 2] = 0.0
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        e1x, e1y, e1z, nx, ny, nz = triangle_cross(verts, tris, t)
        for v in (a, b, c):
            vnormals[v, 0] += nx
            vnormals[v, 1] += ny
            vnormals[v, 2] += nz
        f = frame_of_cross(e1x, e1y, e1z, nx, ny, nz)
        for i in range(9):
            frames[t, i] = f[i]
        spheres[t, 0], spheres[t, 1], spheres[t, 2], spheres[t, 3] = \
            triangle_sphere(verts, tris, t)
    _normalize_rows(vnormals)
