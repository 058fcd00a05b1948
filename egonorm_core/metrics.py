"""Evaluation metrics (METHOD.md §6), computed on each character's *own* body model.

Pure numpy, no I/O, independent of the retargeting kernels (an evaluation must not share
the method's geometry code, or a bug there would cancel out). Every method's avatar motion
and the performer's motion are measured with the same functions: the performer on the
performer's body model, each avatar on its own.

Definitions (``h`` = the body model's height, ``r_h`` its hand radius; metres, seconds):

- **Effectors**: the wrists (``leftHand``, ``rightHand``; sphere radius ``hand_radius``) and
  the ankles (``leftFoot``, ``rightFoot``; sphere radius ``foot_radius``).
- **Hand**: a capsule of radius ``r_h`` from the wrist along the hand bone by the body
  model's hand length (``BodyModel.eff_dir_local`` / ``eff_length``), sampled at the axial
  fractions :data:`HAND_SAMPLES` (0, 1/4, 1/2, 3/4, 1): contact is made by the palm, the
  back of the hand and the fingertips, not only by a sphere at the wrist.
- **Surface distance** of a hand to a region (:func:`hand_region_distances`): the smallest
  over the hand's samples of: for a mesh region (head, chest, belly, pelvis) the distance
  from the sample to the closest triangle of that region minus ``r_h`` (when the sample is
  inside the closed mesh, winding number > 0.5, the region owning the closest triangle gets
  the negated distance minus ``r_h``); for a limb capsule the distance to its axis segment
  minus its radius minus ``r_h``; for the other hand the smallest sample-to-sample
  distance minus ``2 r_h``. The hand's own arm, the hand itself and the feet are not
  regions of a hand. Negative = overlapping.
- **Contact**: surface distance <= ``delta(h) = contact_distance_m * h / reference_height_m``
  (1.5 cm for a 1.7 m body, proportional to the height: a 1.15 m child has 1.01 cm).
- **Penetration** (:func:`penetration_depths`): per frame and effector chain (hand + forearm,
  foot + shin) the deepest intrusion into a non-adjacent body part: the closed head/torso
  mesh and the capsules of the other limbs (the chain's own upper and lower segment are
  adjacent and excluded). The effector sphere intrudes ``max(0, r_e - sd)``, ``sd`` the
  signed distance of its centre (to the mesh; to a capsule: axis distance minus radius).
  The forearm (shin) capsule is sampled as spheres of its radius at the axial fractions
  ``limb_samples`` (0.2, 0.4, 0.6, 0.8 from elbow/knee to wrist/ankle); each intrudes the
  same way. For capsule-capsule contact a sample sphere's overlap ``r1 + r2 - |x - seg2|``
  is a lower bound of the true overlap ``r1 + r2 - dist(seg1, seg2)``, exact when the
  deepest point is at a sample; the end near the wrist is covered by the hand sphere.
- **Recall**: over (frame, hand, region) instances where the performer is in contact, the
  share where the avatar is within its own ``delta(h')`` of the same region. **False
  contact**: an avatar instance in contact whose performer instance is not; counted as
  instances and as frames with at least one (rate = frames / all frames).
- **Proximity error**: over instances where the performer is not in contact and its surface
  distance is below ``proximity_band * h``: mean ``|d'/h' - d/h|``.
- **Jerk**: per hand ``|third finite difference of the wrist position| / dt^3`` (m/s^3),
  divided by the height; the jerk ratio is the avatar's mean over frames and hands divided
  by the performer's on the same frames (a wrong header frame time cancels exactly).
- **Fidelity**: mean angle (radians) between avatar and performer world directions of the
  upper and lower arm and leg bones (8 bones, mean over frames and bones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import body as B
from .character import Character
from .metrics_geometry import _Mesh, point_segment_distance, qrotate

F64 = NDArray[np.float64]
Ints = NDArray[np.int64]
Summary = dict[str, Any]
NUM_REGIONS = B.NUM_REGIONS
REGION_NAMES = B.REGION_NAMES

#: Effector chains (limb root, middle, effector) in effector order.
LIMBS: tuple[tuple[str, str, str], ...] = (
    ("leftUpperArm", "leftLowerArm", "leftHand"),
    ("rightUpperArm", "rightLowerArm", "rightHand"),
    ("leftUpperLeg", "leftLowerLeg", "leftFoot"),
    ("rightUpperLeg", "rightLowerLeg", "rightFoot"))
#: Regions of each chain's own (adjacent) upper and lower segment.
OWN_REGIONS: tuple[tuple[int, int], ...] = (
    (B.LEFT_UPPER_ARM, B.LEFT_LOWER_ARM), (B.RIGHT_UPPER_ARM, B.RIGHT_LOWER_ARM),
    (B.LEFT_UPPER_LEG, B.LEFT_LOWER_LEG), (B.RIGHT_UPPER_LEG, B.RIGHT_LOWER_LEG))
MESH_REGIONS: tuple[int, ...] = (B.HEAD, B.CHEST, B.BELLY, B.PELVIS)
HAND_REGIONS: tuple[int, int] = (B.LEFT_HAND, B.RIGHT_HAND)
#: Report groups of the regions a hand can touch (a hand never touches its own arm, so any
#: arm region a hand touches is the *other* arm); feet are never a hand's region.
GROUP_NAMES: tuple[str, ...] = ("head", "chest", "belly", "pelvis", "otherUpperArm",
                                "otherLowerArm", "upperLeg", "lowerLeg", "otherHand")
REGION_GROUP: dict[int, str] = dict(zip(
    (B.HEAD, B.CHEST, B.BELLY, B.PELVIS, B.LEFT_UPPER_ARM, B.RIGHT_UPPER_ARM, B.LEFT_LOWER_ARM,
     B.RIGHT_LOWER_ARM, B.LEFT_UPPER_LEG, B.RIGHT_UPPER_LEG, B.LEFT_LOWER_LEG,
     B.RIGHT_LOWER_LEG, B.LEFT_HAND, B.RIGHT_HAND),
    ("head", "chest", "belly", "pelvis", "otherUpperArm", "otherUpperArm", "otherLowerArm",
     "otherLowerArm", "upperLeg", "upperLeg", "lowerLeg", "lowerLeg", "otherHand",
     "otherHand"), strict=True))


@dataclass(frozen=True)
class MetricSettings:
    """Thresholds of the metrics (metres unless stated).

    Attributes:
        contact_distance_m: contact threshold ``delta`` of a body of ``reference_height_m``.
        reference_height_m: the height at which ``delta = contact_distance_m``.
        proximity_band: proximity error counts instances closer than this x height [-].
        penetration_threshold_m: "share of frames deeper than" this.
        limb_samples: axial fractions where forearm/shin spheres are sampled [-].
    """

    contact_distance_m: float = 0.015
    reference_height_m: float = 1.7
    proximity_band: float = 0.25
    penetration_threshold_m: float = 0.01
    limb_samples: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8)

    def delta(self, height: float) -> float:
        """Contact threshold (m) of a body ``height`` metres tall."""
        return self.contact_distance_m * height / self.reference_height_m


@dataclass(frozen=True, eq=False)
class PosedBody:
    """A body model posed over F frames (world, metres).

    Attributes:
        height: body height h [m]; frame_time: seconds per frame.
        verts: (F, V, 3) mesh vertices; tris: int (T, 3) outward; tri_region: int (T,).
        cap_a, cap_b: (F, K, 3) capsule axis end points; cap_radius: (K,); cap_region: int (K,).
        limbs: (F, 4, 3, 3) joint positions (root, middle, effector) of :data:`LIMBS`.
        hand_radius, foot_radius: effector sphere radii [m].
        hand_tips: (F, 2, 3) the far end of each hand's capsule (wrist along the hand bone by
            the body model's hand length); the hand is the capsule wrist -> tip.
    """

    height: float
    frame_time: float
    verts: F64
    tris: NDArray[np.int_]
    tri_region: NDArray[np.int_]
    cap_a: F64
    cap_b: F64
    cap_radius: F64
    cap_region: NDArray[np.int_]
    limbs: F64
    hand_radius: float
    foot_radius: float
    hand_tips: F64 | None = None

    @property
    def num_frames(self) -> int:
        """F."""
        return int(self.limbs.shape[0])

    @property
    def effectors(self) -> F64:
        """(F, 4, 3) wrist and ankle positions."""
        return self.limbs[:, :, 2]

    @property
    def effector_radius(self) -> F64:
        """(4,) sphere radius of each effector."""
        return np.array([self.hand_radius, self.hand_radius, self.foot_radius,
                         self.foot_radius])


def posed_body(character: Character, G: F64, P: F64, frame_time: float) -> PosedBody:
    """Pose a character's body model with world rotations G (F, J, 4), positions P (F, J, 3)."""
    b, h = character.body, character.humanoid
    vj = b.vert_joint
    verts = P[:, vj] + qrotate(G[:, vj], b.vert_local[None])
    limb_ids = np.array([[h.index(n) for n in limb] for limb in LIMBS])
    return PosedBody(
        height=float(b.height), frame_time=float(frame_time), verts=verts,
        tris=b.tris.astype(np.int64), tri_region=b.tri_region.astype(np.int64),
        cap_a=P[:, b.cap_j0], cap_b=P[:, b.cap_j1], cap_radius=b.cap_radius.astype(float),
        cap_region=b.cap_region.astype(np.int64), limbs=P[:, limb_ids],
        hand_radius=float(b.hand_radius), foot_radius=float(b.foot_radius),
        hand_tips=_hand_tips(character, G, P))


