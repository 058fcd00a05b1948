"""Plain-numpy reference of the egocentric encode/decode (tests compare the kernels to it).

Written independently of :mod:`egonorm_core.egocentric`: the closest point on a triangle
comes from the plane projection or else the nearest of the three edges, rotations use
matrices, and nothing here is jitted. Slow; for tests only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .quat import to_matrix

COMP_TRI, COMP_CAP, COMP_FLOOR = 0, 1, 2
#: as egonorm_core.egocentric.PAIR_KAPPA (a constant of the method, not shared code)
PAIR_KAPPA = 0.1


def _seg_closest(p: NDArray, a: NDArray, b: NDArray) -> tuple[float, NDArray]:
    d = b - a
    dd = float(d @ d)
    t = 0.0 if dd <= 1e-12 else float(np.clip((p - a) @ d / dd, 0.0, 1.0))
    return t, a + t * d


def pair_param_ref(w: NDArray, u: NDArray, a: NDArray, b: NDArray, kappa: float) -> float:
    """s of the minimiser (s, t) in the unit square of
    |w + s u - a - t (b - a)|^2 + kappa^2 (|u|^2 (s - 1/2)^2 + |b - a|^2 (t - 1/2)^2):
    the interior stationary point if it is inside, else the best boundary point (on each
    edge the clamped 1-D minimum of the quadratic)."""
    e = b - a
    r = w - a
    ms, mt = kappa ** 2 * float(u @ u), kappa ** 2 * float(e @ e)

    def cost(st: NDArray) -> float:
        d = r + st[0] * u - st[1] * e
        return float(d @ d + ms * (st[0] - 0.5) ** 2 + mt * (st[1] - 0.5) ** 2)

    hess = np.array([[u @ u + ms, -(u @ e)], [-(u @ e), e @ e + mt]])
    grad0 = np.array([u @ r - 0.5 * ms, -(e @ r) - 0.5 * mt])  # gradient / 2 at (0, 0)
    if np.linalg.det(hess) > 1e-12:
        st = np.linalg.solve(hess, -grad0)
        if np.all((st >= 0.0) & (st <= 1.0)):
            return float(st[0])
    cands = []
    for fixed in (0, 1):
        for val in (0.0, 1.0):
            other = 1 - fixed
            st = np.zeros(2)
            st[fixed] = val
            h = hess[other, other]
            g = grad0[other] + hess[other, fixed] * val
            st[other] = np.clip(-g / h, 0.0, 1.0) if h > 1e-12 else 0.5
            cands.append(st)
    return float(min(cands, key=cost)[0])


def closest_on_triangle_ref(p: NDArray, a: NDArray, b: NDArray, c: NDArray) -> NDArray:
    """Barycentric (3,) of the closest point of triangle abc to p."""
    n = np.cross(b - a, c - a)
    nn = float(n @ n)
    if nn > 1e-24:
        q = p - ((p - a) @ n) / nn * n
        # barycentric of the projection
        m = np.array([b - a, c - a]).T
        v, w = np.linalg.lstsq(m, q - a, rcond=None)[0]
        if v >= 0 and w >= 0 and v + w <= 1:
            return np.array([1 - v - w, v, w])
    best = None
    for (i, j), (x, y) in zip(((0, 1), (1, 2), (0, 2)), ((a, b), (b, c), (a, c)), strict=True):
        t, q = _seg_closest(p, x, y)
        d = float((p - q) @ (p - q))
        if best is None or d < best[0]:
            bary = np.zeros(3)
            bary[i] = 1 - t
            bary[j] = t
            best = (d, bary)
    assert best is not None
    return best[1]


@dataclass
class RefEncoding:
    """Reference encoding of one effector: per component arrays."""

    ref: NDArray
    rloc: NDArray
    vloc: NDArray
    vlen: NDArray
    coef: NDArray
    tau: NDArray
    lam: NDArray
    hs: NDArray | None = None     # (K,) segment parameter of the effector point
    hc: NDArray | None = None     # (K,) |v_hat . d|, the segment's own Eq. 2 term


def _tri_frame(verts: NDArray, tri: NDArray) -> NDArray:
    a, b, c = verts[tri]
    e1 = (b - a) / np.linalg.norm(b - a)
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    return np.array([e1, np.cross(n, e1), n])  # rows


def cap_ends_ref(G: NDArray, P: NDArray, caps: NDArray, cap_off: NDArray | None,
                 idx: int) -> tuple[NDArray, NDArray]:
    """Axis end points of capsule ``idx``: joints caps[idx], or with a positive length in
    ``cap_off`` (K, 4) the start joint and the point that far along the offset direction
    (in the start joint's frame)."""
    j0, j1 = caps[idx]
    if cap_off is not None and cap_off[idx, 3] > 0:
        return P[j0], P[j0] + cap_off[idx, 3] * (to_matrix(G[j0]) @ cap_off[idx, :3])
    return P[j0], P[j1]


def ref_point(kind: int, idx: int, G: NDArray, P: NDArray, fcorr: NDArray, verts: NDArray,
              tris: NDArray, caps: NDArray, cap_r: NDArray, floor_h: float, ref: NDArray,
              rloc: NDArray, p_e: NDArray, cap_off: NDArray | None = None) -> NDArray:
    """World reference point of a component from its stored coordinates."""
    if kind == COMP_TRI:
        return ref @ verts[tris[idx]]
    if kind == COMP_CAP:
        j0 = caps[idx][0]
        a, b = cap_ends_ref(G, P, caps, cap_off, idx)
        axis = b - a
        q = a + ref[0] * axis
        frame = to_matrix(_qmul(G[j0], fcorr[j0]))
        r = frame @ rloc
        if 0.0 < ref[0] < 1.0:  # cylinder part: radial; end caps: as stored
            u = axis / np.linalg.norm(axis)
            r = r - (r @ u) * u
        return q + cap_r[idx] * r / np.linalg.norm(r)
    return np.array([p_e[0], floor_h, p_e[2]])


def _qmul(a: NDArray, b: NDArray) -> NDArray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def encode_ref(e: int, G: NDArray, P: NDArray, verts: NDArray, tris: NDArray, caps: NDArray,
               cap_r: NDArray, floor_h: float, eff: int, eff_r: float, comps: NDArray,
               paths: list[list[int]], power: float, eps: float, ofloor: float,
               tfloor: float, surface_gap: bool = True, floor_rest: float = 0.0,
               segment: NDArray | None = None, cap_off: NDArray | None = None,
               signed_caps: bool = True) -> RefEncoding:
    """Encode effector joint ``eff`` against components ``comps`` (K, 2: type, index);
    ``floor_rest`` is the standing gap [m] subtracted from the floor's gap; ``segment`` (4,)
    the effector's segment (unit direction in the joint frame, length; None: a point)."""
    k_n = len(comps)
    lmax = max(len(p) for p in paths)
    out = RefEncoding(np.zeros((k_n, 3)), np.zeros((k_n, 3)), np.zeros((k_n, 3)),
                      np.zeros(k_n), np.zeros((k_n, lmax)), np.zeros(k_n), np.zeros(k_n))
    ident = np.tile([1.0, 0, 0, 0], (P.shape[0], 1))
    out.hs, out.hc = np.zeros(k_n), np.zeros(k_n)
    wrist = P[eff]
    length = 0.0 if segment is None else float(segment[3])
    d = to_matrix(G[eff]) @ (np.zeros(3) if segment is None else segment[:3])

    def along(q: NDArray) -> float:
        return float(np.clip((q - wrist) @ d / length, 0.0, 1.0)) if length > 0 else 0.0

    for k, (kind, idx) in enumerate(comps):
        cosn = 1.0
        radial, cap_sd = np.zeros(3), 0.0
        # the effector point: one projection of the joint's closest point onto the segment
        if kind == COMP_TRI:
            bary = closest_on_triangle_ref(wrist, *verts[tris[idx]])
            s_k = along(bary @ verts[tris[idx]])
        elif kind == COMP_CAP:
            a_, b_ = cap_ends_ref(G, P, caps, cap_off, idx)
            s_k = pair_param_ref(wrist, length * d, a_, b_, PAIR_KAPPA) if length > 0 else 0.0
        else:
            s_k = 1.0 if length > 0 and d[1] < 0 else 0.0
        out.hs[k] = s_k
        p = wrist + s_k * length * d
        if kind == COMP_TRI:
            out.ref[k] = closest_on_triangle_ref(p, *verts[tris[idx]])
        elif kind == COMP_CAP:
            j0 = caps[idx][0]
            a, b = cap_ends_ref(G, P, caps, cap_off, idx)
            t, q = _seg_closest(p, a, b)
            r = p - q
            frame = to_matrix(G[j0])
            if np.linalg.norm(r) < 1e-9:  # on the axis: the frame's first axis, made radial
                u = (b - a) / np.linalg.norm(b - a)
                r = frame[:, 0] - (frame[:, 0] @ u) * u
            cap_sd = float(np.linalg.norm(p - q)) - float(cap_r[idx])
            r = r / np.linalg.norm(r)
            radial = r
            loc = frame.T @ r
            out.ref[k] = [t, 0, 0]
            out.rloc[k] = loc / np.linalg.norm(loc)
        x = ref_point(kind, idx, G, P, ident, verts, tris, caps, cap_r, floor_h, out.ref[k],
                      out.rloc[k], p, cap_off)
        v = p - x
        vn = float(np.linalg.norm(v))
        signed = kind == COMP_CAP and signed_caps
        # the signed capsule vector: along the outward radial, negative inside
        u = radial if signed else (v / vn if vn > 1e-9 else np.zeros(3))
        sv = cap_sd if signed else vn
        segs = np.diff(P[paths[k]], axis=0)
        lens = np.linalg.norm(segs, axis=1)
        ok = lens > 1e-12
        c = np.zeros(len(segs))
        c[ok] = np.abs(segs[ok] @ u) / lens[ok]
        out.coef[k, : len(c)] = c
        out.hc[k] = abs(float(u @ d))
        hl = s_k * length
        tau = max(float(lens @ c) + hl * out.hc[k], tfloor * (float(lens.sum()) + hl), 1e-12)
        out.tau[k] = tau
        h = u
        off = (eff_r + (floor_rest if kind == COMP_FLOOR else 0.0)) if surface_gap else 0.0
        out.vlen[k] = (sv - off) / tau if (vn > 1e-9 or signed) else 0.0
        if kind == COMP_TRI:
            fr = _tri_frame(verts, tris[idx])
            out.vloc[k] = fr @ h
            if vn > 1e-9:
                cosn = float(v @ fr[2]) / vn
        elif kind == COMP_CAP:
            out.vloc[k] = to_matrix(G[caps[idx][0]]).T @ h
        else:
            out.vloc[k] = h
            if vn > 1e-9:
                cosn = v[1] / vn
        prox = 1.0 / max(sv - eff_r, eps) ** power
        out.lam[k] = prox * (ofloor + (1 - ofloor) * max(cosn, 0.0))
    out.lam /= out.lam.sum()
    return out


def decode_ref(enc: RefEncoding, G: NDArray, P: NDArray, fcorr: NDArray, verts: NDArray,
               tris: NDArray, caps: NDArray, cap_r: NDArray, floor_h: float, eff: int,
               comps: NDArray, paths: list[list[int]], normalized: bool = True,
               tfloor: float = 0.05, radd: float = 0.0, fadd: float = 0.0,
               segment: NDArray | None = None, src_length: float = 0.0,
               cap_off: NDArray | None = None) -> NDArray:
    """Target position (3,) of the effector on the posed avatar (Eq. 4, weighted);
    ``radd`` is the effector radius added back with the surface-gap setting, ``fadd`` the
    avatar's standing gap added back for the floor; ``segment`` the avatar's effector
    segment (as in :func:`encode_ref`): each component's point is the avatar's segment
    point at the encoded parameter, and the joint's target is it minus the offset
    ``s * src_length * tau' / tau`` along the avatar's segment direction."""
    out = np.zeros(3)
    length = 0.0 if segment is None else float(segment[3])
    d = to_matrix(G[eff]) @ (np.zeros(3) if segment is None else segment[:3])
    for k, (kind, idx) in enumerate(comps):
        s_k = 0.0 if enc.hs is None else enc.hs[k]
        if normalized:
            lens = np.linalg.norm(np.diff(P[paths[k]], axis=0), axis=1)
            hl = s_k * length
            hc = 0.0 if enc.hc is None else enc.hc[k]
            tau = max(float(lens @ enc.coef[k, : len(lens)]) + hl * hc,
                      tfloor * (float(lens.sum()) + hl), 1e-12)
        else:
            tau = enc.tau[k]
        if kind == COMP_TRI:
            w = _tri_frame(verts, tris[idx]).T @ enc.vloc[k]
        elif kind == COMP_CAP:
            w = to_matrix(_qmul(G[caps[idx][0]], fcorr[caps[idx][0]])) @ enc.vloc[k]
        else:
            w = enc.vloc[k]
        off = s_k * src_length * (tau / enc.tau[k]) * d
        x = ref_point(kind, idx, G, P, fcorr, verts, tris, caps, cap_r, floor_h, enc.ref[k],
                      enc.rloc[k], P[eff] + off, cap_off)
        add = radd + (fadd if kind == COMP_FLOOR else 0.0)
        length_k = add + tau * enc.vlen[k] if np.any(enc.vloc[k] != 0) else 0.0
        out += enc.lam[k] * (x + length_k * w - off)
    return out
