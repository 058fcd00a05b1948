"""Per performer->avatar pair tables of the IK-based methods, set up once (Python).

The canonical joints both characters map (paths use only those), the component list of each
effector (every head/torso triangle, every limb capsule off the effector's own chain, the
floor for feet), the kinematic path of each component from its attachment joint to the
effector through the canonical tree, the encode buffers, and the four records
(:mod:`egonorm_core.records`) the per-frame kernel :func:`egonorm_core.pair.ego_step` runs on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quat
from ._jit import compiled_entry
from .body import REGION_NAMES, BodyModel
from .character import Character
from .egocentric import COMP_CAP, COMP_FLOOR, COMP_TRI
from .filters import new_state
from .fk import fk_into
from .geometry import triangle_neighbors
from .ik import subtree_ends
from .methods import MethodSettings
from .pair import ego_step
from .records import make_record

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


def canonical_path(start: str, end: str, common: set[str]) -> list[str]:
    """Canonical joints from ``start`` up to the common ancestor, then down to ``end``."""
    up = _ancestors(start, common)
    down = _ancestors(end, common)
    lca = next(a for a in up if a in down)
    return up[: up.index(lca) + 1] + down[: down.index(lca)][::-1]


#: buffers the encoder writes and the decoder reads (shared by avatars of one performer)
ENCODING_BUFFERS = ("ref", "rloc", "vloc", "vlen", "coef", "tau", "lam", "egap", "sgap", "mgap",
                    "hseg", "src_verts", "frames_s", "bounds_s", "spheres_s", "vnorm_s",
                    "seg_len_s")


#: the copy-pose tables and pose buffers a Retargeter binds (see :meth:`PairTables.bind`)
BOUND_ARRAYS = ("src_parents", "src_G", "src_P", "parents", "rot", "trans", "G", "P", "mode",
                "src_index", "C", "rest_rot", "rest_trans", "root_params", "trans_src")


@dataclass(eq=False)
class PairTables:
    """Everything :func:`egonorm_core.pair.ego_step` needs besides the performer's frame.

    ``arrays`` holds every table and buffer by name (the records share their memory);
    :meth:`bind` adds the Retargeter's copy-pose tables and pose buffers and builds the
    performer and avatar records; the encoding and pair records exist from the start.
    """

    arrays: dict[str, NDArray]  # type: ignore[type-arg]
    src_floor: float
    tgt_floor: float
    common: tuple[str, ...]
    encode: bool = True
    records: dict[str, Any] = field(default_factory=dict)
    #: ego_step's compiled entry point for C-contiguous float64 frames (set by step)
    _entry: Any = field(default=None, repr=False)

    def __post_init__(self) -> None:
        a = self.arrays
        self.records["encoding"] = make_record("encoding", {
            "verts": a["src_verts"], "frames": a["frames_s"], "bounds": a["bounds_s"],
            "spheres": a["spheres_s"], "vnorm": a["vnorm_s"], "seg_len": a["seg_len_s"],
            **{k: a[k] for k in ("ref", "rloc", "vloc", "vlen", "coef", "tau", "lam", "egap",
                                 "sgap", "mgap", "hseg")}})
        self.records["pair"] = make_record("pair", {k: a[k] for k in (
            "ncomp", "ctype", "cidx", "plen", "pseg", "seg_s", "seg_t", "seg_vec", "seg_inv",
            "tris", "nbr", "order", "arm_cap", "limb_ratio", "params",
            "fparams")})

    def bind(self, src_hips: int, tgt_hips: int, **arrays: NDArray) -> None:  # type: ignore[type-arg]
        """Attach the Retargeter's copy-pose tables and pose buffers (:data:`BOUND_ARRAYS`,
        by reference) and build the performer and avatar records on them."""
        missing = [k for k in BOUND_ARRAYS if k not in arrays]
        if missing:
            raise ValueError(f"bind: missing {', '.join(missing)}")
        self.arrays.update(arrays)
        a = self.arrays
        self.records["performer"] = make_record("performer", {
            "parents": a["src_parents"], "G": a["src_G"], "P": a["src_P"], "vj": a["src_vj"],
            "vl": a["src_vl"], "capj": a["src_capj"], "ident": a["src_ident"],
            "cap_r": a["cap_r_s"], "capoff": a["capoff_s"], "eff_r": a["eff_r_s"],
            "effseg": a["effseg_s"], "limbs": a["limbs_s"], "floor": self.src_floor})
        self.records["avatar"] = make_record("avatar", {
            **{k: a[k] for k in ("parents", "rot", "trans", "G", "P", "mode", "src_index", "C",
                                 "rest_rot", "rest_trans", "root_params", "trans_src",
                                 "fcorr", "sub_end", "copyp", "targets", "fstate", "fbuf",
                                 "dpart")},
            "src_hips": src_hips, "tgt_hips": tgt_hips, "vj": a["tgt_vj"], "vl": a["tgt_vl"],
            "capj": a["tgt_capj"], "cap_r": a["cap_r_t"], "capoff": a["capoff_t"],
            "eff_r": a["eff_r_t"],
            "effseg": a["effseg_t"], "limbs": a["limbs_t"], "floor": self.tgt_floor,
            "verts": a["tgt_verts"], "frames": a["frames_t"], "bounds": a["bounds_t"],
            "spheres": a["spheres_t"], "vnorm": a["vnorm_t"], "seg_len": a["seg_len_t"]})

    def set_frame_time(self, dt: float) -> None:
        """Seconds between frames, for the optional output filter."""
        if dt > 0:
            self.arrays["fparams"][1] = dt

    def reset_filter(self) -> None:
        """Forget the filter's history (e.g. at a clip's start or a calibration)."""
        self.arrays["fstate"][:] = new_state(12)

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
        self.records["encoding"] = leader.records["encoding"]
        self.encode = False
        self._entry = None

    def step(self, rotations: NDArray[np.float64], translations: NDArray[np.float64]) -> None:
        """Run :func:`egonorm_core.pair.ego_step` on one performer frame (local rotations
        (Js, 4), translations (Js, 3) [m]); the result is in the bound avatar buffers.

        C-contiguous float64 frames go straight to the kernel's compiled entry point (the
        records' types never change); anything else through the dispatcher."""
        r = self.records
        args = (rotations, translations, r["performer"], r["encoding"], r["avatar"],
                r["pair"], self.encode)
        if self._entry is not None and _plain_frame(rotations) and _plain_frame(translations):
            self._entry(*args)
            return
        ego_step(*args)
        if _plain_frame(rotations) and _plain_frame(translations):
            self._entry = compiled_entry(ego_step, args)


