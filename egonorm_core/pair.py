"""Per performer->avatar pair tables for the IK-based methods, and their per-frame kernel.

Set-up (Python, once): the canonical joints both characters map (paths use only those), the
component list of each effector (every head/torso triangle, every limb capsule off the
effector's own chain, the floor for feet), the kinematic path of each component from its
attachment joint to the effector through the canonical tree, and the encode buffers.

Per frame (:func:`solve_frame`, jitted): encode the performer, then on the avatar, feet
first and then hands (right, left, right: the extra sweep settles arm-arm contacts),
decode the target, push it out of the body, and solve the limb with analytic IK, rotating
the elbow's swivel out of the torso where needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quat
from ._jit import njit
from .body import REGION_NAMES, BodyModel, place_vertices_into
from .character import Character
from .copy_pose import copy_pose_into
from .egocentric import (
    COMP_CAP,
    COMP_FLOOR,
    COMP_TRI,
    P_FAR_END,
    P_FAR_START,
    P_FLAG,
    P_FLOOR_GAP_S,
    P_FLOOR_GAP_T,
    P_HRATIO,
    P_INV_HEIGHT,
    P_PUSH_SOFT,
    P_SEGMENT_RELAX,
    decode_effector,
    encode_into,
    segments_into,
)
from .filters import new_state, one_euro_into
from .fk import fk_into
from .geometry import (
    bounds_into,
    box_distance,
    mesh_signed_distance,
    triangle_frame,
    triangle_frames_into,
    triangle_neighbors,
    triangle_spheres_into,
    vertex_normals_into,
)
from .ik import apply_limb, limb_plane, solve_middle, subtree_ends
from .methods import FLAG_MKM, FLAG_RD, MethodSettings
from .quat import qrot_s

EFFECTORS = ("leftHand", "rightHand", "leftFoot", "rightFoot")
LIMBS = (("leftUpperArm", "leftLowerArm", "leftHand"),
         ("rightUpperArm", "rightLowerArm", "rightHand"),
         ("leftUpperLeg", "leftLowerLeg", "leftFoot"),
         ("rightUpperLeg", "rightLowerLeg", "rightFoot"))
OWN_CHAIN = (("leftUpperArm", "leftLowerArm"), ("rightUpperArm", "rightLowerArm"),
             ("leftUpperLeg", "leftLowerLeg"), ("rightUpperLeg", "rightLowerLeg"))

#: VRM humanoid parent of each canonical joint
CANONICAL_PARENT: dict[str, str | None] = {
    "hips": None, "spine": "hips", "chest": "spine", "upperChest": "chest",
    "neck": "upperChest", "head": "neck",
    "leftShoulder": "upperChest", "leftUpperArm": "leftShoulder",
    "leftLowerArm": "leftUpperArm", "leftHand": "leftLowerArm",
    "rightShoulder": "upperChest", "rightUpperArm": "rightShoulder",
    "rightLowerArm": "rightUpperArm", "rightHand": "rightLowerArm",
    "leftUpperLeg": "hips", "leftLowerLeg": "leftUpperLeg", "leftFoot": "leftLowerLeg",
    "leftToes": "leftFoot",
    "rightUpperLeg": "hips", "rightLowerLeg": "rightUpperLeg", "rightFoot": "rightLowerLeg",
    "rightToes": "rightFoot",
}


def _ancestors(name: str, common: set[str]) -> list[str]:
    """``name`` and its canonical ancestors that are in ``common``, nearest first."""
    out = []
    cur: str | None = name
    while cur is not None:
        if cur in common:
            out.append(cur)
        cur = CANONICAL_PARENT[cur]
    return out


def _lift(name: str, common: set[str]) -> str:
    """The nearest canonical joint at or above ``name`` that both characters map."""
    return _ancestors(name, common)[0]


#: a target closer than this to its allowed gap is left where it is [m]
_PUSH_TOL = 1e-9


def canonical_path(start: str, end: str, common: set[str]) -> list[str]:
    """Canonical joints from ``start`` up to the common ancestor, then down to ``end``."""
    up = _ancestors(start, common)
    down = _ancestors(end, common)
    lca = next(a for a in up if a in down)
    return up[: up.index(lca) + 1] + down[: down.index(lca)][::-1]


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
              cap_r: NDArray[np.float64], floor_h: float, ncomp: NDArray[np.int32],
              ctype: NDArray[np.int32], cidx: NDArray[np.int32], bounds: NDArray[np.float64],
              spheres: NDArray[np.float64], vnormals: NDArray[np.float64],
              nbr: NDArray[np.int32], sgap: NDArray[np.float64], mgap: NDArray[np.float64],
              egap: NDArray[np.float64], keep: float, hratio: float, relative: bool,
              soft: float, seg_relax: bool) -> tuple[float, float, float]:
    """Move p out of what the avatar's body (mesh, off-chain capsules, floor) intrudes on
    beyond the performer's own gap to the same part; 3 passes.

    The allowed gap of the effector's surface (radius ``r_e``) to each part is the
    performer's signed gap to it (``sgap`` (4, K) per capsule/floor component, ``mgap`` (4,)
    to the mesh), capped for the body by the performer's smallest gap to anything
    (``egap``, ``mgap``) clamped to [0, ``keep``] (a target is pushed out by at most the
    performer's clearance, and never further than ``keep`` [m]), capped at 0 for the floor,
    and scaled by ``hratio`` (avatar / performer height):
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
    g_keep = min(max(min(egap[e], mgap[e]), 0.0), keep)
    sx_, sy_, sz_ = qrot_s(G[je, 0], G[je, 1], G[je, 2], G[je, 3],
                           effseg[e, 0], effseg[e, 1], effseg[e, 2])
    for _ in range(3):
        moved = False
        for k in range(ncomp[e]):
            typ = ctype[e, k]
            if typ == COMP_CAP:
                i = cidx[e, k]
                a0, a1 = cap_j0[i], cap_j1[i]
                dx = P[a1, 0] - P[a0, 0]
                dy = P[a1, 1] - P[a0, 1]
                dz = P[a1, 2] - P[a0, 2]
                dd = dx * dx + dy * dy + dz * dz
                # the effector point that relates to this capsule: the joint moved along
                # the avatar's hand/foot segment by the encoder's s (zero: the joint)
                sl = hseg[e, k, 0] * effseg[e, 3] if seg_relax else 0.0
                ox, oy, oz = sl * sx_, sl * sy_, sl * sz_
                t = 0.0
                if dd > 1e-12:
                    t = ((px + ox - P[a0, 0]) * dx + (py + oy - P[a0, 1]) * dy
                         + (pz + oz - P[a0, 2]) * dz) / dd
                    t = min(max(t, 0.0), 1.0)
                qx, qy, qz = P[a0, 0] + t * dx, P[a0, 1] + t * dy, P[a0, 2] + t * dz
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
    ``verts``); also fills the mesh's ``bounds``, ``spheres`` and ``vnormals``. Only gaps
    below ``keep`` matter to the relaxation; beyond the mesh's bounds by more than the
    effector radius + ``keep`` the gap is reported as 1e300."""
    if tris.shape[0] == 0:
        for e in range(4):
            out[e] = 1e300
        return
    bounds_into(verts, bounds)
    triangle_spheres_into(verts, tris, spheres)
    vertex_normals_into(verts, tris, vnormals)
    for e in range(4):
        j = eff[e]
        x, y, z = P[j, 0], P[j, 1], P[j, 2]
        if box_distance(bounds, x, y, z) < eff_r[e] + keep + 1e-6:
            out[e] = mesh_signed_distance(verts, tris, spheres, vnormals, nbr, x, y, z)[0] \
                - eff_r[e]
        else:
            out[e] = 1e300


@njit
def _clearance(verts: NDArray[np.float64], tris: NDArray[np.int32], bounds: NDArray[np.float64],
               spheres: NDArray[np.float64], vnormals: NDArray[np.float64],
               nbr: NDArray[np.int32], radius: float,
               mx: float, my: float, mz: float, wx: float, wy: float, wz: float) -> float:
    """Smallest clearance [m] of the lower bone (a capsule of ``radius`` from the middle
    joint m to the end w) from the mesh, sampled at 0, 1/4, 1/2 and 3/4 of its length:
    signed mesh distance minus the radius (a point outside the mesh's bounds counts with its
    distance to the bounds, a lower bound that is enough to tell it is clear)."""
    out = 1e300
    for f in (0.0, 0.25, 0.5, 0.75):
        x, y, z = mx + f * (wx - mx), my + f * (wy - my), mz + f * (wz - mz)
        d = box_distance(bounds, x, y, z)
        if d <= radius:
            d = mesh_signed_distance(verts, tris, spheres, vnormals, nbr, x, y, z)[0]
        out = min(out, d - radius)
    return out


@njit
def solve_frame(src_G: NDArray[np.float64], src_P: NDArray[np.float64],
                src_vj: NDArray[np.int32], src_vl: NDArray[np.float64],
                src_verts: NDArray[np.float64], src_capj: NDArray[np.int32],
                src_floor: float, src_ident: NDArray[np.float64],
                parents: NDArray[np.int32], rot: NDArray[np.float64],
                trans: NDArray[np.float64], G: NDArray[np.float64], P: NDArray[np.float64],
                tgt_vj: NDArray[np.int32], tgt_vl: NDArray[np.float64],
                tgt_verts: NDArray[np.float64], tris: NDArray[np.int32],
                tgt_capj: NDArray[np.int32], cap_r_s: NDArray[np.float64],
                cap_r_t: NDArray[np.float64], tgt_floor: float, fcorr: NDArray[np.float64],
                limbs_s: NDArray[np.int32], limbs_t: NDArray[np.int32],
                eff_r_s: NDArray[np.float64], eff_r_t: NDArray[np.float64],
                limb_ratio: NDArray[np.float64],
                ncomp: NDArray[np.int32], ctype: NDArray[np.int32], cidx: NDArray[np.int32],
                plen: NDArray[np.int32], pseg: NDArray[np.int32], seg_s: NDArray[np.int32],
                seg_t: NDArray[np.int32], seg_vec: NDArray[np.float64],
                seg_len_s: NDArray[np.float64], seg_len_t: NDArray[np.float64],
                seg_inv: NDArray[np.float64],
                frames_s: NDArray[np.float64], frames_t: NDArray[np.float64],
                bounds_s: NDArray[np.float64], bounds_t: NDArray[np.float64],
                spheres_s: NDArray[np.float64], spheres_t: NDArray[np.float64],
                order: NDArray[np.int32], other_arm: NDArray[np.int32],
                arm_cap: NDArray[np.int32], egap: NDArray[np.float64],
                sgap: NDArray[np.float64], mgap: NDArray[np.float64],
                copyp: NDArray[np.float64], effseg_s: NDArray[np.float64],
                effseg_t: NDArray[np.float64], hseg: NDArray[np.float64],
                fstate: NDArray[np.float64],
                fparams: NDArray[np.float64], fbuf: NDArray[np.float64],
                vnorm_s: NDArray[np.float64],
                vnorm_t: NDArray[np.float64], nbr: NDArray[np.int32],
                sub_end: NDArray[np.int32],
                params: NDArray[np.float64],
                ref: NDArray[np.float64], rloc: NDArray[np.float64],
                vloc: NDArray[np.float64], vlen: NDArray[np.float64],
                coef: NDArray[np.float64], tau: NDArray[np.float64], lam: NDArray[np.float64],
                targets: NDArray[np.float64], do_encode: bool) -> None:
    """One frame of an IK-based method on the avatar's copy pose (modified in place).

    ``limbs_*`` are (4, 3) joint indices (root, middle, end) per effector; ``cap*j`` (K, 2)
    capsule axis joints; ``order`` the effector solve order (a fifth entry is the extra
    right-hand sweep, run on every frame: gating it on the hand's importance on the other
    arm switched the solution on and off); ``other_arm`` is unused; ``targets`` (4, 3)
    receives the decoded (relaxed) target of each effector [m]; ``do_encode`` False
    reuses the encoding already in the buffers (shared by avatars of one performer). Other
    arguments as in :func:`egonorm_core.egocentric.encode_into`.
    """
    flag = int(params[P_FLAG])
    relax = params[5] > 0.5
    swivel_relax = params[6] > 0.5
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
        triangle_frames_into(src_verts, tris, frames_s)
        segments_into(src_P, seg_s, seg_vec, seg_len_s, seg_inv)
        encode_into(src_G, src_P, src_ident, src_verts, tris, frames_s, src_capj[:, 0],
                    src_capj[:, 1], cap_r_s, src_floor, limbs_s[:, 2], eff_r_s, ncomp, ctype,
                    cidx, plen, pseg, seg_vec, seg_len_s, seg_inv, params, ref, rloc, vloc,
                    vlen, coef, tau, lam, egap, sgap, effseg_s, hseg)
        _mesh_gaps(src_P, src_verts, tris, limbs_s[:, 2], eff_r_s, keep, bounds_s, spheres_s,
                   vnorm_s, nbr, mgap)
    place_vertices_into(tgt_vj, tgt_vl, G, P, tgt_verts)
    bounds_into(tgt_verts, bounds_t)
    triangle_spheres_into(tgt_verts, tris, spheres_t)
    vertex_normals_into(tgt_verts, tris, vnorm_t)
    if flag != FLAG_MKM:
        triangle_frames_into(tgt_verts, tris, frames_t)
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
            tx, ty, tz = decode_effector(e, G, P, fcorr, tgt_verts, tris, frames_t,
                                         tgt_capj[:, 0], tgt_capj[:, 1], cap_r_t, tgt_floor,
                                         limbs_t[:, 2], ncomp, ctype, cidx, plen, pseg,
                                         seg_len_t, ref, rloc, vloc, vlen, coef, tau, lam,
                                         flag != FLAG_RD, params[3], radd, fadd, effseg_t,
                                         hseg, effseg_s[e, 3])
            # far from every component the performer's own limb directions: blend towards
            # the copy pose as the performer's gap grows from far0 to far1 (of its height)
            a = _far_weight(egap[e] * inv_hs, far0, far1)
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
                                       tgt_capj[:, 0], tgt_capj[:, 1], cap_r_t, tgt_floor,
                                       ncomp, ctype, cidx, bounds_t, spheres_t, vnorm_t,
                                       nbr, sgap, mgap, egap, keep, hratio,
                                       flag != FLAG_MKM, params[P_PUSH_SOFT], seg_relax)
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
        if swivel_relax and e < 2 and tris.shape[0] > 0:
            c0 = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                            cap_r_t[arm_cap[e]],
                            mx, my, mz, wx, wy, wz)
            need = -1e-3 * hratio
            if c0 < need and flag != FLAG_MKM:
                # the performer's own clearance: only undo penetration the performer did not
                # make
                sl, se2 = limbs_s[e, 1], limbs_s[e, 2]
                cs = _clearance(src_verts, tris, bounds_s, spheres_s, vnorm_s, nbr,
                                cap_r_s[arm_cap[e]],
                                src_P[sl, 0], src_P[sl, 1],
                                src_P[sl, 2], src_P[se2, 0], src_P[se2, 1], src_P[se2, 2])
                # compared relative to body size (height ratio avatar / performer)
                need = min(0.0, cs * hratio) - 1e-3 * hratio
            if c0 < need:
                best = c0
                best_a = 0.0
                bm = (mx, my, mz, wx, wy, wz)
                found = False
                for s in range(1, steps + 1):
                    found = False
                    for sign in (1.0, -1.0):
                        cand = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz,
                                            sign * s * step)
                        c = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                                       cap_r_t[arm_cap[e]], cand[0], cand[1], cand[2],
                                       cand[3], cand[4], cand[5])
                        if c > best:
                            best = c
                            best_a = sign * s * step
                            bm = cand
                        if c >= need + 1e-3:
                            found = True
                            # the smallest swivel that clears, by bisection between the
                            # last angle that did not and this one: the swivel then moves
                            # continuously with the pose instead of in steps
                            lo, hi = sign * (s - 1) * step, sign * s * step
                            for _ in range(8):
                                mid = 0.5 * (lo + hi)
                                cm = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz,
                                                  mid)
                                c = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t,
                                               nbr, cap_r_t[arm_cap[e]], cm[0], cm[1], cm[2],
                                               cm[3], cm[4], cm[5])
                                if c >= need:
                                    hi = mid
                                    bm = cm
                                else:
                                    lo = mid
                            break
                    if found:
                        break
                if not found:
                    # nothing clears: the best swivel near the best angle tried, by ternary
                    # search over one step either side (else it jumps by whole steps)
                    lo = max(best_a - step, -steps * step)
                    hi = min(best_a + step, steps * step)
                    for _ in range(10):
                        a1 = lo + (hi - lo) / 3.0
                        a2 = hi - (hi - lo) / 3.0
                        m1 = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, a1)
                        m2 = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, a2)
                        c1 = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                                        cap_r_t[arm_cap[e]], m1[0], m1[1], m1[2], m1[3],
                                        m1[4], m1[5])
                        c2 = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                                        cap_r_t[arm_cap[e]], m2[0], m2[1], m2[2], m2[3],
                                        m2[4], m2[5])
                        if c1 < c2:
                            lo = a1
                        else:
                            hi = a2
                    am = 0.5 * (lo + hi)
                    cm = solve_middle(sx, sy, sz, l1, l2, tx, ty, tz, px, py, pz, am)
                    c = _clearance(tgt_verts, tris, bounds_t, spheres_t, vnorm_t, nbr,
                                   cap_r_t[arm_cap[e]], cm[0], cm[1], cm[2], cm[3], cm[4],
                                   cm[5])
                    if c >= best:
                        bm = cm
                mx, my, mz, wx, wy, wz = bm
        apply_limb(parents, rot, trans, G, P, ju, jl, je, mx, my, mz, wx, wy, wz, sub_end)


#: buffers the encoder writes and the decoder reads (shared by avatars of one performer)
ENCODING_BUFFERS = ("ref", "rloc", "vloc", "vlen", "coef", "tau", "lam", "egap", "sgap", "mgap",
                    "hseg",
                    "src_verts",
                    "frames_s", "bounds_s", "spheres_s", "vnorm_s")


@njit
def ego_step(src_rot: Any, src_trans: Any, src_parents: Any, tgt_mode: Any, tgt_src_index: Any,
             tgt_C: Any, rest_rot: Any, rest_trans: Any, src_hips: Any, tgt_hips: Any,
             root_params: Any, trans_src: Any, src_G: Any, src_P: Any, parents: Any, rot: Any,
             trans: Any, G: Any, P: Any, src_vj: Any, src_vl: Any, src_verts: Any, src_capj: Any,
             src_floor: Any, src_ident: Any, tgt_vj: Any, tgt_vl: Any, tgt_verts: Any, tris: Any,
             tgt_capj: Any, cap_r_s: Any, cap_r_t: Any, tgt_floor: Any, fcorr: Any, limbs_s: Any,
             limbs_t: Any, eff_r_s: Any, eff_r_t: Any, limb_ratio: Any, ncomp: Any, ctype: Any,
             cidx: Any, plen: Any, pseg: Any, seg_s: Any, seg_t: Any, seg_vec: Any,
             seg_len_s: Any, seg_len_t: Any, seg_inv: Any, frames_s: Any, frames_t: Any,
             bounds_s: Any, bounds_t: Any, spheres_s: Any, spheres_t: Any, order: Any,
             other_arm: Any, arm_cap: Any, egap: Any, sgap: Any, mgap: Any, copyp: Any,
             effseg_s: Any, effseg_t: Any, hseg: Any,
             fstate: Any, fparams: Any, fbuf: Any,
             vnorm_s: Any, vnorm_t: Any, nbr: Any, sub_end: Any, params: Any, ref: Any, rloc: Any,
             vloc: Any, vlen: Any, coef: Any, tau: Any, lam: Any, targets: Any,
             do_encode: Any) -> None:
    """The whole per-frame step of an IK-based method, one jitted entry point: performer FK,
    the rest-aligned copy pose (:func:`egonorm_core.copy_pose.copy_pose_into`) and
    :func:`solve_frame`, on the Retargeter's buffers. Arguments as in those functions."""
    fk_into(src_parents, src_rot, src_trans, src_G, src_P)
    copy_pose_into(src_G, src_P, src_rot, parents, tgt_mode, tgt_src_index, tgt_C, rest_rot,
                   rest_trans, src_hips, tgt_hips, root_params, src_trans, trans_src, rot,
                   trans, G, P)
    solve_frame(src_G, src_P, src_vj, src_vl, src_verts, src_capj, src_floor, src_ident, parents,
                rot, trans, G, P, tgt_vj, tgt_vl, tgt_verts, tris, tgt_capj, cap_r_s, cap_r_t,
                tgt_floor, fcorr, limbs_s, limbs_t, eff_r_s, eff_r_t, limb_ratio, ncomp, ctype,
                cidx, plen, pseg, seg_s, seg_t, seg_vec, seg_len_s, seg_len_t, seg_inv, frames_s,
                frames_t, bounds_s, bounds_t, spheres_s, spheres_t, order, other_arm, arm_cap,
                egap, sgap, mgap, copyp, effseg_s, effseg_t, hseg, fstate, fparams, fbuf,
                vnorm_s, vnorm_t, nbr, sub_end, params, ref, rloc, vloc, vlen, coef, tau, lam,
                targets, do_encode)


