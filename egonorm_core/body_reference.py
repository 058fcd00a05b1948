"""Plain-numpy references of the body model's geometry, for tests and the evaluation:
enclosed volume, generalised winding number, point-triangle distance and the signed distance
of points to a posed body (mesh and capsules). Slow and simple on purpose; the kernels in
:mod:`egonorm_core.geometry` are checked against them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .body import BodyModel


def mesh_volume(verts: NDArray[np.float64], tris: NDArray[np.int32]) -> float:
    """Signed volume (m^3) enclosed by the mesh; positive for outward (CCW) winding."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def winding_number(verts: NDArray[np.float64], tris: NDArray[np.int32],
                   point: NDArray[np.float64]) -> float:
    """Generalised winding number of ``point`` (3,) w.r.t. the mesh (1 inside a closed
    outward mesh, 0 outside; overlapping closed parts add)."""
    a = verts[tris[:, 0]] - point
    b = verts[tris[:, 1]] - point
    c = verts[tris[:, 2]] - point
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
           + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
    return float(np.sum(2.0 * np.arctan2(num, den)) / (4.0 * np.pi))


def _segment_distance(p: NDArray[np.float64], a: NDArray[np.float64],
                      b: NDArray[np.float64]) -> float:
    ab = b - a
    den = float(ab @ ab)
    u = 0.0 if den < 1e-24 else min(max(float((p - a) @ ab) / den, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + u * ab)))


def point_triangle_distance(p: NDArray[np.float64], a: NDArray[np.float64],
                            b: NDArray[np.float64], c: NDArray[np.float64]) -> float:
    """Euclidean distance from p to the closest point of triangle abc (all (3,), metres)."""
    n = np.cross(b - a, c - a)
    nn = float(n @ n)
    if nn > 1e-30:
        q = p - float((p - a) @ n) / nn * n           # projection onto the plane
        if all(float(np.cross(y - x, q - x) @ n) >= 0.0 for x, y in ((a, b), (b, c), (c, a))):
            return float(np.linalg.norm(p - q))
    return min(_segment_distance(p, a, b), _segment_distance(p, b, c), _segment_distance(p, c, a))


def signed_distance_numpy(model: BodyModel, verts: NDArray[np.float64],
                          G: NDArray[np.float64], P: NDArray[np.float64],
                          point: NDArray[np.float64]) -> tuple[float, int]:
    """Reference signed distance (metres, negative inside) of ``point`` to the body.

    Mesh: distance to the closest triangle, negative when the winding number exceeds 0.5;
    capsules: distance to the axis segment minus the radius. Hands and feet are effectors and
    not part of the body here.

    Args:
        model: the body model; verts: (V, 3) posed vertices (:func:`body_world`).
        G: (J, 4) world rotations (unused by the distance; kept for a uniform signature);
        P: (J, 3) world positions, metres; point: (3,).

    Returns:
        ``(distance, region)``: the smallest signed distance and the region id it belongs to.
    """
    del G
    p = np.asarray(point, dtype=np.float64)
    best, region = math.inf, -1
    for t in range(model.num_triangles):
        i, j, k = model.tris[t]
        d = point_triangle_distance(p, verts[i], verts[j], verts[k])
        if d < best:
            best, region = d, int(model.tri_region[t])
    if abs(winding_number(verts, model.tris, p)) > 0.5:
        best = -best
    for c in range(model.cap_j0.shape[0]):
        d = (_segment_distance(p, P[model.cap_j0[c]], P[model.cap_j1[c]])
             - float(model.cap_radius[c]))
        if d < best:
            best, region = d, int(model.cap_region[c])
    return best, region
