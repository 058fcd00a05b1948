"""BVH-style channel rows <-> local poses, and the bundled source skeletons.

A *channel layout* says, for one skeleton, which value of a flat row (BVH motion line,
Axis Neuron frame) is which joint's position (file units) or rotation (degrees, intrinsic
in the listed order). Position channels replace the joint's OFFSET axis by axis, exactly as
:func:`egonorm_core.bvh.clip_to_motion` reads files, so a live row and a file row agree.
Set-up code builds a layout once (which also compiles the kernel);
:meth:`ChannelLayout.decode` runs per frame: one jitted pass over the rotation channels, no
per-joint temporaries.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core._jit import njit
from egonorm_core.bvh import DEFAULT_LIMITS, BvhClip, BvhLimits, clip_to_motion, parse_bvh, read_bvh
from egonorm_core.quat import qmul_s
from egonorm_core.skeleton import Skeleton

from ..paths import project_root

#: ``configs/skeletons`` of the checkout (source skeletons shipped with egonorm).
SKELETON_DIR = project_root() / "configs" / "skeletons"
#: The fixed 59-joint Perception Neuron / Axis Neuron skeleton (cm, Y up, facing +Z).
AXIS_SKELETON_FILE = SKELETON_DIR / "axis_neuron_59.bvh"
#: Unity HumanBodyBones names in a T-pose (metres, egonorm axes): the default VMC performer.
VMC_SKELETON_FILE = SKELETON_DIR / "vmc_humanoid.bvh"

_MOTION_RE = re.compile(r"^\s*MOTION\s*$", re.IGNORECASE | re.MULTILINE)


def parse_bvh_header(text: str, source: str = "<header>", units: str | float = "auto",
                     limits: BvhLimits = DEFAULT_LIMITS) -> tuple[BvhClip, Skeleton, float]:
    """Parse a BVH hierarchy (``MOTION`` and frames optional) into a skeleton.

    Args:
        text: BVH text from ``HIERARCHY``; when it has no ``MOTION`` line an empty motion
            section is appended, so a bare hierarchy is accepted.
        source: name used in error messages.
        units: as for :func:`egonorm_core.bvh.clip_to_motion` (``"auto"``, ``"cm"``, a
            float of metres per file unit...).
        limits: what the text may declare (checked before anything is allocated).

    Returns:
        ``(clip, skeleton, scale)``: the parsed clip (file units), the skeleton in metres
        and the scale in metres per file unit.

    Raises:
        BvhError, SkeletonError, ValueError: the text or the units are invalid.
    """
    if not _MOTION_RE.search(text):
        text = text.rstrip("\n") + "\nMOTION\nFrames: 0\nFrame Time: 1\n"
    clip = parse_bvh(text, source=source, limits=limits)
    motion, scale, _ = clip_to_motion(clip, units)
    return clip, motion.skeleton, scale


def load_bvh_skeleton(path: str | os.PathLike[str], units: str | float = "auto",
                      limits: BvhLimits = DEFAULT_LIMITS) -> tuple[BvhClip, Skeleton, float]:
    """Read a BVH file (hierarchy, frames optional) as :func:`parse_bvh_header` does."""
    clip = read_bvh(path, limits)
    motion, scale, _ = clip_to_motion(clip, units)
    return clip, motion.skeleton, scale


@njit
def euler_rows_into(values: NDArray[np.float64], joints: NDArray[np.intp],
                    cols: NDArray[np.intp], axes: NDArray[np.intp],
                    out: NDArray[np.float64]) -> None:
    """Intrinsic Euler rotations of one channel row into ``out`` (J, 4).

    Args:
        values: (C,) the row; rotation values in degrees.
        joints: (n,) joint of each rotated joint entry.
        cols: (n, 3) columns of its rotation channels in listed order, -1 where absent.
        axes: (n, 3) axis (0 = X, 1 = Y, 2 = Z) of each listed channel.
        out: (J, 4) quaternions (w, x, y, z); rows of ``joints`` are written,
            ``out[j] = R_axes[0](v0) R_axes[1](v1) R_axes[2](v2)``.
    """
    half = 0.5 * math.pi / 180.0
    for i in range(joints.shape[0]):
        w, x, y, z = 1.0, 0.0, 0.0, 0.0
        for k in range(3):
            c = cols[i, k]
            if c < 0:
                continue
            a = values[c] * half
            s = math.sin(a)
            bx, by, bz = 0.0, 0.0, 0.0
            if axes[i, k] == 0:
                bx = s
            elif axes[i, k] == 1:
                by = s
            else:
                bz = s
            w, x, y, z = qmul_s(w, x, y, z, math.cos(a), bx, by, bz)
        j = joints[i]
        out[j, 0] = w
        out[j, 1] = x
        out[j, 2] = y
        out[j, 3] = z


def channel_joints(skeleton: Skeleton) -> NDArray[np.intp]:
    """Indices of the joints that carry data (every joint except End Sites), in order."""
    return np.flatnonzero(~skeleton.is_end)


class ChannelLayout:
    """Value positions of a flat channel row for one skeleton.

    Args:
        skeleton: the skeleton (offsets in metres).
        channels: per joint (``J`` entries, End Sites empty) its channel names in row order,
            canonical spelling (``"Xposition"`` ... ``"Zrotation"``).
        scale: metres per file unit of the position values.
    """

    def __init__(self, skeleton: Skeleton, channels: Sequence[Sequence[str]],
                 scale: float) -> None:
        nj = skeleton.num_joints
        if len(channels) != nj:
            raise ValueError(f"{len(channels)} channel lists for {nj} joints")
        self.skeleton = skeleton
        self.scale = float(scale)
        pos_cols: list[int] = []
        pos_joint: list[int] = []
        pos_axis: list[int] = []
        groups: dict[str, tuple[list[int], list[list[int]]]] = {}
        col = 0
        for j, chans in enumerate(channels):
            rot_cols: list[int] = []
            axes = ""
            for c in chans:
                if c.endswith("position"):
                    pos_cols.append(col)
                    pos_joint.append(j)
                    pos_axis.append("XYZ".index(c[0]))
                elif c.endswith("rotation"):
                    rot_cols.append(col)
                    axes += c[0]
                else:
                    raise ValueError(f"joint {skeleton.names[j]!r}: unknown channel {c!r}")
                col += 1
            if rot_cols:
                order = axes + "".join(a for a in "XYZ" if a not in axes)
                js, cols = groups.setdefault(order, ([], []))
                js.append(j)
                cols.append(rot_cols + [-1] * (3 - len(rot_cols)))
        self.num_values = col
        self._offsets = skeleton.offsets.copy()
        self._pos_cols = np.array(pos_cols, dtype=np.intp)
        self._pos_joint = np.array(pos_joint, dtype=np.intp)
        self._pos_axis = np.array(pos_axis, dtype=np.intp)
        self._groups = [(order, np.array(js, dtype=np.intp), np.array(cols, dtype=np.intp))
                        for order, (js, cols) in groups.items()]
        flat = [(j, c, order) for order, (js, cs) in groups.items() for j, c in zip(js, cs,
                                                                                   strict=True)]
        self._rot_joints = np.array([f[0] for f in flat], dtype=np.intp)
        self._rot_cols = np.array([f[1] for f in flat], dtype=np.intp).reshape(-1, 3)
        self._rot_axes = np.array([["XYZ".index(a) for a in f[2]] for f in flat],
                                  dtype=np.intp).reshape(-1, 3)
        self._identity = np.zeros((nj, 4))
        self._identity[:, 0] = 1.0
        self.decode(np.zeros(self.num_values))  # compile (or load) the kernel now

    @classmethod
    def from_clip(cls, clip: BvhClip, skeleton: Skeleton, scale: float) -> ChannelLayout:
        """The layout of ``clip``'s motion lines."""
        return cls(skeleton, clip.channels, scale)

    @classmethod
    def uniform(cls, skeleton: Skeleton, order: str, root_position: bool = True,
                all_positions: bool = False, scale: float = 1.0) -> ChannelLayout:
        """Every data joint with 3 rotations in ``order``; positions first on the root
        (``root_position``) or on every joint (``all_positions``)."""
        o = order.upper()
        if sorted(o) != ["X", "Y", "Z"]:
            raise ValueError(f"rotation order must be a permutation of XYZ, got {order!r}")
        rot = tuple(f"{a}rotation" for a in o)
        pos = ("Xposition", "Yposition", "Zposition")
        chans: list[tuple[str, ...]] = []
        for j in range(skeleton.num_joints):
            if skeleton.is_end[j]:
                chans.append(())
            elif all_positions or (root_position and j == 0):
                chans.append(pos + rot)
            else:
                chans.append(rot)
        return cls(skeleton, chans, scale)

    def decode(self, values: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                         NDArray[np.float64]]:
        """Local rotations ``(J, 4)`` and translations ``(J, 3)`` [m] of one row.

        Args:
            values: ``(num_values,)`` file units and degrees (finite; not checked here).
        """
        trans = self._offsets.copy()
        if self._pos_cols.size:
            trans[self._pos_joint, self._pos_axis] = values[self._pos_cols] * self.scale
        rot = self._identity.copy()
        euler_rows_into(np.ascontiguousarray(values, dtype=np.float64), self._rot_joints,
                        self._rot_cols, self._rot_axes, rot)
        return rot, trans

    def encode(self, rotations: NDArray[np.float64],
               translations: NDArray[np.float64]) -> NDArray[np.float64]:
        """The row ``(num_values,)`` (file units, degrees) of a local pose ``(J, 4)``,
        ``(J, 3)`` [m]; inverse of :meth:`decode` up to Euler-angle equivalence."""
        values = np.zeros(self.num_values)
        if self._pos_cols.size:
            values[self._pos_cols] = translations[self._pos_joint, self._pos_axis] / self.scale
        for order, js, cols in self._groups:
            ang = np.degrees(quat.to_euler(rotations[js], order))
            mask = cols >= 0
            values[cols[mask]] = ang[mask]
        return values
