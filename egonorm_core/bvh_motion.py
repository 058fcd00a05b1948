"""BVH clips to and from :class:`Motion` (metres, radians), and BVH units.

Re-exported by :mod:`egonorm_core.bvh`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from . import quat
from .bvh_clip import BvhClip
from .conventions import UNIT_SCALES, guess_unit_scale
from .skeleton import Motion, Skeleton


def rest_positions(clip: BvhClip) -> NDArray[np.float64]:
    """World positions ``(J, 3)`` of the rest pose from OFFSETs only, file units."""
    pos = np.zeros_like(clip.offsets)
    for j in range(clip.num_joints):
        p = clip.parents[j]
        pos[j] = clip.offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


def _local_pose(clip: BvhClip) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Local rotations ``(F, J, 4)`` and translations ``(F, J, 3)`` (file units)."""
    nf, nj = clip.num_frames, clip.num_joints
    trans = np.repeat(clip.offsets[None], nf, axis=0)
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, (chans, sl) in enumerate(zip(clip.channels, clip.channel_slices(), strict=True)):
        rot_cols = []
        for k, c in enumerate(chans):
            if c.endswith("position"):
                trans[:, j, "XYZ".index(c[0])] = clip.values[:, sl.start + k]
            else:
                rot_cols.append(sl.start + k)
        if rot_cols:
            # missing axes go last with angle 0, so the listed ones compose in their order
            axes = "".join(c[0] for c in chans if c.endswith("rotation"))
            order = axes + "".join(a for a in "XYZ" if a not in axes)
            js, cols = groups.setdefault(order, ([], []))
            js.append(j)
            cols.append(rot_cols + [-1] * (3 - len(rot_cols)))
    rots = quat.identity(nf, nj)
    for order, (js, cols) in groups.items():
        idx = np.array(cols)
        ang = np.where(idx >= 0, clip.values[:, np.maximum(idx, 0)], 0.0)
        rots[:, js] = quat.from_euler(np.radians(ang), order)
    return rots, trans


def _height(clip: BvhClip, rots: NDArray[np.float64], trans: NDArray[np.float64]) -> float:
    pos = rest_positions(clip)
    height = float(pos[:, 1].max() - pos[:, 1].min())
    if clip.num_frames:
        nf, nj = rots.shape[:2]
        wrot, wpos = np.empty((nf, nj, 4)), np.empty((nf, nj, 3))
        for j in range(nj):
            p = clip.parents[j]
            if p < 0:
                wrot[:, j], wpos[:, j] = rots[:, j], trans[:, j]
            else:
                wrot[:, j] = quat.mul(wrot[:, p], rots[:, j])
                wpos[:, j] = wpos[:, p] + quat.rotate(wrot[:, p], trans[:, j])
        height = max(height, float(np.max(wpos[..., 1].max(1) - wpos[..., 1].min(1))))
    return height


def clip_height(clip: BvhClip) -> float:
    """Height in file units used by ``units="auto"``: the largest Y extent (max minus min Y
    of the joint positions) over the rest pose (OFFSETs only) and every frame."""
    return _height(clip, *_local_pose(clip))


class UnitsError(ValueError):
    """A BVH unit that is neither a known name nor a positive number of metres per unit."""


def _resolve_units(units: str | float, height: Callable[[], float]) -> tuple[float, str]:
    if isinstance(units, str):
        units = units.strip().lower()
    if isinstance(units, str) and units in UNIT_SCALES:
        return UNIT_SCALES[units], f"units {units!r} given ({UNIT_SCALES[units]:g} m per unit)"
    if isinstance(units, str) and units == "auto":
        scale, reason = guess_unit_scale(height())
        return scale, f"auto: {reason}"
    try:
        scale = float(units)
    except (TypeError, ValueError):
        raise UnitsError(f"unknown BVH unit {units!r}: expected one of "
                         f"{', '.join(UNIT_SCALES)}, 'auto', or metres per file unit "
                         "as a number") from None
    if not (math.isfinite(scale) and scale > 0):
        raise UnitsError(f"BVH unit scale must be a positive number of metres per file "
                         f"unit, got {units!r}")
    return scale, f"scale {scale:g} m per file unit given"


def resolve_units(clip: BvhClip, units: str | float = "auto") -> tuple[float, str]:
    """Metres per file unit and the reason, for ``units`` as in :func:`clip_to_motion`."""
    return _resolve_units(units, lambda: clip_height(clip))


