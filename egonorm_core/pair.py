"""The per-frame kernel of the IK-based methods (``egonorm``, ``rd``, ``mkm``) for one pair.

Per frame (:func:`ego_step`, jitted, on the records of :mod:`egonorm_core.records` that
:mod:`egonorm_core.pair_tables` sets up): performer FK and the avatar's copy pose, then
:func:`solve_frame`: encode the performer, then on the avatar, feet first and then hands
(right, left, right: the extra sweep settles arm-arm contacts), decode the target, blend it
into the copy pose far from the body, move it out of what the avatar's body intrudes on
beyond the performer's own gap (relative relaxation), clamp it to the reach, and solve the
limb with analytic IK, rotating the elbow's swivel out of the torso where needed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._jit import njit
from .body import place_vertices_into
from .copy_pose import copy_pose_into
from .decode import decode_effector
from .egocentric import (
    COMP_CAP,
    COMP_FLOOR,
    P_FAR_END,
    P_FAR_START,
    P_FLAG,
    P_FLOOR_GAP_S,
    P_FLOOR_GAP_T,
    P_HRATIO,
    P_INV_HEIGHT,
    P_PER_PART,
    P_PUSH_SOFT,
    P_SEGMENT_RELAX,
    P_TARGET_RELAX,
    encode_into,
    segments_into,
)
from .filters import one_euro_into
from .fk import fk_into
from .geometry import (
    box_distance,
    capsule_ends,
    mesh_signed_distance,
    mesh_tables_into,
    triangle_frame,
    triangle_frames_into,
)
from .ik import apply_limb, limb_plane, solve_middle
from .limb_relax import clearance, swivel_relax, target_relax
from .methods import FLAG_MKM, FLAG_RD
from .quat import qrot_s

#: a target closer than this to its allowed gap is left where it is [m]
_PUSH_TOL = 1e-9


@njit
def _soft_push(depth: float, w: float) -> float:
    """How far [m] to move a point ``depth`` [m] deeper than allowed: 0 at or below 0,
    ``depth^2 / (2 w)`` up to ``w``, ``depth - w / 2`` beyond (C1: the push and its rate
    start from zero); ``w`` <= 0 gives the hard projection (``max(depth, 0)``)."""
    if depth <= 0.0:
        return 0.0
    if w <= 0.0:
        return depth
    if depth < w:
        return 0.5 * depth * depth / w
    return depth - 0.5 * w


@njit
def _push_out(e: int, px: float, py: float, pz: float, r_e: float, je: int,
              G: NDArray[np.float64], effseg: NDArray[np.float64],
              hseg: NDArray[np.float64], P: NDArray[np.float64],
              verts: NDArray[np.float64], tris: NDArray[np.int32],
              cap_j0: NDArray[np.int32], cap_j1: NDArray[np.int32],
              cap_r: NDArray[np.float64], cap_off: NDArray[np.float64], floor_h: float,
              ncomp: NDArray[np.int32],
              ctype: NDArray[np.int32], cidx: NDArray[np.int32], bounds: NDArray[np.float64],
              spheres: NDArray[np.float64], vnormals: NDArray[np.float64],
              nbr: NDArray[np.int32], sgap: NDArray[np.float64], mgap: NDArray[np.float64],
              egap: NDArray[np.float64], keep: float, hratio: float, relative: bool,
              soft: float, seg_relax: bool, per_part: bool) -> tuple[float, float, float]:
    """Move p out of what the avatar's body (mesh, off-chain capsules, floor) intrudes on
    beyond the performer's own gap to the same part; 3 passes.

    The allowed gap of the effector's surface (radius ``r_e``) to each part is the
    performer's signed gap to it (``sgap`` (4, K) per capsule/floor component, ``mgap`` (4,)
    to the mesh), capped for the body by the performer's smallest gap to anything
    (``egap``, ``mgap``) clamped to [0, ``keep``] (a target is pushed out by at most the
    performer's clearance, and never further than ``keep`` [m]), capped at 0 for the floor,
    and scaled by ``hratio`` (avatar / performer height); with ``per_part`` the cap is
    ``keep`` alone, so each part keeps the performer's clearance to that part:
    where the performer is 1 cm inside its own thigh, the avatar may be 1 cm x hratio inside
    its own, so the performer's own skeleton is reproduced exactly. With ``seg_relax``
    (the encoding's ``sgap`` then refers to the same point) the point kept out of a
    capsule is the one the encoder related to it: the joint ``je`` moved along the
    avatar's effector segment (``effseg`` (4, 4), direction in the joint frame of ``G``
    and length) by the encoder's parameter s (``hseg`` (4, K, 2)); the joint moves with
    it. Else it is the joint. ``relative`` False
    (no encoding, method ``mkm``) allows a zero gap everywhere. A point ``delta`` deeper
    than allowed moves out by :func:`_soft_push` (``delta``, ``soft``) along the same
    direction, so the relaxation sets in smoothly (``soft`` = 0: onto the allowed gap).
    """
    # the cap of the allowed gaps: the performer's smallest gap to anything, or with
    # ``per_part`` each part's own gap up to ``keep``
    g_keep = keep if per_part else min(max(min(egap[e], mgap[e]), 0.0), keep)
    sx_, sy_, sz_ = qrot_s(G[je, 0], G[je, 1], G[je, 2], G[je, 3],
                           effseg[e, 0], effseg[e, 1], effseg[e, 2])
    for _ in range(3):
        moved = False
        # the components are the mesh's triangles first (handled as one mesh below), then
        # the capsules and the floor
        for k in range(tris.shape[0], ncomp[e]):
            typ = ctype[e, k]
            if typ == COMP_CAP:
                i = cidx[e, k]
                cax, cay, caz, cbx, cby, cbz = capsule_ends(G, P, cap_j0[i], cap_j1[i],
                                                            cap_off, i)
                dx, dy, dz = cbx - cax, cby - cay, cbz - caz
                dd = dx * dx + dy * dy + dz * dz
                # the effector point that relates to this capsule: the joint moved along
                # the avatar's hand/foot segment by the encoder's s (zero: the joint)
                sl = hseg[e, k, 0] * effseg[e, 3] if seg_relax else 0.0
                ox, oy, oz = sl * sx_, sl * sy_, sl * sz_
                t = 0.0
                if dd > 1e-12:
                    t = ((px + ox - cax) * dx + (py + oy - cay) * dy + (pz + oz - caz) * dz) / dd
                    t = min(max(t, 0.0), 1.0)
                qx, qy, qz = cax + t * dx, cay + t * dy, caz + t * dz
                rx, ry, rz = px + ox - qx, py + oy - qy, pz + oz - qz
                rn = np.sqrt(rx * rx + ry * ry + rz * rz)
                allowed = min(sgap[e, k], g_keep) * hratio if relative else 0.0
                need = cap_r[i] + r_e + allowed
                if rn < need - _PUSH_TOL and rn > 1e-12:
                    s = (rn + _soft_push(need - rn, soft)) / rn
                    px, py, pz = qx + rx * s - ox, qy + ry * s - oy, qz + rz * s - oz
                    moved = True
            elif typ == COMP_FLOOR:
                allowed = min(sgap[e, k], 0.0) * hratio if relative else 0.0
                need = floor_h + r_e + allowed
                if py < need - _PUSH_TOL:
                    py += _soft_push(need - py, soft)
                    moved = True
        need = r_e + (min(mgap[e], g_keep) * hratio if relative else 0.0)
        if tris.shape[0] > 0 and box_distance(bounds, px, py, pz) < max(need, 1e-9):
            d, qx, qy, qz, t = mesh_signed_distance(verts, tris, spheres, vnormals, nbr,
                                                    px, py, pz)
            if d < need - _PUSH_TOL and t >= 0:
                if d > 1e-9:
                    nx, ny, nz = (px - qx) / d, (py - qy) / d, (pz - qz) / d
                elif d < -1e-9:
                    nx, ny, nz = (qx - px) / -d, (qy - py) / -d, (qz - pz) / -d
                else:
                    nx, ny, nz = triangle_frame(verts, tris, t)[6:9]
                dn = d + _soft_push(need - d, soft)
                px, py, pz = qx + nx * dn, qy + ny * dn, qz + nz * dn
                moved = True
        if not moved:
            break
    return px, py, pz


@njit
def _far_weight(g: float, g0: float, g1: float) -> float:
    """1 at or below the normalized gap g0, 0 at or above g1, smooth (C1) between."""
    if g <= g0:
        return 1.0
    if g >= g1:
        return 0.0
    x = (g - g0) / (g1 - g0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


@njit
def _mesh_gaps(P: NDArray[np.float64], verts: NDArray[np.float64], tris: NDArray[np.int32],
               eff: NDArray[np.int32], eff_r: NDArray[np.float64], keep: float,
               bounds: NDArray[np.float64], spheres: NDArray[np.float64],
               vnormals: NDArray[np.float64], nbr: NDArray[np.int32],
               out: NDArray[np.float64]) -> None:
    """The performer's signed gap (4,) [m] of each effector's surface to its mesh (posed
    ``verts``, its ``bounds``, ``spheres`` and ``vnormals`` current). Only gaps
    below ``keep`` matter to the relaxation; beyond the mesh's bounds by more than the
    effector radius + ``keep`` the gap is reported as 1e300."""
    if tris.shape[0] == 0:
        for e in range(4):
            out[e] = 1e300
        return
    for e in range(4):
        j = eff[e]
        x, y, z = P[j, 0], P[j, 1], P[j, 2]
        if box_distance(bounds, x, y, z) < eff_r[e] + keep + 1e-6:
            out[e] = mesh_signed_distance(verts, tris, spheres, vnormals, nbr, x, y, z)[0] \
                - eff_r[e]
        else:
            out[e] = 1e300


@njit
def solve_frame(perf: Any, enc: Any, av: Any, pr: Any, do_encode: bool) -> None:
    """One frame of an IK-based method on the avatar's copy pose (modified in place).

    ``perf``, ``enc``, ``av``, ``pr`` are the performer, encoding, avatar and pair records
    (:mod:`egonorm_core.records`): the performer's posed ``G``/``P`` must be current and the
    avatar's ``rot``/``trans``/``G``/``P`` hold its copy pose. ``limbs`` are (4, 3) joint
    indices (root, middle, end) per effector; ``capj`` (K, 2) capsule axis joints; ``order``
    the effector solve order (a fifth entry is the extra right-hand sweep, run on every
    frame: gating it on the hand's importance on the other arm switched the solution on and
    off); the avatar's ``targets`` (4, 3) receive the decoded
    (relaxed) target of each effector [m]; ``do_encode`` False reuses the encoding already in
    ``enc`` (shared by avatars of one performer). The arrays are described in
    :func:`egonorm_core.egocentric.encode_into`.
    """
    src_G, src_P, src_vj, src_vl = perf.G, perf.P, perf.vj, perf.vl
    src_capj, src_floor, src_ident, cap_r_s = perf.capj, perf.floor, perf.ident, perf.cap_r
    capoff_s, capoff_t = perf.capoff, av.capoff
    eff_r_s, effseg_s, limbs_s = perf.eff_r, perf.effseg, perf.limbs
    src_verts, frames_s, bounds_s, spheres_s = enc.verts, enc.frames, enc.bounds, enc.spheres
    vnorm_s, seg_len_s = enc.vnorm, enc.seg_len
    ref, rloc, vloc, vlen, coef = enc.ref, enc.rloc, enc.vloc, enc.vlen, enc.coef
    tau, lam, egap, sgap, mgap, hseg = enc.tau, enc.lam, enc.egap, enc.sgap, enc.mgap, enc.hseg
    parents, rot, trans, G, P = av.parents, av.rot, av.trans, av.G, av.P
    tgt_vj, tgt_vl, tgt_capj, cap_r_t = av.vj, av.vl, av.capj, av.cap_r
    eff_r_t, effseg_t, limbs_t, tgt_floor = av.eff_r, av.effseg, av.limbs, av.floor
    fcorr, sub_end, tgt_verts, frames_t = av.fcorr, av.sub_end, av.verts, av.frames
    bounds_t, spheres_t, vnorm_t, seg_len_t = av.bounds, av.spheres, av.vnorm, av.seg_len
    copyp, targets, fstate, fbuf, dpart = av.copyp, av.targets, av.fstate, av.fbuf, av.dpart
    ncomp, ctype, cidx, plen, pseg = pr.ncomp, pr.ctype, pr.cidx, pr.plen, pr.pseg
    seg_s, seg_t, seg_vec, seg_inv = pr.seg_s, pr.seg_t, pr.seg_vec, pr.seg_inv
    tris, nbr, order, arm_cap = pr.tris, pr.nbr, pr.order, pr.arm_cap
    limb_ratio, params, fparams = pr.limb_ratio, pr.params, pr.fparams
    flag = int(params[P_FLAG])
    relax = params[5] > 0.5
    swivel_on = params[6] > 0.5
    target_relax_on = params[P_TARGET_RELAX] > 0.5
    # the capsule relaxation keeps out the encoder's segment point (needs an encoding)
    seg_relax = flag != FLAG_MKM and params[P_SEGMENT_RELAX] > 0.5
    steps = int(params[8])
    step = params[9]
    surf = 1.0 if params[10] > 0.5 else 0.0
    keep = params[11]
    far0, far1 = params[P_FAR_START], params[P_FAR_END]
    hratio = params[P_HRATIO]
    inv_hs = params[P_INV_HEIGHT]
    if flag != FLAG_MKM and do_encode:
        place_vertices_into(src_vj, src_vl, src_G, src_P, src_verts)
        if relax or swivel_on:
            # the relaxations also read the performer mesh's culling tables
            mesh_tables_into(src_verts, tris, bounds_s, spheres_s, vnorm_s, frames_s)
        else:
            triangle_frames_into(src_verts, tris, frames_s)
        segments_into(src_P, seg_s, seg_vec, seg_len_s, seg_inv)
        encode_into(src_G, src_P, src_ident, src_verts, tris, frames_s, src_capj[:, 0],
                    src_capj[:, 1], cap_r_s, capoff_s, src_floor, limbs_s[:, 2], eff_r_s,
                    ncomp, ctype, cidx, plen, pseg, seg_vec, seg_len_s, seg_inv, params, ref,
                    rloc, vloc, vlen, coef, tau, lam, egap, sgap, effseg_s, hseg)
        if relax or swivel_on:
            # only the relaxations read the performer's mesh gaps
            _mesh_gaps(src_P, src_verts, tris, limbs_s[:, 2], eff_r_s, keep, bounds_s,
                       spheres_s, vnorm_s, nbr, mgap)
    place_vertices_into(tgt_vj, tgt_vl, G, P, tgt_verts)
    mesh_tables_into(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, frames_t)
    for e in range(4):
        dpart[e, 3] = np.nan    # the decode's triangle share: computed at its first decode
    if flag != FLAG_MKM:
        # segment lengths of the avatar: IK below only moves rigid limb bones
        segments_into(P, seg_t, seg_vec, seg_len_t, seg_inv)
    for e in range(4):
        # the rotation-copy position of each effector (the far-field target)
        copyp[e, 0] = P[limbs_t[e, 2], 0]
        copyp[e, 1] = P[limbs_t[e, 2], 1]
        copyp[e, 2] = P[limbs_t[e, 2], 2]
    for oi in range(order.shape[0]):
        e = order[oi]
        ju, jl, je = limbs_t[e, 0], limbs_t[e, 1], limbs_t[e, 2]
        if flag == FLAG_MKM:
            su, se = limbs_s[e, 0], limbs_s[e, 2]
            r = limb_ratio[e]
            tx = P[ju, 0] + (src_P[se, 0] - src_P[su, 0]) * r
            ty = P[ju, 1] + (src_P[se, 1] - src_P[su, 1]) * r
            tz = P[ju, 2] + (src_P[se, 2] - src_P[su, 2]) * r
        else:
            radd = surf * (eff_r_s[e] if flag == FLAG_RD else eff_r_t[e])
            fadd = surf * params[(P_FLOOR_GAP_S if flag == FLAG_RD else P_FLOOR_GAP_T) + e]
            # far from every component the performer's own limb directions: blend towards
            # the copy pose as the performer's gap grows from far0 to far1 (of its height);
            # beyond far1 the decoded target has weight 0 and is not computed
            a = _far_weight(egap[e] * inv_hs, far0, far1)
            tx, ty, tz = 0.0, 0.0, 0.0
            if a > 0.0:
                tx, ty, tz = decode_effector(e, G, P, fcorr, tgt_verts, tris, frames_t,
                                             tgt_capj[:, 0], tgt_capj[:, 1], cap_r_t,
                                             capoff_t, tgt_floor, limbs_t[:, 2], ncomp,
                                             ctype, cidx, plen, pseg, seg_len_t, ref, rloc,
                                             vloc, vlen,
                                             coef, tau, lam, flag != FLAG_RD, params[3], radd,
                                             fadd, effseg_t, hseg, effseg_s[e, 3], dpart)
            if a < 1.0:
                tx = a * tx + (1.0 - a) * copyp[e, 0]
                ty = a * ty + (1.0 - a) * copyp[e, 1]
                tz = a * tz + (1.0 - a) * copyp[e, 2]
        if fparams[0] > 0.0:
            # optional One Euro filter on the decoded target (stateful; off by default)
            fbuf[0] = tx
            fbuf[1] = ty
            fbuf[2] = tz
            one_euro_into(fbuf, fstate[3 * e: 3 * e + 3], fparams[1], fparams[0], fparams[2],
                          fparams[3])
            tx, ty, tz = fbuf[0], fbuf[1], fbuf[2]
        sx, sy, sz = P[ju, 0], P[ju, 1], P[ju, 2]
        l1 = np.sqrt((P[jl, 0] - sx) ** 2 + (P[jl, 1] - sy) ** 2 + (P[jl, 2] - sz) ** 2)
        l2 = np.sqrt((P[je, 0] - P[jl, 0]) ** 2 + (P[je, 1] - P[jl, 1]) ** 2
                     + (P[je, 2] - P[jl, 2]) ** 2)
        if relax:
            # reach and penetration relaxation, alternated: an unreachable target is pulled
            # onto the reach sphere, which may put it inside the body, and so on
            reach = (l1 + l2) * (1.0 - 1e-9)
            # keep (part of) the performer's own clearance, so that a target decoded just
            # inside a curved torso is not snapped onto the surface (a false contact)
            for _ in range(3):
                tx, ty, tz = _push_out(e, tx, ty, tz, eff_r_t[e], je, G, effseg_t, hseg, P,
                                       tgt_verts, tris,
                                       tgt_capj[:, 0], tgt_capj[:, 1], cap_r_t, capoff_t,
                                       tgt_floor, ncomp, ctype, cidx, bounds_t, spheres_t, vnorm_t,
                                       nbr, sgap, mgap, egap, keep, hratio,
                                       flag != FLAG_MKM, params[P_PUSH_SOFT], seg_relax,
                                       params[P_PER_PART] > 0.5)
                dx, dy, dz = tx - sx, ty - sy, tz - sz
                dn = np.sqrt(dx * dx + dy * dy + dz * dz)
                if dn <= reach:
                    break
                tx, ty, tz = sx + dx * reach / dn, sy + dy * reach / dn, sz + dz * reach / dn
        targets[e, 0] = tx
        targets[e, 1] = ty
        targets[e, 2] = tz
        _, _, _, px, py, pz = limb_plane(G, P, ju, jl, je)
        mx, my, mz, wx, wy, wz = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, 0.0)
        if swivel_on and e < 2 and tris.shape[0] > 0:
            c0 = clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                            cap_r_t[arm_cap[e]],
                            mx, my, mz, wx, wy, wz)
            need = -1e-3 * hratio
            if c0 < need and flag != FLAG_MKM:
                # the performer's own clearance: only undo penetration the performer did not
                # make
                sl, se2 = limbs_s[e, 1], limbs_s[e, 2]
                cs = clearance(src_verts, tris, bounds_s, spheres_s, vnorm_s, nbr,
                                cap_r_s[arm_cap[e]],
                                src_P[sl, 0], src_P[sl, 1],
                                src_P[sl, 2], src_P[se2, 0], src_P[se2, 1], src_P[se2, 2])
                # compared relative to body size (height ratio avatar / performer)
                need = min(0.0, cs * hratio) - 1e-3 * hratio
            if c0 < need:
                mx, my, mz, wx, wy, wz, c1, ang = swivel_relax(
                    tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr, cap_r_t[arm_cap[e]],
                    sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, c0, need, steps, step)
                if c1 < need and target_relax_on:
                    mx, my, mz, wx, wy, wz, tx, ty, tz = target_relax(
                        tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                        cap_r_t[arm_cap[e]], sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz,
                        ang, need, (mx, my, mz, wx, wy, wz))
                    targets[e, 0] = tx
                    targets[e, 1] = ty
                    targets[e, 2] = tz
        apply_limb(parents, rot, trans, G, P, ju, jl, je, mx, my, mz, wx, wy, wz, sub_end)


@njit
def ego_step(src_rot: Any, src_trans: Any, perf: Any, enc: Any, av: Any, pr: Any,
             do_encode: bool) -> None:
    """The whole per-frame step of an IK-based method, one jitted entry point: performer FK,
    the rest-aligned copy pose (:func:`egonorm_core.copy_pose.copy_pose_into`) and
    :func:`solve_frame`, on the records' buffers. ``src_rot`` (Js, 4) and ``src_trans``
    (Js, 3) [m] are the performer's local frame."""
    fk_into(perf.parents, src_rot, src_trans, perf.G, perf.P)
    copy_pose_into(perf.G, perf.P, src_rot, av.parents, av.mode, av.src_index, av.C,
                   av.rest_rot, av.rest_trans, av.src_hips, av.tgt_hips, av.root_params,
                   src_trans, av.trans_src, av.rot, av.trans, av.G, av.P)
    solve_frame(perf, enc, av, pr, do_encode)