def _hand_tips(character: Character, G: F64, P: F64) -> F64:
    """(F, 2, 3) hand capsule tips: wrist + G_wrist * direction * hand length."""
    b, h = character.body, character.humanoid
    out = np.empty((P.shape[0], 2, 3))
    for e, name in enumerate(("leftHand", "rightHand")):
        j = h.index(name)
        out[:, e] = P[:, j] + qrotate(G[:, j], b.eff_dir_local[e][None]) * b.eff_length[e]
    return out


#: axial fractions of the hand capsule at which hand distances are sampled (wrist = 0)
HAND_SAMPLES: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)


def hand_points(body: PosedBody, e: int) -> F64:
    """(S, F, 3) points along hand ``e``'s capsule axis at :data:`HAND_SAMPLES` (the wrist
    alone when the body has no hand tips)."""
    p = body.effectors[:, e]
    if body.hand_tips is None:
        return p[None]
    tip = body.hand_tips[:, e]
    return np.stack([p + f * (tip - p) for f in HAND_SAMPLES])


# ------------------------------------------------------------------------------ per frame

def hand_region_distances(body: PosedBody) -> F64:
    """Surface distances (F, 2, NUM_REGIONS) of each hand to every region [m].

    Layout and definition in the module docstring; +inf for regions that are not a hand's
    (its own arm, itself, the feet) and for mesh regions without triangles.
    """
    nf = body.num_frames
    out = np.full((nf, 2, NUM_REGIONS), np.inf)
    mesh = _Mesh(body.verts, body.tris)
    rows = np.arange(nf)
    rh = body.hand_radius
    for e in (0, 1):
        pts = hand_points(body, e)
        others = hand_points(body, 1 - e)
        for p in pts:
            cur = np.full((nf, NUM_REGIONS), np.inf)
            if mesh.count:
                sd, best, u = mesh.signed(p, rows)
                for reg in MESH_REGIONS:
                    cols = np.nonzero(body.tri_region == reg)[0]
                    if cols.size:
                        cur[:, reg] = u[:, cols].min(axis=1) - rh
                near = body.tri_region[best]
                cur[rows, near] = sd - rh
            for k in range(body.cap_region.shape[0]):
                reg = int(body.cap_region[k])
                if reg in OWN_REGIONS[e]:
                    continue
                cur[:, reg] = (point_segment_distance(p, body.cap_a[:, k], body.cap_b[:, k])
                               - body.cap_radius[k] - rh)
            for q in others:
                cur[:, HAND_REGIONS[1 - e]] = np.minimum(
                    cur[:, HAND_REGIONS[1 - e]], np.linalg.norm(p - q, axis=1) - 2.0 * rh)
            out[:, e] = np.minimum(out[:, e], cur)
    return out


