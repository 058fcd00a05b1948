"""Calibration takes built from a known body: the hand touches generated points on the known
body model's surface (palm point exactly one hand radius off it, by the model's own signed
distance), holds each touch still for about a second with small joint noise, and moves
between touches through a neutral pose (arms hanging, 20 degrees out).

Arm poses come from the analytic two-bone IK (``egonorm_core.ik.two_bone_ik``); touches low
on the legs bend the spine forward and lift the knee until the hand can reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from egonorm_core import quat
from egonorm_core.body import RING_VERTICES, BodyModel, BodyParams, body_world
from egonorm_core.body_holds import PosedModel
from egonorm_core.character import Character, character_from_proportions
from egonorm_core.fk import fk_into
from egonorm_core.ik import two_bone_ik
from egonorm_core.skeleton import Motion

HEIGHT = 1.75
#: The known performer's body: differs from the typical one where a touch pins it down.
KNOWN = BodyParams(head_radius=0.105, chest_front=0.128, waist_front=0.118, waist_back=0.102,
                   waist_width=0.34, upper_leg_radius=0.078, lower_arm_radius=0.036)
#: which known parameter each place pins down
PINS = {"face": "head_radius", "back of the head": "head_radius", "chest": "chest_front",
        "belly": "waist_front", "lower back": "waist_back", "left hip": "waist_width",
        "right hip": "waist_width", "left thigh": "upper_leg_radius",
        "right thigh": "upper_leg_radius", "left knee": "upper_leg_radius",
        "right knee": "upper_leg_radius", "left forearm": "lower_arm_radius",
        "right forearm": "lower_arm_radius"}
FPS = 60.0


def known_performer(params: BodyParams = KNOWN) -> Character:
    """The performer whose body the take is built on."""
    return character_from_proportions("known", {"height": HEIGHT}, params)


def typical_performer() -> Character:
    """The same skeleton with the typical (default) body: the fit's starting point."""
    return character_from_proportions("known", {"height": HEIGHT})


@dataclass(frozen=True)
class Touch:
    """One generated touch: the hand, the place, the frames of the hold and the palm point."""

    hand: str
    place: str
    start: int
    end: int
    palm: np.ndarray


