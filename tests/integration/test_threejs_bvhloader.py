"""A real consumer reads our BVH: three.js's own BVHLoader (in node) agrees with egonorm's FK.

The BVH is written by the CLI (``egonorm retarget``); ``js/load_bvh.mjs`` loads it with
``three/examples/jsm/loaders/BVHLoader.js``, plays it with an ``AnimationMixer`` and prints
every bone's world position at every frame. BVHLoader *adds* position channels to the OFFSET;
egonorm writes position channels on the root only, with a zero root OFFSET, so both readings
must agree to float32 precision (three stores keyframe values as float32).

Skips when ``node`` or ``clients/web/node_modules/three`` is missing, except under
``CI=true``, where that is a failure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from egonorm_cli.cli import main
from egonorm_server.characters import load_character, performer_from_clip

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.bvh_write import depth_first_order
from egonorm_core.fk import forward
from egonorm_core.retarget import Retargeter

REPO = Path(__file__).resolve().parents[2]
THREE_DIR = REPO / "clients" / "web" / "node_modules" / "three"
LOADER = THREE_DIR / "examples" / "jsm" / "loaders" / "BVHLoader.js"
SCRIPT = Path(__file__).resolve().parent / "js" / "load_bvh.mjs"
CLIP = REPO / "tests" / "data" / "cmu_74_12_thinker.bvh"
MIXAMO = REPO / "tests" / "data" / "skeletons" / "mixamo.bvh"

#: 0.1 mm, in metres.
TOLERANCE_M = 1e-4


def _need_node() -> str:
    node = shutil.which("node")
    missing = []
    if node is None:
        missing.append("`node` is not on PATH")
    if not LOADER.is_file():
        missing.append(f"{LOADER} is missing (run `npm install` in clients/web)")
    if missing:
        reason = "three.js BVHLoader check needs node and three: " + "; ".join(missing)
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason + " (CI=true: this must not be skipped)")
        pytest.skip(reason)
    assert node is not None
    return node


def _load_with_three(node: str, path: Path, direct: bool) -> dict[str, Any]:
    frames = ",".join(map(str, range(read_bvh(path).num_frames)))
    cmd = [node, str(SCRIPT), str(path), "--three", str(THREE_DIR), "--frames", frames]
    proc = subprocess.run(cmd + (["--direct"] if direct else []), capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, f"node failed:\n{proc.stderr}"
    assert "THREE." not in proc.stderr, proc.stderr[:2000]   # loader or binding warnings
    result: dict[str, Any] = json.loads(proc.stdout)
    return result


@pytest.mark.parametrize("target", ["adult", "ogre", "mixamo-cm"])
def test_threejs_bvhloader_matches_egonorm_fk(tmp_path: Path, target: str) -> None:
    node = _need_node()
    spec = str(MIXAMO) if target == "mixamo-cm" else target
    out = tmp_path / f"{target}.bvh"
    assert main(["retarget", str(CLIP), "--target", spec, "-o", str(out), "--quiet",
                 "--performer-body", "typical"]) == 0

    # egonorm's own answer: the same retargeting, in memory, through egonorm's FK
    clip = read_bvh(CLIP)
    motion, _scale, _reason = clip_to_motion(clip)
    character = load_character(spec)
    rt = Retargeter(performer_from_clip(clip, name=CLIP.stem), character, "egonorm")
    expected_m = forward(rt.run(motion))[1]
    order = depth_first_order(character.skeleton.parents)
    expected = expected_m[:, order] / character.unit_scale   # file units, file joint order

    # Mixamo joint names contain ':', which three's PropertyBinding refuses ("No target node
    # found for track"): an AnimationMixer leaves such a skeleton in its OFFSET pose. That is
    # three's naming rule, not the file's; read those tracks' values directly instead.
    got = _load_with_three(node, out, direct=target == "mixamo-cm")
    names = [character.skeleton.names[j] for j in order]
    for name, is_end, three_name in zip(names, character.skeleton.is_end[order], got["names"],
                                        strict=True):
        assert three_name == ("ENDSITE" if is_end else name)
    assert got["num_frames"] == motion.num_frames
    assert got["frame_time"] == pytest.approx(clip.frame_time, rel=1e-6)
    positions = np.asarray(got["positions"])
    assert positions.shape == expected.shape
    err_m = np.abs(positions - expected).max() * character.unit_scale
    assert err_m < TOLERANCE_M, f"max joint position difference {err_m * 1e3:.4f} mm"
    if target == "mixamo-cm":   # the file really is in the avatar's units (cm), not metres
        assert 50 < np.ptp(positions[0, :, 1]) < 250
