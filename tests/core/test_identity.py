"""Exact where nothing needs changing (METHOD.md §4, docs/method.md "relative relaxation").

Onto the performer's own skeleton egonorm reproduces every joint of every frame within 1 mm,
and onto a uniformly scaled copy of it (scale k) within k x 1 mm: on the bundled clips always,
and on every clip of the shared corpus (../shared/mocap) where it is present. No frame is
excluded, penetrating ones included: the relaxations only act on what the avatar does beyond
what the performer does to its own body.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import _calibration, performer_from_clip

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import character_from_motion
from egonorm_core.fk import forward
from egonorm_core.methods import MethodSettings
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
SHARED = ROOT.parent / "shared" / "mocap"
BUNDLED = [DATA / "cmu_74_12_thinker.bvh", DATA / "cmu_141_18_peekaboo.bvh",
           ROOT / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"]
CORPUS = sorted(SHARED.glob("*.bvh")) if SHARED.is_dir() else []
TOL = 1e-3  # metres, per unit of scale


def _check(path: Path, method: str = "egonorm", scales: tuple[float, ...] = (0.6, 1.7),
           settings: MethodSettings | None = None) -> None:
    clip = read_bvh(path)
    motion, _, _ = clip_to_motion(clip)
    perf = performer_from_clip(clip, "auto", None, name=path.stem)
    want = forward(motion)[1]
    got = forward(Retargeter(perf, perf, method, settings).run(motion))[1]
    err = np.linalg.norm(got - want, axis=2)
    f, j = np.unravel_index(int(err.argmax()), err.shape)
    assert err.max() <= TOL, (f"{path.name} onto itself ({method}): joint "
                              f"{perf.skeleton.names[j]} frame {f} moved {err.max() * 1e3:.2f} mm")
    frame = _calibration(motion, None, None)
    for k in scales:
        scaled = Motion(motion.skeleton.scaled(k), motion.rotations, motion.translations * k,
                        motion.frame_time)
        big = character_from_motion("scaled", scaled, perf.unit_scale * k, frame)
        out = forward(Retargeter(perf, big, method, settings).run(motion))[1]
        err = np.linalg.norm(out - k * want, axis=2)
        f, j = np.unravel_index(int(err.argmax()), err.shape)
        assert err.max() <= TOL * k, (
            f"{path.name} onto itself x{k} ({method}): joint {perf.skeleton.names[j]} frame {f} "
            f"off by {err.max() * 1e3:.2f} mm (bound {TOL * k * 1e3:.2f} mm)")


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_clip_onto_its_own_skeleton(path: Path) -> None:
    _check(path)


def test_rd_is_exact_on_its_own_skeleton_too() -> None:
    # rd keeps unnormalized vectors, so only the performer's own size is exact
    _check(BUNDLED[0], "rd", scales=())


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_segment_relax_is_exact_too(path: Path) -> None:
    # the capsule relaxation's reference point moves along the hand; still nothing to undo
    _check(path, settings=MethodSettings(segment_relax=True, push_soft=0.003))


@pytest.mark.skipif(not CORPUS, reason="shared mocap corpus (../shared/mocap) absent")
@pytest.mark.parametrize("path", CORPUS, ids=[p.name for p in CORPUS])
def test_corpus_clip_onto_its_own_skeleton(path: Path) -> None:
    _check(path)