def _fk(ch: Character, rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = ch.skeleton.num_joints
    G, P = np.empty((n, 4)), np.empty((n, 3))
    fk_into(ch.skeleton.parents, np.ascontiguousarray(rot), np.ascontiguousarray(trans), G, P)
    return G, P


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class TakeBuilder:
    """Builds the local rotations of a take on a known performer."""

    def __init__(self, known: Character, seed: int = 0) -> None:
        self.ch = known
        self.body: BodyModel = known.body
        self.h = known.humanoid
        self.rng = np.random.default_rng(seed)
        self.trans = known.rest_translations.copy()
        self.neutral = self._neutral()
        self.frames: list[np.ndarray] = []
        self.touches: list[Touch] = []

    def idx(self, name: str) -> int:
        return self.h.index(name)

    def _neutral(self) -> np.ndarray:
        rot = self.ch.rest_rotations.copy()
        for side, s in (("left", -1.0), ("right", 1.0)):
            rot[self.idx(side + "UpperArm")] = quat.from_axis_angle([0, 0, 1],
                                                                    s * math.radians(70))
        return rot

    def posture(self, bend_deg: float = 0.0, lift: str = "", lift_deg: float = 0.0
                ) -> np.ndarray:
        """Neutral, the spine and chest bent forward by ``bend_deg`` in all, and one knee
        lifted by ``lift_deg``."""
        rot = self.neutral.copy()
        for name in ("spine", "chest"):
            rot[self.idx(name)] = quat.from_axis_angle([1, 0, 0], math.radians(0.5 * bend_deg))
        if lift:
            rot[self.idx(lift + "UpperLeg")] = quat.from_axis_angle([1, 0, 0],
                                                                    -math.radians(lift_deg))
        return rot

    # ------------------------------------------------------------------ targets
    def _ring_centre(self, verts: np.ndarray, ring: int) -> np.ndarray:
        return verts[2 + ring * RING_VERTICES: 2 + (ring + 1) * RING_VERTICES].mean(axis=0)

    def _on_mesh(self, posed: PosedModel, origin: np.ndarray, direction: np.ndarray
                 ) -> np.ndarray:
        """The point along the ray whose signed distance to the mesh is the hand radius."""
        lo, hi = 0.0, 0.6
        target = self.body.hand_radius
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if posed.mesh(origin + mid * direction)[0] < target:
                lo = mid
            else:
                hi = mid
        return origin + 0.5 * (lo + hi) * direction

    def palm_target(self, rot: np.ndarray, hand: str, place: str
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(palm point, preferred finger direction) for ``place`` in the pose ``rot``."""
        G, P = _fk(self.ch, rot, self.trans)
        posed = PosedModel(self.body, G, P)
        verts = body_world(self.body, G, P)
        G0, _ = self.ch.rest_world()

        def axis(j: int, v: np.ndarray) -> np.ndarray:
            return quat.rotate(quat.mul(G[j], quat.conj(G0[j])), v)

        b = self.body
        head = self.idx("head")
        down = -axis(self.idx("spine"), b.up)
        if place in ("head top", "face", "back of the head"):
            centre = verts[b.vert_joint == head].mean(axis=0)
            d = {"head top": axis(head, b.up), "face": axis(head, b.forward),
                 "back of the head": -axis(head, b.forward)}[place]
            fingers = axis(head, b.forward) if place == "head top" else axis(head, b.up)
            return self._on_mesh(posed, centre, _unit(d)), fingers
        if place in ("chest", "belly", "lower back", "left hip", "right hip"):
            ring = 2 if place == "chest" else 1
            j = self.idx("chest" if ring == 2 else "spine")
            centre = self._ring_centre(verts, ring)
            d = {"chest": b.forward, "belly": b.forward, "lower back": -b.forward,
                 "left hip": b.lateral, "right hip": -b.lateral}[place]
            return self._on_mesh(posed, centre, _unit(axis(j, d))), down
        side, part = place.split(" ")
        if part in ("thigh", "knee"):
            ul, ll = self.idx(side + "UpperLeg"), self.idx(side + "LowerLeg")
            t = 0.5 if part == "thigh" else 1.0
            a = P[ul] + t * (P[ll] - P[ul])
            r = max(b.cap_radius[4], b.cap_radius[5]) if part == "knee" else b.cap_radius[4]
            fwd = _unit(axis(ul, b.forward))
            return a + (r + b.hand_radius) * fwd, _unit(P[ll] - P[ul])
        # forearm of ``side``: its mid-point, from above
        la, hd = self.idx(side + "LowerArm"), self.idx(side + "Hand")
        a = 0.5 * (P[la] + P[hd])
        return a + (b.cap_radius[1] + b.hand_radius) * _unit(-down), _unit(P[hd] - P[la])

    def reach(self, rot: np.ndarray, hand: str, palm: np.ndarray, fingers: np.ndarray
              ) -> np.ndarray | None:
        """``rot`` with the ``hand`` arm solved so the palm point is at ``palm`` (the hand's
        fingers along ``fingers`` made tangent), or None when out of reach."""
        rot = rot.copy()
        e = 0 if hand == "left" else 1
        ua, la, hd = (self.idx(hand + n) for n in ("UpperArm", "LowerArm", "Hand"))
        G, P = _fk(self.ch, rot, self.trans)
        dir_w = quat.rotate(G[hd], self.body.eff_dir_local[e])
        q = _between(dir_w, fingers)
        want = quat.mul(q, G[hd])
        rot[hd] = quat.mul(quat.conj(G[la]), want)
        G, P = _fk(self.ch, rot, self.trans)
        off = quat.rotate(want, self.body.eff_dir_local[e]) * 0.5 * self.body.eff_length[e]
        wrist = palm - off
        two_bone_ik(self.ch.skeleton.parents, rot, self.trans, G, P, ua, la, hd, wrist)
        G, P = _fk(self.ch, rot, self.trans)
        if float(np.linalg.norm(P[hd] - wrist)) > 1e-6:
            return None
        return rot

    # ------------------------------------------------------------------ frames
    def _noisy(self, rot: np.ndarray, deg: float) -> np.ndarray:
        n = rot.shape[0]
        axis = self.rng.normal(size=(n, 3))
        noise = quat.from_axis_angle(axis, np.radians(deg) * self.rng.normal(size=n))
        return quat.normalize(quat.mul(rot, noise))

    def move(self, to: np.ndarray, seconds: float = 0.6, noise_deg: float = 0.5) -> None:
        start = self.frames[-1] if self.frames else self.neutral
        n = max(2, int(round(seconds * FPS)))
        for i in range(1, n + 1):
            self.frames.append(self._noisy(_slerp(start, to, i / n), noise_deg))

    def hold(self, rot: np.ndarray, seconds: float, noise_deg: float = 0.03) -> tuple[int, int]:
        a = len(self.frames)
        for _ in range(int(round(seconds * FPS))):
            self.frames.append(self._noisy(rot, noise_deg))
        return a, len(self.frames)

    def touch(self, hand: str, place: str, seconds: float = 1.0) -> Touch:
        """Move to a touch of ``place`` by ``hand``, hold it, and come back to neutral."""
        base = self.neutral
        if place.endswith("forearm"):
            other = place.split(" ")[0]
            base = self.forearm_across(other)
        for bend in (0.0, 20.0, 40.0, 60.0, 75.0):
            lift = place.split(" ")[0] if place.endswith(("thigh", "knee")) else ""
            rot = self.posture(bend, lift, 1.2 * bend) if bend else base
            if place.endswith("forearm"):
                rot = base
            palm, fingers = self.palm_target(rot, hand, place)
            got = self.reach(rot, hand, palm, fingers)
            if got is not None:
                break
        else:
            raise AssertionError(f"{hand} hand cannot reach {place}")
        self.move(got)
        a, b = self.hold(got, seconds)
        self.move(self.neutral)
        self.hold(self.neutral, 0.3, noise_deg=0.3)
        t = Touch(hand, place, a, b, palm)
        self.touches.append(t)
        return t

    def forearm_across(self, side: str) -> np.ndarray:
        """Neutral with the ``side`` upper arm 30 degrees forward of hanging and the forearm
        and hand held level across in front of the belly (the calibration pose's arm bones
        lie along +-X with identity parents, so the rotations are set directly)."""
        rot = self.neutral.copy()
        s = 1.0 if side == "left" else -1.0
        bone = np.array([s, 0.0, 0.0])
        upper = np.array([0.0, -math.cos(math.radians(30)), math.sin(math.radians(30))])
        fore = _unit(np.array([-s, 0.0, 0.3]))
        q1 = _between(bone, upper)
        rot[self.idx(side + "UpperArm")] = q1
        rot[self.idx(side + "LowerArm")] = quat.mul(quat.conj(q1), _between(bone, fore))
        rot[self.idx(side + "Hand")] = quat.identity()
        return rot

    def motion(self) -> Motion:
        rot = np.stack(self.frames)
        trans = np.broadcast_to(self.trans, rot.shape[:2] + (3,)).copy()
        return Motion(self.ch.skeleton, rot, trans, 1.0 / FPS)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = _unit(a), _unit(b)
    c = np.cross(a, b)
    d = float(a @ b)
    if d < -1 + 1e-9:
        return quat.from_axis_angle(_unit(np.cross(a, [1.0, 0.0, 0.0])), math.pi)
    return quat.normalize(np.array([1.0 + d, *c]))


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    w0 = np.where(s > 1e-9, np.sin((1 - t) * theta) / np.where(s > 1e-9, s, 1), 1 - t)
    w1 = np.where(s > 1e-9, np.sin(t * theta) / np.where(s > 1e-9, s, 1), t)
    return quat.normalize(w0 * a + w1 * b)


#: The full protocol (docs/calibration.md), in order.
PROTOCOL: tuple[tuple[str, str], ...] = (
    ("right", "head top"), ("right", "face"), ("left", "back of the head"),
    ("right", "chest"), ("left", "belly"), ("right", "lower back"),
    ("left", "left hip"), ("right", "right hip"), ("left", "left thigh"),
    ("right", "right thigh"), ("left", "left knee"), ("right", "right knee"),
    ("right", "left forearm"))


def build_take(touches: tuple[tuple[str, str], ...] = PROTOCOL, known: Character | None = None,
               seed: int = 0, neutral_s: float = 0.5) -> tuple[Motion, list[Touch]]:
    """A calibration take on the known performer and the touches it contains."""
    b = TakeBuilder(known or known_performer(), seed)
    b.hold(b.neutral, neutral_s, noise_deg=0.3)
    for hand, place in touches:
        b.touch(hand, place)
    return b.motion(), b.touches
