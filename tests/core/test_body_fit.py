"""Body calibration: holds found and classified on takes built from a known body, the fit
recovers the known body, holds lie on the fitted surface, motion bounds keep the legs apart
on real walks, absurd fits are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from calib_take import KNOWN, PINS, PROTOCOL, build_take, known_performer, typical_performer
from helpers_body import region_distance

from egonorm_core import body as B
from egonorm_core import body_reference as R
from egonorm_core.body import BodyParams, body_world, build_body_model
from egonorm_core.body_bounds import leg_axis_distances, segment_distances
from egonorm_core.body_fit import (
    FIT_KEYS,
    PLACE_KEYS,
    BodyFitError,
    check_plausible,
    fit_body,
)
from egonorm_core.body_holds import (
    PLACES,
    Hold,
    HoldSettings,
    find_holds,
    palm_speed,
    take_pose,
)
from egonorm_core.body_reference import signed_distance_numpy
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import Character, character_from_motion
from egonorm_core.skeleton import Motion

MOCAP = Path(__file__).resolve().parents[2].parent / "shared" / "mocap"
WALKS = sorted(MOCAP.glob("bn1_walk_*.bvh")) + sorted(MOCAP.glob("cmu*walk*.bvh"))
needs_corpus = pytest.mark.skipif(not WALKS, reason="shared mocap corpus (../shared/mocap) "
                                                    "absent")
#: region(s) of the known model each place's surface belongs to (for the reference distance)
PLACE_REGIONS = {"head top": (B.HEAD,), "face": (B.HEAD,), "back of the head": (B.HEAD,),
                 "chest": (B.CHEST, B.BELLY), "belly": (B.BELLY, B.PELVIS, B.CHEST),
                 "lower back": (B.BELLY, B.PELVIS, B.CHEST),
                 "left hip": (B.BELLY, B.PELVIS), "right hip": (B.BELLY, B.PELVIS),
                 "left thigh": (B.LEFT_UPPER_LEG,), "right thigh": (B.RIGHT_UPPER_LEG,),
                 "left knee": (B.LEFT_UPPER_LEG, B.LEFT_LOWER_LEG),
                 "right knee": (B.RIGHT_UPPER_LEG, B.RIGHT_LOWER_LEG),
                 "left forearm": (B.LEFT_LOWER_ARM,), "right forearm": (B.RIGHT_LOWER_ARM,)}


@pytest.fixture(scope="module")
def protocol_take():
    motion, touches = build_take()
    typical = typical_performer()
    take = take_pose(typical, motion)
    holds, still = find_holds(typical, take)
    return motion, touches, typical, take, holds, still


@pytest.fixture(scope="module")
def protocol_fit(protocol_take):
    _, _, typical, take, holds, _ = protocol_take
    return fit_body(typical, take, holds)


def test_overrides_of_ring_extents_and_segments_reach_the_model() -> None:
    ch = known_performer(BodyParams(chest_front=0.2, waist_back=0.05, hand_length=0.3))
    assert ch.body.params.chest_front == 0.2 and ch.body.params.waist_back == 0.05
    assert ch.body.eff_length[0] == ch.body.eff_length[1] == 0.3
    G0, P0 = ch.rest_world()
    verts = body_world(ch.body, G0, P0)
    ring = verts[2 + 2 * B.RING_VERTICES: 2 + 3 * B.RING_VERTICES]   # the chest ring
    centre = 0.5 * (ring[0] + ring[4])                   # its two side vertices
    front = ring[2]
    assert float((front - centre) @ ch.body.forward) == pytest.approx(0.2, abs=1e-9)


def test_every_protocol_touch_is_found_once_and_classified(protocol_take) -> None:
    _, touches, _, _, holds, _ = protocol_take
    assert [(h.hand, h.place) for h in holds] == list(PROTOCOL)
    for h, t in zip(holds, touches, strict=True):
        assert h.place in PLACES
        assert abs(h.start - t.start) <= 3 and abs(h.end - t.end) <= 3
        assert h.duration == pytest.approx(1.0, abs=0.1)


def test_other_still_hands_are_not_touches(protocol_take) -> None:
    _, touches, _, _, holds, still = protocol_take
    # the free hand hangs still during each touch: reported as such, never a hold
    assert len(still) == len(touches)
    assert all(s.reason.startswith("not near the body") for s in still)


def test_speed_is_measured_in_the_hips_frame(protocol_take) -> None:
    motion, touches, typical, _, _, _ = protocol_take
    # the whole performer walking off at 1 m/s does not change the palm speed
    moving = motion.translations.copy()
    t = np.arange(motion.num_frames) * motion.frame_time
    moving[:, 0, 2] += 1.0 * t
    walk = Motion(motion.skeleton, motion.rotations, moving, motion.frame_time)
    a = palm_speed(typical.body, take_pose(typical, motion), "right",
                   typical.humanoid.index("hips"), 0.1)
    b = palm_speed(typical.body, take_pose(typical, walk), "right",
                   typical.humanoid.index("hips"), 0.1)
    assert np.allclose(a, b, atol=1e-9)
    holds, _ = find_holds(typical, take_pose(typical, walk))
    assert [(h.hand, h.place) for h in holds] == list(PROTOCOL)


def test_fit_recovers_the_known_body(protocol_take, protocol_fit) -> None:
    r = protocol_fit
    for key in sorted(set(PINS.values())):
        assert r.values[key] == pytest.approx(getattr(KNOWN, key), abs=0.002), key
        # and each pinned value really moved from the typical one
        assert abs(r.typical[key] - getattr(KNOWN, key)) > 0.002, key
    # keys no hold may move and no motion bound changed stay typical
    free = {k for h in protocol_take[4] for k in PLACE_KEYS[h.place]}
    changed = {n.split(" ")[0] for n in r.notes}
    for key in FIT_KEYS:
        if key not in free and key not in changed:
            assert r.values[key] == r.typical[key], key


def test_holds_lie_on_the_fitted_surface_by_an_independent_distance(protocol_take,
                                                                    protocol_fit) -> None:
    _, _, typical, take, holds, _ = protocol_take
    r = protocol_fit
    fitted = Character("fitted", typical.skeleton, typical.humanoid, r.model,
                       typical.rest_rotations, typical.rest_translations)
    assert np.max(np.abs(r.residuals)) < 0.005
    for h in holds:
        G, P = take.G[h.frame], take.P[h.frame]
        verts = body_world(r.model, G, P)
        p = h.point(take)
        d = min(region_distance(fitted, verts, P, p, reg) for reg in PLACE_REGIONS[h.place])
        assert abs(d - r.model.hand_radius) < 0.005, h.place
        # outside the body everywhere else too (reference signed distance, own arm aside)
        sd, _ = signed_distance_numpy(r.model, verts, G, P, p)
        assert sd > 0.0, h.place


def test_typical_model_misses_the_known_surface(protocol_take) -> None:
    # the check above can fail: on the typical body the same holds are centimetres off
    _, _, typical, take, holds, _ = protocol_take
    from egonorm_core.body_fit import hold_gaps
    gaps = hold_gaps(typical, typical.body, take, holds)
    assert np.max(np.abs(gaps)) > 0.02


def test_any_subset_in_any_order() -> None:
    touches = (("left", "right knee"), ("right", "belly"), ("left", "face"),
               ("left", "right forearm"), ("right", "lower back"))
    motion, _ = build_take(touches, seed=3)
    typical = typical_performer()
    take = take_pose(typical, motion)
    holds, _ = find_holds(typical, take)
    assert [(h.hand, h.place) for h in holds] == list(touches)
    r = fit_body(typical, take, holds)
    assert np.max(np.abs(r.residuals)) < 0.005
    for key in ("waist_front", "waist_back", "head_radius", "lower_arm_radius"):
        assert r.values[key] == pytest.approx(getattr(KNOWN, key), abs=0.003), key


def test_short_touches_are_not_holds() -> None:
    from calib_take import TakeBuilder
    b = TakeBuilder(known_performer(), seed=5)
    b.hold(b.neutral, 0.5, noise_deg=0.3)
    b.touch("right", "chest", seconds=0.3)
    typical = typical_performer()
    holds, _ = find_holds(typical, take_pose(typical, b.motion()))
    assert holds == []
    holds, _ = find_holds(typical, take_pose(typical, b.motion()),
                          HoldSettings(min_duration=0.2))
    assert [(h.hand, h.place) for h in holds] == [("right", "chest")]


def test_without_holds_the_motion_only_fit_keeps_typical_proportions(protocol_take) -> None:
    _, _, typical, take, _, _ = protocol_take
    r = fit_body(typical, take)
    assert r.residuals.shape == (0,) and r.holds == ()
    # standing hip-width apart with arms clear of the torso: nothing changes but the forearm
    # radius, which the palm resting on the other forearm bounds (body_arm_bounds: the
    # wrist's distance to that forearm's axis), close to the known body's
    rest = {k: v for k, v in r.values.items() if k != "lower_arm_radius"}
    assert rest == {k: v for k, v in r.typical.items() if k != "lower_arm_radius"}
    assert r.values["lower_arm_radius"] < r.typical["lower_arm_radius"]
    assert abs(r.values["lower_arm_radius"] - KNOWN.lower_arm_radius) < 0.003
    assert len(r.notes) == 1 and "other forearm" in r.notes[0]


def test_legs_passing_close_shrink_the_leg_radii(protocol_take) -> None:
    motion, _, typical, _, _, _ = protocol_take
    # the right leg swings in until its foot is 7 cm from the left one at mid-take
    rot = motion.rotations.copy()
    from egonorm_core import quat
    F = motion.num_frames
    ang = 0.14 * np.sin(np.linspace(0.0, np.pi, F))     # inwards, about the hip's Z axis
    j = typical.humanoid.index("rightUpperLeg")
    rot[:, j] = quat.mul(rot[:, j], quat.from_axis_angle([0.0, 0.0, 1.0], ang))
    take = take_pose(typical, Motion(motion.skeleton, rot, motion.translations,
                                     motion.frame_time))
    d = leg_axis_distances(typical, take)
    r = fit_body(typical, take)
    ru, rl = r.values["upper_leg_radius"], r.values["lower_leg_radius"]
    assert ru < r.typical["upper_leg_radius"] and rl < r.typical["lower_leg_radius"]
    assert np.all(d["upper"] >= 2 * ru) and np.all(d["lower"] >= 2 * rl)
    assert np.all(d["cross"] >= ru + rl)
    assert r.leg_overlap_frames == 0 and any("leg axes" in n for n in r.notes)


def _fake_hold(ch: Character, take, place: str, joint: str, offset: np.ndarray) -> Hold:
    j = ch.humanoid.index(joint)
    return Hold("right", place, 0, 30, 15, 0.5, j, np.asarray(offset, dtype=float), 0.0)


def test_absurd_fits_are_refused(protocol_take) -> None:
    _, _, typical, take, _, _ = protocol_take
    # a "chest" touch 45 cm in front of the chest joint: deeper than the torso is tall
    far = _fake_hold(typical, take, "chest", "chest", 0.45 * typical.body.forward)
    with pytest.raises(BodyFitError, match="chest_front"):
        fit_body(typical, take, [far])
    # a "thigh" touch on the thigh's axis: the radius would be zero or negative
    inside = _fake_hold(typical, take, "left thigh", "leftUpperLeg", np.array([0, -0.2, 0]))
    with pytest.raises(BodyFitError, match="upper_leg_radius .* zero or negative"):
        fit_body(typical, take, [inside])


def test_plausibility_limits() -> None:
    ch = typical_performer()
    check_plausible(ch, ch.body)
    for params, match in ((BodyParams(head_radius=0.3), "head_radius .* more than 0.09"),
                          (BodyParams(chest_front=0.26, chest_back=0.255), "deeper than tall"),
                          (BodyParams(lower_leg_radius=0.001), "lower_leg_radius .* zero")):
        G0, P0 = ch.rest_world()
        model = build_body_model(ch.skeleton, ch.humanoid, G0, P0, params)
        with pytest.raises(BodyFitError, match=match):
            check_plausible(ch, model)


def test_a_take_on_another_skeleton_is_refused(protocol_take) -> None:
    motion = protocol_take[0]
    sk = motion.skeleton
    names = tuple("tail" if n == "head_end" else n for n in sk.names)
    other = Motion(type(sk)(names, sk.parents, sk.offsets, sk.is_end), motion.rotations,
                   motion.translations, motion.frame_time)
    with pytest.raises(ValueError, match="'head_end'"):
        take_pose(typical_performer(), other)


def test_segment_distances_match_dense_sampling() -> None:
    rng = np.random.default_rng(1)
    p0, p1, q0, q1 = (rng.normal(size=(200, 3)) for _ in range(4))
    q1[:20] = q0[:20] + 1e-3 * (p1[:20] - p0[:20])      # near-degenerate and parallel cases
    got = segment_distances(p0, p1, q0, q1)
    t = np.linspace(0.0, 1.0, 401)
    a = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]
    b = q0[:, None] + t[None, :, None] * (q1 - q0)[:, None]
    ref = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
    assert np.all(got <= ref + 1e-12)
    assert np.allclose(got, ref, atol=5e-3)


def _dense_leg_gaps(ch: Character, take, ru: float, rl: float) -> float:
    """Smallest (axis distance - sum of radii) over frames and leg pairs, by sampling."""
    h = ch.humanoid
    P = take.P
    t = np.linspace(0.0, 1.0, 101)

    def pts(a: str, b: str) -> np.ndarray:
        pa, pb = P[:, h.index(a)], P[:, h.index(b)]
        return pa[:, None] + t[None, :, None] * (pb - pa)[:, None]

    segs = {(s, part): pts(s + j0, s + j1) for s in ("left", "right")
            for part, j0, j1 in (("u", "UpperLeg", "LowerLeg"), ("l", "LowerLeg", "Foot"))}
    radius = {"u": ru, "l": rl}
    worst = np.inf
    for (pa, pb) in (("u", "u"), ("l", "l"), ("u", "l"), ("l", "u")):
        a, b = segs[("left", pa)], segs[("right", pb)]
        d = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=-1).min(axis=(1, 2))
        worst = min(worst, float(np.min(d - radius[pa] - radius[pb])))
    return worst


@needs_corpus
@pytest.mark.parametrize("path", WALKS, ids=[p.name for p in WALKS])
def test_motion_only_fit_of_corpus_walks_keeps_the_legs_apart(path: Path) -> None:
    from egonorm_server.characters import performer_from_clip
    clip = read_bvh(path)
    motion, _, _ = clip_to_motion(clip)
    ch = performer_from_clip(clip, name=path.stem)
    take = take_pose(ch, motion)
    before = _dense_leg_gaps(ch, take, ch.body.params.upper_leg_radius or 0.0,
                             ch.body.params.lower_leg_radius or 0.0)
    r = fit_body(ch, take)
    after = _dense_leg_gaps(ch, take, r.values["upper_leg_radius"],
                            r.values["lower_leg_radius"])
    assert after > 0.0, f"legs intersect by {-1000 * after:.1f} mm (typical: {before:.3f})"
    assert r.leg_overlap_frames == 0


@needs_corpus
def test_corpus_hand_on_hip_is_found_and_fitted() -> None:
    path = MOCAP / "bn2_wave-right-hand_masculine_001.bvh"
    from egonorm_server.characters import performer_from_clip
    clip = read_bvh(path)
    motion, _, _ = clip_to_motion(clip)
    ch = performer_from_clip(clip, name=path.stem)
    take = take_pose(ch, motion)
    holds, _ = find_holds(ch, take)
    # MANIFEST: left hand on the left hip (akimbo) over frames 3-192 while the right waves
    hip = [h for h in holds if (h.hand, h.place) == ("left", "left hip")]
    assert hip and max(h.duration for h in hip) > 4.0
    assert not [h for h in holds if h.hand == "right"]
    r = fit_body(ch, take, holds)
    assert np.max(np.abs(r.residuals)) < 0.005


def test_character_from_motion_accepts_the_fitted_params(protocol_take, protocol_fit) -> None:
    motion = protocol_take[0]
    ch = character_from_motion("p", motion, 1.0, 0, None, protocol_fit.params)
    for key in FIT_KEYS:
        assert getattr(ch.body.params, key) == pytest.approx(protocol_fit.values[key])


def test_arms_hanging_close_shrink_the_arm_radius() -> None:
    """Arms hanging 3 degrees out touch the typical chest: the motion-only fit thins the
    upper arm until the arm axis clears the torso mesh by its radius (reference signed
    distance), on at least 95 % of the frames (the bound is a 5th percentile)."""
    from calib_take import TakeBuilder

    from egonorm_core import quat
    b = TakeBuilder(known_performer(), seed=6)
    close = b.neutral.copy()
    for side, s in (("left", -1.0), ("right", 1.0)):
        close[b.idx(side + "UpperArm")] = quat.from_axis_angle([0, 0, 1], s * np.radians(87))
    b.hold(close, 2.0, noise_deg=0.2)
    typical = typical_performer()
    take = take_pose(typical, b.motion())
    r = fit_body(typical, take)
    ru = r.values["upper_arm_radius"]
    assert ru < r.typical["upper_arm_radius"] - 0.002
    assert any("arm hangs" in n for n in r.notes)
    h = typical.humanoid
    clear = []
    for f in range(0, take.num_frames, 6):
        G, P = take.G[f], take.P[f]
        verts = body_world(r.model, G, P)
        worst = np.inf
        for side in ("left", "right"):
            ua, la = P[h.index(side + "UpperArm")], P[h.index(side + "LowerArm")]
            for t in (0.5, 0.75, 1.0):
                p = ua + t * (la - ua)
                d = min(R.point_triangle_distance(p, *verts[tri]) for tri in r.model.tris)
                if R.winding_number(verts, r.model.tris, p) > 0.5:
                    d = -d
                worst = min(worst, d - ru)
        clear.append(worst)
    clear = np.array(clear)
    assert np.mean(clear >= 0.0) >= 0.95 and clear.min() > -0.001