def penetration_depths(body: PosedBody, settings: MetricSettings | None = None
                       ) -> tuple[F64, NDArray[np.int_]]:
    """Deepest intrusion (F, 4) [m, >= 0] of each effector chain into a non-adjacent body
    part, and the region id (F, 4) it intrudes (-1 where there is none)."""
    s = settings or MetricSettings()
    nf = body.num_frames
    depth = np.zeros((nf, 4))
    region = np.full((nf, 4), -1, dtype=np.int64)
    mesh = _Mesh(body.verts, body.tris)
    radius = body.effector_radius
    for e in range(4):
        lower = [k for k in range(body.cap_region.shape[0])
                 if int(body.cap_region[k]) == OWN_REGIONS[e][1]]
        points: list[tuple[F64, float]] = [(body.effectors[:, e], float(radius[e]))]
        for k in lower:
            for t in s.limb_samples:
                x = body.cap_a[:, k] + t * (body.cap_b[:, k] - body.cap_a[:, k])
                points.append((x, float(body.cap_radius[k])))
        others = [k for k in range(body.cap_region.shape[0])
                  if int(body.cap_region[k]) not in OWN_REGIONS[e]]
        for x, r in points:
            if mesh.count:
                rows = np.nonzero(mesh.box_distance(x) < r)[0]
                if rows.size > nf // 2:      # cheaper to compute every frame than to gather
                    rows = np.arange(nf)
                if rows.size:
                    sd, best, _u = mesh.signed(x, rows)
                    d = r - sd
                    better = d > depth[rows, e]
                    depth[rows[better], e] = d[better]
                    region[rows[better], e] = body.tri_region[best[better]]
            for k in others:
                d = r + body.cap_radius[k] - point_segment_distance(x, body.cap_a[:, k],
                                                                    body.cap_b[:, k])
                better = d > depth[:, e]
                depth[better, e] = d[better]
                region[better, e] = body.cap_region[k]
    return depth, region


