"""An avatar's own mesh as its body: regions, accessories, decimation, the template fit, and
constructed contact poses landing on the *real* mesh of a VRM avatar.

The test avatar (tests/avatar_builder.py) is made of closed parts of known size, so the
fitted sizes have known answers: limb radii ``LIMB_R``, hand radius ``HAND_R`` (the hand
joint is its sphere's centre), floor at the soles (y = 0), height ``HEIGHT``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from avatar_builder import HAND_R, HEIGHT, LIMB_R, write_avatar
from egonorm_server.characters import CharacterFileError, load_character
from poses import reach, region_surface_point, relaxed_arms

from egonorm_core import body as B
from egonorm_core.gltf import read_avatar
from egonorm_core.mesh_body import (
    MAX_FACET_SHIFT,
    MIN_REGION_TRIANGLES,
    TRUNK_REGIONS,
    AvatarCharacter,
    MeshBodySettings,
    build_avatar_character,
)
from egonorm_core.mesh_query import closest_points, cluster_decimate, signed_distance
from egonorm_core.retarget import Retargeter

HAIR_BOX_VERTICES = 8


@pytest.fixture(scope="module")
def vrm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_avatar(tmp_path_factory.mktemp("mesh") / "me.vrm", "vrm1")


@pytest.fixture(scope="module")
def avatar(vrm: Path) -> AvatarCharacter:
    ch = load_character(vrm)
    assert isinstance(ch, AvatarCharacter)
    return ch


def test_fitted_sizes_are_the_known_shape(avatar: AvatarCharacter) -> None:
    b = avatar.body
    key = {"upper_arm_radius": "UpperArm", "lower_arm_radius": "LowerArm",
           "upper_leg_radius": "UpperLeg", "lower_leg_radius": "LowerLeg"}
    want = [LIMB_R[key[c[3]]] for c in B.CAPSULES]
    np.testing.assert_allclose(b.cap_radius, want, atol=1e-3)
    assert b.hand_radius == pytest.approx(HAND_R, abs=1e-3)
    assert b.floor_height == pytest.approx(0.0, abs=1e-6)
    assert b.height == pytest.approx(HEIGHT, abs=1e-6)
    # same template topology as every other character (the kernels share the triangles)
    adult = load_character("adult")
    np.testing.assert_array_equal(b.tris, adult.body.tris)
    np.testing.assert_array_equal(b.tri_region, adult.body.tri_region)


def test_template_fitted_to_the_real_surface(avatar: AvatarCharacter) -> None:
    G, P = avatar.rest_world()
    tv = B.body_world(avatar.body, G, P)
    a = read_avatar(avatar.model_path)
    trunk = a.tris[np.isin(a.skin_joints[a.tris[:, 0], 0],
                           [a.skeleton.index(n) for n in ("Hips", "Spine", "Chest",
                                                          "UpperChest", "Neck", "Head")])]
    # the template's facets straddle the file's head/torso surface: sample points of every
    # template triangle are on average within a few mm of it, about as many in as out
    samples = np.einsum("sk,tkd->tsd", np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2],
                                                 [0.2, 0.6, 0.2], [0.2, 0.2, 0.6]]),
                        tv[avatar.body.tris]).reshape(-1, 3)
    d, _, _ = closest_points(a.vertices, trunk, samples)
    assert d.mean() < 0.008, d.mean()
    inside = np.mean([signed_distance(a.vertices, trunk, p) < 0 for p in samples[::7]])
    assert 0.2 < inside < 0.8, inside
    # vertices: on or near the surface (the facet fit moves them at most MAX_FACET_SHIFT)
    d, _, _ = closest_points(a.vertices, trunk, tv)
    assert np.median(d) < 0.01 and d.max() <= MAX_FACET_SHIFT + 1e-6, (np.median(d), d.max())
    # the reported fit is a measurement of the same thing
    fit = avatar.fit
    assert fit is not None and fit.samples > tv.shape[0]
    assert fit.mean_distance < 0.008 and fit.max_distance <= MAX_FACET_SHIFT + 1e-6, fit


def test_accessories_left_out_unless_asked(vrm: Path, avatar: AvatarCharacter) -> None:
    m = avatar.mesh
    assert m is not None and m.excluded_vertices == HAIR_BOX_VERTICES
    # no kept vertex is at the hair box (behind the head, z < -0.1)
    G, P = avatar.rest_world()
    assert not np.any(m.world(G, P)[:, 2] < -0.101)
    with_hair = build_avatar_character("x", read_avatar(vrm),
                                       MeshBodySettings(include_accessories=True))
    assert with_hair.mesh is not None and with_hair.mesh.excluded_vertices == 0
    hv = with_hair.mesh.rest_vertices
    assert np.any(hv[:, 2] < -0.101)


def test_decimation_budget_and_error(vrm: Path) -> None:
    a = read_avatar(vrm)
    errors = {}
    for budget in (400, 2000):
        ch = build_avatar_character("x", a, MeshBodySettings(triangle_budget=budget))
        m = ch.mesh
        assert m is not None and m.tris.shape[0] <= budget + MIN_REGION_TRIANGLES * B.NUM_REGIONS
        # kept vertices are file vertices, and the decimated surface stays near the file's
        d, _, _ = closest_points(a.vertices, a.tris, m.rest_vertices)
        assert d.max() < 1e-9
        hair = a.skin_joints[:, 0] == a.skeleton.index("Hair")
        d, _, _ = closest_points(m.rest_vertices, m.tris, a.vertices[~hair])
        errors[budget] = (float(d.max()), float(d.mean()))
    # max / mean distance of the file's body vertices to the decimated surface, metres
    assert errors[2000][0] < 0.01 and errors[400][0] < 0.045, errors
    assert errors[2000][1] < errors[400][1] < 0.01, errors
    v, t, src = cluster_decimate(a.vertices, a.tris, np.zeros(len(a.vertices), np.int64), 10**6)
    assert t.shape == a.tris.shape and np.all(src >= 0)


def test_mesh_settings_in_a_character_file(tmp_path: Path, vrm: Path) -> None:
    f = tmp_path / "me.toml"
    f.write_text(f'model = "{vrm}"\n[mesh]\ntriangle_budget = 500\n[body]\nhand_radius = 0.05\n',
                 encoding="utf-8")
    ch = load_character(f)
    assert isinstance(ch, AvatarCharacter) and ch.body.hand_radius == 0.05
    limit = 500 + MIN_REGION_TRIANGLES * B.NUM_REGIONS
    assert ch.mesh is not None and ch.mesh.tris.shape[0] <= limit
    f.write_text(f'model = "{vrm}"\n[mesh]\nbudget = 5\n', encoding="utf-8")
    with pytest.raises(CharacterFileError, match=r"\[mesh\]: unknown key\(s\) budget"):
        load_character(f)
    f.write_text('model = "nothere.vrm"\n', encoding="utf-8")
    with pytest.raises(CharacterFileError, match="nothere.vrm: no such file"):
        load_character(f)


# ------------------------------------------------------------------------------ contacts

def _contact_pose(perf, case: str):
    r_h = perf.body.hand_radius
    rot, trans = relaxed_arms(perf)
    if case == "hand_on_head":
        c, n = region_surface_point(perf, B.HEAD, np.array([0.0, 1.0, 0.0]))
        reach(perf, rot, trans, "right", c + n * r_h)
        return rot, trans, ["rightHand"]
    for side, lat in (("left", 1.0), ("right", -1.0)):
        c, n = region_surface_point(perf, B.PELVIS, np.array([lat, 0.0, 0.0]))
        reach(perf, rot, trans, side, c + n * r_h)
    return rot, trans, ["leftHand", "rightHand"]


_OWN = {"leftHand": (B.LEFT_UPPER_ARM, B.LEFT_LOWER_ARM, B.LEFT_HAND),
        "rightHand": (B.RIGHT_UPPER_ARM, B.RIGHT_LOWER_ARM, B.RIGHT_HAND)}


@pytest.mark.parametrize("case", ["hand_on_head", "hands_on_hips"])
def test_contact_lands_on_the_real_mesh(avatar: AvatarCharacter, case: str) -> None:
    perf = load_character("adult")
    rot, trans, hands = _contact_pose(perf, case)
    pose = Retargeter(perf, avatar, "egonorm").step(rot, trans)
    G, P = pose.world_rotations, pose.world_positions
    m = avatar.mesh
    assert m is not None
    verts = m.world(G, P)
    bar = 0.015 * avatar.body.height / perf.body.height
    r = avatar.body.hand_radius
    for hand in hands:
        p = P[avatar.humanoid.index(hand)]
        # the hand sphere's gap to the real head/torso surface ...
        d, _, _ = closest_points(verts, m.region_tris(TRUNK_REGIONS), p)
        gap = float(d[0]) - r
        # ... and how deep it sinks into the real body (its own arm left out)
        others = [x for x in range(B.NUM_REGIONS) if x not in _OWN[hand]]
        depth = max(0.0, r - signed_distance(verts, m.region_tris(others), p))
        assert abs(gap) <= bar and depth < 0.005, (case, hand, gap, depth, bar)


def test_copy_misses_the_real_mesh(avatar: AvatarCharacter) -> None:
    """The check above can fail: rotation copy does not put the hand on this avatar's head."""
    perf = load_character("adult")
    rot, trans, _ = _contact_pose(perf, "hand_on_head")
    pose = Retargeter(perf, avatar, "copy").step(rot, trans)
    m = avatar.mesh
    assert m is not None
    verts = m.world(pose.world_rotations, pose.world_positions)
    p = pose.world_positions[avatar.humanoid.index("rightHand")]
    d, _, _ = closest_points(verts, m.region_tris(TRUNK_REGIONS), p)
    assert abs(float(d[0]) - avatar.body.hand_radius) > 0.015 * avatar.body.height / 1.7
