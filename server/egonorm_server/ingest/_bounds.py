"""The physical-range check every decoded frame passes before it reaches the pipeline.

NaN and infinity are not the only bad numbers: 1e308 in an Axis string frame or float32's
maximum in a native frame are finite, pass a finiteness check, and still come out of the
retargeting as inf/NaN (squared, or sent as float32). A frame is therefore dropped, and
counted under its reason, unless every translation lies within ``max_position_m`` of the
origin on each axis and every rotation is a unit quaternion (the decoders normalise; a
quaternion that could not be normalised, e.g. zero or of overflowing norm, fails).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ._stats import NONFINITE

#: Reason of a frame whose position lies beyond the bound.
OUT_OF_RANGE = "out_of_range"
#: Reason of a frame with a rotation that is not a unit quaternion.
BAD_QUATERNION = "bad_quaternion"
#: Default bound on every position coordinate [m].
DEFAULT_MAX_POSITION_M = 1000.0
#: Largest accepted deviation of a rotation's norm from 1.
QUAT_NORM_TOLERANCE = 1e-3


class FrameBounds:
    """The physical range of a frame.

    Args:
        max_position_m: bound on the absolute value of every translation coordinate [m]
            (the root's world position and the joints' local translations).
    """

    def __init__(self, max_position_m: float = DEFAULT_MAX_POSITION_M) -> None:
        if not (math.isfinite(max_position_m) and max_position_m > 0):
            raise ValueError(f"max_position_m must be a positive number, got {max_position_m!r}")
        self.max_position_m = float(max_position_m)

    def check(self, rotations: NDArray[np.float64],
              translations: NDArray[np.float64]) -> tuple[str, str] | None:
        """None when the frame is in range, else ``(reason, detail)``.

        Args:
            rotations: ``(J, 4)`` local quaternions (w, x, y, z).
            translations: ``(J, 3)`` local translations [m].
        """
        if not (np.isfinite(rotations).all() and np.isfinite(translations).all()):
            return NONFINITE, "NaN or infinite value in the decoded frame"
        big = float(np.abs(translations).max(initial=0.0))
        if big > self.max_position_m:
            return OUT_OF_RANGE, (f"position coordinate {big:.3g} m beyond "
                                  f"max_position_m = {self.max_position_m:g}")
        norms = np.einsum("ij,ij->i", rotations, rotations)
        dev = float(np.abs(norms - 1.0).max(initial=0.0))
        if not dev <= 2 * QUAT_NORM_TOLERANCE:
            return BAD_QUATERNION, "a rotation is not a unit quaternion"
        return None