def hand_jerk(body: PosedBody) -> F64:
    """Wrist jerk magnitude (F - 3, 2) [m/s^3] (third finite difference / dt^3)."""
    p = body.effectors[:, :2]
    if p.shape[0] < 4:
        return np.zeros((0, 2))
    d3 = p[3:] - 3.0 * p[2:-1] + 3.0 * p[1:-2] - p[:-3]
    return np.asarray(np.linalg.norm(d3, axis=-1) / body.frame_time ** 3)


def limb_directions(body: PosedBody) -> F64:
    """Unit world directions (F, 8, 3) of the upper and lower segment of each limb (zero
    for a zero-length bone)."""
    j = body.limbs
    v = np.concatenate([j[:, :, 1] - j[:, :, 0], j[:, :, 2] - j[:, :, 1]], axis=1)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.asarray(np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), 0.0))


def direction_angles(a: F64, b: F64) -> F64:
    """Angles (...,) [rad] between unit vectors a and b (..., 3)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.asarray(np.arctan2(cross, np.einsum("...k,...k->...", a, b)))


# ------------------------------------------------------------------------------ one run

@dataclass
class RunMetrics:
    """Accumulators of one performer -> avatar run (:func:`evaluate_run`); :func:`summary`
    turns them into the reported numbers. Counts are over (frame, hand, region) instances.

    Attributes:
        frames: F. height: avatar height [m].
        penetration, penetration_hands, penetration_feet: (F,) deepest intrusion over the
            four chains / the hand+forearm chains / the foot+shin chains [m].
        penetration_excess: (F,) ``max(0, pen' - pen h'/h)``: the avatar's intrusion beyond
            the performer's own (scaled to the avatar's height) in the same frame [m].
        contacts, hits, false_contacts: (NUM_REGIONS,) performer contacts, of those the ones
            the avatar keeps, and avatar contacts the performer did not make.
        false_contact_frames: frames with at least one false contact.
        proximity_count, proximity_sum: instances in the proximity band and their summed
            error [-]. jerk_avatar, jerk_performer: mean height-normalised hand jerk [1/s^3].
        fidelity_sum, fidelity_count: summed bone angles [rad] and their number.
        threshold_m: the penetration "deeper than" threshold [m].
    """

    frames: int
    height: float
    penetration: F64
    penetration_hands: F64
    penetration_feet: F64
    penetration_excess: F64
    contacts: Ints
    hits: Ints
    false_contacts: Ints
    false_contact_frames: int
    proximity_count: int
    proximity_sum: float
    jerk_avatar: float
    jerk_performer: float
    fidelity_sum: float
    fidelity_count: int
    threshold_m: float = 0.01


@dataclass(frozen=True, eq=False)
class PerformerFrames:
    """What every run of a clip needs of the performer (:func:`prepare`).

    Attributes:
        body: the performer's posed body; distances: (F, 2, NUM_REGIONS) surface distances;
        jerk: mean height-normalised hand jerk [1/s^3]; directions: (F, 8, 3) limb
        directions; penetration: (F,) its own deepest intrusion over the four chains [m].
    """

    body: PosedBody
    distances: F64
    jerk: float
    directions: F64
    penetration: F64


def _mean_jerk(body: PosedBody) -> float:
    j = hand_jerk(body)
    return float(j.mean()) / body.height if j.size else math.nan


def prepare(body: PosedBody, settings: MetricSettings | None = None) -> PerformerFrames:
    """The performer's per-frame quantities (reused by every run of a clip)."""
    return PerformerFrames(body, hand_region_distances(body), _mean_jerk(body),
                           limb_directions(body), penetration_depths(body, settings)[0].max(1))


