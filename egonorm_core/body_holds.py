"""Holds in a calibration take: a hand kept still on the body, and where on the body it is.

Pure computation on a take already in metres (:class:`TakePose`). A *hold* is a run of
frames in which a hand's palm point moves slower than ``speed_threshold`` (m/s) in the body's
own frame (the hips joint's frame, so swaying or walking with a hand on the hip still counts)
for at least ``min_duration`` seconds, while the hand's surface is within ``near_distance``
(a fraction of the standing height) of the performer's current body model. The palm point is
the middle of the hand segment: wrist + ``BodyModel.eff_dir_local`` (turned by the wrist's
world rotation) x ``eff_length / 2``. The speed is the displacement over ``speed_window``
seconds (centred) divided by that time, which averages out marker jitter; the run of slow
frames is widened by half the window at each end (where the window reached into the motion
before and after).

Each hold is classified to a body place (:data:`PLACES`) from the nearest component of the
current model (the hand's own arm excluded), mapped back into the calibration pose through
that component's joint, in the body's own axes (``up``, ``lateral``, ``forward``):

- the head blob: ``head top`` when the point lies within ~57 degrees of straight up from the
  blob's centre, else ``face`` (in front of the centre) or ``back of the head``;
- the torso mesh, at height ``h`` above the upperLeg joints' mid-point (``S`` = the span to
  the upperArm joints' mid-point), in front (within 30 degrees of straight ahead, measured
  in the torso's own elliptical proportions at that height), behind (likewise) or at a
  side: front ``chest`` (h >= 0.55 S) or ``belly``; behind ``lower back`` (h < 0.6 S); side
  ``left hip`` / ``right hip`` (h < 0.6 S). The neck, upper back and flanks are not
  places;
- an upper leg capsule: ``left knee`` / ``right knee`` beyond 80 % of its length, else
  ``left thigh`` / ``right thigh`` unless the palm is at the outside of the thigh (more than
  53 degrees outwards): that is a hand hanging at the side, not a touch;
- a lower leg capsule: its knee within the first 30 % of its length (else the shin: none);
- the other arm's lower arm: ``left forearm`` / ``right forearm`` (the arm touched); the
  other upper arm is not a place, and loses to the torso when that is at most 2 cm farther
  (a hand on the chest beside the other arm).

A still hand that is not a touch (at the side, on another place, near the other hand, or far
from the body) is returned as a :class:`StillHand` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .body import (
    CAPSULES,
    LEFT_LOWER_ARM,
    LEFT_LOWER_LEG,
    LEFT_UPPER_ARM,
    LEFT_UPPER_LEG,
    RIGHT_LOWER_ARM,
    RIGHT_LOWER_LEG,
    RIGHT_UPPER_ARM,
    RIGHT_UPPER_LEG,
    BodyModel,
    body_world,
)
from .character import Character
from .fk import forward
from .geometry import (
    capsule_point,
    mesh_signed_distance,
    triangle_neighbors,
    triangle_spheres_into,
    vertex_normals_into,
)
from .quat import conj, mul, rotate
from .skeleton import Motion

#: Body places a hold can be classified to, in protocol order.
PLACES: tuple[str, ...] = (
    "head top", "face", "back of the head", "chest", "belly", "lower back",
    "left hip", "right hip", "left thigh", "right thigh", "left knee", "right knee",
    "left forearm", "right forearm")
HANDS: tuple[str, ...] = ("left", "right")
_OWN_ARM = {"left": (LEFT_UPPER_ARM, LEFT_LOWER_ARM), "right": (RIGHT_UPPER_ARM, RIGHT_LOWER_ARM)}
_OTHER_UPPER_ARM = (LEFT_UPPER_ARM, RIGHT_UPPER_ARM)
#: the torso wins over the other upper arm when it is at most this much farther [m]
_PREFER_TORSO = 0.02
_LEG_SIDE = {LEFT_UPPER_LEG: "left", RIGHT_UPPER_LEG: "right",
             LEFT_LOWER_LEG: "left", RIGHT_LOWER_LEG: "right"}


@dataclass(frozen=True, slots=True)
class HoldSettings:
    """How holds are found.

    Attributes:
        speed_threshold: a palm slower than this in the hips frame is still [m/s].
        speed_window: the speed is the displacement over this centred window [s].
        min_duration: shortest hold [s].
        near_distance: the hand's surface (palm point minus the hand radius) within this
            fraction of the standing height of the current body model (generous: the
            current model may be centimetres off the performer's real surface).
        hands_apart: a palm within this of the other palm [m] (beyond the two hand radii)
            is holding the other hand, not the body.
    """

    speed_threshold: float = 0.08
    speed_window: float = 0.1
    min_duration: float = 0.5
    near_distance: float = 0.05
    hands_apart: float = 0.03

    def __post_init__(self) -> None:
        for k in ("speed_threshold", "speed_window", "min_duration", "near_distance",
                  "hands_apart"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"hold setting {k!r} must be a positive number, got {v!r}")


@dataclass(frozen=True, slots=True, eq=False)
class TakePose:
    """A take's world pose: G (F, J, 4) rotations, P (F, J, 3) positions [m], frame time [s]."""

    G: NDArray[np.float64]
    P: NDArray[np.float64]
    frame_time: float

    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return int(self.G.shape[0])


def take_pose(character: Character, motion: Motion) -> TakePose:
    """FK of every frame of ``motion`` (metres), which must be on ``character``'s skeleton.

    Raises:
        ValueError: the motion's joints are not the character's (names the first missing).
    """
    have, want = motion.skeleton.names, character.skeleton.names
    if have != want:
        missing = next((n for n in want if n not in have), None)
        extra = next((n for n in have if n not in want), None)
        what = (f"it lacks joint {missing!r}" if missing is not None else
                f"it has joint {extra!r} the performer lacks" if extra is not None else
                "its joints are in another order")
        raise ValueError(f"the take is not on the performer's skeleton: {what}")
    G, P = forward(motion)
    return TakePose(G, P, float(motion.frame_time))


@dataclass(frozen=True, slots=True, eq=False)
class Hold:
    """A hand held still on a body place.

    Attributes:
        hand: ``"left"`` or ``"right"``.
        place: one of :data:`PLACES`.
        start, end: first frame and one past the last frame of the hold.
        frame: the representative (middle) frame; duration: seconds.
        anchor: joint index the point is expressed in (the touched component's joint).
        point_local: (3,) palm point in the anchor joint's frame at ``frame``, averaged over
            the hold [m].
        gap: palm distance to the touched component minus the hand radius, on the current
            body model at detection [m] (negative: inside).
    """

    hand: str
    place: str
    start: int
    end: int
    frame: int
    duration: float
    anchor: int
    point_local: NDArray[np.float64]
    gap: float

    def point(self, take: TakePose) -> NDArray[np.float64]:
        """The palm point (3,) in world coordinates at the representative frame [m]."""
        g, p = take.G[self.frame, self.anchor], take.P[self.frame, self.anchor]
        return p + rotate(g, self.point_local)


@dataclass(frozen=True, slots=True)
class StillHand:
    """A hand still for long enough that is not a touch: frames, seconds and why."""

    hand: str
    start: int
    end: int
    duration: float
    reason: str


class PosedModel:
    """The body model placed at one pose, with the tables the distance queries need."""

    def __init__(self, body: BodyModel, G: NDArray[np.float64], P: NDArray[np.float64],
                 neighbors: NDArray[np.int32] | None = None) -> None:
        self.body = body
        self.G = np.ascontiguousarray(G, dtype=np.float64)
        self.P = np.ascontiguousarray(P, dtype=np.float64)
        self.verts = body_world(body, self.G, self.P)
        self.spheres = np.empty((body.num_triangles, 4))
        triangle_spheres_into(self.verts, body.tris, self.spheres)
        self.vnormals = np.empty((body.num_vertices, 3))
        vertex_normals_into(self.verts, body.tris, self.vnormals)
        self.nbr = neighbors if neighbors is not None else triangle_neighbors(body.tris)

    def mesh(self, p: NDArray[np.float64]) -> tuple[float, int]:
        """Signed distance [m] of p (3,) to the head+torso mesh and the closest triangle."""
        d, _, _, _, t = mesh_signed_distance(self.verts, self.body.tris, self.spheres,
                                             self.vnormals, self.nbr, float(p[0]),
                                             float(p[1]), float(p[2]))
        return float(d), int(t)

    def capsule(self, c: int, p: NDArray[np.float64]) -> tuple[float, float]:
        """Signed distance [m] of p to capsule ``c`` and the axial parameter in [0, 1]."""
        b = self.body
        t, ax, ay, az = capsule_point(self.P, int(b.cap_j0[c]), int(b.cap_j1[c]),
                                      float(p[0]), float(p[1]), float(p[2]))
        d = math.sqrt((p[0] - ax) ** 2 + (p[1] - ay) ** 2 + (p[2] - az) ** 2)
        return d - float(b.cap_radius[c]), float(t)


def palm_points(body: BodyModel, take: TakePose, hand: str) -> NDArray[np.float64]:
    """Palm point (F, 3) of one hand in every frame [m] (see the module docstring)."""
    e = HANDS.index(hand)
    j = _hand_joint(body, e)
    off = body.eff_dir_local[e] * (0.5 * float(body.eff_length[e]))
    return take.P[:, j] + rotate(take.G[:, j], off)


def _hand_joint(body: BodyModel, e: int) -> int:
    # the hand joint is the end of the lower arm capsule
    cap = [i for i, c in enumerate(CAPSULES) if c[0] == (LEFT_LOWER_ARM, RIGHT_LOWER_ARM)[e]][0]
    return int(body.cap_j1[cap])


def palm_speed(body: BodyModel, take: TakePose, hand: str, hips: int,
               window: float) -> NDArray[np.float64]:
    """Palm speed (F,) in the hips joint's frame [m/s], over a centred ``window`` [s]."""
    pts = palm_points(body, take, hand)
    local = rotate(conj(take.G[:, hips]), pts - take.P[:, hips])
    n = take.num_frames
    k = max(1, int(round(0.5 * window / take.frame_time)))
    idx = np.arange(n)
    lo, hi = np.clip(idx - k, 0, n - 1), np.clip(idx + k, 0, n - 1)
    span = np.maximum(hi - lo, 1) * take.frame_time
    return np.asarray(np.linalg.norm(local[hi] - local[lo], axis=1) / span)


def still_runs(still: NDArray[np.bool_], min_frames: int) -> list[tuple[int, int]]:
    """(start, end) of each run of True at least ``min_frames`` long (end exclusive)."""
    pad = np.concatenate([[False], np.asarray(still, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(pad.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            if b - a >= min_frames]


@dataclass(frozen=True, slots=True)
class _Place:
    place: str | None      # None: not a touch (reason)
    reason: str
    anchor: int
    gap: float


def _rest_point(ch: Character, G: NDArray[np.float64], P: NDArray[np.float64], j: int,
                p: NDArray[np.float64], G0: NDArray[np.float64], P0: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """p carried from the pose into the calibration pose rigidly with joint j."""
    return P0[j] + rotate(mul(G0[j], conj(G[j])), p - P[j])


def _ring_extent(body: BodyModel, h: float) -> tuple[float, float, float]:
    """Half width, front and back extent [m] of the torso at relative height ``h`` (0 at
    the pelvis ring, 1 at the upperArm joints), interpolated between the pelvis, waist,
    chest and shoulder rings."""
    p = body.params
    hs = (0.0, 0.35, 0.70, 1.0)
    rings = ("pelvis", "waist", "chest", "shoulder")

    def at(suffix: str, scale: float) -> float:
        vals = [scale * float(getattr(p, r + suffix) or 0.0) for r in rings]
        return max(float(np.interp(h, hs, vals)), 1e-3)

    return at("_width", 0.5), at("_front", 1.0), at("_back", 1.0)


def classify(ch: Character, posed: PosedModel, p: NDArray[np.float64], hand: str,
             near: float) -> _Place:
    """The place of the palm point p (3,) of ``hand`` on the posed body (module docstring);
    ``near`` is the accepted gap [m]."""
    body = ch.body
    hr = body.hand_radius
    G0, P0 = ch.rest_world()
    d_mesh, tri = posed.mesh(p)
    best = (d_mesh, -1, 0.0)
    for c in range(body.cap_j0.shape[0]):
        if int(body.cap_region[c]) in _OWN_ARM[hand]:
            continue
        d, t = posed.capsule(c, p)
        if d < best[0]:
            best = (d, c, t)
    d, c, t = best
    if c >= 0 and int(body.cap_region[c]) in _OTHER_UPPER_ARM and d_mesh < d + _PREFER_TORSO:
        d, c, t = d_mesh, -1, 0.0        # a hand on the chest beside the other upper arm
    gap = d - hr
    if gap > near:
        return _Place(None, f"not near the body ({100 * gap:.0f} cm from it)", -1, gap)
    up, lat, fwd = body.up, body.lateral, body.forward
    if c < 0:
        j = int(body.tri_joint[tri])
        q = _rest_point(ch, posed.G, posed.P, j, p, G0, P0)
        head = ch.humanoid.index("head")
        if j == head:
            verts0 = body_world(body, G0, P0)
            centre = verts0[body.vert_joint == head].mean(axis=0)
            v = q - centre
            nv = float(np.linalg.norm(v)) or 1.0
            place = ("head top" if float(v @ up) > 0.55 * nv
                     else "face" if float(v @ fwd) > 0.0 else "back of the head")
            return _Place(place, "", j, gap)
        region = int(body.tri_region[tri])
        h_ids = ch.humanoid
        bottom = 0.5 * (P0[h_ids.index("leftUpperLeg")] + P0[h_ids.index("rightUpperLeg")])
        top = 0.5 * (P0[h_ids.index("leftUpperArm")] + P0[h_ids.index("rightUpperArm")])
        span = max(float((top - bottom) @ up), 1e-6)
        h = float((q - bottom) @ up) / span
        v = q - bottom - h * span * up
        x, z = float(v @ lat), float(v @ fwd)
        # in the ring's own proportions (an ellipse), so the sectors do not depend on depth
        w, f, bk = _ring_extent(body, h)
        x, z = x / w, z / (f if z > 0.0 else bk)
        nv = math.hypot(x, z) or 1.0
        if h > 1.0:
            return _Place(None, "on the neck or shoulders", j, gap)
        if z > 0.87 * nv:
            return _Place("chest" if h >= 0.55 else "belly", "", j, gap)
        if z < -0.87 * nv:
            return (_Place("lower back", "", j, gap) if h < 0.6
                    else _Place(None, "on the upper back", j, gap))
        if h < 0.6:
            return _Place("left hip" if x > 0.0 else "right hip", "", j, gap)
        return _Place(None, "on the side of the chest", j, gap)
    region = int(body.cap_region[c])
    j0 = int(body.cap_j0[c])
    if region in (LEFT_UPPER_LEG, RIGHT_UPPER_LEG):
        side = _LEG_SIDE[region]
        if t > 0.8:
            return _Place(side + " knee", "", j0, gap)
        q = _rest_point(ch, posed.G, posed.P, j0, p, G0, P0)
        a0, a1 = P0[body.cap_j0[c]], P0[body.cap_j1[c]]
        v = q - (a0 + t * (a1 - a0))
        nv = float(np.linalg.norm(v)) or 1.0
        outwards = float(v @ lat) * (1.0 if side == "left" else -1.0)
        if outwards > 0.6 * nv and side == hand:
            return _Place(None, "hanging at the side", j0, gap)
        return _Place(side + " thigh", "", j0, gap)
    if region in (LEFT_LOWER_LEG, RIGHT_LOWER_LEG):
        if t < 0.3:
            return _Place(_LEG_SIDE[region] + " knee", "", j0, gap)
        return _Place(None, "on the shin", j0, gap)
    if region in (LEFT_LOWER_ARM, RIGHT_LOWER_ARM):
        return _Place(("left" if region == LEFT_LOWER_ARM else "right") + " forearm", "",
                      j0, gap)
    return _Place(None, "on the other upper arm", j0, gap)


def find_holds(ch: Character, take: TakePose, settings: HoldSettings | None = None
               ) -> tuple[list[Hold], list[StillHand]]:
    """Every hold of both hands in the take, in time order, and the still hands that are
    not touches (module docstring).

    Args:
        ch: the performer (its current body model is the reference for "near" and places).
        take: the take's world pose (:func:`take_pose`).
        settings: thresholds (default :class:`HoldSettings`).

    Returns:
        ``(holds, still_hands)``.
    """
    s = settings or HoldSettings()
    body = ch.body
    hips = ch.humanoid.index("hips")
    nbr = triangle_neighbors(body.tris)
    palms = {h: palm_points(body, take, h) for h in HANDS}
    min_frames = max(1, int(math.ceil(s.min_duration / take.frame_time - 1e-9)))
    holds: list[Hold] = []
    others: list[StillHand] = []
    near = s.near_distance * body.height
    apart = 2.0 * body.hand_radius + s.hands_apart
    k = max(1, int(round(0.5 * s.speed_window / take.frame_time)))
    for hand in HANDS:
        speed = palm_speed(body, take, hand, hips, s.speed_window)
        for a, b in still_runs(speed < s.speed_threshold, max(1, min_frames - 2 * k)):
            a, b = max(a - k, 0), min(b + k, take.num_frames)
            f = (a + b) // 2
            dur = (b - a) * take.frame_time
            other = palms["right" if hand == "left" else "left"]
            if float(np.linalg.norm(palms[hand][f] - other[f])) < apart:
                others.append(StillHand(hand, a, b, dur, "holding the other hand"))
                continue
            posed = PosedModel(body, take.G[f], take.P[f], nbr)
            pl = classify(ch, posed, palms[hand][f], hand, near)
            if pl.place is None:
                others.append(StillHand(hand, a, b, dur, pl.reason))
                continue
            g = take.G[a:b, pl.anchor]
            local = rotate(conj(g), palms[hand][a:b] - take.P[a:b, pl.anchor]).mean(axis=0)
            holds.append(Hold(hand, pl.place, a, b, f, dur, pl.anchor, local, pl.gap))
    holds.sort(key=lambda h: (h.start, h.hand))
    others.sort(key=lambda h: (h.start, h.hand))
    return holds, others


def describe(holds: Sequence[Hold]) -> str:
    """``found 2 holds: lower back (left hand, 1.4 s), chest (right hand, 1.0 s)``."""
    items = ", ".join(f"{h.place} ({h.hand} hand, {h.duration:.1f} s)" for h in holds)
    return f"found {len(holds)} hold{'s' if len(holds) != 1 else ''}" + (
        f": {items}" if items else "")
