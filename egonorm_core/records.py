"""The per-frame kernel's records: the performer, its encoding, the avatar, the pair's tables.

The IK-based methods' one jitted entry point (:func:`egonorm_core.pair.ego_step`) takes four
records instead of some eighty positional arrays, in the spirit of MuJoCo's ``mjModel`` /
``mjData`` split: tables built once, buffers written every frame. Each record is a numba
``structref`` whose fields are the numpy arrays the Python side also holds (the same memory:
a kernel's writes are visible in the arrays and the other way round), so a call dispatches
four arguments instead of eighty (~1 us each under load instead of ~12 us for them all).

- :data:`PERFORMER`: the performer's skeleton, its posed buffers (``G``, ``P``) and body
  tables (mesh vertex attachment, capsules with their end offsets, effector radii and
  segments, limbs, floor).
- :data:`ENCODING`: what the encoder writes and the decoder reads (the performer's posed
  mesh and the per-component encoding); shared by every avatar of one performer.
- :data:`AVATAR`: the avatar's skeleton, pose buffers, copy-pose tables, body tables and
  per-frame work buffers.
- :data:`PAIR`: the pair's component tables, kinematic paths and settings.

The field names and shapes are documented with :func:`egonorm_core.pair.build_pair_tables`
(the arrays dict) and :class:`egonorm_core.retarget.Retargeter`. With ``NUMBA_DISABLE_JIT=1``
a record is a plain namespace with the same attributes.

The constructors are written out field by field (not generated), so that numba can cache
them: a generated function has no source file to cache against.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numba
import numpy as np
from numba import types
from numba.experimental import structref

from ._jit import njit

_F1 = types.float64[::1]
_F2 = types.float64[:, ::1]
_F3 = types.float64[:, :, ::1]
_I1 = types.int32[::1]
_I2 = types.int32[:, ::1]
_I3 = types.int32[:, :, ::1]


@structref.register
class RecordType(types.StructRef):
    """The numba type of every record (the field list makes the concrete type)."""

    def preprocess_fields(self, fields: Any) -> Any:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class Record(structref.StructRefProxy):  # type: ignore[misc]
    """Python handle of a record (fields are read and written inside kernels)."""


structref.define_boxing(RecordType, Record)

PERFORMER_FIELDS: tuple[tuple[str, Any], ...] = (
    ("parents", _I1), ("G", _F2), ("P", _F2), ("vj", _I1), ("vl", _F2), ("capj", _I2),
    ("ident", _F2), ("cap_r", _F1), ("capoff", _F2), ("eff_r", _F1), ("effseg", _F2),
    ("limbs", _I2), ("floor", types.float64))
ENCODING_FIELDS: tuple[tuple[str, Any], ...] = (
    ("verts", _F2), ("frames", _F2), ("bounds", _F1), ("spheres", _F2), ("vnorm", _F2),
    ("seg_len", _F1), ("ref", _F3), ("rloc", _F3), ("vloc", _F3), ("vlen", _F2),
    ("coef", _F3), ("tau", _F2), ("lam", _F2), ("egap", _F1), ("sgap", _F2), ("mgap", _F1),
    ("hseg", _F3))
AVATAR_FIELDS: tuple[tuple[str, Any], ...] = (
    ("parents", _I1), ("rot", _F2), ("trans", _F2), ("G", _F2), ("P", _F2), ("mode", _I1),
    ("src_index", _I1), ("C", _F2), ("rest_rot", _F2), ("rest_trans", _F2),
    ("src_hips", types.int64), ("tgt_hips", types.int64), ("root_params", _F1),
    ("trans_src", _I1), ("vj", _I1), ("vl", _F2), ("capj", _I2), ("cap_r", _F1),
    ("capoff", _F2), ("eff_r", _F1), ("effseg", _F2), ("limbs", _I2), ("floor", types.float64),
    ("fcorr", _F2), ("sub_end", _I1), ("verts", _F2), ("frames", _F2), ("bounds", _F1),
    ("spheres", _F2), ("vnorm", _F2), ("seg_len", _F1), ("copyp", _F2), ("targets", _F2),
    ("fstate", _F2), ("fbuf", _F1), ("dpart", _F2))
PAIR_FIELDS: tuple[tuple[str, Any], ...] = (
    ("ncomp", _I1), ("ctype", _I2), ("cidx", _I2), ("plen", _I2), ("pseg", _I3),
    ("seg_s", _I2), ("seg_t", _I2), ("seg_vec", _F2), ("seg_inv", _F1), ("tris", _I2),
    ("nbr", _I2), ("order", _I1), ("arm_cap", _I1),
    ("limb_ratio", _F1), ("params", _F1), ("fparams", _F1))

#: ``structref.new`` (an intrinsic: typed for mypy as needing its typing context)
_new: Any = structref.new

PERFORMER = RecordType(list(PERFORMER_FIELDS))
ENCODING = RecordType(list(ENCODING_FIELDS))
AVATAR = RecordType(list(AVATAR_FIELDS))
PAIR = RecordType(list(PAIR_FIELDS))


@njit
def _new_performer(parents: Any, G: Any, P: Any, vj: Any, vl: Any, capj: Any, ident: Any,
                   cap_r: Any, capoff: Any, eff_r: Any, effseg: Any, limbs: Any,
                   floor: Any) -> Any:
    r: Any = _new(PERFORMER)
    r.parents = parents
    r.G = G
    r.P = P
    r.vj = vj
    r.vl = vl
    r.capj = capj
    r.ident = ident
    r.cap_r = cap_r
    r.capoff = capoff
    r.eff_r = eff_r
    r.effseg = effseg
    r.limbs = limbs
    r.floor = floor
    return r


@njit
def _new_encoding(verts: Any, frames: Any, bounds: Any, spheres: Any, vnorm: Any,
                  seg_len: Any, ref: Any, rloc: Any, vloc: Any, vlen: Any, coef: Any, tau: Any,
                  lam: Any, egap: Any, sgap: Any, mgap: Any, hseg: Any) -> Any:
    r: Any = _new(ENCODING)
    r.verts = verts
    r.frames = frames
    r.bounds = bounds
    r.spheres = spheres
    r.vnorm = vnorm
    r.seg_len = seg_len
    r.ref = ref
    r.rloc = rloc
    r.vloc = vloc
    r.vlen = vlen
    r.coef = coef
    r.tau = tau
    r.lam = lam
    r.egap = egap
    r.sgap = sgap
    r.mgap = mgap
    r.hseg = hseg
    return r


@njit
def _new_avatar(parents: Any, rot: Any, trans: Any, G: Any, P: Any, mode: Any, src_index: Any,
                C: Any, rest_rot: Any, rest_trans: Any, src_hips: Any, tgt_hips: Any,
                root_params: Any, trans_src: Any, vj: Any, vl: Any, capj: Any, cap_r: Any,
                capoff: Any, eff_r: Any, effseg: Any, limbs: Any, floor: Any, fcorr: Any,
                sub_end: Any,
                verts: Any, frames: Any, bounds: Any, spheres: Any, vnorm: Any, seg_len: Any,
                copyp: Any, targets: Any, fstate: Any, fbuf: Any, dpart: Any) -> Any:
    r: Any = _new(AVATAR)
    r.parents = parents
    r.rot = rot
    r.trans = trans
    r.G = G
    r.P = P
    r.mode = mode
    r.src_index = src_index
    r.C = C
    r.rest_rot = rest_rot
    r.rest_trans = rest_trans
    r.src_hips = src_hips
    r.tgt_hips = tgt_hips
    r.root_params = root_params
    r.trans_src = trans_src
    r.vj = vj
    r.vl = vl
    r.capj = capj
    r.cap_r = cap_r
    r.capoff = capoff
    r.eff_r = eff_r
    r.effseg = effseg
    r.limbs = limbs
    r.floor = floor
    r.fcorr = fcorr
    r.sub_end = sub_end
    r.verts = verts
    r.frames = frames
    r.bounds = bounds
    r.spheres = spheres
    r.vnorm = vnorm
    r.seg_len = seg_len
    r.copyp = copyp
    r.targets = targets
    r.fstate = fstate
    r.fbuf = fbuf
    r.dpart = dpart
    return r


@njit
def _new_pair(ncomp: Any, ctype: Any, cidx: Any, plen: Any, pseg: Any, seg_s: Any, seg_t: Any,
              seg_vec: Any, seg_inv: Any, tris: Any, nbr: Any, order: Any, arm_cap: Any,
              limb_ratio: Any, params: Any, fparams: Any) -> Any:
    r: Any = _new(PAIR)
    r.ncomp = ncomp
    r.ctype = ctype
    r.cidx = cidx
    r.plen = plen
    r.pseg = pseg
    r.seg_s = seg_s
    r.seg_t = seg_t
    r.seg_vec = seg_vec
    r.seg_inv = seg_inv
    r.tris = tris
    r.nbr = nbr
    r.order = order
    r.arm_cap = arm_cap
    r.limb_ratio = limb_ratio
    r.params = params
    r.fparams = fparams
    return r


_CONSTRUCTORS = {"performer": (_new_performer, PERFORMER_FIELDS),
                 "encoding": (_new_encoding, ENCODING_FIELDS),
                 "avatar": (_new_avatar, AVATAR_FIELDS),
                 "pair": (_new_pair, PAIR_FIELDS)}


def _checked(kind: str, name: str, typ: Any, value: Any) -> Any:
    """``value`` as the field's exact type: C-contiguous arrays of its dtype and rank, or a
    Python scalar; a wrong rank is a ValueError naming the record and the field."""
    if isinstance(typ, types.Array):
        arr = np.asarray(value)
        if arr.ndim != typ.ndim:
            raise ValueError(f"{kind} record field {name!r}: expected {typ.ndim} dimensions, "
                             f"got shape {arr.shape}")
        if arr.dtype != np.dtype(str(typ.dtype)) or not arr.flags.c_contiguous:
            raise ValueError(f"{kind} record field {name!r}: expected a C-contiguous "
                             f"{typ.dtype} array, got {arr.dtype} "
                             f"({'' if arr.flags.c_contiguous else 'not '}contiguous); the "
                             "kernel writes through it, so it is not converted")
        return arr
    return float(value) if typ == types.float64 else int(value)


def make_record(kind: str, fields: Mapping[str, Any]) -> Any:
    """A record of ``kind`` ("performer", "encoding", "avatar", "pair") from a mapping of its
    field names to arrays (kept by reference: the record shares their memory) and scalars.

    Raises:
        ValueError: a field is missing, unknown, or not of its exact type (arrays are never
            copied, so that the kernel's writes reach the caller's arrays).
    """
    ctor, spec = _CONSTRUCTORS[kind]
    names = [n for n, _ in spec]
    missing = [n for n in names if n not in fields]
    extra = sorted(set(fields) - set(names))
    if missing or extra:
        raise ValueError(f"{kind} record: missing {missing}, unknown {extra}")
    values = [_checked(kind, n, t, fields[n]) for n, t in spec]
    if getattr(numba.config, "DISABLE_JIT", False):
        return SimpleNamespace(**dict(zip(names, values, strict=True)))
    make: Any = ctor
    return make(*values)


__all__ = ["ENCODING", "ENCODING_FIELDS", "AVATAR", "AVATAR_FIELDS", "PAIR", "PAIR_FIELDS",
           "PERFORMER", "PERFORMER_FIELDS", "Record", "RecordType", "make_record"]
