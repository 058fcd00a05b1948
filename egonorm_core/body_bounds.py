"""Motion bounds of a performer's body model: what the take's ordinary poses allow.

Pure computation (:mod:`egonorm_core.body_fit` uses it; the same bounds are the whole fit
when a take has no holds):

- legs: on every frame the distance between the leg capsule axes (left/right upper legs,
  lower legs, and each upper against the other lower); its ``leg_percentile`` over the
  frames (default 0: the closest frame), less ``margin``, bounds the sum of the two radii,
  so the legs do not intersect where they pass in a walk. Radii only shrink, at most to
  ``min_radius_fraction`` of the typical value;
- arms at the sides (frames where an arm hangs within 30 degrees of the torso's down axis
  with the elbow bent less than 25 degrees, the hand not holding a touch): the clearance of
  the arm axes (the outer half of the upper arm, the forearm) from the torso mesh, at
  ``arm_percentile`` over those frames less ``margin``, bounds the arm radii; where even the
  smallest allowed radius intersects, the nearest torso ring (pelvis, waist or chest)
  narrows by the rest.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .body import BodyModel, body_world
from .body_holds import PosedModel, TakePose
from .character import Character
from .geometry import triangle_neighbors

Progress = Callable[[int, int], None]


@dataclass(frozen=True, slots=True)
class BoundSettings:
    """Settings of the motion bounds (module docstring).

    Attributes:
        leg_percentile: percentile of the frames' leg-axis distances bounding the leg radii
            (0: the closest frame).
        arm_percentile: percentile of the arms-at-the-sides clearances bounding the arms.
        margin: kept between capsules that pass each other [m].
        min_radius_fraction: the bounds never shrink a radius or ring width below this
            fraction of its typical value.
        max_frames: frames sampled evenly for the arms-at-the-sides check.
    """

    leg_percentile: float = 0.0
    arm_percentile: float = 5.0
    margin: float = 0.003
    min_radius_fraction: float = 0.3
    max_frames: int = 400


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


def leg_bounds(ch: Character, take: TakePose, v: dict[str, float], typical: dict[str, float],
               s: BoundSettings, notes: list[str], limits: dict[str, float]) -> None:
    """Shrink the leg radii in ``v`` (metres, updated in place) so the leg capsules stay
    apart (module docstring); ``typical`` gives the floors, ``notes`` gets one line per
    change, ``limits`` the largest radius the motion allows per key."""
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


def arm_clearance(ch: Character, body: BodyModel, take: TakePose, frames: NDArray[np.int_],
                  side: str, tick: Callable[[int], None] | None = None
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per frame: the torso clearance (signed distance) of the outer upper arm axis and of
    the forearm axis [m], and the calibration-pose height (above the upperLeg joints'
    mid-point, metres) of the torso triangle nearest to the arm. ``tick(i)`` is called
    after every 50th frame."""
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
        if tick is not None and i % 50 == 49:
            tick(i + 1)
    return cu, cl, hh


def arm_bounds(ch: Character, body: BodyModel, take: TakePose, v: dict[str, float],
               typical: dict[str, float], busy: dict[str, NDArray[np.bool_]],
               s: BoundSettings, notes: list[str], limits: dict[str, float],
               progress: Progress | None = None) -> None:
    """Bound the arm radii by their clearance from the torso with the arms at the sides
    (module docstring), ``body`` built from ``v``; ``busy`` (F,) per side marks the frames
    where that hand holds a touch. Same in/out arguments as :func:`leg_bounds`."""
    span = torso_span(ch)
    todo = {}
    for side in ("left", "right"):
        frames = np.flatnonzero(arms_at_sides(ch, take, side) & ~busy[side])
        if len(frames) > s.max_frames:
            frames = frames[np.linspace(0, len(frames) - 1, s.max_frames).astype(int)]
        todo[side] = frames
    total = sum(len(f) for f in todo.values())
    done = 0
    for side, frames in todo.items():
        if len(frames) == 0:
            continue
        tick = None if progress is None else (lambda i, d=done: progress(d + i, total))
        cu, cl, hh = arm_clearance(ch, body, take, frames, side, tick)
        done += len(frames)
        for key, c in (("upper_arm_radius", cu), ("lower_arm_radius", cl)):
            clear = float(np.percentile(c, s.arm_percentile)) - s.margin
            old = v[key]
            floor = s.min_radius_fraction * typical[key]
            limits[key] = min(limits.get(key, np.inf), clear)
            if clear < old - 5e-4:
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
        progress(total, total)
