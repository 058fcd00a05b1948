"""Fit a performer's body model to a take: the holds lie on the surface, the body does not
intersect itself in the take's ordinary poses (METHOD.md §1; protocol in docs/calibration.md).

Pure computation, no I/O. Steps of :func:`fit_body`:

1. Start from the current model's resolved parameters (typical human proportions of the
   skeleton where nothing else is known).
2. Motion bounds (also the whole fit when there are no holds):

   - legs: on every frame the distance between the leg capsule axes (left/right upper legs,
     lower legs, and each upper against the other lower); its ``leg_percentile`` over the
     frames, less ``margin``, bounds the sum of the two radii (so the legs do not intersect
     where they pass in a walk). Radii only shrink, at most to ``min_radius_fraction`` of
     the typical value;
   - arms at the sides (frames where an arm hangs within 30 degrees of the torso's down
     axis with the elbow bent less than 25 degrees, the hand not holding anything): the
     clearance of the arm axes (the outer half of the upper arm, the forearm) from the
     torso mesh, at ``arm_percentile`` over those frames less ``margin``, bounds the arm
     radii; where even the smallest allowed radius intersects, the nearest torso ring
     (pelvis, waist or chest) narrows by the rest.

3. Holds: Levenberg-Marquardt over the keys the holds' places may move (:data:`PLACE_KEYS`)
   minimising ``sum(rho(gap_t) / 1 mm^2) + sum(((x_k - x0_k) / (prior_sigma x0_k))^2)``
   (``rho`` the soft-L1 loss with scale ``robust_scale``; ``gap_t`` the median over the
   holds on one place, left and right sides together since the model is symmetric and
   repeated holds are one touch; plus each torso ring's
   depth / width ratio held near the typical one with ``aspect_sigma``), where each hold's
   gap
   is its palm point's signed distance to its place's component minus the hand
   radius (the palm's surface touching the body) and ``x0`` the parameters after step 2
   (so keys no hold constrains keep their value). Mesh places use the head+torso mesh;
   thighs the upper leg capsule; knees the nearer of the upper/lower leg capsules; forearms
   the lower arm capsule.
4. Refuse absurd results (:func:`check_plausible`).

The head blob's top is fixed at the skeleton's head top, so a ``head top`` hold is checked
rather than fitted; its residual is reported like the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .body import (
    LEFT_LOWER_ARM,
    LEFT_LOWER_LEG,
    LEFT_UPPER_LEG,
    RIGHT_LOWER_ARM,
    RIGHT_LOWER_LEG,
    RIGHT_UPPER_LEG,
    BodyModel,
    BodyParams,
    BodyParamsError,
    body_world,
    build_body_model,
)
from .body_holds import Hold, PosedModel, TakePose
from .character import Character
from .geometry import triangle_neighbors

#: The parameters the fit chooses (BodyParams keys), metres.
FIT_KEYS: tuple[str, ...] = (
    "pelvis_width", "waist_width", "chest_width", "shoulder_width",
    "pelvis_front", "pelvis_back", "waist_front", "waist_back",
    "chest_front", "chest_back", "shoulder_front", "shoulder_back",
    "head_radius", "upper_arm_radius", "lower_arm_radius", "upper_leg_radius",
    "lower_leg_radius")
_RINGS = ("pelvis", "waist", "chest", "shoulder")
_RADII = ("head_radius", "upper_arm_radius", "lower_arm_radius", "upper_leg_radius",
          "lower_leg_radius")
#: plausible range of each fitted dimension for a human performer, as fractions of the
#: standing height (typical values: head radius 0.057, limb radii 0.022-0.040, torso widths
#: 0.17-0.22, front/back extents about 0.05); ring keys by their suffix
LIMITS: dict[str, tuple[float, float]] = {
    "head_radius": (0.03, 0.09), "upper_arm_radius": (0.006, 0.07),
    "lower_arm_radius": (0.006, 0.07), "upper_leg_radius": (0.006, 0.07),
    "lower_leg_radius": (0.006, 0.07), "width": (0.08, 0.32), "front": (0.015, 0.15),
    "back": (0.015, 0.15)}
_FLOOR = 1e-3            # metres: the solver never goes below (then refused as zero)
_SIGMA_HOLD = 1e-3       # metres
#: the parameters each place's holds may move (the rings around the touched height and side)
PLACE_KEYS: dict[str, tuple[str, ...]] = {
    "head top": ("head_radius",), "face": ("head_radius",),
    "back of the head": ("head_radius",),
    "chest": ("waist_front", "chest_front", "shoulder_front"),
    "belly": ("pelvis_front", "waist_front", "chest_front"),
    "lower back": ("pelvis_back", "waist_back", "chest_back"),
    "left hip": ("pelvis_width", "waist_width"), "right hip": ("pelvis_width", "waist_width"),
    "left thigh": ("upper_leg_radius",), "right thigh": ("upper_leg_radius",),
    "left knee": ("upper_leg_radius", "lower_leg_radius"),
    "right knee": ("upper_leg_radius", "lower_leg_radius"),
    "left forearm": ("lower_arm_radius",), "right forearm": ("lower_arm_radius",)}
_PLACE_CAPSULES: dict[str, tuple[int, ...]] = {
    "left thigh": (LEFT_UPPER_LEG,), "right thigh": (RIGHT_UPPER_LEG,),
    "left knee": (LEFT_UPPER_LEG, LEFT_LOWER_LEG),
    "right knee": (RIGHT_UPPER_LEG, RIGHT_LOWER_LEG),
    "left forearm": (LEFT_LOWER_ARM,), "right forearm": (RIGHT_LOWER_ARM,)}

Progress = Callable[[int, int], None]


class BodyFitError(ValueError):
    """A fit that cannot be used (absurd dimensions); the message names the key."""


@dataclass(frozen=True, slots=True)
class FitSettings:
    """Settings of :func:`fit_body` (see the module docstring).

    Attributes:
        leg_percentile: percentile of the frames' leg-axis distances bounding the leg radii.
        arm_percentile: percentile of the arms-at-the-sides clearances bounding the arms.
        margin: kept between capsules that pass each other [m].
        min_radius_fraction: motion bounds never shrink a radius or ring width below this
            fraction of its typical value.
        prior_sigma: relative spread of the typical values in the hold fit.
        robust_scale: hold gaps beyond this [m] weigh linearly, not quadratically.
        aspect_sigma: spread of each torso ring's depth / width around the typical ratio
            (keeps disagreeing holds from flattening a ring into a plank).
        max_iterations: Levenberg-Marquardt iterations.
        max_frames: frames sampled evenly for the arms-at-the-sides check.
    """

    leg_percentile: float = 0.0
    arm_percentile: float = 5.0
    margin: float = 0.003
    min_radius_fraction: float = 0.3
    prior_sigma: float = 0.25
    robust_scale: float = 0.005
    aspect_sigma: float = 0.15
    max_iterations: int = 40
    max_frames: int = 400


@dataclass(frozen=True, slots=True, eq=False)
class FitResult:
    """What :func:`fit_body` found.

    Attributes:
        params: the fitted :data:`FIT_KEYS` (other keys None).
        model: the performer's body model rebuilt with them.
        holds: the holds used; residuals: (H,) gap of each hold to the fitted surface [m]
            (positive: the hand surface is off the body, negative: inside).
        typical: the starting (typical) values of :data:`FIT_KEYS` [m].
        notes: one line per change the motion bounds made, and per bound a hold overrode.
        leg_overlap_frames: frames in which the fitted leg capsules still intersect.
    """

    params: BodyParams
    model: BodyModel
    holds: tuple[Hold, ...]
    residuals: NDArray[np.float64]
    typical: dict[str, float]
    notes: tuple[str, ...] = ()
    leg_overlap_frames: int = 0
    values: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------------------ geometry

def segment_distances(p0: NDArray[np.float64], p1: NDArray[np.float64],
                      q0: NDArray[np.float64], q1: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (N,) between segments p0->p1 and q0->q1, each (N, 3) [m] (closest points
    of two clamped segments)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    a_s, e_s = np.maximum(a, 1e-18), np.maximum(e, 1e-18)
    den = a * e - b * b
    s = np.where(den > 1e-18, np.clip((b * f - c * e) / np.maximum(den, 1e-18), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    s = np.where(t < 0.0, np.clip(-c / a_s, 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    gap = p0 + s[:, None] * d1 - (q0 + t[:, None] * d2)
    return np.asarray(np.linalg.norm(gap, axis=1))


def leg_axis_distances(ch: Character, take: TakePose) -> dict[str, NDArray[np.float64]]:
    """Per-frame distances (F,) [m] between the leg capsule axes: ``upper`` (left upper vs
    right upper leg), ``lower`` (lower vs lower) and ``cross`` (an upper leg against the
    other lower leg, the smaller of the two)."""
    h = ch.humanoid
    P = take.P
    seg = {s: (P[:, h.index(s + "UpperLeg")], P[:, h.index(s + "LowerLeg")],
               P[:, h.index(s + "Foot")]) for s in ("left", "right")}
    (lu, lk, lf), (ru, rk, rf) = seg["left"], seg["right"]
    return {"upper": segment_distances(lu, lk, ru, rk),
            "lower": segment_distances(lk, lf, rk, rf),
            "cross": np.minimum(segment_distances(lu, lk, rk, rf),
                                segment_distances(lk, lf, ru, rk))}


def _unit_rows(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12))


def arms_at_sides(ch: Character, take: TakePose, side: str) -> NDArray[np.bool_]:
    """(F,) frames where the ``side`` arm hangs (module docstring)."""
    h = ch.humanoid
    P = take.P
    bottom = 0.5 * (P[:, h.index("leftUpperLeg")] + P[:, h.index("rightUpperLeg")])
    top = 0.5 * (P[:, h.index("leftUpperArm")] + P[:, h.index("rightUpperArm")])
    down = _unit_rows(bottom - top)
    ua, la, hd = (P[:, h.index(side + n)] for n in ("UpperArm", "LowerArm", "Hand"))
    arm = _unit_rows(hd - ua)
    u1, u2 = _unit_rows(la - ua), _unit_rows(hd - la)
    hang = np.einsum("ij,ij->i", arm, down) > math.cos(math.radians(30.0))
    straight = np.einsum("ij,ij->i", u1, u2) > math.cos(math.radians(25.0))
    return np.asarray(hang & straight)


# ------------------------------------------------------------------------------ fitting

def _values(model: BodyModel) -> dict[str, float]:
    return {k: float(getattr(model.params, k)) for k in FIT_KEYS}


def _build(ch: Character, values: dict[str, float]) -> BodyModel:
    G0, P0 = ch.rest_world()
    params = ch.body.overrides.merged(BodyParams(**values))
    return build_body_model(ch.skeleton, ch.humanoid, G0, P0, params)


def _leg_bounds(ch: Character, take: TakePose, v: dict[str, float], typical: dict[str, float],
                s: FitSettings, notes: list[str], limits: dict[str, float]) -> None:
    d = {k: float(np.percentile(x, s.leg_percentile)) - s.margin
         for k, x in leg_axis_distances(ch, take).items()}
    where = (f"closest of {take.num_frames} frames" if s.leg_percentile <= 0.0 else
             f"{s.leg_percentile:g}th percentile of {take.num_frames} frames")
    ru, rl = v["upper_leg_radius"], v["lower_leg_radius"]
    ru2, rl2 = min(ru, 0.5 * d["upper"]), min(rl, 0.5 * d["lower"])
    limits["upper_leg_radius"] = min(0.5 * d["upper"], d["cross"] - rl2)
    limits["lower_leg_radius"] = min(0.5 * d["lower"], d["cross"] - ru2)
    if ru2 + rl2 > d["cross"]:
        k = max(d["cross"], 0.0) / (ru2 + rl2)
        ru2, rl2 = ru2 * k, rl2 * k
    for key, old, new, what in (("upper_leg_radius", ru, ru2, "upper"),
                                ("lower_leg_radius", rl, rl2, "lower")):
        new = max(new, s.min_radius_fraction * typical[key])
        if new < old - 1e-6:
            v[key] = new
            notes.append(f"{key} {100 * old:.1f} -> {100 * new:.1f} cm: the leg axes pass "
                         f"{100 * (d[what] + s.margin):.1f} cm apart ({what}; {where})")


def torso_span(ch: Character) -> float:
    """Height [m] from the upperLeg joints' mid-point to the upperArm joints' mid-point along
    the body's up axis in the calibration pose (the ``S`` of the body model's ring table)."""
    _, P0 = ch.rest_world()
    h = ch.humanoid
    bottom = 0.5 * (P0[h.index("leftUpperLeg")] + P0[h.index("rightUpperLeg")])
    top = 0.5 * (P0[h.index("leftUpperArm")] + P0[h.index("rightUpperArm")])
    return max(float((top - bottom) @ ch.body.up), 1e-6)


def _arm_clearance(ch: Character, body: BodyModel, take: TakePose, frames: NDArray[np.int_],
                   side: str) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                       NDArray[np.float64]]:
    """Per frame: the torso clearance (signed distance) of the outer upper arm axis and of
    the forearm axis [m], and the calibration-pose height (above the upperLeg joints'
    mid-point, metres) of the torso triangle nearest to the arm."""
    h = ch.humanoid
    ua, la, hd = (h.index(side + n) for n in ("UpperArm", "LowerArm", "Hand"))
    nbr = triangle_neighbors(body.tris)
    G0, P0 = ch.rest_world()
    verts0 = body_world(body, G0, P0)
    bottom0 = 0.5 * (P0[h.index("leftUpperLeg")] + P0[h.index("rightUpperLeg")])
    cu, cl, hh = (np.empty(len(frames)) for _ in range(3))
    for i, f in enumerate(frames):
        posed = PosedModel(body, take.G[f], take.P[f], nbr)
        P = take.P[f]
        up_best = lo_best = best = np.inf
        for k, t in enumerate((0.5, 0.75, 1.0, 0.25, 0.5, 0.75, 1.0)):
            p = P[ua] + t * (P[la] - P[ua]) if k < 3 else P[la] + t * (P[hd] - P[la])
            d, tri = posed.mesh(p)
            if k < 3:
                up_best = min(up_best, d)
            else:
                lo_best = min(lo_best, d)
            if d < best:
                best = d
                hh[i] = float((verts0[body.tris[tri, 0]] - bottom0) @ body.up)
        cu[i], cl[i] = up_best, lo_best
    return cu, cl, hh


def _arm_bounds(ch: Character, take: TakePose, v: dict[str, float],
                typical: dict[str, float], busy: dict[str, NDArray[np.bool_]],
                s: FitSettings, notes: list[str], limits: dict[str, float],
                progress: Progress | None) -> None:
    body = _build(ch, v)
    span = torso_span(ch)
    for n_side, side in enumerate(("left", "right")):
        if progress is not None:
            progress(n_side, 2)
        frames = np.flatnonzero(arms_at_sides(ch, take, side) & ~busy[side])
        if len(frames) == 0:
            continue
        if len(frames) > s.max_frames:
            frames = frames[np.linspace(0, len(frames) - 1, s.max_frames).astype(int)]
        cu, cl, hh = _arm_clearance(ch, body, take, frames, side)
        for key, c in (("upper_arm_radius", cu), ("lower_arm_radius", cl)):
            clear = float(np.percentile(c, s.arm_percentile)) - s.margin
            old = v[key]
            floor = s.min_radius_fraction * typical[key]
            limits[key] = min(limits.get(key, np.inf), clear)
            if clear < old:
                v[key] = max(clear, floor)
                notes.append(f"{key} {100 * old:.1f} -> {100 * v[key]:.1f} cm: the {side} "
                             f"arm hangs {100 * (clear + s.margin):.1f} cm from the torso "
                             f"({len(frames)} frames with the arm at the side)")
            if clear < floor:
                ring_h = np.array([0.0, 0.35, 0.70]) * span
                ring = ("pelvis", "waist", "chest")[
                    int(np.argmin(np.abs(ring_h - float(np.median(hh)))))]
                key_w = ring + "_width"
                w_old = v[key_w]
                v[key_w] = max(w_old - 2.0 * (floor - clear),
                               s.min_radius_fraction * typical[key_w])
                notes.append(f"{key_w} {100 * w_old:.1f} -> {100 * v[key_w]:.1f} cm: the "
                             f"{side} arm at the side would still enter the torso")
    if progress is not None:
        progress(2, 2)


def hold_gaps(ch: Character, model: BodyModel, take: TakePose, holds: Sequence[Hold]
              ) -> NDArray[np.float64]:
    """Gap (H,) of each hold's palm point to its place's component on ``model`` minus the
    hand radius [m] (0: the hand surface touches the body)."""
    nbr = triangle_neighbors(model.tris)
    out = np.empty(len(holds))
    posed: dict[int, PosedModel] = {}
    for i, hd in enumerate(holds):
        pm = posed.get(hd.frame)
        if pm is None:
            pm = posed[hd.frame] = PosedModel(model, take.G[hd.frame], take.P[hd.frame], nbr)
        p = hd.point(take)
        caps = _PLACE_CAPSULES.get(hd.place)
        if caps is None:
            d = pm.mesh(p)[0]
        else:
            d = min(pm.capsule(int(np.flatnonzero(model.cap_region == c)[0]), p)[0]
                    for c in caps)
        out[i] = d - model.hand_radius
    return out


def _touch(place: str) -> str:
    """The place without its side: the model's left and right share their parameters."""
    return place.removeprefix("left ").removeprefix("right ")


