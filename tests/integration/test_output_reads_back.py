"""Output written by egonorm reads back in egonorm and in three.js with the same humanoid map
and pose, whatever rig is the target: every corpus clip (``../shared/mocap``; its distinct
rigs) and the bundled skeletons. A rig that keeps its bone lengths in per-joint position
channels (Bandai Namco) used to come back with zero OFFSETs that the humanoid map could not
read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import load_character, performer_from_clip
from test_threejs_bvhloader import TOLERANCE_M, _load_with_three, _need_node

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.bvh_motion import motion_to_clip
from egonorm_core.bvh_write import depth_first_order, write_bvh
from egonorm_core.fk import forward
from egonorm_core.humanoid import find_humanoid_map
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "mocap"
CLIP = REPO / "tests" / "data" / "cmu_74_12_thinker.bvh"
BUNDLED = sorted((REPO / "tests" / "data" / "skeletons").glob("*.bvh"))
BUNDLED = [p for p in BUNDLED if p.stem != "quadruped"]


def _rigs() -> list[Path]:
    """One corpus clip per distinct rig (joint names), the bundled humanoid skeletons."""
    seen: dict[tuple[str, ...], Path] = {}
    for p in sorted(SHARED.glob("*.bvh")) if SHARED.is_dir() else []:
        seen.setdefault(tuple(read_bvh(p).names), p)
    return list(seen.values())


CORPUS_RIGS = _rigs()


def _round_trip(target_path: Path, tmp_path: Path) -> tuple[object, Path, np.ndarray]:
    clip = read_bvh(CLIP)
    motion, _, _ = clip_to_motion(clip)
    motion = Motion(motion.skeleton, motion.rotations[::40], motion.translations[::40],
                    motion.frame_time * 40)
    target = load_character(str(target_path))
    out = Retargeter(performer_from_clip(clip, name=CLIP.stem), target, "egonorm").run(motion)
    path = tmp_path / f"{target_path.stem}_out.bvh"
    path.write_text(write_bvh(motion_to_clip(out, scale=target.unit_scale,
                                             orders=target.rotation_orders)), encoding="utf-8")
    back, _, _ = clip_to_motion(read_bvh(path), target.unit_scale)
    # the same joints, the same humanoid map, the same pose
    assert back.skeleton.names == target.skeleton.names
    hm = find_humanoid_map(back.skeleton)
    want = {k: target.skeleton.names[j] for k, j in target.humanoid.joints.items()}
    got = {k: back.skeleton.names[j] for k, j in hm.joints.items()}
    assert got == want, f"{target_path.name}: humanoid map differs on read-back"
    expected = forward(out)[1]
    err = np.abs(forward(back)[1] - expected).max()
    assert err < 1e-6, f"{target_path.name}: read-back pose differs by {err * 1e3:.4f} mm"
    return target, path, expected


@pytest.mark.parametrize("rig", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_bundled_rig_as_target_reads_back(tmp_path: Path, rig: Path) -> None:
    _round_trip(rig, tmp_path)


@pytest.mark.skipif(not CORPUS_RIGS, reason="shared mocap corpus (../shared/mocap) absent")
@pytest.mark.parametrize("rig", CORPUS_RIGS, ids=[p.stem for p in CORPUS_RIGS])
def test_corpus_rig_as_target_reads_back_in_egonorm_and_three(tmp_path: Path,
                                                             rig: Path) -> None:
    target, path, expected = _round_trip(rig, tmp_path)
    node = _need_node()
    names = target.skeleton.names
    direct = any(":" in n for n in names)   # three's PropertyBinding refuses ':' in names
    got = _load_with_three(node, path, direct=direct)
    order = depth_first_order(target.skeleton.parents)
    positions = np.asarray(got["positions"]) * target.unit_scale
    err = np.abs(positions - expected[:, order]).max()
    assert err < TOLERANCE_M, f"{rig.name}: three.js disagrees by {err * 1e3:.4f} mm"
