"""Fit a performer's body model to a take: the holds lie on the surface, the body does not
intersect itself in the take's ordinary poses (METHOD.md §1; protocol in docs/calibration.md).

Pure computation, no I/O. Steps of :func:`fit_body`:

1. Start from the current model's resolved parameters (typical human proportions of the
   skeleton where nothing else is known).
2. Motion bounds (:mod:`egonorm_core.body_bounds`, :mod:`egonorm_core.body_arm_bounds`;
   the whole fit when there are no holds): the leg radii so the legs stay apart where they
   pass, the arm radii (or the torso) so the arms hanging at the sides stay clear of the
   torso, the torso rings so the forearms do not pass through it in any pose, and the
   forearm radius so clasped hands touch rather than overlap.
3. Holds: Levenberg-Marquardt over the keys the holds' places may move (:data:`PLACE_KEYS`)
   minimising ``sum(rho(gap_t) / 1 mm^2) + sum(((x_k - x0_k) / (prior_sigma x0_k))^2)``
   plus each torso ring's depth / width ratio held near the typical one (``aspect_sigma``).
   ``rho`` is the soft-L1 loss with scale ``robust_scale``; ``gap_t`` the median gap of the
   holds on one place, left and right sides together (the model is symmetric, and repeated
   holds are one touch); a hold's gap is its palm point's signed distance to its place's
   component minus the hand radius (the palm's surface touching the body); ``x0`` the
   parameters after step 2 (keys no hold constrains keep their value). Mesh places use the
   head+torso mesh; thighs the upper leg capsule; knees the nearer of the upper/lower leg
   capsules; forearms the lower arm capsule.
4. Refuse absurd results (:func:`check_plausible`).

The head blob's top is fixed at the skeleton's head top, so a ``head top`` hold is checked
rather than fitted; its residual is reported like the others.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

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
    build_body_model,
)
from .body_arm_bounds import ArmBoundSettings, arm_motion_bounds
from .body_bounds import BoundSettings, arm_bounds, leg_axis_distances, leg_bounds, torso_span
from .body_holds import Hold, PosedModel, TakePose, take_pose
from .character import Character
from .geometry import triangle_neighbors
from .skeleton import Motion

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
        bounds: the motion bounds' settings (:class:`~egonorm_core.body_bounds.BoundSettings`).
        arms: the arm bounds' settings
            (:class:`~egonorm_core.body_arm_bounds.ArmBoundSettings`).
        prior_sigma: relative spread of the typical values in the hold fit.
        robust_scale: hold gaps beyond this [m] weigh linearly, not quadratically.
        aspect_sigma: spread of each torso ring's depth / width around the typical ratio
            (keeps disagreeing holds from flattening a ring into a plank).
        max_iterations: Levenberg-Marquardt iterations.
    """

    bounds: BoundSettings = field(default_factory=BoundSettings)
    arms: ArmBoundSettings = field(default_factory=ArmBoundSettings)
    prior_sigma: float = 0.25
    robust_scale: float = 0.005
    aspect_sigma: float = 0.15
    max_iterations: int = 40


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
        values: the fitted :data:`FIT_KEYS` as a plain mapping [m].
    """

    params: BodyParams
    model: BodyModel
    holds: tuple[Hold, ...]
    residuals: NDArray[np.float64]
    typical: dict[str, float]
    notes: tuple[str, ...] = ()
    leg_overlap_frames: int = 0
    values: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------------------ fitting

def _values(model: BodyModel) -> dict[str, float]:
    return {k: float(getattr(model.params, k)) for k in FIT_KEYS}


def _build(ch: Character, values: dict[str, float]) -> BodyModel:
    G0, P0 = ch.rest_world()
    params = ch.body.overrides.merged(BodyParams(**values))
    return build_body_model(ch.skeleton, ch.humanoid, G0, P0, params)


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
    leg_bounds(ch, take, v, typical, s.bounds, notes, limits)
    busy = {side: np.zeros(take.num_frames, dtype=bool) for side in ("left", "right")}
    for hd in holds:
        busy[hd.hand][hd.start:hd.end] = True
    arm_bounds(ch, _build(ch, v), take, v, typical, busy, s.bounds, notes, limits, progress)
    H = ch.body.height
    lower = {k: 1.05 * H * LIMITS[k.split("_", 1)[1] if k.startswith(_RINGS) else k][0]
             for k in FIT_KEYS}
    arm_motion_bounds(ch, lambda vals: _build(ch, vals), take, v, typical, busy,
                      float(ch.body.hand_radius), lower, s.arms, notes, limits)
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


def fit_from_motion(ch: Character, motion: Motion, settings: FitSettings | None = None
                    ) -> tuple[Character, FitResult]:
    """``ch`` with its body model fitted from ``motion`` alone (no holds): the motion-only
    fit of :func:`fit_body`, the default body of a performer whose clip is known (offline
    retargeting, the evaluation, replayed takes).

    Raises:
        BodyFitError: the fit is absurd (the caller keeps the typical body).
    """
    result = fit_body(ch, take_pose(ch, motion), (), settings)
    return replace(ch, body=result.model), result