def _aspect(v: dict[str, float], ring: str) -> float:
    return (v[ring + "_front"] + v[ring + "_back"]) / max(v[ring + "_width"], 1e-6)


def _levenberg_marquardt(fn: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                         x0: NDArray[np.float64], sigma: NDArray[np.float64],
                         iterations: int) -> NDArray[np.float64]:
    """Minimise |fn(x) / 1 mm|^2 + |(x - x0) / sigma|^2 with x >= 1 mm (forward-difference
    Jacobian)."""
    def full(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([fn(x) / _SIGMA_HOLD, (x - x0) / sigma])

    x = x0.copy()
    r = full(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        J = np.empty((r.shape[0], x.shape[0]))
        for k in range(x.shape[0]):
            xs = x.copy()
            xs[k] += 1e-5
            J[:, k] = (full(xs) - r) / 1e-5
        A, g = J.T @ J, J.T @ r
        while True:
            step = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-9), g)
            xn = np.maximum(x + step, _FLOOR)
            rn = full(xn)
            cn = float(rn @ rn)
            if cn < cost:
                x, r, cost = xn, rn, cn
                lam = max(lam * 0.3, 1e-9)
                break
            lam *= 10.0
            if lam > 1e10:
                return x
        if float(np.max(np.abs(step))) < 1e-6:
            break
    return x


