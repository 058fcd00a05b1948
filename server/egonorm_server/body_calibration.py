"""Live body calibration: record a performer's frames for a while, fit its body model from
the touches in them (:mod:`egonorm_core.body_fit`), and keep the result in a body file.

The app taps the performer's own pose stream for the requested seconds
(:class:`FrameRecorder`, a pipeline sink), then runs :func:`fit_recording` in a worker
thread. The body file is written beside the configuration as ``<config>.<performer>.body.toml``
(:mod:`egonorm_server.body_file`); it is used from the next frame on, and at the next start
when the performer's ``body`` key names it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egonorm_core.body_fit import FitResult, fit_body
from egonorm_core.body_holds import PLACES, HoldSettings, describe, find_holds, take_pose
from egonorm_core.character import Character, with_body
from egonorm_core.skeleton import Motion

from .pipeline import StreamPose

#: Longest recording accepted [s].
MAX_SECONDS = 300.0


def body_file_path(config_path: Path, performer: str) -> Path:
    """Where a live-fitted body of ``performer`` is stored for the configuration."""
    return config_path.with_name(f"{config_path.name}.{performer}.body.toml")


@dataclass(slots=True)
class FrameRecorder:
    """A pipeline sink keeping the local pose of one stream: (t_ingest [s], (J, 4), (J, 3))."""

    stream: str
    times: list[float] = field(default_factory=list)
    rotations: list[NDArray[np.float64]] = field(default_factory=list)
    translations: list[NDArray[np.float64]] = field(default_factory=list)

    def __call__(self, pose: StreamPose) -> None:
        if pose.stream == self.stream:
            self.times.append(float(pose.t_ingest))
            self.rotations.append(np.array(pose.rotations, dtype=np.float64))
            self.translations.append(np.array(pose.translations, dtype=np.float64))

    def motion(self, character: Character, fallback_frame_time: float) -> Motion:
        """The recording as a motion on ``character``'s skeleton; the frame time is the
        median interval between the frames' arrivals (``fallback_frame_time`` with fewer
        than three frames).

        Raises:
            LookupError: fewer than two frames were recorded.
        """
        n = len(self.times)
        if n < 2:
            raise LookupError(f"only {n} frame(s) arrived while recording; is the performer "
                              "streaming?")
        dt = float(np.median(np.diff(self.times))) if n >= 3 else fallback_frame_time
        if not dt > 0.0:
            dt = fallback_frame_time
        return Motion(character.skeleton, np.stack(self.rotations),
                      np.stack(self.translations), dt)


@dataclass(frozen=True, slots=True, eq=False)
class LiveFit:
    """A live fit: the performer with its fitted body, the fit, and the summary line."""

    character: Character
    result: FitResult
    summary: str


def fit_recording(character: Character, motion: Motion) -> LiveFit:
    """Find the holds in a recording of ``character`` and fit its body (blocking: call it in
    a worker thread).

    Raises:
        ValueError: no detectable holds (the message says what was looked for) or an absurd
            fit (:class:`~egonorm_core.body_fit.BodyFitError`).
    """
    take = take_pose(character, motion)
    hs = HoldSettings()
    holds, _ = find_holds(character, take, hs)
    if not holds:
        raise ValueError(
            f"no detectable holds in {motion.num_frames} frames: looked for a hand still for "
            f">= {hs.min_duration:g} s (slower than {hs.speed_threshold:g} m/s relative to "
            f"the hips) within {100 * hs.near_distance * character.body.height:.0f} cm of "
            f"the body, on: {', '.join(PLACES)}")
    result = fit_body(character, take, holds)
    return LiveFit(with_body(character, result.params), result, describe(holds))