_F64 = np.dtype(np.float64)


def _plain_frame(a: Any) -> bool:
    """A C-contiguous 2-d float64 numpy array (the type the entry point is compiled for)."""
    return (type(a) is np.ndarray and a.dtype is _F64 and a.ndim == 2
            and a.flags.c_contiguous)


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


def _capsules(ch: Character, body: BodyModel, settings: MethodSettings, side: str
              ) -> dict[str, NDArray]:  # type: ignore[type-arg]
    """The pair's capsule tables of one character (``side`` "s" performer, "t" avatar): the
    body model's capsules, then one per hand from the wrist along the hand segment, with the
    hand radius. ``capj`` (K, 2) axis joints (a hand's both the wrist), ``cap_r`` (K,) [m],
    ``capoff`` (K, 4): the end's offset (unit direction in the start joint's frame, length
    [m]; length 0: the end is the second joint), see :func:`~egonorm_core.geometry.capsule_ends`.
    """
    seg = _segments(body, settings)
    hands = [ch.humanoid.index(n) for n in EFFECTORS[:2]]
    j0 = np.concatenate([body.cap_j0, hands])
    j1 = np.concatenate([body.cap_j1, hands])
    off = np.zeros((j0.shape[0], 4))
    off[-2:] = seg[:2]
    side_key = "src" if side == "s" else "tgt"
    return {f"{side_key}_capj": np.ascontiguousarray(np.stack([j0, j1], 1), dtype=np.int32),
            f"cap_r_{side}": np.concatenate([body.cap_radius, [body.hand_radius] * 2]
                                            ).astype(np.float64),
            f"capoff_{side}": np.ascontiguousarray(off)}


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
    # the pair's capsules: the body model's, then each hand's (wrist to fingertips, see
    # _capsules), which the other hand relates to
    kmax = n_tri + n_cap + 2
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
        if e < 2 and settings.hand_contact:
            lst.append((COMP_CAP, n_cap + 1 - e, canonical_path(EFFECTORS[1 - e], eff, common)))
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
        **_capsules(source, bs, settings, "s"), **_capsules(target, bt, settings, "t"),
        "src_ident": quat.identity(source.skeleton.num_joints),
        "tgt_vj": bt.vert_joint.astype(np.int32), "tgt_vl": np.ascontiguousarray(bt.vert_local),
        "tgt_verts": np.zeros((bt.vert_joint.shape[0], 3)),
        "tris": np.ascontiguousarray(bs.tris, dtype=np.int32),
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
        # the decode's per-frame triangle share per effector (NaN: not yet this frame)
        "dpart": np.full((4, 4), np.nan),
        "vnorm_s": np.zeros((bs.vert_joint.shape[0], 3)),
        "vnorm_t": np.zeros((bt.vert_joint.shape[0], 3)),
        "nbr": triangle_neighbors(bs.tris),
        "sub_end": subtree_ends(target.skeleton.parents),
        # One Euro on the targets: min_cutoff [Hz] (0 = off), dt [s], beta, d_cutoff [Hz]
        "fparams": np.array([settings.filter_min_cutoff, 1.0 / 60.0, settings.filter_beta,
                             settings.filter_d_cutoff]),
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
