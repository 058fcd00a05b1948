"""The egocentric method: Eq. 1, tau > 0, kernels vs the numpy reference, self and scaled
retargeting on real clips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import load_character, performer_from_clip

from egonorm_core import body as B
from egonorm_core import egocentric as eg
from egonorm_core import geometry as geo
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.egocentric_ref import decode_ref, encode_ref
from egonorm_core.methods import MethodSettings
from egonorm_core.retarget import Retargeter

DATA = Path(__file__).resolve().parents[1] / "data"
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "mocap"


@pytest.fixture(scope="module")
def thinker():
    clip = read_bvh(DATA / "cmu_74_12_thinker.bvh")
    motion, _, _ = clip_to_motion(clip)
    return motion, performer_from_clip(clip, "auto", None, name="thinker")


def _encoded(rt: Retargeter, rot: np.ndarray, trans: np.ndarray) -> dict:
    rt.step(rot, trans)
    assert rt.tables is not None
    return rt.tables.arrays


def _paths(a: dict, e: int) -> list[list[int]]:
    """Joint index paths (source skeleton) of each component of effector e."""
    out = []
    for k in range(a["ncomp"][e]):
        n = a["plen"][e, k]
        segs = a["seg_s"][a["pseg"][e, k, : n - 1]]
        out.append([int(segs[0, 0])] + [int(s[1]) for s in segs])
    return out


def _decode(a: dict, tgt, e: int, G: np.ndarray, P: np.ndarray, verts: np.ndarray,
            frames: np.ndarray, seg_len: np.ndarray, tau_floor: float,
            part: np.ndarray) -> np.ndarray:
    """The kernel's decode of effector e on the avatar pose (G, P) from the tables ``a``."""
    return np.array(eg.decode_effector(
        e, G, P, a["fcorr"], verts, tgt.body.tris.astype(np.int32), frames,
        a["tgt_capj"][:, 0].copy(), a["tgt_capj"][:, 1].copy(), a["cap_r_t"], a["capoff_t"],
        tgt.body.floor_height, a["limbs_t"][:, 2].copy(), a["ncomp"], a["ctype"], a["cidx"],
        a["plen"], a["pseg"], seg_len, a["ref"], a["rloc"], a["vloc"], a["vlen"], a["coef"],
        a["tau"], a["lam"], True, tau_floor, a["eff_r_t"][e],
        a["params"][eg.P_FLOOR_GAP_T + e], a["effseg_t"], a["hseg"], a["effseg_s"][e, 3],
        part))


def test_eq1_identity_and_tau_positive_on_real_frames(thinker) -> None:
    motion, perf = thinker
    rt = Retargeter(perf, load_character("ogre"), "egonorm")
    src_verts = np.empty((perf.body.vert_joint.shape[0], 3))
    for f in range(0, motion.num_frames, 10):
        a = _encoded(rt, motion.rotations[f], motion.translations[f])
        G, P = rt.source_world
        B.place_vertices_into(a["src_vj"], a["src_vl"], G, P, src_verts)
        ident = a["src_ident"]
        for e in range(4):
            pe = P[a["limbs_s"][e, 2]]
            for k, path in enumerate(_paths(a, e)):
                x = np.array(eg.reference_point(
                    G, P, ident, src_verts, a["tris"], a["src_capj"][:, 0].copy(),
                    a["src_capj"][:, 1].copy(), a["cap_r_s"], a["capoff_s"], rt.tables.src_floor,
                    a["ctype"][e, k], a["cidx"][e, k], a["ref"][e, k], a["rloc"][e, k], *pe))
                v = pe - x
                segs = np.diff(P[path], axis=0)
                x_j0 = x - P[path[0]]
                assert np.allclose(v, segs.sum(0) - x_j0, atol=1e-12)  # Eq. 1
                assert path[-1] == a["limbs_s"][e, 2]
                assert a["tau"][e, k] > 0.0  # Eq. 3, tau > 0 always
            assert np.isclose(a["lam"][e, : a["ncomp"][e]].sum(), 1.0)
            assert np.all(a["lam"][e, : a["ncomp"][e]] >= 0.0)