def evaluate_run(performer: PerformerFrames | PosedBody, avatar: PosedBody,
                 settings: MetricSettings | None = None) -> tuple[RunMetrics, F64]:
    """Every metric of one run (performer and avatar frame-aligned, same F >= 1).

    Returns:
        ``(metrics, avatar_distances)``: the accumulators and the avatar's (F, 2,
        NUM_REGIONS) hand-region surface distances [m] (for plots).
    """
    s = settings or MetricSettings()
    perf = performer if isinstance(performer, PerformerFrames) else prepare(performer, s)
    nf = avatar.num_frames
    if perf.body.num_frames != nf or nf == 0:
        raise ValueError(f"performer has {perf.body.num_frames} frames, avatar {nf}; "
                         "need the same number, at least 1")
    d, da = perf.distances, hand_region_distances(avatar)
    hs, ha = perf.body.height, avatar.height
    cs, ca = d <= s.delta(hs), da <= s.delta(ha)
    false = ca & ~cs
    band = ~cs & (d < s.proximity_band * hs)
    err = np.abs(da[band] / ha - d[band] / hs)
    pen, _reg = penetration_depths(avatar, s)
    ang = direction_angles(limb_directions(avatar), perf.directions)
    valid = np.linalg.norm(perf.directions, axis=-1) > 0
    m = RunMetrics(
        frames=nf, height=ha, penetration=pen.max(axis=1),
        penetration_hands=pen[:, :2].max(axis=1), penetration_feet=pen[:, 2:].max(axis=1),
        penetration_excess=np.maximum(pen.max(axis=1) - perf.penetration * ha / hs, 0.0),
        contacts=cs.sum(axis=(0, 1)), hits=(cs & ca).sum(axis=(0, 1)),
        false_contacts=false.sum(axis=(0, 1)),
        false_contact_frames=int(false.any(axis=(1, 2)).sum()),
        proximity_count=int(err.size), proximity_sum=float(err.sum()),
        jerk_avatar=_mean_jerk(avatar), jerk_performer=perf.jerk,
        fidelity_sum=float(ang[valid].sum()), fidelity_count=int(valid.sum()),
        threshold_m=s.penetration_threshold_m)
    return m, da


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def summary(m: RunMetrics) -> Summary:
    """The reported numbers of one run (units in the key names; NaN where undefined):
    ``contact_recall`` (NaN without performer contacts), ``false_contact_rate`` (frames with
    a false contact / frames), penetration mean / p95 / % of height / ``penetration_share``
    (frames deeper than the threshold), ``proximity_error``, ``jerk_ratio``,
    ``fidelity_deg``, and ``regions``: group -> [performer contacts, kept]."""
    n, pen = m.frames, m.penetration
    regions = {g: [0, 0] for g in GROUP_NAMES}
    for reg, g in REGION_GROUP.items():
        regions[g][0] += int(m.contacts[reg])
        regions[g][1] += int(m.hits[reg])

    def mean(x: NDArray[Any]) -> float:
        return float(x.mean()) if n else math.nan

    return {
        "frames": n, "contact_instances": int(m.contacts.sum()),
        "contact_recall": _ratio(float(m.hits.sum()), float(m.contacts.sum())),
        "false_contact_instances": int(m.false_contacts.sum()),
        "false_contact_frames": m.false_contact_frames,
        "false_contact_rate": _ratio(m.false_contact_frames, n),
        "penetration_mean_m": mean(pen),
        "penetration_p95_m": float(np.percentile(pen, 95)) if n else math.nan,
        "penetration_share": mean(pen > m.threshold_m),
        "penetration_pct_height": 100.0 * mean(pen) / m.height,
        "penetration_hands_mean_m": mean(m.penetration_hands),
        "penetration_feet_mean_m": mean(m.penetration_feet),
        "penetration_excess_mean_m": mean(m.penetration_excess),
        "proximity_instances": m.proximity_count,
        "proximity_error": _ratio(m.proximity_sum, m.proximity_count),
        "jerk_ratio": _ratio(m.jerk_avatar, m.jerk_performer),
        "fidelity_deg": math.degrees(_ratio(m.fidelity_sum, m.fidelity_count)),
        "regions": regions}


