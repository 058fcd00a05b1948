"""Evaluation metrics on constructed cases with known answers, and against the body model's
plain-numpy references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egonorm_core import metrics as M
from egonorm_core.body import (
    CHEST,
    HEAD,
    LEFT_HAND,
    PELVIS,
    RIGHT_HAND,
    RIGHT_UPPER_LEG,
    body_world,
)
from egonorm_core.body_reference import point_triangle_distance, winding_number
from egonorm_core.character import character_from_proportions

HAND_R, FOREARM_R, LEG_R, FOOT_R = 0.03, 0.02, 0.06, 0.04
#: capsule regions in body-model order: (limb, segment) -> region 4..11
CAP_REGIONS = np.arange(4, 12)

# a closed unit cube (12 outward triangles); the +X face is "chest", the rest "pelvis"
CUBE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                   [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float)
CUBE_T = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                   [2, 3, 7], [2, 7, 6], [1, 2, 6], [1, 6, 5], [0, 4, 7], [0, 7, 3]])
CUBE_R = np.array([PELVIS] * 8 + [CHEST] * 2 + [PELVIS] * 2)


def far_limbs(frames: int = 1) -> np.ndarray:
    """(F, 4, 3, 3) limbs 10 m apart from each other and from the origin, pointing down."""
    limbs = np.zeros((frames, 4, 3, 3))
    for i in range(4):
        base = np.array([20.0 + 10.0 * i, 5.0, 0.0])
        limbs[:, i] = base + np.array([[0, 0, 0], [0, -0.3, 0], [0, -0.6, 0]])
    return limbs


def make_body(limbs: np.ndarray, verts: np.ndarray | None = None, tris: np.ndarray = CUBE_T,
              regions: np.ndarray = CUBE_R, height: float = 1.7, dt: float = 1 / 60
              ) -> M.PosedBody:
    """A PosedBody from limbs (F, 4, 3, 3); capsules follow the limbs; the cube mesh sits
    100 m away unless ``verts`` (F, V, 3) is given."""
    nf = limbs.shape[0]
    if verts is None:
        verts = np.broadcast_to(CUBE_V + 100.0, (nf, 8, 3)).copy()
    a = np.stack([limbs[:, i, s] for i in range(4) for s in (0, 1)], axis=1)
    b = np.stack([limbs[:, i, s + 1] for i in range(4) for s in (0, 1)], axis=1)
    radius = np.array([0.03, FOREARM_R, 0.03, FOREARM_R, LEG_R, 0.05, LEG_R, 0.05])
    return M.PosedBody(height, dt, verts, tris, regions, a, b, radius, CAP_REGIONS.copy(),
                       limbs, HAND_R, FOOT_R)


def test_delta_scales_with_height() -> None:
    s = M.MetricSettings()
    assert s.delta(1.7) == pytest.approx(0.015)
    assert s.delta(1.15) == pytest.approx(0.015 * 1.15 / 1.7)


def test_hand_sphere_pushed_2cm_into_capsule() -> None:
    limbs = far_limbs()
    limbs[0, 3] = [[0, 1.0, 0], [0, 0.5, 0], [0, 0.0, 0]]        # right leg, vertical
    hand = np.array([HAND_R + LEG_R - 0.02, 0.75, 0.0])           # 2 cm into the thigh
    limbs[0, 0] = [hand + [0.7, 0, 0], hand + [0.45, 0, 0], hand]  # left arm along +X
    depth, region = M.penetration_depths(make_body(limbs))
    assert depth[0, 0] == pytest.approx(0.02)
    assert region[0, 0] == RIGHT_UPPER_LEG
    assert np.all(depth[0, 1:] == 0.0) and np.all(region[0, 1:] == -1)
    # 1 cm short of touching: no penetration
    limbs[0, 0] += [0.03, 0, 0]
    assert M.penetration_depths(make_body(limbs))[0][0, 0] == 0.0


def test_forearm_sample_intrudes_mesh() -> None:
    limbs = far_limbs()
    # the forearm crosses the cube's +X face; the sample at 0.4 of the forearm is 5 cm deep
    elbow, wrist = np.array([0.95 - 0.4 * 0.5, 0.5, 0.5]), np.array([0.95 + 0.6 * 0.5, 0.5, 0.5])
    limbs[0, 1] = [elbow - [0.3, 0, 0], elbow, wrist]
    verts = CUBE_V[None].copy()
    depth, region = M.penetration_depths(make_body(limbs, verts))
    # deepest sample: t = 0.2 at x = 0.85, 0.15 inside the +X face; + its radius
    assert depth[0, 1] == pytest.approx(0.15 + FOREARM_R)
    assert region[0, 1] == CHEST


def test_hand_on_triangle_is_contact_with_its_region() -> None:
    limbs = far_limbs()
    wrist = np.array([1.0 + HAND_R, 0.3, 0.6])        # hand surface exactly on the +X face
    limbs[0, 0] = [wrist + [0.6, 0, 0], wrist + [0.3, 0, 0], wrist]
    body = make_body(limbs, CUBE_V[None].copy())
    d = M.hand_region_distances(body)
    assert d[0, 0, CHEST] == pytest.approx(0.0, abs=1e-12)
    assert d[0, 0, PELVIS] > 0.0
    assert d[0, 0, HEAD] == math.inf                       # a region without triangles
    m, _ = M.evaluate_run(body, body)
    s = M.summary(m)
    assert s["regions"]["chest"] == [1, 1] and s["contact_instances"] == 1
    # inside the cube: negative, attributed to the nearest face's region
    limbs[0, 0] -= [0.1 + HAND_R, 0, 0]
    d = M.hand_region_distances(make_body(limbs, CUBE_V[None].copy()))
    assert d[0, 0, CHEST] == pytest.approx(-0.1 - HAND_R)


def test_other_hand_distance() -> None:
    limbs = far_limbs()
    limbs[0, 1, 2] = limbs[0, 0, 2] + [0.1, 0, 0]
    d = M.hand_region_distances(make_body(limbs))
    assert d[0, 0, RIGHT_HAND] == pytest.approx(0.1 - 2 * HAND_R)
    assert d[0, 1, LEFT_HAND] == pytest.approx(0.1 - 2 * HAND_R)
    assert d[0, 0, LEFT_HAND] == math.inf and d[0, 0, 4] == math.inf   # itself, own arm


def test_jerk_of_cubic_is_six() -> None:
    dt, nf = 0.01, 30
    t = np.arange(nf) * dt
    limbs = far_limbs(nf)
    limbs[:, 0, 2, 0] += t ** 3
    limbs[:, 1, 2, 1] += 2.0 * t ** 3
    j = M.hand_jerk(make_body(limbs, dt=dt))
    assert j.shape == (nf - 3, 2)
    np.testing.assert_allclose(j[:, 0], 6.0, rtol=1e-6)
    np.testing.assert_allclose(j[:, 1], 12.0, rtol=1e-6)


def test_fidelity_zero_and_known_angle() -> None:
    perf = make_body(far_limbs())
    m, _ = M.evaluate_run(perf, perf)
    assert M.summary(m)["fidelity_deg"] == pytest.approx(0.0, abs=1e-9)
    limbs = far_limbs()
    elbow = limbs[0, 0, 1]
    ang = math.radians(30.0)
    limbs[0, 0, 2] = elbow + 0.3 * np.array([math.sin(ang), -math.cos(ang), 0.0])
    avatar = make_body(limbs)
    angles = M.direction_angles(M.limb_directions(avatar), M.limb_directions(perf))
    assert angles[0, 4] == pytest.approx(ang)                # left lower arm
    assert np.allclose(np.delete(angles[0], 4), 0.0)
    m, _ = M.evaluate_run(perf, avatar)
    assert M.summary(m)["fidelity_deg"] == pytest.approx(30.0 / 8)


def _touching_scene(nf: int = 10) -> np.ndarray:
    limbs = far_limbs(nf)
    limbs[:, 3] = [[0, 10.0, 0], [0, -10.0, 0], [0, -10.5, 0]]   # a long thigh only
    hand = np.array([HAND_R + LEG_R + 0.005, 0.75, 0.0])          # 5 mm gap: contact
    limbs[:, 0] = [hand + [0.7, 0, 0], hand + [0.45, 0, 0], hand]
    limbs[:, 0] += (0.001 * np.arange(nf) ** 3 / nf ** 2)[:, None, None] * [0, 1, 0]
    return limbs


def test_identical_motion_recall_one() -> None:
    body = make_body(_touching_scene())
    m, _ = M.evaluate_run(body, body)
    s = M.summary(m)
    assert s["contact_instances"] == 10 and s["contact_recall"] == 1.0
    assert s["regions"]["upperLeg"] == [10, 10]
    assert s["false_contact_frames"] == 0
    assert s["proximity_instances"] == 0 and math.isnan(s["proximity_error"])   # none near
    assert s["jerk_ratio"] == pytest.approx(1.0) and s["penetration_mean_m"] == 0.0


def test_missed_and_false_contacts_and_proximity() -> None:
    perf_limbs = _touching_scene()
    perf_limbs[5:, 0] += [0.1, 0, 0]               # frames 5..9: 10.5 cm away (band)
    avatar_limbs = _touching_scene()
    avatar_limbs[:5, 0] += [0.05, 0, 0]            # frames 0..4: misses the contact
    perf, avatar = make_body(perf_limbs), make_body(avatar_limbs)
    s = M.summary(M.evaluate_run(perf, avatar)[0])
    assert s["contact_instances"] == 5 and s["contact_recall"] == 0.0
    assert s["false_contact_frames"] == 5 and s["false_contact_rate"] == 0.5
    # the band holds frames 5..9 (d = 0.105 m) and the misses are not in it
    assert s["proximity_instances"] == 5
    assert s["proximity_error"] == pytest.approx(0.1 / 1.7)


def test_pool_adds_counts() -> None:
    body = make_body(_touching_scene())
    m, _ = M.evaluate_run(body, body)
    total = M.pool([m, m])
    assert total["contact_instances"] == 20 and total["frames"] == 20
    assert total["contact_recall"] == 1.0 and total["runs"] == 2
    assert math.isnan(M.pool([])["contact_recall"])


@pytest.fixture(scope="module")
def adult() -> object:
    return character_from_proportions("adult", {"height": 1.75})


def test_posed_body_matches_body_model(adult: object) -> None:
    from egonorm_core.character import Character
    assert isinstance(adult, Character)
    G, P = adult.rest_world()
    body = M.posed_body(adult, G[None], P[None], 1 / 60)
    np.testing.assert_allclose(body.verts[0], body_world(adult.body, G, P), atol=1e-12)
    np.testing.assert_allclose(body.effectors[0, 0], P[adult.humanoid.index("leftHand")])


def test_mesh_signed_distance_matches_reference(adult: object) -> None:
    from egonorm_core.character import Character
    assert isinstance(adult, Character)
    G, P = adult.rest_world()
    verts = body_world(adult.body, G, P)
    tris = adult.body.tris
    rng = np.random.default_rng(3)
    lo, hi = verts.min(axis=0) - 0.1, verts.max(axis=0) + 0.1
    pts = rng.uniform(lo, hi, size=(60, 3))
    mesh = M._Mesh(np.broadcast_to(verts, (60,) + verts.shape).copy(), tris.astype(np.int64))
    sd, best, _ = mesh.signed(pts, np.arange(60))
    for i, p in enumerate(pts):
        ref = min(point_triangle_distance(p, *verts[t]) for t in tris)
        inside = abs(winding_number(verts, tris, p)) > 0.5
        assert sd[i] == pytest.approx(-ref if inside else ref, abs=1e-9)
        assert point_triangle_distance(p, *verts[tris[best[i]]]) == pytest.approx(ref)


def test_real_character_hand_on_chest(adult: object) -> None:
    """A rest-pose wrist moved so that its sphere rests on a chest triangle is a chest
    contact at distance 0; the performer against itself keeps it."""
    from egonorm_core.character import Character
    assert isinstance(adult, Character)
    G, P = adult.rest_world()
    body = M.posed_body(adult, G[None], P[None], 1 / 60)
    assert np.all(M.hand_region_distances(body)[0, :, CHEST] > 0.1)    # T-pose: hands out
    verts, tris = body.verts[0], adult.body.tris
    t = int(np.nonzero(adult.body.tri_region == CHEST)[0][0])
    a, b, c = verts[tris[t]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    P2 = P.copy()
    P2[adult.humanoid.index("leftHand")] = (a + b + c) / 3 + adult.body.hand_radius * n
    body = M.posed_body(adult, G[None], P2[None], 1 / 60)
    d = M.hand_region_distances(body)
    assert d[0, 0, CHEST] == pytest.approx(0.0, abs=1e-9)
    s = M.summary(M.evaluate_run(body, body)[0])
    assert s["regions"]["chest"][0] >= 1 and s["contact_recall"] == 1.0


def test_penetration_excess_over_the_performer() -> None:
    def scene(depth: float) -> M.PosedBody:
        limbs = far_limbs()
        limbs[0, 3] = [[0, 10.0, 0], [0, -10.0, 0], [0, -10.5, 0]]
        hand = np.array([HAND_R + LEG_R - depth, 0.75, 0.0])
        limbs[0, 0] = [hand + [0.7, 0, 0], hand + [0.45, 0, 0], hand]
        return make_body(limbs)

    perf = scene(0.02)
    s = M.summary(M.evaluate_run(perf, perf)[0])
    assert s["penetration_mean_m"] == pytest.approx(0.02)
    assert s["penetration_excess_mean_m"] == pytest.approx(0.0)
    s = M.summary(M.evaluate_run(perf, scene(0.03))[0])
    assert s["penetration_mean_m"] == pytest.approx(0.03)
    assert s["penetration_excess_mean_m"] == pytest.approx(0.01)


def test_hand_capsule_touches_with_its_tip() -> None:
    """The hand is a capsule wrist -> tip: a fingertip resting on the thigh is a contact
    even though the wrist is 10 cm away; without a tip only the wrist counts."""
    limbs = far_limbs()
    limbs[0, 3] = [[0, 1.0, 0], [0, 0.5, 0], [0, 0.0, 0]]        # right leg, vertical
    wrist = np.array([HAND_R + LEG_R + 0.10, 0.75, 0.0])
    limbs[0, 0, 2] = wrist                                         # left hand's wrist
    body = make_body(limbs)
    d_wrist = M.hand_region_distances(body)[0, 0, RIGHT_UPPER_LEG]
    assert d_wrist == pytest.approx(0.10)
    tips = np.zeros((1, 2, 3))
    tips[0, 0] = wrist - np.array([0.10, 0.0, 0.0])                # 10 cm hand towards the leg
    tips[0, 1] = limbs[0, 1, 2]
    with_tip = M.PosedBody(**{**body.__dict__, "hand_tips": tips})
    assert M.hand_region_distances(with_tip)[0, 0, RIGHT_UPPER_LEG] == pytest.approx(0.0,
                                                                                     abs=1e-9)
