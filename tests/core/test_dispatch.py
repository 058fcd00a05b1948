"""The per-frame step's fast call: the compiled entry point gives what the dispatcher gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from egonorm_server.characters import load_character, performer_from_clip

from egonorm_core._jit import compiled_entry
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.pair import ego_step
from egonorm_core.retarget import Retargeter

DATA = Path(__file__).resolve().parents[2] / "egonorm_core" / "data"


def test_entry_point_step_equals_dispatcher_step() -> None:
    clip = read_bvh(DATA / "cmu_143_35_macarena.bvh")
    motion, _, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", None, name="macarena")
    fast = Retargeter(perf, load_character("ogre"), "egonorm")
    slow = Retargeter(perf, load_character("ogre"), "egonorm")
    fast.warmup()
    slow.warmup()
    assert fast.tables is not None and slow.tables is not None
    assert fast.tables._entry is not None  # the fast path is taken after the first step
    rs = slow.tables.records
    rot = np.ascontiguousarray(motion.rotations)
    trans = np.ascontiguousarray(motion.translations)
    for f in range(0, motion.num_frames, 9):
        got = fast.step(rot[f], trans[f]).world_positions.copy()
        ego_step(rot[f], trans[f], rs["performer"], rs["encoding"], rs["avatar"], rs["pair"],
                 True)
        assert np.array_equal(got, slow.pose.world_positions)
    # a frame the entry point is not compiled for (not C-contiguous) takes the dispatcher
    f = 40
    want = fast.step(rot[f], trans[f]).world_positions.copy()
    strided = np.asfortranarray(rot[f])
    assert not strided.flags.c_contiguous
    assert np.array_equal(fast.step(strided, trans[f]).world_positions, want)


def test_compiled_entry_of_a_plain_function_is_none() -> None:
    def plain(x: float) -> float:
        return x

    assert compiled_entry(plain, (1.0,)) is None