def check_plausible(ch: Character, model: BodyModel, holds: Sequence[Hold] = ()) -> None:
    """Refuse absurd fitted dimensions of ``model`` (built on ``ch``'s calibration pose).

    Raises:
        BodyFitError: a radius, width or extent that is zero or negative, outside its
            range as fractions of the height (:data:`LIMITS`), or a torso ring deeper than
            the torso is tall (the upperLeg to the upperArm joints). The message names the
            key and the places of the ``holds`` that moved it.
    """
    H = model.height
    p = model.params

    def pulled(k: str) -> str:
        places = sorted({h.place for h in holds if k in PLACE_KEYS[h.place]})
        return f" (moved there by the holds on {', '.join(places)})" if places else ""

    for k in FIT_KEYS:
        x = float(getattr(p, k))
        if not x > _FLOOR * 1.0001:
            raise BodyFitError(f"fitted {k} is {100 * x:.1f} cm: zero or negative (a hold "
                               f"lies at or inside the body's axis){pulled(k)}; not used")
    for k in FIT_KEYS:
        lo, hi = LIMITS[k.split("_", 1)[1] if k.startswith(_RINGS) else k]
        x = float(getattr(p, k))
        if not lo * H <= x <= hi * H:
            side = f"less than {lo:g}" if x < lo * H else f"more than {hi:g}"
            raise BodyFitError(f"fitted {k} is {100 * x:.1f} cm, {side} of the height "
                               f"({100 * H:.0f} cm){pulled(k)}; not used")
    tall = torso_span(ch)
    for r in _RINGS:
        depth = float(getattr(p, r + "_front")) + float(getattr(p, r + "_back"))
        if depth > tall:
            raise BodyFitError(f"fitted torso is deeper than tall: {r}_front + {r}_back = "
                               f"{100 * depth:.1f} cm > {100 * tall:.1f} cm (hip joints to "
                               f"shoulder joints){pulled(r + '_front') or pulled(r + '_back')}"
                               "; not used")


