"""Body model: closed outward mesh, rigid attachment, thickness, parameters, signed distance."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from egonorm_core import quat
from egonorm_core._jit import njit
from egonorm_core.body import (
    BELLY,
    CHEST,
    HEAD,
    LEFT_UPPER_ARM,
    NUM_REGIONS,
    PELVIS,
    REGION_NAMES,
    RING_VERTICES,
    BodyModel,
    BodyParams,
    BodyParamsError,
    body_world,
    body_world_into,
    build_body_model,
    place_vertices_into,
)
from egonorm_core.body_reference import mesh_volume, signed_distance_numpy, winding_number
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import (
    Character,
    character_from_motion,
    character_from_proportions,
    skeleton_from_proportions,
)
from egonorm_core.fk import fk_into
from egonorm_core.humanoid import CANONICAL, HumanoidMap, find_humanoid_map


def _fk(parents, rot, trans):
    G = np.empty((len(parents), 4))
    P = np.empty((len(parents), 3))
    fk_into(parents, np.ascontiguousarray(rot), np.ascontiguousarray(trans), G, P)
    return G, P


@pytest.fixture(scope="module")
def adult() -> Character:
    return character_from_proportions("adult", {"height": 1.75})


def _random_pose(ch: Character, seed: int = 0):
    rng = np.random.default_rng(seed)
    rot = quat.normalize(rng.normal(size=(ch.skeleton.num_joints, 4)))
    trans = ch.rest_translations.copy()
    trans[0] += rng.normal(size=3)
    return _fk(ch.skeleton.parents, rot, trans)


def test_region_constants() -> None:
    assert len(REGION_NAMES) == NUM_REGIONS == 16
    assert REGION_NAMES[HEAD] == "head" and REGION_NAMES[CHEST] == "chest"
    assert REGION_NAMES[BELLY] == "belly" and REGION_NAMES[PELVIS] == "pelvis"
    assert REGION_NAMES[LEFT_UPPER_ARM] == "leftUpperArm"


def test_arrays_are_flat_and_typed(adult: Character) -> None:
    b = adult.body
    for a, dt in ((b.vert_joint, np.int32), (b.tris, np.int32), (b.tri_region, np.int32),
                  (b.tri_joint, np.int32), (b.cap_j0, np.int32), (b.cap_j1, np.int32),
                  (b.cap_region, np.int32), (b.vert_local, np.float64),
                  (b.cap_radius, np.float64)):
        assert a.dtype == dt and a.flags.c_contiguous
    assert b.vert_local.shape == (b.num_vertices, 3)
    assert 40 <= b.num_triangles <= 150
    assert set(b.tri_region.tolist()) == {HEAD, CHEST, BELLY, PELVIS}
    np.testing.assert_array_equal(b.tri_joint, b.vert_joint[b.tris[:, 0]])
    h = adult.humanoid
    allowed = {h.get(n) for n in ("head", "neck", "upperChest", "chest", "spine", "hips")}
    assert set(b.vert_joint.tolist()) <= allowed
    names = [adult.skeleton.names[j] for j in b.cap_j0], [adult.skeleton.names[j] for j in b.cap_j1]
    assert list(zip(*names, strict=True))[:2] == [("leftUpperArm", "leftLowerArm"),
                                                  ("leftLowerArm", "leftHand")]
    assert [REGION_NAMES[r] for r in b.cap_region] == list(REGION_NAMES[4:12])


def test_mesh_is_closed_and_consistently_oriented(adult: Character) -> None:
    tris = adult.body.tris
    undirected = Counter(tuple(sorted((int(t[i]), int(t[(i + 1) % 3])))) for t in tris
                         for i in range(3))
    assert set(undirected.values()) == {2}
    directed = Counter((int(t[i]), int(t[(i + 1) % 3])) for t in tris for i in range(3))
    assert max(directed.values()) == 1          # each edge once each way: consistent winding
    assert len(set(tris.ravel().tolist())) == adult.body.num_vertices


def test_mesh_is_outward(adult: Character) -> None:
    b = adult.body
    G, P = adult.rest_world()
    v = body_world(b, G, P)
    assert mesh_volume(v, b.tris) > 0
    head_only = np.all(b.vert_joint[b.tris] == adult.humanoid.index("head"), axis=1)
    assert mesh_volume(v, b.tris[head_only]) > 0 and mesh_volume(v, b.tris[~head_only]) > 0
    spine = P[adult.humanoid.index("spine")]
    d, region = signed_distance_numpy(b, v, G, P, spine)
    assert d < 0 and region in (BELLY, PELVIS, CHEST)
    assert winding_number(v, b.tris, spine) == pytest.approx(1.0)
    front = spine + 1.0 * b.forward
    d, _ = signed_distance_numpy(b, v, G, P, front)
    assert d > 0.8
    assert winding_number(v, b.tris, front) == pytest.approx(0.0, abs=1e-9)
    # every head triangle faces away from the head's centre
    hv = v[b.tris[head_only]]
    n = np.cross(hv[:, 1] - hv[:, 0], hv[:, 2] - hv[:, 0])
    centre = v[b.vert_joint == adult.humanoid.index("head")].mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", n, hv.mean(axis=1) - centre) > 0)


def test_frame_floor_and_height(adult: Character) -> None:
    b = adult.body
    np.testing.assert_allclose(b.up, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(b.lateral, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(b.forward, [0, 0, 1], atol=1e-12)
    assert b.floor_height == pytest.approx(0.0, abs=1e-12)
    assert b.height == pytest.approx(1.75, abs=1e-12)
    assert b.hand_radius > 0 and b.foot_radius > 0


def test_body_world_into_matches_numpy_reference(adult: Character) -> None:
    b = adult.body
    G, P = _random_pose(adult, 3)
    out = np.empty((b.num_vertices, 3))
    body_world_into(b, G, P, out)
    m = quat.to_matrix(G[b.vert_joint])
    ref = P[b.vert_joint] + np.einsum("vij,vj->vi", m, b.vert_local)
    np.testing.assert_allclose(out, ref, atol=1e-12, rtol=0)
    assert np.all(np.isfinite(out))


def test_kernel_callable_from_njit(adult: Character) -> None:
    @njit
    def twice(vj, vl, G, P, out):  # type: ignore[no-untyped-def]
        place_vertices_into(vj, vl, G, P, out)
        place_vertices_into(vj, vl, G, P, out)

    b = adult.body
    G, P = _random_pose(adult, 4)
    out = np.empty((b.num_vertices, 3))
    twice(b.vert_joint, b.vert_local, G, P, out)
    np.testing.assert_allclose(out, body_world(b, G, P), atol=1e-14)


def test_vertices_follow_their_joints_rigidly(adult: Character) -> None:
    b = adult.body
    G0, P0 = adult.rest_world()
    v0 = body_world(b, G0, P0)
    for seed in range(3):
        G, P = _random_pose(adult, seed)
        v = body_world(b, G, P)
        for j in np.unique(b.vert_joint):
            idx = np.nonzero(b.vert_joint == j)[0]
            d0 = np.linalg.norm(v0[idx, None] - v0[None, idx], axis=-1)
            d1 = np.linalg.norm(v[idx, None] - v[None, idx], axis=-1)
            np.testing.assert_allclose(d1, d0, atol=1e-12)
            # and keep their offset to the joint
            np.testing.assert_allclose(np.linalg.norm(v[idx] - P[j], axis=1),
                                       np.linalg.norm(v0[idx] - P0[j], axis=1), atol=1e-12)


def test_thickness_doubles_depth_and_limb_radii(adult: Character) -> None:
    thick = character_from_proportions("thick", {"height": 1.75}, {"thickness": 2.0})
    a, t = adult.body, thick.body
    np.testing.assert_allclose(t.torso_depths, 2.0 * a.torso_depths, rtol=1e-12)
    np.testing.assert_allclose(t.torso_widths[:4], a.torso_widths[:4], rtol=1e-12)
    np.testing.assert_allclose(t.cap_radius, 2.0 * a.cap_radius, rtol=1e-12)
    assert t.params.thickness == 2.0 and a.params.thickness == 1.0
    # the mesh itself: forward extent of the torso rings doubles
    G, P = adult.rest_world()
    va, vt = body_world(a, G, P), body_world(t, G, P)
    n = 2 + 5 * RING_VERTICES
    za, zt = va[2:n, 2], vt[2:n, 2]
    assert zt.max() - zt.min() == pytest.approx(2.0 * (za.max() - za.min()), rel=1e-9)
    assert mesh_volume(vt, t.tris) > 1.5 * mesh_volume(va, a.tris)


def test_explicit_overrides_are_used_as_given(adult: Character) -> None:
    ch = character_from_proportions("x", {"height": 1.75},
                                    {"thickness": 2.0, "upper_arm_radius": 0.05,
                                     "hand_radius": 0.03, "floor_offset": -0.01,
                                     "chest_width": 0.4, "depth_ratio": 0.5})
    b = ch.body
    assert b.cap_radius[0] == 0.05 and b.cap_radius[2] == 0.05
    assert b.cap_radius[1] == pytest.approx(2.0 * adult.body.cap_radius[1])
    assert b.hand_radius == 0.03
    assert b.floor_height == pytest.approx(-0.01)
    assert b.torso_widths[2] == 0.4 and b.torso_depths[2] == pytest.approx(0.4 * 0.5 * 2.0)


def test_body_params_validation() -> None:
    with pytest.raises(BodyParamsError) as e:
        BodyParams.from_mapping({"thicknes": 2.0, "depth_ratio": 0.5})
    msg = str(e.value)
    assert "'thicknes'" in msg and "thickness" in msg and "floor_offset" in msg
    for bad in (-1.0, 0.0, float("nan"), True, "fat"):
        with pytest.raises(BodyParamsError, match="thickness"):
            BodyParams.from_mapping({"thickness": bad})
    assert BodyParams.from_mapping({"floor_offset": -0.02}).floor_offset == -0.02
    assert BodyParams.from_mapping({"thickness": 2}).thickness == 2.0


def test_build_is_covariant_under_a_global_rotation(adult: Character) -> None:
    """A calibration pose facing +X (root turned 90 degrees about Y) gives the same local
    offsets, a forward axis of +X and the same floor."""
    sk = adult.skeleton
    rot = adult.rest_rotations.copy()
    rot[0] = quat.from_axis_angle([0.0, 1.0, 0.0], np.pi / 2)
    G, P = _fk(sk.parents, rot, adult.rest_translations)
    b = build_body_model(sk, adult.humanoid, G, P, adult.body.params)
    np.testing.assert_allclose(b.forward, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(b.vert_local, adult.body.vert_local, atol=1e-12)
    assert b.floor_height == pytest.approx(adult.body.floor_height, abs=1e-12)
    v = body_world(b, G, P)
    assert mesh_volume(v, b.tris) > 0
    assert signed_distance_numpy(b, v, G, P, P[adult.humanoid.index("spine")])[0] < 0


def test_toes_decide_the_facing() -> None:
    """Toes behind the ankles (left still at +X) win: the character faces -Z."""
    sk, rot, trans = skeleton_from_proportions({"height": 1.7})
    offsets = sk.offsets.copy()
    for j, n in enumerate(sk.names):
        if n.endswith("Toes") or n.endswith("Toes_end"):
            offsets[j, 2] *= -1.0
    sk2 = type(sk)(sk.names, sk.parents, offsets, sk.is_end)
    G, P = _fk(sk2.parents, rot, offsets)
    # the automatic map would reject the mislabelled sides; build the map by hand
    h = HumanoidMap({n: sk2.index(n) for n in CANONICAL})
    b = build_body_model(sk2, h, G, P)
    np.testing.assert_allclose(b.forward, [0, 0, -1], atol=1e-12)
    v = body_world(b, G, P)
    assert mesh_volume(v, b.tris) > 0


def test_missing_required_joint_is_named() -> None:
    sk, rot, trans = skeleton_from_proportions({"height": 1.7})
    h = find_humanoid_map(sk)
    no_spine = HumanoidMap({k: j for k, j in h.joints.items() if k != "spine"})
    G, P = _fk(sk.parents, rot, trans)
    with pytest.raises(ValueError, match="spine"):
        build_body_model(sk, no_spine, G, P)


# ------------------------------------------------------------------ signed distance

def _cube_model() -> BodyModel:
    """A unit cube centred at the origin on joint 0, no capsules (hand-built, outward)."""
    v = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, c, d in quads:
        tris += [(a, b, c), (a, c, d)]
    e = np.zeros(0, dtype=np.int32)
    return BodyModel(np.zeros(8, np.int32), v, np.array(tris, np.int32),
                     np.full(12, CHEST, np.int32), np.zeros(12, np.int32), e, e.copy(),
                     np.zeros(0), e.copy(), 0.03, 0.05, 0.0, 1.0, BodyParams(),
                     np.array([0., 1, 0]), np.array([1., 0, 0]), np.array([0., 0, 1]),
                     np.zeros(5), np.zeros(5))


def test_signed_distance_on_a_cube() -> None:
    m = _cube_model()
    G, P = quat.identity(1), np.zeros((1, 3))
    v = body_world(m, G, P)
    assert mesh_volume(v, m.tris) == pytest.approx(1.0)
    assert signed_distance_numpy(m, v, G, P, np.zeros(3)) == (pytest.approx(-0.5), CHEST)
    assert signed_distance_numpy(m, v, G, P, np.array([0.8, 0.1, 0.0]))[0] == pytest.approx(0.3)
    assert signed_distance_numpy(m, v, G, P, np.array([0.4, 0.0, 0.1]))[0] == pytest.approx(-0.1)
    corner = np.array([1.5, 1.5, 1.5])
    assert signed_distance_numpy(m, v, G, P, corner)[0] == pytest.approx(np.sqrt(3.0))


def test_signed_distance_capsule_and_head(adult: Character) -> None:
    b = adult.body
    G, P = adult.rest_world()
    v = body_world(b, G, P)
    h = adult.humanoid
    a, e = P[h.index("leftUpperArm")], P[h.index("leftLowerArm")]
    mid = 0.6 * a + 0.4 * e
    r = float(b.cap_radius[0])
    d, region = signed_distance_numpy(b, v, G, P, mid + np.array([0.0, r - 0.02, 0.0]))
    assert d == pytest.approx(-0.02, abs=1e-12) and region == LEFT_UPPER_ARM
    d, region = signed_distance_numpy(b, v, G, P, mid + np.array([0.0, 0.0, -(r + 0.05)]))
    assert d == pytest.approx(0.05, abs=1e-12) and region == LEFT_UPPER_ARM
    top = v[b.vert_joint == h.index("head")][:, 1].max()
    d, region = signed_distance_numpy(b, v, G, P, np.array([0.0, top + 0.1, 0.0]))
    assert d == pytest.approx(0.1, abs=1e-12) and region == HEAD
    d, region = signed_distance_numpy(b, v, G, P, np.array([0.0, top - 0.1, 0.0]))
    assert d < 0 and region == HEAD


DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize("name", ["mixamo", "ue4_mannequin", "unity_vrm", "makehuman_default",
                                  "biped_3dsmax", "perception_neuron", "cmu_74_12_thinker"])
def test_real_rigs_give_closed_outward_bodies(name: str, adult: Character) -> None:
    path = next((p for p in (DATA / "skeletons" / f"{name}.bvh", DATA / f"{name}.bvh")
                 if p.is_file()), None)
    if path is None:
        pytest.skip(f"{name}.bvh not in tests/data")
    motion, _, _ = clip_to_motion(read_bvh(path))
    ch = character_from_motion(name, motion, 1.0, None)
    b = ch.body
    np.testing.assert_array_equal(b.tris, adult.body.tris)
    G, P = ch.rest_world()
    v = body_world(b, G, P)
    assert mesh_volume(v, b.tris) > 0.005
    for joint in ("hips", "spine"):
        assert signed_distance_numpy(b, v, G, P, P[ch.humanoid.index(joint)])[0] < 0
    assert signed_distance_numpy(b, v, G, P, P[ch.humanoid.index("spine")] + b.forward)[0] > 0.5
    assert b.floor_height == pytest.approx(0.0, abs=1e-9)
    assert 1.2 < b.height < 2.0
    assert np.all(np.isfinite(b.vert_local)) and np.all(b.cap_radius > 0)
