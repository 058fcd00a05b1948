"""A ``Retargeter`` per performer -> avatar pair: set-up once, then ``step(frame) -> pose``.

Set-up (allocating, Python) computes the rest alignment, the root scaling and, for the
egocentric methods, the component tables and kinematic paths
(:mod:`egonorm_core.pair_tables`; the kernel is :mod:`egonorm_core.pair`).
``step`` only runs jitted kernels on buffers the ``Retargeter`` owns: it allocates nothing
and loops over no joint in Python. The returned :class:`Pose` holds views of those buffers,
valid until the next ``step`` (copy them to keep them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import quat
from .character import Character
from .copy_pose import MODE_MAPPED, MODE_NAMED, copy_pose_into
from .fk import fk_into, forward
from .humanoid import CANONICAL
from .methods import METHODS, MethodSettings
from .pair_tables import PairTables, build_pair_tables
from .skeleton import Motion, SkeletonError

#: canonical joint -> the canonical joints whose direction defines its bone, nearest first
_BONE_CHILD: dict[str, tuple[str, ...]] = {
    "spine": ("chest", "upperChest", "neck", "head"),
    "chest": ("upperChest", "neck", "head"),
    "upperChest": ("neck", "head"),
    "neck": ("head",),
    "leftShoulder": ("leftUpperArm",), "rightShoulder": ("rightUpperArm",),
    "leftUpperArm": ("leftLowerArm",), "rightUpperArm": ("rightLowerArm",),
    "leftLowerArm": ("leftHand",), "rightLowerArm": ("rightHand",),
    "leftUpperLeg": ("leftLowerLeg",), "rightUpperLeg": ("rightLowerLeg",),
    "leftLowerLeg": ("leftFoot",), "rightLowerLeg": ("rightFoot",),
    "leftFoot": ("leftToes",), "rightFoot": ("rightToes",),
}

#: joints without a mapped child whose rest alignment uses the body model's effector
#: segment (index into ``BodyModel.eff_dir_local``)
_SEGMENT_END: dict[str, int] = {"leftHand": 0, "rightHand": 1, "leftFoot": 2, "rightFoot": 3}


@dataclass(frozen=True, eq=False)
class Pose:
    """One avatar frame (views of the Retargeter's buffers).

    Attributes:
        rotations: (J, 4) local quaternions.
        translations: (J, 3) local translations, metres (root: world position).
        world_rotations: (J, 4).
        world_positions: (J, 3), metres.
    """

    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    world_rotations: NDArray[np.float64]
    world_positions: NDArray[np.float64]


def _world_rest(character: Character) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    sk = character.skeleton
    G = np.empty((sk.num_joints, 4))
    P = np.empty((sk.num_joints, 3))
    fk_into(sk.parents, np.ascontiguousarray(character.rest_rotations),
            np.ascontiguousarray(character.rest_translations), G, P)
    return G, P


def _leg_length(P: NDArray[np.float64], character: Character) -> float:
    h = character.humanoid
    total = 0.0
    for side in ("left", "right"):
        a, b, c = (h.index(side + n) for n in ("UpperLeg", "LowerLeg", "Foot"))
        total += float(np.linalg.norm(P[b] - P[a]) + np.linalg.norm(P[c] - P[b]))
    return 0.5 * total


class Retargeter:
    """Retargets a performer's frames onto one avatar.

    Args:
        source: the performer's character (its rest pose is the calibration pose).
        target: the avatar's character.
        method: one of :data:`egonorm_core.methods.METHODS`.
        settings: method settings (defaults: :class:`MethodSettings`).
    """

    def __init__(self, source: Character, target: Character, method: str = "egonorm",
                 settings: MethodSettings | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
        self.source = source
        self.target = target
        self.method = method
        self.settings = settings or MethodSettings()
        js, jt = source.skeleton.num_joints, target.skeleton.num_joints
        gs0, ps0 = _world_rest(source)
        gt0, pt0 = _world_rest(target)
        self._mode = np.zeros(jt, dtype=np.int32)
        self._src_index = np.full(jt, -1, dtype=np.int32)
        self._C = quat.identity(jt)
        hs, ht = source.humanoid, target.humanoid
        for name in CANONICAL:
            s, t = hs.get(name, -1), ht.get(name, -1)
            if s < 0 or t < 0:
                continue
            a = np.array([1.0, 0.0, 0.0, 0.0])
            for child in _BONE_CHILD.get(name, ()):
                cs, ct = hs.get(child, -1), ht.get(child, -1)
                if cs >= 0 and ct >= 0:
                    a = np.array(quat.qbetween_s(*(ps0[cs] - ps0[s]), *(pt0[ct] - pt0[t])))
                    break
            else:
                if name in _SEGMENT_END:
                    # a hand (or a foot without toes) has no mapped child: its bone is the
                    # body model's hand/foot segment, so that a hand straight along the
                    # forearm in the performer's calibration pose is straight on the avatar
                    # whatever pose the two were calibrated in
                    e = _SEGMENT_END[name]
                    a = np.array(quat.qbetween_s(
                        *quat.rotate(gs0[s], source.body.eff_dir_local[e]),
                        *quat.rotate(gt0[t], target.body.eff_dir_local[e])))
            self._mode[t] = MODE_MAPPED
            self._src_index[t] = s
            self._C[t] = quat.mul(quat.mul(quat.conj(gs0[s]), quat.conj(a)), gt0[t])
        src_names = {n: i for i, n in enumerate(source.skeleton.names)}
        for j, n in enumerate(target.skeleton.names):
            if self._mode[j] == 0 and n in src_names and not target.skeleton.is_end[j]:
                s = src_names[n]
                self._mode[j] = MODE_NAMED
                self._src_index[j] = s
                self._C[j] = quat.mul(quat.conj(source.rest_rotations[s]),
                                      target.rest_rotations[j])
        self._src_hips = int(hs.index("hips"))
        self._tgt_hips = int(ht.index("hips"))
        floor_s, floor_t = source.body.floor_height, target.body.floor_height
        hip_s = ps0[self._src_hips, 1] - floor_s
        hip_t = pt0[self._tgt_hips, 1] - floor_t
        if hip_s <= 0 or hip_t <= 0:
            raise SkeletonError("hips must be above the floor in the calibration/rest pose "
                                f"(performer {hip_s:.3f} m, avatar {hip_t:.3f} m)")
        self.leg_ratio = _leg_length(pt0, target) / _leg_length(ps0, source)
        self.hip_ratio = hip_t / hip_s
        self._root = np.array([ps0[self._src_hips, 0], ps0[self._src_hips, 2],
                               pt0[self._tgt_hips, 0], pt0[self._tgt_hips, 2],
                               floor_s, floor_t, self.leg_ratio, self.hip_ratio])
        # joints above the avatar's hips (an extra root) copy a same-named performer joint's
        # translation, so a rig like the performer's keeps its root motion
        self._trans_src = np.full(jt, -1, dtype=np.int32)
        for j in target.skeleton.chain(self._tgt_hips)[:-1]:
            name = target.skeleton.names[j]
            if name in src_names:
                self._trans_src[j] = src_names[name]
        self._rest_rot = np.ascontiguousarray(target.rest_rotations, dtype=np.float64)
        self._rest_trans = np.ascontiguousarray(target.rest_translations, dtype=np.float64)
        # buffers
        self._src_G = np.zeros((js, 4))
        self._src_P = np.zeros((js, 3))
        self._rot = np.zeros((jt, 4))
        self._trans = np.zeros((jt, 3))
        self._G = np.zeros((jt, 4))
        self._P = np.zeros((jt, 3))
        self.pose = Pose(self._rot, self._trans, self._G, self._P)
        self.tables: PairTables | None = None
        self._step: Callable[[NDArray[np.float64], NDArray[np.float64]], None]
        if method == "copy":
            self._step = self._step_copy
        else:
            self.tables = build_pair_tables(source, target, self.settings, method, self._C)
            self.tables.bind(
                self._src_hips, self._tgt_hips, src_parents=source.skeleton.parents,
                src_G=self._src_G, src_P=self._src_P, parents=target.skeleton.parents,
                rot=self._rot, trans=self._trans, G=self._G, P=self._P, mode=self._mode,
                src_index=self._src_index, C=self._C, rest_rot=self._rest_rot,
                rest_trans=self._rest_trans, root_params=self._root, trans_src=self._trans_src)
            self._step = self.tables.step

    # ------------------------------------------------------------------ per frame
    def _step_copy(self, rotations: NDArray[np.float64],
                   translations: NDArray[np.float64]) -> None:
        sk = self.source.skeleton
        fk_into(sk.parents, rotations, translations, self._src_G, self._src_P)
        copy_pose_into(self._src_G, self._src_P, rotations, self.target.skeleton.parents,
                       self._mode, self._src_index, self._C, self._rest_rot, self._rest_trans,
                       self._src_hips, self._tgt_hips, self._root, translations,
                       self._trans_src, self._rot, self._trans, self._G, self._P)

    def step(self, rotations: NDArray[np.float64], translations: NDArray[np.float64]) -> Pose:
        """Retarget one performer frame.

        Args:
            rotations: (Js, 4) performer local quaternions, C-contiguous float64.
            translations: (Js, 3) performer local translations, metres.

        Returns:
            The avatar pose (views of internal buffers, valid until the next call).
        """
        self._step(rotations, translations)
        return self.pose

    def warmup(self) -> None:
        """Compile (or load from cache) every kernel ``step`` uses, on the rest pose."""
        r = np.ascontiguousarray(self.source.rest_rotations, dtype=np.float64)
        t = np.ascontiguousarray(self.source.rest_translations, dtype=np.float64)
        self.step(r, t)

    @property
    def source_world(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Performer world rotations (Js, 4) and positions (Js, 3) of the last step."""
        return self._src_G, self._src_P

    # ------------------------------------------------------------------ offline
    def run(self, motion: Motion,
            progress: Callable[[int, int], None] | None = None) -> Motion:
        """Retarget a whole clip; ``progress(done, total)`` is called now and then."""
        if motion.skeleton.num_joints != self.source.skeleton.num_joints:
            raise SkeletonError(
                f"clip has {motion.skeleton.num_joints} joints, performer skeleton has "
                f"{self.source.skeleton.num_joints}")
        n = motion.num_frames
        jt = self.target.skeleton.num_joints
        rot = np.empty((n, jt, 4))
        trans = np.empty((n, jt, 3))
        r_all = np.ascontiguousarray(motion.rotations, dtype=np.float64)
        t_all = np.ascontiguousarray(motion.translations, dtype=np.float64)
        every = max(1, n // 100)
        if self.tables is not None:
            self.tables.set_frame_time(motion.frame_time)
            self.tables.reset_filter()
        for f in range(n):
            pose = self.step(r_all[f], t_all[f])
            rot[f] = pose.rotations
            trans[f] = pose.translations
            if progress is not None and (f % every == 0 or f == n - 1):
                progress(f + 1, n)
        return Motion(self.target.skeleton, rot, trans, motion.frame_time)


class RetargeterGroup:
    """One performer onto several avatars, encoding the performer once per frame.

    The egocentric encoding depends only on the performer's frame, the settings and the
    canonical joints both characters map; avatars that agree on those share it, which saves
    the encode (about a third of a step) for every avatar after the first.

    Args:
        source: the performer's character.
        targets: (avatar character, method) pairs, or (character, method, settings)
            triples when avatars have their own settings.
        settings: method settings of the pairs that give none.
    """

    def __init__(self, source: Character,
                 targets: Sequence[tuple[Character, str] | tuple[Character, str,
                                                                 MethodSettings | None]],
                 settings: MethodSettings | None = None) -> None:
        self.retargeters = []
        for t in targets:
            own = t[2] if len(t) > 2 else None  # type: ignore[misc]
            self.retargeters.append(Retargeter(source, t[0], t[1], own or settings))
        leaders: dict[tuple[object, ...], PairTables] = {}
        # solve leaders first so that followers read this frame's encoding
        order: list[int] = []
        followers: list[int] = []
        for i, rt in enumerate(self.retargeters):
            if rt.tables is None or rt.method == "mkm":
                order.append(i)
                continue
            key = (rt.tables.common, rt.settings)
            if key in leaders:
                rt.tables.share_encoding(leaders[key])
                followers.append(i)
            else:
                leaders[key] = rt.tables
                order.append(i)
        self._order = order + followers

    @property
    def solve_order(self) -> list[int]:
        """Indices of ``retargeters`` in the order they must be stepped each frame (the
        encoding leaders first)."""
        return list(self._order)

    def step(self, rotations: NDArray[np.float64],
             translations: NDArray[np.float64]) -> list[Pose]:
        """Retarget one performer frame onto every avatar (poses in ``targets`` order)."""
        for i in self._order:
            self.retargeters[i].step(rotations, translations)
        return [rt.pose for rt in self.retargeters]

    def warmup(self) -> None:
        """Compile or load every kernel."""
        for rt in self.retargeters:
            rt.warmup()


def world_positions(motion: Motion) -> NDArray[np.float64]:
    """World positions (F, J, 3) [m] of every frame (:func:`egonorm_core.fk.forward`)."""
    return forward(motion)[1]