@pytest.mark.parametrize("target", ["child", "ogre", "longarms"])
def test_kernels_equal_numpy_reference(thinker, target: str) -> None:
    motion, perf = thinker
    tgt = load_character(target)
    settings = MethodSettings()
    rt = Retargeter(perf, tgt, "egonorm", settings)
    for f in (0, 120, 240):
        a = _encoded(rt, motion.rotations[f], motion.translations[f])
        G, P = rt.source_world
        src_verts = B.body_world(perf.body, G, P)
        # the avatar in its copy pose (the decode's input for the first effector)
        rt._step_copy(motion.rotations[f], motion.translations[f])
        Gt, Pt = rt.pose.world_rotations.copy(), rt.pose.world_positions.copy()
        tgt_verts = B.body_world(tgt.body, Gt, Pt)
        # the pair's capsules: the body model's and the two hands'
        caps_s, caps_t = a["src_capj"], a["tgt_capj"]
        for e in range(4):
            comps = np.stack([a["ctype"][e, : a["ncomp"][e]], a["cidx"][e, : a["ncomp"][e]]], 1)
            paths = _paths(a, e)
            eff_r = a["eff_r_s"][e]
            ref = encode_ref(e, G, P, src_verts, perf.body.tris, caps_s, a["cap_r_s"],
                             perf.body.floor_height, int(a["limbs_s"][e, 2]), eff_r, comps,
                             paths, settings.importance_power, settings.proximity_eps,
                             settings.orientation_floor, settings.tau_floor,
                             settings.surface_gap, a["params"][eg.P_FLOOR_GAP_S + e],
                             a["effseg_s"][e], a["capoff_s"])
            n = a["ncomp"][e]
            for name in ("ref", "vloc", "vlen", "tau", "lam"):
                got = a[name][e, :n]
                assert np.allclose(got, getattr(ref, name), rtol=1e-9, atol=1e-9), name
            assert np.allclose(a["hseg"][e, :n, 0], ref.hs, atol=1e-9)
            assert np.allclose(a["hseg"][e, :n, 1], ref.hc, atol=1e-9)
            cap = a["ctype"][e, :n] == eg.COMP_CAP
            assert np.allclose(a["rloc"][e, :n][cap], ref.rloc[cap], atol=1e-9)
            lp = min(ref.coef.shape[1], a["coef"].shape[2])
            assert np.allclose(a["coef"][e, :n, :lp], ref.coef[:, :lp], atol=1e-9)
            # decode on the avatar's copy pose
            inv = {int(j): nm for nm, j in perf.humanoid.joints.items()}
            paths_t = [[tgt.humanoid.index(inv[j]) for j in p] for p in paths]
            want = decode_ref(ref, Gt, Pt, a["fcorr"], tgt_verts, tgt.body.tris, caps_t,
                              a["cap_r_t"], tgt.body.floor_height,
                              int(a["limbs_t"][e, 2]), comps, paths_t, True,
                              settings.tau_floor, a["eff_r_t"][e],
                              a["params"][eg.P_FLOOR_GAP_T + e], a["effseg_t"][e],
                              a["effseg_s"][e, 3], a["capoff_t"])
            frames_t = np.empty((tgt.body.tris.shape[0], 9))
            geo.triangle_frames_into(tgt_verts, tgt.body.tris.astype(np.int32), frames_t)
            seg_vec = np.empty_like(a["seg_vec"])
            seg_len = np.empty(seg_vec.shape[0])
            eg.segments_into(Pt, a["seg_t"], seg_vec, seg_len, np.empty(seg_vec.shape[0]))
            part = np.full((4, 4), np.nan)

            def decode(G: np.ndarray, P: np.ndarray, part: np.ndarray, e: int = e,
                       seg_len: np.ndarray = seg_len, frames_t: np.ndarray = frames_t,
                       verts: np.ndarray = tgt_verts, a: dict = a) -> np.ndarray:
                return _decode(a, tgt, e, G, P, verts, frames_t, seg_len, settings.tau_floor,
                               part)

            got = decode(Gt, Pt, part)
            assert np.allclose(got, want, atol=1e-9)
            assert not np.isnan(part[e]).any()  # the triangles' share is kept
            # a second decode in the same frame reuses it: the same target, also after the
            # limbs moved (the IK between the sweep's decodes; the mesh stays as it was)
            assert np.allclose(decode(Gt, Pt, part), got, rtol=0, atol=1e-12)
            Gm, Pm = Gt.copy(), Pt.copy()
            Pm[a["limbs_t"][1 - e % 2, 1]] += [0.05, -0.03, 0.02]  # the other arm's elbow
            Gm[a["limbs_t"][e, 2]] = Gt[a["limbs_t"][e, 0]]  # this hand's turn
            fresh = np.full((4, 4), np.nan)
            assert np.allclose(decode(Gm, Pm, part), decode(Gm, Pm, fresh), rtol=0, atol=1e-12)


