"""The arm bounds of the motion-only fit (egonorm_core.body_arm_bounds): takes built on a known
body whose forearms rest on its surface, fitted starting from the typical body; the result
is checked with the plain-numpy reference signed distance (egonorm_core.body_reference)."""

from __future__ import annotations

import numpy as np
import pytest
from calib_take import TakeBuilder, known_performer, typical_performer
from poses import reach

from egonorm_core import body_reference as R
from egonorm_core.body import BodyParams, body_world
from egonorm_core.body_fit import fit_body
from egonorm_core.body_holds import PosedModel, take_pose
from egonorm_core.fk import forward
from egonorm_core.skeleton import Motion


def _belly_rest_take(known_front: float) -> tuple[object, object, object]:
    """Both wrists one hand radius in front of the known body's waist ring (forearms
    across the belly), held for 2 s with small joint noise."""
    known = known_performer(BodyParams(waist_front=known_front))
    b = TakeBuilder(known, seed=3)
    rot = b.neutral.copy()
    trans = b.trans.copy()
    G, P = forward(Motion(known.skeleton, rot[None], trans[None], 1 / 60))
    posed = PosedModel(known.body, G[0], P[0])
    verts = body_world(known.body, G[0], P[0])
    waist = verts[2 + 8: 2 + 16]               # the waist ring's 8 vertices
    centre = waist.mean(axis=0)
    fwd = known.body.forward
    lat = np.cross(known.body.up, fwd)
    for side, s in (("left", 1.0), ("right", -1.0)):
        # a point 4 cm to the side of the front, then out along the ray to the hand radius
        origin = centre + s * 0.04 * lat
        lo, hi = 0.0, 0.5
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if posed.mesh(origin + mid * fwd)[0] < known.body.hand_radius:
                lo = mid
            else:
                hi = mid
        reach(known, rot, trans, side, origin + 0.5 * (lo + hi) * fwd)
    b.hold(rot, 2.0, noise_deg=0.2)
    return known, b.motion(), rot


def _forearm_intrusions(model, ch, take, frames) -> np.ndarray:
    """Deepest intrusion [m] of either forearm (samples 1/4 .. wrist) into ``model``'s mesh
    per frame, by the reference signed distance."""
    h = ch.humanoid
    rl = float(model.cap_radius[1])
    out = []
    for f in frames:
        verts = body_world(model, take.G[f], take.P[f])
        worst = 0.0
        for side in ("left", "right"):
            la, hd = take.P[f, h.index(side + "LowerArm")], take.P[f, h.index(side + "Hand")]
            for t in (0.25, 0.5, 0.75, 1.0):
                p = la + t * (hd - la)
                d = min(R.point_triangle_distance(p, *verts[tri]) for tri in model.tris)
                if R.winding_number(verts, model.tris, p) > 0.5:
                    d = -d
                worst = max(worst, rl - d)
        out.append(worst)
    return np.array(out)


@pytest.mark.parametrize("shrink", [0.6, 0.8])
def test_forearms_resting_on_a_thinner_belly_shrink_the_waist(shrink: float) -> None:
    """The typical waist reaches further forward than the known one: the forearms resting
    on the known belly are inside the typical model; the fit takes the waist's front in
    until they are clear on 90 % of the frames, and not much beyond the known surface."""
    typical = typical_performer()
    front0 = float(typical.body.params.waist_front)
    known, motion, _ = _belly_rest_take(shrink * front0)
    take = take_pose(typical, motion)
    frames = np.arange(0, take.num_frames, 8)
    before = _forearm_intrusions(typical.body, typical, take, frames)
    assert np.median(before) > 0.01            # the typical model is entered by > 1 cm
    r = fit_body(typical, take)
    assert r.values["waist_front"] < front0 - 0.005
    assert any("forearms passed inside the torso" in n for n in r.notes)
    after = _forearm_intrusions(r.model, typical, take, frames)
    assert np.mean(after <= 0.003) >= 0.9, after
    # it stops near the known body: the front is not taken in far past the known one
    assert r.values["waist_front"] > shrink * front0 - 0.03


def test_arms_clear_of_the_torso_change_nothing() -> None:
    """Arms hanging clear (the builder's neutral pose): no torso key and no arm radius
    moves (the rest of the fit's motion bounds are checked in test_body_fit)."""
    typical = typical_performer()
    b = TakeBuilder(known_performer(), seed=5)
    b.hold(b.neutral, 2.0, noise_deg=0.2)
    r = fit_body(typical, take_pose(typical, b.motion()))
    assert r.values == r.typical, r.notes


def test_clasped_wrists_bound_the_forearm_radius() -> None:
    """The wrists 4 cm apart (hands clasped) on every frame: the forearm radius becomes
    that distance less the hand radius and the margin, as the module says."""
    typical = typical_performer()
    b = TakeBuilder(typical, seed=8)
    rot = b.neutral.copy()
    trans = b.trans.copy()
    G, P = forward(Motion(typical.skeleton, rot[None], trans[None], 1 / 60))
    h = typical.humanoid
    pelvis = P[0, h.index("hips")]
    fwd = typical.body.forward
    lat = np.cross(typical.body.up, fwd)
    centre = pelvis + 0.35 * fwd + 0.05 * typical.body.up
    for side, s in (("left", 1.0), ("right", -1.0)):
        reach(typical, rot, trans, side, centre + s * 0.02 * lat)
    b.hold(rot, 2.0, noise_deg=0.05)
    take = take_pose(typical, b.motion())
    r = fit_body(typical, take)
    from egonorm_core.body_bounds import segment_distances
    w = take.P[:, h.index("leftHand")]
    d = segment_distances(w, w, take.P[:, h.index("rightLowerArm")],
                          take.P[:, h.index("rightHand")])
    expect = float(np.percentile(d, 2.0)) - typical.body.hand_radius - 0.002
    assert expect < r.typical["lower_arm_radius"]
    assert r.values["lower_arm_radius"] == pytest.approx(
        max(expect, 0.5 * r.typical["lower_arm_radius"]), abs=2e-3)
    assert any("other forearm" in n for n in r.notes)
