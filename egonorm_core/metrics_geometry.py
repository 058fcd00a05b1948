"""Plain-numpy geometry of the evaluation metrics (:mod:`egonorm_core.metrics`): quaternion
rotation, point-segment distance, and a closed triangle mesh queried for unsigned and signed
distances (sign from the winding number) over many frames at once.

Independent of the retargeting kernels on purpose: an evaluation must not share the method's
geometry code, or a bug there would cancel out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def qrotate(q: F64, v: F64) -> F64:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4) (w, x, y, z), broadcasting."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return np.asarray(v + w * t + np.cross(u, t))


def point_segment_distance(p: F64, a: F64, b: F64) -> F64:
    """Distance (...,) from points p to segments ab, all (..., 3) broadcasting."""
    ab = b - a
    den = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a, ab) / np.where(den > 1e-24, den, 1.0)
    t = np.clip(np.where(den > 1e-24, t, 0.0), 0.0, 1.0)
    return np.asarray(np.linalg.norm(p - (a + t[..., None] * ab), axis=-1))


class _Mesh:
    """Per-frame triangle data of a posed mesh, for distance queries of one point per frame.

    Arrays are component-first (3, F, T) so that dot products are three multiply-adds.
    """

    def __init__(self, verts: F64, tris: NDArray[np.int_]) -> None:
        v = np.moveaxis(verts, -1, 0)                                   # (3, F, V)
        self.a, self.b, self.c = (v[:, :, tris[:, k]] for k in range(3))  # (3, F, T)
        self.edges = (self.b - self.a, self.c - self.b, self.a - self.c)
        self.starts = (self.a, self.b, self.c)
        n = _cross(self.edges[0], self.c - self.a)
        norm = np.sqrt(_dot(n, n))
        self.flat = norm <= 1e-15                                       # degenerate
        self.unit_n = n / np.where(self.flat, 1.0, norm)
        self.inward = tuple(_cross(n, e) for e in self.edges)           # in-plane, inwards
        self.inv_len2 = tuple(1.0 / np.maximum(_dot(e, e), 1e-24) for e in self.edges)
        self.lo = verts.min(axis=1)
        self.hi = verts.max(axis=1)
        self.count = int(tris.shape[0])

    def box_distance(self, p: F64) -> F64:
        """(F,) distance from p (F, 3) to the mesh's bounding box (0 inside)."""
        d = np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0)
        return np.asarray(np.linalg.norm(d, axis=1))

    def unsigned(self, p: F64, rows: NDArray[np.int_]) -> F64:
        """(R, T) distance from p[rows] to every triangle of frames ``rows``."""
        sel = _selector(rows, self.lo.shape[0])
        q = p[rows].T[:, :, None]                                       # (3, R, 1)
        inside = ~self.flat[sel]
        edge = np.full(inside.shape, np.inf)
        for x, e, w, il in zip(self.starts, self.edges, self.inward, self.inv_len2,
                               strict=True):
            qx = q - x[:, sel]
            inside &= _dot(qx, w[:, sel]) >= 0.0
            ee = e[:, sel]
            t = np.clip(_dot(qx, ee) * il[sel], 0.0, 1.0)
            r = qx - t * ee
            edge = np.minimum(edge, _dot(r, r))
        plane = np.abs(_dot(q - self.a[:, sel], self.unit_n[:, sel]))
        return np.asarray(np.where(inside, plane, np.sqrt(edge)))

    def inside(self, p: F64, rows: NDArray[np.int_]) -> NDArray[np.bool_]:
        """(R,) True where p[rows] is inside the closed mesh (winding number > 0.5)."""
        sel = _selector(rows, self.lo.shape[0])
        q = p[rows].T[:, :, None]
        a, b, c = self.a[:, sel] - q, self.b[:, sel] - q, self.c[:, sel] - q
        la, lb, lc = (np.sqrt(_dot(x, x)) for x in (a, b, c))
        num = _dot(a, _cross(b, c))
        den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
        w = np.sum(2.0 * np.arctan2(num, den), axis=1) / (4.0 * np.pi)
        return np.asarray(np.abs(w) > 0.5)

    def signed(self, p: F64, rows: NDArray[np.int_]) -> tuple[F64, NDArray[np.int_], F64]:
        """For p (F, 3) at frames ``rows``: signed distance (R,), closest triangle (R,) and
        the unsigned distance to every triangle (R, T). Without triangles: +inf, -1."""
        r = rows.shape[0]
        if self.count == 0:
            return np.full(r, np.inf), np.full(r, -1), np.zeros((r, 0))
        u = self.unsigned(p, rows)
        best = np.argmin(u, axis=1)
        d = u[np.arange(r), best]
        inside = np.zeros(r, dtype=bool)
        box = (p[rows] >= self.lo[rows]).all(axis=1) & (p[rows] <= self.hi[rows]).all(axis=1)
        if box.any():
            inside[box] = self.inside(p, rows[box])
        return np.where(inside, -d, d), best, u


def _selector(rows: NDArray[np.int_], count: int) -> NDArray[np.int_] | slice:
    """``rows`` (sorted, unique) as an index; a view, not a gather, when it is every frame."""
    return slice(None) if rows.shape[0] == count else rows


def _dot(a: F64, b: F64) -> F64:
    """Component-first dot product: (3, ...) x (3, ...) -> (...)."""
    return np.asarray(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def _cross(a: F64, b: F64) -> F64:
    """Component-first cross product (3, ...)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])