@dataclass(eq=False)
class PairTables:
    """Everything :func:`solve_frame` needs besides the poses (arrays, set up once)."""

    def set_frame_time(self, dt: float) -> None:
        """Seconds between frames, for the optional output filter."""
        if dt > 0:
            self.arrays["fparams"][1] = dt

    def reset_filter(self) -> None:
        """Forget the filter's history (e.g. at a clip's start or a calibration)."""
        self.arrays["fstate"][:] = new_state(12)

    arrays: dict[str, NDArray]  # type: ignore[type-arg]
    src_floor: float
    tgt_floor: float
    common: tuple[str, ...]
    encode: bool = True

    def share_encoding(self, leader: PairTables) -> None:
        """Read the performer's encoding from ``leader``'s buffers instead of encoding again.

        Both pairs must encode identically (same performer frame, settings and common
        canonical joints); ``leader`` must be solved first each frame.
        """
        for name in ENCODING_BUFFERS:
            if self.arrays[name].shape != leader.arrays[name].shape:
                raise ValueError(f"cannot share encoding: {name} shapes differ")
        for name in ("ncomp", "ctype", "cidx", "plen", "pseg", "seg_s"):
            if not np.array_equal(self.arrays[name], leader.arrays[name]):
                raise ValueError(f"cannot share encoding: component tables ({name}) differ")
        for name in ENCODING_BUFFERS:
            self.arrays[name] = leader.arrays[name]
        self.encode = False

    def step(self, copy_args: tuple[Any, ...], src_G: NDArray[np.float64],
             src_P: NDArray[np.float64], parents: NDArray[np.int32],
             rot: NDArray[np.float64], trans: NDArray[np.float64], G: NDArray[np.float64],
             P: NDArray[np.float64]) -> None:
        """Run :func:`ego_step`: ``copy_args`` are the performer frame and the copy-pose
        tables (see ``Retargeter``); the other arrays are the Retargeter's buffers."""
        a = self.arrays
        ego_step(*copy_args, src_G, src_P, parents, rot, trans, G, P,  # type: ignore[call-arg]
                 a["src_vj"], a["src_vl"], a["src_verts"], a["src_capj"], self.src_floor,
                 a["src_ident"], a["tgt_vj"], a["tgt_vl"], a["tgt_verts"],
                 a["tris"], a["tgt_capj"], a["cap_r_s"], a["cap_r_t"],
                 self.tgt_floor, a["fcorr"], a["limbs_s"], a["limbs_t"],
                 a["eff_r_s"], a["eff_r_t"], a["limb_ratio"], a["ncomp"],
                 a["ctype"], a["cidx"], a["plen"], a["pseg"], a["seg_s"],
                 a["seg_t"], a["seg_vec"], a["seg_len_s"], a["seg_len_t"],
                 a["seg_inv"], a["frames_s"], a["frames_t"], a["bounds_s"],
                 a["bounds_t"], a["spheres_s"], a["spheres_t"], a["order"],
                 a["other_arm"], a["arm_cap"], a["egap"], a["sgap"], a["mgap"], a["copyp"],
                 a["effseg_s"], a["effseg_t"], a["hseg"],
                 a["fstate"], a["fparams"],
                 a["fbuf"], a["vnorm_s"], a["vnorm_t"], a["nbr"], a["sub_end"],
                 a["params"], a["ref"], a["rloc"], a["vloc"], a["vlen"], a["coef"],
                 a["tau"], a["lam"], a["targets"], self.encode)