def fit_body(ch: Character, take: TakePose, holds: Sequence[Hold] = (),
             settings: FitSettings | None = None, progress: Progress | None = None
             ) -> FitResult:
    """Fit the performer's body model (module docstring); without holds the motion-only fit.

    Args:
        ch: the performer (skeleton, calibration pose, current model and its overrides).
        take: the take's world pose (:func:`~egonorm_core.body_holds.take_pose`).
        holds: from :func:`~egonorm_core.body_holds.find_holds` on the same take.
        settings: see :class:`FitSettings`.
        progress: called with (done, total) during the per-frame passes.

    Raises:
        BodyFitError: the result is absurd (:func:`check_plausible`).
    """
    s = settings or FitSettings()
    typical = _values(ch.body)
    v = dict(typical)
    notes: list[str] = []
    limits: dict[str, float] = {}
    _leg_bounds(ch, take, v, typical, s, notes, limits)
    busy = {side: np.zeros(take.num_frames, dtype=bool) for side in ("left", "right")}
    for hd in holds:
        busy[hd.hand][hd.start:hd.end] = True
    _arm_bounds(ch, take, v, typical, busy, s, notes, limits, progress)
    if holds:
        free = [k for k in FIT_KEYS if any(k in PLACE_KEYS[h.place] for h in holds)]
        # repeated holds on one place are one touch, and the body is symmetric: the median
        # gap of the holds on a place (left and right sides together) is one residual
        keys = sorted({_touch(h.place) for h in holds})
        groups = [np.array([i for i, h in enumerate(holds) if _touch(h.place) == k])
                  for k in keys]
        x0 = np.array([v[k] for k in free])
        before = dict(v)

        def gaps(x: NDArray[np.float64]) -> NDArray[np.float64]:
            vx = v | dict(zip(free, x.tolist(), strict=True))
            aspect = [(_aspect(vx, r) - _aspect(typical, r)) / s.aspect_sigma * _SIGMA_HOLD
                      for r in _RINGS]
            try:
                model = _build(ch, vx)
            except (BodyParamsError, ValueError):
                return np.full(len(groups) + len(aspect), 1.0)
            g = hold_gaps(ch, model, take, holds)
            r = np.array([np.median(g[idx]) for idx in groups])
            # soft-L1: quadratic within ``robust_scale``, linear beyond (disagreeing holds
            # must not drag the other parameters)
            c = s.robust_scale
            rho = np.sign(r) * np.sqrt(2.0 * c * c * (np.sqrt(1.0 + (r / c) ** 2) - 1.0))
            return np.concatenate([rho, aspect])

        x = _levenberg_marquardt(gaps, x0, s.prior_sigma * x0, s.max_iterations)
        v = v | dict(zip(free, x.tolist(), strict=True))
        for k, limit in limits.items():
            if k in free and v[k] > max(limit, before[k]) + 1e-4:
                notes.append(f"{k} {100 * v[k]:.1f} cm from the holds exceeds the motion "
                             f"bound {100 * limit:.1f} cm: the holds win")
    model = _build(ch, v)
    check_plausible(ch, model, holds)
    d = leg_axis_distances(ch, take)
    ru, rl = v["upper_leg_radius"], v["lower_leg_radius"]
    overlap = int(np.count_nonzero((d["upper"] < 2 * ru) | (d["lower"] < 2 * rl)
                                   | (d["cross"] < ru + rl)))
    res = hold_gaps(ch, model, take, holds) if holds else np.zeros(0)
    return FitResult(BodyParams(**v), model, tuple(holds), res, typical, tuple(notes),
                     overlap, v)