def clip_to_motion(clip: BvhClip, units: str | float = "auto") -> tuple[Motion, float, str]:
    """Convert a clip to a :class:`Motion` in metres and radians.

    Args:
        clip: parsed BVH content.
        units: ``"m"``, ``"cm"``, ``"mm"``, ``"inch"``, ``"auto"``, or metres per file
            unit as a float or numeric string (``"0.0564"``); anything else:
            :class:`UnitsError` (a ValueError).
            ``"auto"`` passes :func:`clip_height` to
            :func:`egonorm_core.conventions.guess_unit_scale`. The rest pose alone is not
            enough: the Bandai Namco rigs point their bones along local X and only stand
            up once rotated (OFFSET height 1.0 m of a 1.4 m performer would read as inches).

    Returns:
        ``(motion, scale, reason)``: rotations ``(F, J, 4)`` from each joint's rotation
        channels composed intrinsically in the listed order (identity for joints without
        rotation channels and for End Sites); translations ``(F, J, 3)`` in metres: the
        OFFSET, except that on any joint with position channels (root or not) the
        channel values are the local translation and replace the OFFSET axis by axis (an
        axis without a channel keeps the OFFSET's value). three.js's BVHLoader instead
        adds position channels to the OFFSET, which doubles the hips height on the Bandai
        Namco files (their 6 channels repeat the OFFSET on every joint). ``scale`` is
        metres per file unit and ``reason`` says how it was chosen. The skeleton has the
        clip's names, parents, is_end and ``offsets * scale``.
    """
    rots, trans = _local_pose(clip)
    scale, reason = _resolve_units(units, lambda: _height(clip, rots, trans))
    skel = Skeleton(clip.names, clip.parents.copy(), clip.offsets * scale, clip.is_end.copy())
    return Motion(skel, rots, trans * scale, clip.frame_time), scale, reason


def motion_to_clip(motion: Motion, scale: float = 1.0, orders: Sequence[str] | None = None,
                   frame_time_text: str | None = None, source: str = "<motion>") -> BvhClip:
    """The portable BVH form of a motion.

    Args:
        motion: rotations and translations in metres/radians.
        scale: metres per output file unit (0.01 writes centimetres).
        orders: per joint a 3-letter rotation order (End Sites' entries ignored), or one
            string for all joints; default ``"ZYX"`` everywhere.
        frame_time_text: the ``Frame Time:`` text (default ``repr(motion.frame_time)``);
            the clip's ``frame_time`` is its value.
        source: stored in the clip.

    Returns:
        A clip whose root has ``Xposition Yposition Zposition`` + 3 rotation channels and
        a zero OFFSET; other non-End-Site joints have 3 rotation channels and as OFFSET
        their translation, which is the same in every frame (within 1e-9 relative; the
        skeleton's offset when there are no frames), except a joint whose translation
        changes between frames, which gets 6 channels and a zero OFFSET. End Sites keep
        their offsets (their rotations and translations are not stored). Angles are in
        degrees.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be positive metres per file unit, got {scale!r}")
    skel = motion.skeleton
    nj, nf = skel.num_joints, motion.num_frames
    if orders is None or isinstance(orders, str):
        orders = [orders or "ZYX"] * nj
    if len(orders) != nj:
        raise ValueError(f"orders has {len(orders)} entries for {nj} joints")
    offsets = skel.offsets / scale
    trans = motion.translations / scale
    channels: list[tuple[str, ...]] = []
    columns: list[NDArray[np.float64]] = []
    for j in range(nj):
        if skel.is_end[j]:
            channels.append(())
            continue
        order = orders[j].upper()
        if sorted(order) != ["X", "Y", "Z"]:
            raise ValueError(f"joint {skel.names[j]!r}: rotation order must be a permutation "
                             f"of XYZ, got {orders[j]!r}")
        rot = tuple(f"{a}rotation" for a in order)
        t = trans[:, j]
        tol = 1e-9 * max(float(np.abs(offsets[j]).max()), float(np.abs(t).max(initial=0.0)))
        constant = nf > 0 and bool(np.all(np.abs(t - t[0]) <= tol))
        if j == 0 or not constant:
            channels.append(("Xposition", "Yposition", "Zposition") + rot)
            offsets[j] = 0.0
            columns.append(t)
        else:
            # a translation that never changes is the joint's OFFSET (a rig that keeps its
            # bone lengths in position channels, e.g. Bandai Namco's, reads back as a rig
            # with real offsets: every reader agrees on it, and the humanoid map finds it)
            if nf > 0:
                offsets[j] = t[0]
            channels.append(rot)
        columns.append(np.degrees(quat.to_euler(motion.rotations[:, j], order)))
    values = np.concatenate(columns, axis=1) if columns else np.zeros((nf, 0))
    text = frame_time_text if frame_time_text is not None else repr(float(motion.frame_time))
    try:
        frame_time = float(text)
    except ValueError:
        raise ValueError(f"frame_time_text {text!r} is not a number") from None
    return BvhClip(skel.names, skel.parents.copy(), offsets, skel.is_end.copy(),
                   tuple(channels), values, frame_time, text, source)
