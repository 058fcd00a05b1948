"""Egocentric encoding and decoding kernels (METHOD.md §2-§3, paper Eqs. 1-4).

Effectors ``e`` are indexed 0 leftHand, 1 rightHand, 2 leftFoot, 3 rightFoot. Each has a
component list (set up by :mod:`egonorm_core.pair`): type ``COMP_TRI`` (a head/torso
triangle), ``COMP_CAP`` (a limb capsule off the effector's own chain) or ``COMP_FLOOR``.

Per component ``k`` the encoder stores, in caller buffers of shape (4, K, ...):

- ``ref``: the reference point: barycentric (u, v, w) on a triangle; (t, 0, 0) on a capsule
  with the radial direction in ``rloc`` (in the capsule joint's frame); unused for the floor;
- ``vloc``: the unit direction of v in the component's frame (triangle: edge, normal x
  edge, normal; capsule: the joint's frame; floor: world), zero for a contact (|v| ~ 0),
  and ``vlen`` its normalized length |v| / tau (Eq. 3), or (|v| - r_e) / tau with the
  surface-gap setting;
- ``coef``: per path segment the coefficients c_i = |v_hat . s_hat_i| (Eq. 2), ``tau`` (Eq. 3);
- ``lam``: the normalized importance (proximity x orientation; sums to 1 per effector).

Scalar-style throughout: no temporaries, no allocation. Divisions are guarded.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._jit import njit, njit_inline
from .geometry import capsule_ends, closest_on_triangle, segment_pair_param, segment_point
from .quat import qmul_s, qrot_s

COMP_TRI = 0
COMP_CAP = 1
COMP_FLOOR = 2

#: indices into the parameter vector (see MethodSettings.as_array)
P_POWER = 0
P_EPS = 1
P_OFLOOR = 2
P_TAUFLOOR = 3
P_FLAG = 4
P_SURFACE = 10
P_FAR_START = 12
P_FAR_END = 13
P_PUSH_SOFT = 14
P_SEGMENT_RELAX = 15
P_TARGET_RELAX = 16
P_SIGNED_CAPS = 17
P_PER_PART = 18
#: appended by the pair tables: avatar / performer height, 1 / performer height [1/m]
P_HRATIO = 19
P_INV_HEIGHT = 20
#: 4 values each: per effector, the gap of its surface to the floor in the calibration
#: pose (0 for hands) of the performer and of the avatar [m]
P_FLOOR_GAP_S = 21
P_FLOOR_GAP_T = 25

_TINY = 1e-12
CONTACT_EPS = 1e-9
#: pull of a hand/foot segment's point related to a capsule towards the middles of both
#: segments (:func:`~egonorm_core.geometry.segment_pair_param`): it makes the pair unique
#: where the two are parallel (a hand along a forearm, palms together) [-]
PAIR_KAPPA = 0.1


@njit
def segments_into(P: NDArray[np.float64], seg: NDArray[np.int32],
                  out_vec: NDArray[np.float64], out_len: NDArray[np.float64],
                  out_inv: NDArray[np.float64]) -> None:
    """Vectors (S, 3), lengths (S,) [m] and inverse lengths (0 for a zero-length
    segment) of the path segments seg[s] = (from, to) joints."""
    for s in range(seg.shape[0]):
        a, b = seg[s, 0], seg[s, 1]
        x = P[b, 0] - P[a, 0]
        y = P[b, 1] - P[a, 1]
        z = P[b, 2] - P[a, 2]
        out_vec[s, 0] = x
        out_vec[s, 1] = y
        out_vec[s, 2] = z
        ln = math.sqrt(x * x + y * y + z * z)
        out_len[s] = ln
        out_inv[s] = 1.0 / ln if ln > _TINY else 0.0


@njit_inline
def _frame_quat(G: NDArray[np.float64], fcorr: NDArray[np.float64], j: int
                ) -> tuple[float, float, float, float]:
    return qmul_s(G[j, 0], G[j, 1], G[j, 2], G[j, 3],
                  fcorr[j, 0], fcorr[j, 1], fcorr[j, 2], fcorr[j, 3])


@njit_inline
def _capsule_reference(G: NDArray[np.float64], P: NDArray[np.float64],
                       fcorr: NDArray[np.float64], j0: int, j1: int,
                       off: NDArray[np.float64], i: int, radius: float, t: float,
                       lx: float, ly: float, lz: float) -> tuple[float, float, float]:
    """Surface point of capsule ``i`` (axis from j0, see
    :func:`~egonorm_core.geometry.capsule_ends`) at axial parameter t in the stored radial
    direction (lx, ly, lz) of the j0 frame (radial on the cylinder part, as stored on the
    caps)."""
    ax, ay, az, bx, by, bz = capsule_ends(G, P, j0, j1, off, i)
    dx, dy, dz = bx - ax, by - ay, bz - az
    qx, qy, qz = ax + t * dx, ay + t * dy, az + t * dz
    fw, fx, fy, fz = _frame_quat(G, fcorr, j0)
    rx, ry, rz = qrot_s(fw, fx, fy, fz, lx, ly, lz)
    dd = dx * dx + dy * dy + dz * dz
    if dd > _TINY and 0.0 < t < 1.0:
        # on the cylinder the direction is radial: remove what the frames disagree on
        k = (rx * dx + ry * dy + rz * dz) / dd
        rx -= k * dx
        ry -= k * dy
        rz -= k * dz
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    if rn < _TINY:
        return qx, qy, qz
    r = radius / rn
    return qx + r * rx, qy + r * ry, qz + r * rz


@njit
def reference_point(G: NDArray[np.float64], P: NDArray[np.float64], fcorr: NDArray[np.float64],
                    verts: NDArray[np.float64], tris: NDArray[np.int32],
                    cap_j0: NDArray[np.int32], cap_j1: NDArray[np.int32],
                    cap_r: NDArray[np.float64], cap_off: NDArray[np.float64], floor_h: float,
                    typ: int, idx: int, ref: NDArray[np.float64], rloc: NDArray[np.float64],
                    ex: float, ey: float, ez: float) -> tuple[float, float, float]:
    """World position of a stored reference point on a (posed) component.

    ``ref``/``rloc`` are the component's stored coordinates (3,); ``e`` is the effector's
    current position (used by the floor only: its reference is below the effector).
    """
    if typ == COMP_TRI:
        a, b, c = tris[idx, 0], tris[idx, 1], tris[idx, 2]
        u, v, w = ref[0], ref[1], ref[2]
        return (u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0],
                u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1],
                u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2])
    if typ == COMP_CAP:
        return _capsule_reference(G, P, fcorr, cap_j0[idx], cap_j1[idx], cap_off, idx,
                                  cap_r[idx], ref[0], rloc[0], rloc[1], rloc[2])
    return ex, floor_h, ez


@njit_inline
def _seg_param(qx: float, qy: float, qz: float, dx: float, dy: float, dz: float,
               length: float) -> float:
    """Parameter in [0, 1] of the projection of q (relative to the segment's start) on the
    segment of unit direction d and ``length``."""
    return min(max((qx * dx + qy * dy + qz * dz) / length, 0.0), 1.0)


@njit
def encode_into(G: NDArray[np.float64], P: NDArray[np.float64], fcorr: NDArray[np.float64],
                verts: NDArray[np.float64], tris: NDArray[np.int32],
                tri_frames: NDArray[np.float64],
                cap_j0: NDArray[np.int32], cap_j1: NDArray[np.int32],
                cap_r: NDArray[np.float64], cap_off: NDArray[np.float64], floor_h: float,
                eff: NDArray[np.int32], eff_r: NDArray[np.float64],
                ncomp: NDArray[np.int32], ctype: NDArray[np.int32], cidx: NDArray[np.int32],
                plen: NDArray[np.int32], pseg: NDArray[np.int32],
                seg_vec: NDArray[np.float64], seg_len: NDArray[np.float64],
                seg_inv: NDArray[np.float64], params: NDArray[np.float64],
                ref: NDArray[np.float64], rloc: NDArray[np.float64],
                vloc: NDArray[np.float64], vlen: NDArray[np.float64],
                coef: NDArray[np.float64], tau: NDArray[np.float64],
                lam: NDArray[np.float64], egap: NDArray[np.float64],
                sgap: NDArray[np.float64], effseg: NDArray[np.float64],
                hseg: NDArray[np.float64]) -> None:
    """Encode the performer's four effectors against their components (METHOD.md §2).

    Args:
        G, P: performer world rotations (J, 4) / positions (J, 3) [m].
        fcorr: (J, 4) frame correction per joint (identity for the performer).
        verts: (V, 3) posed body-mesh vertices [m]; tris (T, 3); tri_frames (T, 9) from
            :func:`triangle_frames_into`.
        cap_j0, cap_j1, cap_r, cap_off: capsules (axis joints, radius [m], end offsets
            (K, 4): see :func:`~egonorm_core.geometry.capsule_ends`); floor_h: floor Y [m].
        eff: (4,) effector joints; eff_r: (4,) effector radii [m].
        ncomp, ctype, cidx: (4,), (4, K), (4, K) component tables.
        plen, pseg: (4, K) path joint counts and (4, K, L-1) segment ids of each kinematic
            path (from the component's attachment joint j0 to the effector).
        seg_vec, seg_len, seg_inv: (S, 3), (S,), (S,) segment vectors, lengths and inverse
            lengths (:func:`segments_into`).
        params: settings vector (P_* indices).
        ref, rloc, vloc: (4, K, 3) outputs (vloc: unit direction of v in the component
            frame); vlen (4, K) normalized length; coef (4, K, L-1); tau, lam (4, K);
            egap (4,) the effector surface's smallest gap to any component [m];
            sgap (4, K) the signed gap of the effector joint's sphere to each component
            [m] (with the segment_relax setting, for a capsule: of the sphere at the
            segment point related to it, at ``hseg``'s s; negative inside a capsule or
            below the floor; unsigned for a triangle), the relaxation's reference.
        effseg: (4, 4) each effector's segment (hand bone, heel-to-toe): unit direction in
            the effector joint's frame and length [m] (length 0: a point effector).
        hseg: (4, K, 2) output: per component the segment parameter s in [0, 1] of the
            effector point that relates to it (the segment point closest to the component,
            found by one alternating projection from the joint; for a capsule the point of
            the two axes' closest pair, :func:`~egonorm_core.geometry.segment_pair_param`
            with :data:`PAIR_KAPPA`) and c_h = |v_hat . d|, the
            segment's own term of Eq. 2 (its length s * L joins the kinematic path).
    """
    surf = 1.0 if params[P_SURFACE] > 0.5 else 0.0
    seg_relax = params[P_SEGMENT_RELAX] > 0.5
    signed_caps = params[P_SIGNED_CAPS] > 0.5
    power = params[P_POWER]
    eps = params[P_EPS]
    ofloor = params[P_OFLOOR]
    tfloor = params[P_TAUFLOOR]
    for e in range(4):
        je = eff[e]
        wx0, wy0, wz0 = P[je, 0], P[je, 1], P[je, 2]
        seg_l = effseg[e, 3]
        dx, dy, dz = qrot_s(G[je, 0], G[je, 1], G[je, 2], G[je, 3],
                            effseg[e, 0], effseg[e, 1], effseg[e, 2])
        wsum = 0.0
        gmin = 1e300
        for k in range(ncomp[e]):
            typ = ctype[e, k]
            idx = cidx[e, k]
            cosn = 1.0
            # the effector point: the joint, then along the segment towards the component
            s_k = 0.0
            # a capsule's outward radial unit at the effector point and its signed gap
            cux = cuy = cuz = 0.0
            csd = 0.0
            if typ == COMP_TRI:
                a, b, c = tris[idx, 0], tris[idx, 1], tris[idx, 2]
                u, v, w = closest_on_triangle(wx0, wy0, wz0,
                                              verts[a, 0], verts[a, 1], verts[a, 2],
                                              verts[b, 0], verts[b, 1], verts[b, 2],
                                              verts[c, 0], verts[c, 1], verts[c, 2])
                if seg_l > 0.0:
                    qx = u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0]
                    qy = u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1]
                    qz = u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2]
                    s_k = _seg_param(qx - wx0, qy - wy0, qz - wz0, dx, dy, dz, seg_l)
                px, py, pz = wx0 + s_k * seg_l * dx, wy0 + s_k * seg_l * dy, wz0 + s_k * seg_l * dz
                if s_k > 0.0:
                    u, v, w = closest_on_triangle(px, py, pz,
                                                  verts[a, 0], verts[a, 1], verts[a, 2],
                                                  verts[b, 0], verts[b, 1], verts[b, 2],
                                                  verts[c, 0], verts[c, 1], verts[c, 2])
                ref[e, k, 0] = u
                ref[e, k, 1] = v
                ref[e, k, 2] = w
                xx = u * verts[a, 0] + v * verts[b, 0] + w * verts[c, 0]
                xy = u * verts[a, 1] + v * verts[b, 1] + w * verts[c, 1]
                xz = u * verts[a, 2] + v * verts[b, 2] + w * verts[c, 2]
            elif typ == COMP_CAP:
                j0 = cap_j0[idx]
                cax, cay, caz, cbx, cby, cbz = capsule_ends(G, P, j0, cap_j1[idx], cap_off, idx)
                t, qx, qy, qz = segment_point(cax, cay, caz, cbx, cby, cbz, wx0, wy0, wz0)
                # the relaxation's reference: the gap of the joint's sphere, or with the
                # segment_relax setting of the sphere at the effector point related to
                # this capsule (below)
                sgap[e, k] = math.sqrt((wx0 - qx) ** 2 + (wy0 - qy) ** 2 + (wz0 - qz) ** 2) \
                    - cap_r[idx] - eff_r[e]
                if seg_l > 0.0:
                    # the segment's point of the (regularised) closest pair with the axis
                    s_k = segment_pair_param(wx0, wy0, wz0, seg_l * dx, seg_l * dy,
                                             seg_l * dz, cax, cay, caz, cbx, cby, cbz,
                                             PAIR_KAPPA)
                px, py, pz = wx0 + s_k * seg_l * dx, wy0 + s_k * seg_l * dy, wz0 + s_k * seg_l * dz
                if s_k > 0.0:
                    t, qx, qy, qz = segment_point(cax, cay, caz, cbx, cby, cbz, px, py, pz)
                if seg_relax:
                    sgap[e, k] = math.sqrt((px - qx) ** 2 + (py - qy) ** 2
                                           + (pz - qz) ** 2) - cap_r[idx] - eff_r[e]
                fw, fx, fy, fz = _frame_quat(G, fcorr, j0)
                rx, ry, rz = px - qx, py - qy, pz - qz
                rn = math.sqrt(rx * rx + ry * ry + rz * rz)
                if rn < 1e-9:
                    # on the axis: any radial direction; take the frame's first axis
                    rx, ry, rz = qrot_s(fw, fx, fy, fz, 1.0, 0.0, 0.0)
                    ax, ay, az = cbx - cax, cby - cay, cbz - caz
                    dd = ax * ax + ay * ay + az * az
                    if dd > _TINY:
                        kk = (rx * ax + ry * ay + rz * az) / dd
                        rx, ry, rz = rx - kk * ax, ry - kk * ay, rz - kk * az
                    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
                    if rn < _TINY:
                        rx, ry, rz = qrot_s(fw, fx, fy, fz, 0.0, 0.0, 1.0)
                        rn = 1.0
                lx, ly, lz = qrot_s(fw, -fx, -fy, -fz, rx / rn, ry / rn, rz / rn)
                ref[e, k, 0] = t
                ref[e, k, 1] = 0.0
                ref[e, k, 2] = 0.0
                rloc[e, k, 0] = lx
                rloc[e, k, 1] = ly
                rloc[e, k, 2] = lz
                r = cap_r[idx] / rn
                xx, xy, xz = qx + r * rx, qy + r * ry, qz + r * rz
                cux, cuy, cuz = rx / rn, ry / rn, rz / rn
                csd = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2) - cap_r[idx]
            else:
                sgap[e, k] = wy0 - floor_h - eff_r[e]
                # the lowest point of the segment (the sole)
                s_k = 1.0 if seg_l > 0.0 and dy < 0.0 else 0.0
                px, py, pz = wx0 + s_k * seg_l * dx, wy0 + s_k * seg_l * dy, wz0 + s_k * seg_l * dz
                xx, xy, xz = px, floor_h, pz
            vx, vy, vz = px - xx, py - xy, pz - xz
            vn = math.sqrt(vx * vx + vy * vy + vz * vz)
            # sv: the signed length of v; (ux, uy, uz) = v / sv, the direction the
            # coefficients see (|v_hat . s_i|; zero at a contact)
            sv = vn
            inv_vn = 1.0 / vn if vn > CONTACT_EPS else 0.0
            ux, uy, uz = vx * inv_vn, vy * inv_vn, vz * inv_vn
            if typ == COMP_CAP and signed_caps:
                # v along the capsule's outward radial, negative inside: the stored vector
                # then passes continuously through the surface (|v| along +-v_hat would
                # flip its direction there, and the decoded point would jump by twice the
                # difference of the effector radii)
                sv = csd
                ux, uy, uz = cux, cuy, cuz
            gmin = min(gmin, sv - eff_r[e])
            hseg[e, k, 0] = s_k
            if typ == COMP_TRI:
                sgap[e, k] = vn - eff_r[e]    # the mesh as a whole is the reference there
                if vn > CONTACT_EPS:
                    cosn = (vx * tri_frames[idx, 6] + vy * tri_frames[idx, 7]
                            + vz * tri_frames[idx, 8]) / vn
            elif typ == COMP_FLOOR and vn > CONTACT_EPS:
                cosn = vy / vn
            # importance = proximity x orientation
            d = max(sv - eff_r[e], eps)
            if power == 2.0:
                prox = 1.0 / (d * d)
            elif power == 1.0:
                prox = 1.0 / d
            else:
                prox = 1.0 / d ** power
            lk = prox * (ofloor + (1.0 - ofloor) * max(cosn, 0.0))
            lam[e, k] = lk
            wsum += lk
            # the direction u and the signed length wait in vloc / vlen for the second
            # loop (short loop bodies: the closest points of one component overlap the path
            # sums of another)
            vloc[e, k, 0] = ux
            vloc[e, k, 1] = uy
            vloc[e, k, 2] = uz
            vlen[e, k] = sv
        egap[e] = gmin
        inv_w = 1.0 / wsum if wsum > 0.0 else 1.0
        for k in range(ncomp[e]):
            lam[e, k] *= inv_w
            typ = ctype[e, k]
            idx = cidx[e, k]
            ux, uy, uz = vloc[e, k, 0], vloc[e, k, 1], vloc[e, k, 2]
            sv = vlen[e, k]
            # Eq. 2-3 over the kinematic path
            tau_k = 0.0
            slen = 0.0
            for i in range(plen[e, k] - 1):
                sg = pseg[e, k, i]
                slen += seg_len[sg]
                # c_i = |v . s_i| / (|v| |s_i|); |s_i| c_i = |v . s_i| / |v|
                dot = abs(ux * seg_vec[sg, 0] + uy * seg_vec[sg, 1] + uz * seg_vec[sg, 2])
                coef[e, k, i] = dot * seg_inv[sg]
                tau_k += dot
            # the effector's own segment, from the joint to the effector point
            hl = hseg[e, k, 0] * seg_l
            hdot = abs(ux * dx + uy * dy + uz * dz)
            hseg[e, k, 1] = hdot
            tau_k += hl * hdot
            slen += hl
            tau_k = max(tau_k, tfloor * slen, _TINY)
            tau[e, k] = tau_k
            # stored: the unit direction and the normalized length (Eq. 3); with the
            # surface-gap setting the length is the gap between the effector's surface and
            # the component, |v| - r_e, so the avatar's own effector radius is added back
            if ux != 0.0 or uy != 0.0 or uz != 0.0:
                hx, hy, hz = ux, uy, uz
                # the floor's gap counts from the standing gap of the calibration pose, so
                # the performer's stance maps onto the avatar's own stance
                rest = params[P_FLOOR_GAP_S + e] if typ == COMP_FLOOR else 0.0
                vlen[e, k] = (sv - surf * eff_r[e] - surf * rest) / tau_k
            else:
                hx, hy, hz = 0.0, 0.0, 0.0
                vlen[e, k] = 0.0
            # direction in the component frame
            if typ == COMP_TRI:
                vloc[e, k, 0] = (hx * tri_frames[idx, 0] + hy * tri_frames[idx, 1]
                                 + hz * tri_frames[idx, 2])
                vloc[e, k, 1] = (hx * tri_frames[idx, 3] + hy * tri_frames[idx, 4]
                                 + hz * tri_frames[idx, 5])
                vloc[e, k, 2] = (hx * tri_frames[idx, 6] + hy * tri_frames[idx, 7]
                                 + hz * tri_frames[idx, 8])
            elif typ == COMP_CAP:
                fw, fx, fy, fz = _frame_quat(G, fcorr, cap_j0[idx])
                lx, ly, lz = qrot_s(fw, -fx, -fy, -fz, hx, hy, hz)
                vloc[e, k, 0] = lx
                vloc[e, k, 1] = ly
                vloc[e, k, 2] = lz
            else:
                vloc[e, k, 0] = hx
                vloc[e, k, 1] = hy
                vloc[e, k, 2] = hz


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
            xx, xy, xz = _capsule_reference(G, P, fcorr, cap_j0[idx], cap_j1[idx], cap_off,
                                            idx, cap_r[idx], ref[e, k, 0], rloc[e, k, 0],
                                            rloc[e, k, 1], rloc[e, k, 2])
            fw, fx, fy, fz = _frame_quat(G, fcorr, cap_j0[idx])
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


