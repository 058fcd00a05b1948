"""Motion bounds of a performer's body model from the arms in every pose: a real forearm
never passes through the real torso, and clasped hands do not sink into each other.

Pure computation (:func:`egonorm_core.body_fit.fit_body` runs it after
:mod:`egonorm_core.body_bounds`):

- **torso**: on every sampled frame where the hand holds no touch, the deepest intrusion of
  the forearm (samples at 1/4, 1/2, 3/4 and the wrist, the lower arm's radius) into the
  head/torso mesh, and where: the ring (pelvis, waist, chest, shoulder) of the nearest mesh
  vertex and its side (front, back, lateral, or a diagonal of two). Per ring and side, the
  ``torso_percentile`` of the intrusions over the frames (zero where the arm is clear) plus
  ``margin`` is taken off that ring's front / back extent or half width (a diagonal splits
  it between the two by 1/sqrt 2), never below ``min_fraction`` of its typical value or the
  plausible range of :data:`egonorm_core.body_fit.LIMITS`; three passes, since the mesh
  between two rings follows both;
- **wrists**: the distance of each wrist to the other forearm's axis on every frame; its
  ``wrist_percentile``, less the hand radius and ``margin``, bounds the lower arm radius,
  so hands clasped or resting on the other wrist touch instead of overlapping by
  centimetres.

A ring shrinks only where the performer's own arm *was* inside it on many frames, so the
model meets the body the motion shows; it never grows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .body import RING_VERTICES, BodyModel
from .body_bounds import segment_distances
from .body_holds import PosedModel, TakePose
from .character import Character
from .geometry import triangle_neighbors

_RINGS = ("pelvis", "waist", "chest", "shoulder")
#: index of the first vertex of the pelvis ring (crotch and neck apexes come first)
_FIRST_RING_VERTEX = 2
_FOREARM_SAMPLES = (0.25, 0.5, 0.75, 1.0)
#: makes the body model of a set of parameter values
BuildFn = Callable[[dict[str, float]], BodyModel]


@dataclass(frozen=True, slots=True)
class ArmBoundSettings:
    """Settings of the arm bounds (module docstring).

    Attributes:
        torso_percentile: percentile over the frames of a ring side's intrusion that is
            taken off it (90: the arm clear of the torso on 9 frames in 10).
        wrist_percentile: percentile of the wrist-to-other-forearm distances bounding the
            lower arm radius.
        margin: kept between the arm and the torso, and between the wrists [m].
        min_fraction: the bounds never shrink a ring extent or radius below this fraction
            of its typical value.
        max_frames: frames sampled evenly.
        passes: torso passes.
    """

    torso_percentile: float = 90.0
    wrist_percentile: float = 2.0
    margin: float = 0.002
    min_fraction: float = 0.5
    max_frames: int = 300
    passes: int = 3


def _side_keys(ring: int, k: int) -> list[tuple[str, float]]:
    """The parameters moved by an intrusion at ring vertex ``k`` (angle 2 pi k / 8: 0 and 4
    lateral, 2 front, 6 back) and the share of the intrusion each takes off."""
    name = _RINGS[ring]
    th = 2.0 * math.pi * k / RING_VERTICES
    c, s = abs(math.cos(th)), math.sin(th)
    out: list[tuple[str, float]] = []
    if c > 1e-6:
        out.append((name + "_width", 2.0 * c))  # the half width moves by c: the width by 2c
    if s > 1e-6:
        out.append((name + "_front", s))
    elif s < -1e-6:
        out.append((name + "_back", -s))
    return out


def torso_intrusions(ch: Character, body: BodyModel, take: TakePose, frames: NDArray[np.int_],
                     free: dict[str, NDArray[np.bool_]]) -> dict[str, NDArray[np.float64]]:
    """Per parameter key: (len(frames),) how much [m] it must shrink on each frame for the
    forearms to clear the torso (the deepest intrusion of either arm, shared per the side
    of the nearest ring vertex; 0 where clear). ``free`` (F,) per side: frames to use."""
    h = ch.humanoid
    nbr = triangle_neighbors(body.tris)
    r = float(body.cap_radius[[i for i in range(len(body.cap_region))
                               if body.cap_j0[i] == h.index("leftLowerArm")][0]])
    ring_end = _FIRST_RING_VERTEX + 4 * RING_VERTICES
    out: dict[str, NDArray[np.float64]] = {}
    for i, f in enumerate(frames):
        posed = PosedModel(body, take.G[f], take.P[f], nbr)
        P = take.P[f]
        for side in ("left", "right"):
            if not free[side][f]:
                continue
            la, hd = h.index(side + "LowerArm"), h.index(side + "Hand")
            deep, where = 0.0, -1
            for t in _FOREARM_SAMPLES:
                p = P[la] + t * (P[hd] - P[la])
                d, tri = posed.mesh(p)
                if r - d > deep:
                    vs = body.tris[tri]
                    near = int(vs[np.argmin(np.linalg.norm(posed.verts[vs] - p, axis=1))])
                    if _FIRST_RING_VERTEX <= near < ring_end:
                        deep, where = r - d, near
            if where < 0:
                continue
            ring, k = divmod(where - _FIRST_RING_VERTEX, RING_VERTICES)
            for key, share in _side_keys(ring, k):
                arr = out.setdefault(key, np.zeros(len(frames)))
                arr[i] = max(arr[i], deep * share)
    return out


def arm_motion_bounds(ch: Character, build: BuildFn, take: TakePose, v: dict[str, float],
                      typical: dict[str, float], busy: dict[str, NDArray[np.bool_]],
                      hand_radius: float, lower_limits: dict[str, float],
                      s: ArmBoundSettings, notes: list[str], limits: dict[str, float]) -> None:
    """Apply both bounds (module docstring) to the parameter values ``v`` in place.

    ``build(v)`` makes the body model of values ``v``; ``busy`` (F,) per side marks frames
    where that hand holds a touch; ``lower_limits`` the smallest plausible value of each key
    [m]; ``notes`` receives one line per change and ``limits`` the bound of each key [m].
    """
    nf = take.num_frames
    frames = np.arange(nf) if nf <= s.max_frames else \
        np.linspace(0, nf - 1, s.max_frames).astype(int)
    free = {side: ~busy[side] for side in ("left", "right")}
    h = ch.humanoid
    # wrists against the other forearm's axis
    dists = []
    for side, other in (("left", "right"), ("right", "left")):
        w = take.P[:, h.index(side + "Hand")]
        a = take.P[:, h.index(other + "LowerArm")]
        b = take.P[:, h.index(other + "Hand")]
        ok = free[side] & free[other]
        if ok.any():
            dists.append(segment_distances(w[ok], w[ok], a[ok], b[ok]))
    if dists:
        d = float(np.percentile(np.concatenate(dists), s.wrist_percentile))
        bound = d - hand_radius - s.margin
        key = "lower_arm_radius"
        floor = max(s.min_fraction * typical[key], lower_limits.get(key, 0.0))
        limits[key] = min(limits.get(key, np.inf), max(bound, floor))
        if bound < v[key] - 5e-4:
            old = v[key]
            v[key] = max(bound, floor, min(old, floor))
            if v[key] < old - 5e-4:
                notes.append(f"{key} {100 * old:.1f} -> {100 * v[key]:.1f} cm: a wrist comes "
                             f"{100 * d:.1f} cm from the other forearm's axis")
    start = dict(v)
    for _ in range(s.passes):
        need = torso_intrusions(ch, build(v), take, frames, free)
        moved = False
        for key, arr in need.items():
            cut = float(np.percentile(arr, s.torso_percentile))
            if cut <= 0.0:
                continue
            floor = max(s.min_fraction * typical[key], lower_limits.get(key, 0.0))
            new = max(v[key] - cut - s.margin, floor, min(v[key], floor))
            if new < v[key] - 2e-4:
                v[key] = new
                limits[key] = min(limits.get(key, np.inf), new)
                moved = True
        if not moved:
            break
    for key in sorted(k for k in v if v[k] < start[k] - 5e-4):
        notes.append(f"{key} {100 * start[key]:.1f} -> {100 * v[key]:.1f} cm: the forearms "
                     f"passed inside the torso there ({s.torso_percentile:g}th percentile of "
                     f"{len(frames)} frames)")