def _segments(body: BodyModel, settings: MethodSettings) -> NDArray[np.float64]:
    """(4, 4) effector segments: direction in the joint frame, length [m] (0 when off)."""
    length = body.eff_length if settings.effector_segments else np.zeros(4)
    return np.ascontiguousarray(np.hstack([body.eff_dir_local, length[:, None]]))


def _standing_gaps(ch: Character, limbs: NDArray[np.int32]) -> NDArray[np.float64]:
    """(4,) gap [m] of each foot's surface to the floor in the calibration pose (hands 0)."""
    _, pos = ch.rest_world()
    out = np.zeros(4)
    for e in (2, 3):
        out[e] = max(float(pos[limbs[e, 2], 1]) - ch.body.floor_height - ch.body.foot_radius,
                     0.0)
    return out


def _inverse_map(ch: Character) -> dict[int, str]:
    return {int(j): n for n, j in ch.humanoid.joints.items()}


def build_pair_tables(source: Character, target: Character, settings: MethodSettings,
                      method: str, C: NDArray[np.float64] | None = None) -> PairTables:
    """Set up the tables of one pair (see module docstring).

    ``C`` is the Retargeter's per-joint rest-alignment rotation of the avatar (Jt, 4); the
    avatar frame of a capsule joint is ``Gt * C^-1`` so that it coincides with the
    performer's at the copy pose.
    """
    bs, bt = source.body, target.body
    if bs.tris.shape != bt.tris.shape or not np.array_equal(bs.tris, bt.tris):
        raise ValueError(f"body meshes of {source.name!r} and {target.name!r} differ in "
                         "topology; both must be built by egonorm_core.body")
    if not np.array_equal(bs.cap_region, bt.cap_region):
        raise ValueError("capsule lists of the two body models differ")
    hs, ht = source.humanoid, target.humanoid
    common = {n for n in CANONICAL_PARENT if hs.get(n, -1) >= 0 and ht.get(n, -1) >= 0}
    inv_s, inv_t = _inverse_map(source), _inverse_map(target)
    region_index = {n: i for i, n in enumerate(REGION_NAMES)}
    n_tri = bs.tris.shape[0]
    n_cap = bs.cap_j0.shape[0]
    kmax = n_tri + n_cap + 1
    comps: list[list[tuple[int, int, list[str]]]] = []
    for e, eff in enumerate(EFFECTORS):
        own = {region_index[r] for r in OWN_CHAIN[e]}
        lst: list[tuple[int, int, list[str]]] = []
        for t in range(n_tri):
            j0 = _lift(inv_s[int(bs.tri_joint[t])], common)
            j0t = _lift(inv_t[int(bt.tri_joint[t])], common)
            if j0 != j0t:
                raise ValueError(f"triangle {t} is attached to {j0} on {source.name!r} and "
                                 f"{j0t} on {target.name!r}")
            lst.append((COMP_TRI, t, canonical_path(j0, eff, common)))
        for c in range(n_cap):
            if int(bs.cap_region[c]) in own:
                continue
            j0 = _lift(inv_s[int(bs.cap_j0[c])], common)
            lst.append((COMP_CAP, c, canonical_path(j0, eff, common)))
        if e >= 2:
            lst.append((COMP_FLOOR, 0, canonical_path("hips", eff, common)))
        comps.append(lst)
    lmax = max(len(p) for lst in comps for (_, _, p) in lst)
    seg_ids: dict[tuple[str, str], int] = {}
    for lst in comps:
        for _, _, path in lst:
            for a, b in zip(path[:-1], path[1:], strict=True):
                seg_ids.setdefault((a, b), len(seg_ids))
    pseg = np.zeros((4, kmax, max(lmax - 1, 1)), dtype=np.int32)
    ncomp = np.array([len(lst) for lst in comps], dtype=np.int32)
    ctype = np.zeros((4, kmax), dtype=np.int32)
    cidx = np.zeros((4, kmax), dtype=np.int32)
    plen = np.zeros((4, kmax), dtype=np.int32)
    for e, lst in enumerate(comps):
        for k, (typ, idx, path) in enumerate(lst):
            ctype[e, k] = typ
            cidx[e, k] = idx
            plen[e, k] = len(path)
            for i, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True)):
                pseg[e, k, i] = seg_ids[(a, b)]
    limbs_s = np.array([[hs.index(n) for n in limb] for limb in LIMBS], dtype=np.int32)
    limbs_t = np.array([[ht.index(n) for n in limb] for limb in LIMBS], dtype=np.int32)

    def limb_len(ch: Character, limbs: NDArray[np.int32], e: int) -> float:
        g = np.empty((ch.skeleton.num_joints, 4))
        pos = np.empty((ch.skeleton.num_joints, 3))
        fk_into(ch.skeleton.parents, np.ascontiguousarray(ch.rest_rotations),
                np.ascontiguousarray(ch.rest_translations), g, pos)
        a, b, c = limbs[e]
        return float(np.linalg.norm(pos[b] - pos[a]) + np.linalg.norm(pos[c] - pos[b]))

    limb_ratio = np.array([limb_len(target, limbs_t, e) / limb_len(source, limbs_s, e)
                           for e in range(4)])
    jt = target.skeleton.num_joints
    fcorr = quat.identity(jt) if C is None else quat.conj(C)
    order = [2, 3, 1, 0, 1] if settings.sweep else [2, 3, 1, 0]
    arrays: dict[str, NDArray] = {  # type: ignore[type-arg]
        "src_vj": bs.vert_joint.astype(np.int32), "src_vl": np.ascontiguousarray(bs.vert_local),
        "src_verts": np.zeros((bs.vert_joint.shape[0], 3)),
        "src_capj": np.ascontiguousarray(np.stack([bs.cap_j0, bs.cap_j1], 1), dtype=np.int32),
        "src_ident": quat.identity(source.skeleton.num_joints),
        "tgt_vj": bt.vert_joint.astype(np.int32), "tgt_vl": np.ascontiguousarray(bt.vert_local),
        "tgt_verts": np.zeros((bt.vert_joint.shape[0], 3)),
        "tris": np.ascontiguousarray(bs.tris, dtype=np.int32),
        "tgt_capj": np.ascontiguousarray(np.stack([bt.cap_j0, bt.cap_j1], 1), dtype=np.int32),
        "cap_r_s": np.ascontiguousarray(bs.cap_radius, dtype=np.float64),
        "cap_r_t": np.ascontiguousarray(bt.cap_radius, dtype=np.float64),
        "fcorr": np.ascontiguousarray(fcorr),
        "limbs_s": limbs_s, "limbs_t": limbs_t,
        "eff_r_s": np.array([bs.hand_radius] * 2 + [bs.foot_radius] * 2),
        "eff_r_t": np.array([bt.hand_radius] * 2 + [bt.foot_radius] * 2),
        "limb_ratio": limb_ratio, "ncomp": ncomp, "ctype": ctype, "cidx": cidx, "plen": plen,
        "pseg": pseg,
        "seg_s": np.array([[hs.index(a), hs.index(b)] for a, b in seg_ids], dtype=np.int32),
        "seg_t": np.array([[ht.index(a), ht.index(b)] for a, b in seg_ids], dtype=np.int32),
        "seg_vec": np.zeros((len(seg_ids), 3)), "seg_len_s": np.zeros(len(seg_ids)),
        "seg_len_t": np.zeros(len(seg_ids)), "seg_inv": np.zeros(len(seg_ids)),
        "frames_s": np.zeros((n_tri, 9)), "frames_t": np.zeros((n_tri, 9)),
        "bounds_s": np.zeros(6), "bounds_t": np.zeros(6),
        "spheres_s": np.zeros((n_tri, 4)), "spheres_t": np.zeros((n_tri, 4)),
        "order": np.array(order, dtype=np.int32),
        "arm_cap": np.array([list(bs.cap_region).index(region_index[n]) for n in
                             ("leftLowerArm", "rightLowerArm", "leftLowerLeg",
                              "rightLowerLeg")], dtype=np.int32),
        "egap": np.zeros(4), "sgap": np.zeros((4, kmax)), "mgap": np.zeros(4),
        "copyp": np.zeros((4, 3)), "hseg": np.zeros((4, kmax, 2)),
        "effseg_s": _segments(bs, settings), "effseg_t": _segments(bt, settings),
        "fstate": new_state(12), "fbuf": np.zeros(3),
        "vnorm_s": np.zeros((bs.vert_joint.shape[0], 3)),
        "vnorm_t": np.zeros((bt.vert_joint.shape[0], 3)),
        "nbr": triangle_neighbors(bs.tris),
        "sub_end": subtree_ends(target.skeleton.parents),
        # One Euro on the targets: min_cutoff [Hz] (0 = off), dt [s], beta, d_cutoff [Hz]
        "fparams": np.array([settings.filter_min_cutoff, 1.0 / 60.0, settings.filter_beta,
                             settings.filter_d_cutoff]),
        # capsules of the left arm (the right hand's "other arm", for the sweep)
        "other_arm": np.array([int(r) in (region_index["leftUpperArm"],
                                          region_index["leftLowerArm"])
                               for r in bs.cap_region], dtype=np.int32),
        "params": np.concatenate([settings.as_array(method),
                                  [bt.height / bs.height, 1.0 / bs.height],
                                  _standing_gaps(source, limbs_s),
                                  _standing_gaps(target, limbs_t)]),
        "ref": np.zeros((4, kmax, 3)), "rloc": np.zeros((4, kmax, 3)),
        "vloc": np.zeros((4, kmax, 3)), "vlen": np.zeros((4, kmax)),
        "coef": np.zeros((4, kmax, max(lmax - 1, 1))),
        "tau": np.zeros((4, kmax)), "lam": np.zeros((4, kmax)), "targets": np.zeros((4, 3)),
    }
    return PairTables(arrays, float(bs.floor_height), float(bt.floor_height),
                      tuple(sorted(common)))
