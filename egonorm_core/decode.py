"""The egocentric decoder (METHOD.md §3, paper Eq. 4): an effector's target on the avatar
from the performer's encoding (:func:`egonorm_core.egocentric.encode_into`).

Scalar-style like the encoder: no temporaries, no allocation, divisions guarded. The
component types, the stored coordinates and the frames are those of
:mod:`egonorm_core.egocentric`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._jit import njit
from .egocentric import COMP_CAP, COMP_FLOOR, COMP_TRI, capsule_reference, frame_quat
from .quat import qrot_s

_TINY = 1e-12


@njit
def decode_effector(e: int, G: NDArray[np.float64], P: NDArray[np.float64],
                    fcorr: NDArray[np.float64], verts: NDArray[np.float64],
                    tris: NDArray[np.int32], tri_frames: NDArray[np.float64],
                    cap_j0: NDArray[np.int32], cap_j1: NDArray[np.int32],
                    cap_r: NDArray[np.float64], cap_off: NDArray[np.float64], floor_h: float,
                    eff: NDArray[np.int32], ncomp: NDArray[np.int32], ctype: NDArray[np.int32],
                    cidx: NDArray[np.int32], plen: NDArray[np.int32], pseg: NDArray[np.int32],
                    seg_len: NDArray[np.float64],
                    ref: NDArray[np.float64], rloc: NDArray[np.float64],
                    vloc: NDArray[np.float64], vlen: NDArray[np.float64],
                    coef: NDArray[np.float64], tau: NDArray[np.float64],
                    lam: NDArray[np.float64], normalized: bool, tfloor: float,
                    radd: float, fadd: float, effseg: NDArray[np.float64],
                    hseg: NDArray[np.float64], src_len: float,
                    part: NDArray[np.float64]) -> tuple[float, float, float]:
    """Target position of effector ``e`` on the avatar (METHOD.md §3, Eq. 4).

    ``G``/``P``/``verts``/``tri_frames`` describe the avatar's current pose, ``seg_len`` its
    path segment lengths; ``fcorr`` carries the avatar's joint frames onto the performer's
    (the inverse rest-alignment rotation). With ``normalized`` False the stored vectors are
    used unnormalized (``v' = v``, method ``rd``). ``tfloor`` is the encoder's tau floor;
    ``radd`` the effector radius added back to the stored length (the avatar's, or for
    ``rd`` the performer's; 0 without the surface-gap setting): |v'| = radd + tau' * vlen;
    for the floor also ``fadd``, the standing gap of the calibration pose (the avatar's, for
    ``rd`` the performer's) that the encoder subtracted. ``effseg`` (4, 4) is the avatar's
    effector segments (direction in the joint frame, length), ``hseg`` the encoder's segment
    parameters: each component's decoded point is the avatar's effector point at the same
    s, and the joint's target is that point minus s * src_len * (tau' / tau) * d' (d' from
    the current pose, ``src_len`` the performer's segment length): the offset is scaled
    like the vector it is part of, so turning the hand about the wrist moves the decoded
    point and the offset alike and leaves the joint where it was.
    ``part`` (4, 4) holds per effector the mesh triangles' share of the sum, which depends
    on the pose only through ``verts``, ``tri_frames`` and ``seg_len`` (set once per frame:
    the IK moves limbs, not the head and torso): sum lam_k (x'_k + v'_k) and sum lam_k *
    offset_k over the triangles. A row whose last entry is NaN is computed and stored; a
    stored row is used as it is (a second decode of the effector in the same frame, the
    sweep, then only visits the capsules and the floor). Set ``part[:, 3]`` to NaN whenever
    the mesh changes.
    Returns p*_e = sum_k lam_k (x'_k + v'_k) [m].
    """
    je = eff[e]
    ex, ez = P[je, 0], P[je, 2]
    seg_l = effseg[e, 3]
    dx, dy, dz = qrot_s(G[je, 0], G[je, 1], G[je, 2], G[je, 3],
                        effseg[e, 0], effseg[e, 1], effseg[e, 2])
    ox, oy, oz = 0.0, 0.0, 0.0
    # the triangles' share: sum lam (x' + v') in t*, sum lam * offset length in tso
    known = part[e, 3] == part[e, 3]
    if known:
        tx, ty, tz, tso = part[e, 0], part[e, 1], part[e, 2], part[e, 3]
    else:
        tx, ty, tz, tso = 0.0, 0.0, 0.0, 0.0
    # written without array views or helper calls in the loop: this is the hottest loop
    for k in range(ncomp[e]):
        typ = ctype[e, k]
        if known and typ == COMP_TRI:
            continue
        idx = cidx[e, k]
        hx, hy, hz = vloc[e, k, 0], vloc[e, k, 1], vloc[e, k, 2]
        sl_k = hseg[e, k, 0] * seg_l
        if typ == COMP_TRI:
            a, b, c = tris[idx, 0], tris[idx, 1], tris[idx, 2]
            u, v, w = ref[e, k, 0], ref[e, k, 1], ref[e, k, 2]
            xx = u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0]
            xy = u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1]
            xz = u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2]
            wx = hx * tri_frames[idx, 0] + hy * tri_frames[idx, 3] + hz * tri_frames[idx, 6]
            wy = hx * tri_frames[idx, 1] + hy * tri_frames[idx, 4] + hz * tri_frames[idx, 7]
            wz = hx * tri_frames[idx, 2] + hy * tri_frames[idx, 5] + hz * tri_frames[idx, 8]
        elif typ == COMP_CAP:
            xx, xy, xz = capsule_reference(G, P, fcorr, cap_j0[idx], cap_j1[idx], cap_off,
                                            idx, cap_r[idx], ref[e, k, 0], rloc[e, k, 0],
                                            rloc[e, k, 1], rloc[e, k, 2])
            fw, fx, fy, fz = frame_quat(G, fcorr, cap_j0[idx])
            wx, wy, wz = qrot_s(fw, fx, fy, fz, hx, hy, hz)
        else:
            xx, xy, xz = ex, floor_h, ez      # plus the offset's horizontal part, below
            wx, wy, wz = hx, hy, hz
        if normalized:
            # Eq. 4 with the same floor as the encoder's Eq. 3
            tp = 0.0
            slen = 0.0
            for i in range(plen[e, k] - 1):
                sl = seg_len[pseg[e, k, i]]
                slen += sl
                tp += sl * coef[e, k, i]
            tp += sl_k * hseg[e, k, 1]
            slen += sl_k
            tp = max(tp, tfloor * slen, _TINY)
        else:
            tp = tau[e, k]
        lk = lam[e, k]
        add = radd + fadd if typ == COMP_FLOOR else radd
        ln = add + tp * vlen[e, k] if (hx != 0.0 or hy != 0.0 or hz != 0.0) else 0.0
        so = hseg[e, k, 0] * src_len * tp / tau[e, k]
        if typ == COMP_TRI:
            tx += lk * (xx + ln * wx)
            ty += lk * (xy + ln * wy)
            tz += lk * (xz + ln * wz)
            tso += lk * so
            continue
        if typ == COMP_FLOOR:
            xx += so * dx
            xz += so * dz
        ox += lk * (xx + ln * wx - so * dx)
        oy += lk * (xy + ln * wy - so * dy)
        oz += lk * (xz + ln * wz - so * dz)
    if not known:
        part[e, 0] = tx
        part[e, 1] = ty
        part[e, 2] = tz
        part[e, 3] = tso
    return ox + tx - tso * dx, oy + ty - tso * dy, oz + tz - tso * dz


