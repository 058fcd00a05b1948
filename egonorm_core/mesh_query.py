"""Distance, ray and decimation helpers on an avatar's real triangle mesh (set-up and
evaluation; never per frame).

Meshes are ``verts`` (V, 3) metres and ``tris`` int32 (T, 3), counter-clockwise seen from
outside; they may be unions of overlapping closed parts (a skinned avatar's body, arms and
head), so "inside" is decided by the generalised winding number, which adds up over parts.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._jit import njit
from .body_reference import winding_number
from .geometry import closest_on_triangle


@njit
def closest_points_into(verts: NDArray[np.float64], tris: NDArray[np.int32],
                        points: NDArray[np.float64], out_dist: NDArray[np.float64],
                        out_point: NDArray[np.float64], out_tri: NDArray[np.int32]) -> None:
    """For each point (N, 3): distance [m] to the closest triangle, that closest point
    (N, 3) and the triangle's index (N,), -1 (distance 1e300) for an empty mesh."""
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best = 1e300
        bt = -1
        bx = by = bz = 0.0
        for t in range(tris.shape[0]):
            a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
            u, v, w = closest_on_triangle(px, py, pz, verts[a, 0], verts[a, 1], verts[a, 2],
                                          verts[b, 0], verts[b, 1], verts[b, 2],
                                          verts[c, 0], verts[c, 1], verts[c, 2])
            qx = u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0]
            qy = u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1]
            qz = u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2]
            d2 = (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2
            if d2 < best:
                best, bt, bx, by, bz = d2, t, qx, qy, qz
        out_dist[i] = math.sqrt(best) if bt >= 0 else 1e300
        out_point[i, 0], out_point[i, 1], out_point[i, 2] = bx, by, bz
        out_tri[i] = bt


def closest_points(verts: NDArray[np.float64], tris: NDArray[np.int32],
                   points: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int32]]:
    """``(distance (N,), closest point (N, 3), triangle (N,))`` of points (N, 3) to a mesh."""
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    d = np.empty(pts.shape[0])
    q = np.empty_like(pts)
    t = np.empty(pts.shape[0], dtype=np.int32)
    closest_points_into(np.ascontiguousarray(verts, dtype=np.float64),
                        np.ascontiguousarray(tris, dtype=np.int32), pts, d, q, t)
    return d, q, t


def signed_distance(verts: NDArray[np.float64], tris: NDArray[np.int32],
                    point: NDArray[np.float64]) -> float:
    """Signed distance [m] of ``point`` (3,) to the mesh: negative when its winding number
    exceeds 0.5 (inside some closed part)."""
    d, _, _ = closest_points(verts, tris, point)
    inside = winding_number(np.asarray(verts, float), np.asarray(tris), np.asarray(point, float))
    return -float(d[0]) if inside > 0.5 else float(d[0])


def ray_hits(verts: NDArray[np.float64], tris: NDArray[np.int32], origin: NDArray[np.float64],
             direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed ray parameters ``t`` (both directions) where the line ``origin + t direction``
    crosses the mesh's triangles (Moller-Trumbore, edges included)."""
    a = verts[tris[:, 0]]
    e1 = verts[tris[:, 1]] - a
    e2 = verts[tris[:, 2]] - a
    h = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * (q @ direction)
    t = inv * np.einsum("ij,ij->i", e2, q)
    eps = 1e-9
    hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1.0 + eps)
    return t[hit]


def cluster_decimate(verts: NDArray[np.float64], tris: NDArray[np.int32],
                     keys: NDArray[np.int64], budget: int
                     ) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.int64]]:
    """Vertex-clustering decimation to at most ``budget`` triangles.

    Vertices are merged per cell of a uniform grid (and per ``keys`` value, e.g. the joint
    a vertex is attached to, so merged vertices move together); the cell is the smallest
    power-of-1.25 multiple of 1 mm that meets the budget. Triangles that collapse or repeat
    are dropped.

    Returns:
        ``(verts (V', 3) one input vertex per cell (the one nearest the cell's mean),
        tris (T', 3), source (V,) new index of each input
        vertex, -1 if unused)``. With ``budget >= T`` the mesh is returned unchanged.
    """
    used = np.unique(tris)
    if tris.shape[0] <= budget:
        src = np.full(verts.shape[0], -1, dtype=np.int64)
        src[used] = np.arange(used.size)
        return verts[used].copy(), src[tris].astype(np.int32), src
    cell = 1e-3
    lo = verts[used].min(axis=0)
    while True:
        q = np.floor((verts - lo) / cell).astype(np.int64)
        ident = np.concatenate([q, keys[:, None]], axis=1)
        _, label = np.unique(ident[used], axis=0, return_inverse=True)
        src = np.full(verts.shape[0], -1, dtype=np.int64)
        src[used] = label.reshape(-1)
        t = src[tris]
        keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
        t = t[keep]
        t = np.unique(np.sort(t, axis=1), axis=0, return_index=True)[1]
        t = src[tris][keep][np.sort(t)]
        if t.shape[0] <= budget:
            break
        cell *= 1.25
    lab = label.reshape(-1)
    n = int(lab.max()) + 1
    sums = np.zeros((n, 3))
    np.add.at(sums, lab, verts[used])
    mean = sums / np.bincount(lab, minlength=n)[:, None]
    # each cluster is represented by its member nearest the mean (a vertex of the surface:
    # means of a curved surface's vertices lie inside it)
    d2 = np.sum((verts[used] - mean[lab]) ** 2, axis=1)
    order = np.lexsort((d2, lab))
    first = order[np.r_[True, lab[order][1:] != lab[order][:-1]]]
    rep = np.empty(n, dtype=np.int64)
    rep[lab[first]] = used[first]
    return verts[rep].copy(), t.astype(np.int32), src
