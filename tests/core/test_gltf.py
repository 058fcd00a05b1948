"""Avatar files (VRM 1.0, VRM 0.x, plain glTF) read back to the skeleton, humanoid map, rest
pose and mesh they were written with (tests/avatar_builder.py), and bad files are refused
with one line naming the file and what is wrong."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from avatar_builder import NAMES, VRM_BONES, build_mesh, world_positions, write_avatar

from egonorm_core.character import _world
from egonorm_core.gltf import GltfError, read_avatar
from egonorm_core.humanoid import CANONICAL

KINDS = [("vrm1", "a.vrm"), ("vrm0", "a.vrm"), ("gltf", "a.gltf"), ("gltf", "a.glb")]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("avatars")
    out = {}
    for kind, name in KINDS:
        sub = d / f"{kind}{Path(name).suffix}"
        sub.mkdir()
        out[f"{kind}{Path(name).suffix}"] = write_avatar(sub / name, kind)
    return out


@pytest.mark.parametrize("key", ["vrm1.vrm", "vrm0.vrm", "gltf.gltf", "gltf.glb"])
def test_humanoid_map_and_rest_pose(files: dict[str, Path], key: str) -> None:
    a = read_avatar(files[key])
    assert a.kind == key.split(".")[0]
    names = a.humanoid.names(a.skeleton)
    # every canonical joint maps to the node the builder named after it
    for c in CANONICAL:
        assert names[c] == c[0].upper() + c[1:], c
    if a.kind != "gltf":
        assert set(a.bone_names) == set(VRM_BONES.values())
        assert a.skeleton.names[a.bone_names["leftIndexProximal"]] == "LeftIndexProximal"
    # rest-pose FK in egonorm's frame (VRM 0.x turned to face +Z, centimetres under a
    # 0.01 armature converted) equals the positions the avatar was built with
    _, P = _world(a.skeleton, a.rest_rotations, a.rest_translations)
    idx = [a.skeleton.names.index(n) for n in NAMES]
    np.testing.assert_allclose(P[idx], world_positions(), atol=1e-6)
    # the skinned rest mesh is the built mesh (the mesh node's own transform ignored)
    verts, tris, _, _ = build_mesh()
    np.testing.assert_allclose(a.vertices, verts, atol=1e-5)
    np.testing.assert_array_equal(a.tris, tris)


def test_plain_gltf_overrides(files: dict[str, Path]) -> None:
    a = read_avatar(files["gltf.gltf"], {"leftToes": ""})
    assert "leftToes" not in a.humanoid and "rightToes" in a.humanoid
    with pytest.raises(GltfError, match="humanoid overrides apply to plain glTF only"):
        read_avatar(files["vrm1.vrm"], {"leftToes": ""})


def _one_line(e: pytest.ExceptionInfo[GltfError], path: Path, *words: str) -> None:
    msg = str(e.value)
    assert "\n" not in msg, msg
    assert msg.startswith(str(path)), msg
    for w in words:
        assert w in msg, msg


def test_refusals(tmp_path: Path, files: dict[str, Path]) -> None:
    p = tmp_path / "garbage.vrm"
    p.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "not a valid glTF")

    p = tmp_path / "broken.gltf"
    p.write_text('{"asset": {"version": "2.0"}, "nodes": [', encoding="utf-8")
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "not a valid glTF")

    p = tmp_path / "missing.glb"
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "no such file")

    p = write_avatar(tmp_path / "noskin.vrm", "vrm1", skin=False)
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "no skin")

    for kind, where in (("vrm1", "VRMC_vrm"), ("vrm0", "extensions.VRM.humanoid")):
        p = write_avatar(tmp_path / f"nohand_{kind}.vrm", kind, drop_bone="leftHand")
        with pytest.raises(GltfError) as e:
            read_avatar(p)
        _one_line(e, p, where, "lacks required humanoid bone(s) leftHand")

    # a bad accessor reference inside an otherwise valid file
    src = files["gltf.gltf"]
    doc = json.loads(src.read_text(encoding="utf-8"))
    doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 99
    p = tmp_path / "badaccessor.gltf"
    p.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "POSITION", "accessors index 99 out of range")


def test_plain_gltf_without_a_humanoid(tmp_path: Path, files: dict[str, Path]) -> None:
    src = files["gltf.gltf"]
    doc = json.loads(src.read_text(encoding="utf-8"))
    for n in doc["nodes"]:
        n["name"] = "bone" if n.get("name") not in ("Armature", "Body") else n["name"]
    p = tmp_path / "anonymous.gltf"
    p.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(GltfError) as e:
        read_avatar(p)
    _one_line(e, p, "humanoid map", "cannot map canonical joint")
