"""Limits on what a BVH text may declare, checked by the parser before it allocates.

Every count read from a file (joints, nesting depth, channels per joint, ``Frames:``) is
compared with these limits before anything of that size is built, so a 157-byte file
declaring a billion frames is a :class:`~egonorm_core.bvh.BvhError` and not gigabytes of
memory. A *value* is one cell of the ``(frames, max(channels, joints))`` tables the parser
and :func:`~egonorm_core.bvh.clip_to_motion` build (8 bytes in the parser's table, ~56 bytes
in a :class:`~egonorm_core.skeleton.Motion`).
"""

from __future__ import annotations

from dataclasses import dataclass

#: Channels a joint can have at most (three positions, three rotations, none repeated).
MAX_CHANNELS_PER_JOINT = 6


class BvhWarning(UserWarning):
    """A BVH file was read with a repair (e.g. frame lines beyond its ``Frames:`` count,
    which a recorder killed between a frame and its count update leaves)."""


@dataclass(frozen=True, slots=True)
class BvhLimits:
    """What a BVH text may declare (see the module docstring).

    Attributes:
        max_joints: joints including End Sites.
        max_depth: deepest nesting of joints (the root is depth 1).
        max_frames: the largest ``Frames:`` count (and frame lines read).
        max_values: frames times ``max(channels, joints)``.
        max_line_chars: characters of one line (a file is read line by line; a longer
            line is refused before it is split into tokens).
    """

    max_joints: int = 4096
    max_depth: int = 256
    max_frames: int = 10_000_000
    max_values: int = 20_000_000
    max_line_chars: int = 1 << 20

    def __post_init__(self) -> None:
        for name in ("max_joints", "max_depth", "max_frames", "max_values", "max_line_chars"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"BvhLimits.{name} must be a positive integer, got {v!r}")


#: The limits used when none are given.
DEFAULT_LIMITS = BvhLimits()
