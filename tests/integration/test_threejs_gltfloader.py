"""A real consumer reads our avatar files the same way: three.js's GLTFLoader with
@pixiv/three-vrm's VRMLoaderPlugin (in node, ``js/load_gltf.mjs``) gives every skeleton
joint of the rest pose where egonorm's reader and FK put it (within 0.1 mm, after undoing
the VRM 0.x half turn), and three-vrm reads the same humanoid bone -> node map.

Skips when ``node`` or the viewer's npm packages are missing, except under ``CI=true``,
where that is a failure.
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
from avatar_builder import write_avatar

from egonorm_core.character import _world
from egonorm_core.gltf import read_avatar

REPO = Path(__file__).resolve().parents[2]
WEB = REPO / "clients" / "web"
NEEDED = [WEB / "node_modules" / "three" / "examples" / "jsm" / "loaders" / "GLTFLoader.js",
          WEB / "node_modules" / "@pixiv" / "three-vrm" / "lib" / "three-vrm.module.js"]
SCRIPT = Path(__file__).resolve().parent / "js" / "load_gltf.mjs"
#: 0.1 mm, in metres.
TOLERANCE_M = 1e-4


def _need_node() -> str:
    node = shutil.which("node")
    missing = [] if node else ["`node` is not on PATH"]
    missing += [f"{p} is missing (run `npm install` in clients/web)" for p in NEEDED
                if not p.is_file()]
    if missing:
        reason = "three.js GLTFLoader check needs node, three and three-vrm: " + "; ".join(missing)
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason + " (CI=true: this must not be skipped)")
        pytest.skip(reason)
    assert node is not None
    return node


def load_with_three(path: Path) -> dict[str, Any]:
    """What ``js/load_gltf.mjs`` prints for the file."""
    node = _need_node()
    proc = subprocess.run([node, str(SCRIPT), str(path), "--web", str(WEB)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, f"node failed:\n{proc.stderr}"
    assert "THREE." not in proc.stderr, proc.stderr[:2000]
    result: dict[str, Any] = json.loads(proc.stdout)
    return result


@pytest.mark.parametrize("kind,name", [("vrm1", "a.vrm"), ("vrm0", "a.vrm"),
                                       ("gltf", "a.gltf"), ("gltf", "a.glb")])
def test_rest_pose_fk_matches_three(tmp_path: Path, kind: str, name: str) -> None:
    path = write_avatar(tmp_path / name, kind)
    three = load_with_three(path)
    a = read_avatar(path)
    _, P = _world(a.skeleton, a.rest_rotations, a.rest_translations)
    file_frame = P @ a.turn            # egonorm -> the file's axes (turn is a rotation)
    got = np.array([three["nodes"][n] for n in a.skeleton.names])
    err = np.linalg.norm(got - file_frame, axis=1)
    assert err.max() < TOLERANCE_M, (a.skeleton.names[int(err.argmax())], err.max())
    if kind == "vrm0":                 # the turn is real: the file faces -Z
        assert three["nodes"]["LeftHand"][0] < 0 < P[a.skeleton.index("LeftHand"), 0]
    if kind == "gltf":
        assert "vrm" not in three
        return
    assert three["vrm"]["metaVersion"] == ("1" if kind == "vrm1" else "0")
    ours = {b: a.skeleton.names[j] for b, j in a.bone_names.items()}
    assert three["vrm"]["humanoid"] == ours