def pool(runs: list[RunMetrics]) -> Summary:
    """Totals over several runs, in the keys of :func:`summary` plus ``runs``.

    Counts and sums are added, so recall, false-contact rate, proximity error and fidelity
    are pooled over instances / frames and penetration over all frames (its % of height
    per frame with each run's own height); the jerk ratio is the mean of the runs' ratios
    (each is scale-free; pooling raw jerk would let the noisiest capture dominate).
    """
    cat, zero = np.concatenate, np.zeros(NUM_REGIONS, np.int64)
    total = RunMetrics(
        frames=sum(r.frames for r in runs), height=1.0,
        penetration=cat([r.penetration for r in runs] or [np.zeros(0)]),
        penetration_hands=cat([r.penetration_hands for r in runs] or [np.zeros(0)]),
        penetration_feet=cat([r.penetration_feet for r in runs] or [np.zeros(0)]),
        penetration_excess=cat([r.penetration_excess for r in runs] or [np.zeros(0)]),
        contacts=sum((r.contacts for r in runs), zero), hits=sum((r.hits for r in runs), zero),
        false_contacts=sum((r.false_contacts for r in runs), zero),
        false_contact_frames=sum(r.false_contact_frames for r in runs),
        proximity_count=sum(r.proximity_count for r in runs),
        proximity_sum=sum(r.proximity_sum for r in runs), jerk_avatar=math.nan,
        jerk_performer=math.nan, fidelity_sum=sum(r.fidelity_sum for r in runs),
        fidelity_count=sum(r.fidelity_count for r in runs),
        threshold_m=runs[0].threshold_m if runs else 0.01)
    out = summary(total)
    ratios = [x for r in runs if math.isfinite(x := _ratio(r.jerk_avatar, r.jerk_performer))]
    pct = cat([100.0 * r.penetration / r.height for r in runs] or [np.zeros(0)])
    out.update(jerk_ratio=float(np.mean(ratios)) if ratios else math.nan, runs=len(runs),
               penetration_pct_height=float(pct.mean()) if pct.size else math.nan)
    return out


__all__ = ["LIMBS", "REGION_GROUP", "GROUP_NAMES", "MetricSettings", "PosedBody",
           "posed_body", "hand_region_distances", "penetration_depths", "hand_jerk",
           "limb_directions", "direction_angles", "RunMetrics", "PerformerFrames", "prepare",
           "evaluate_run", "summary", "pool"]
