"""Frames in, poses out: per-performer latest-frame slots and the retargeting step.

Rules of this module:

- Each performer has one :class:`LatestSlot`. A newer frame replaces an unread one (the old
  one is counted as dropped, reason ``superseded``); a frame whose sequence number is not
  newer than the last accepted one is dropped (``old_seq``), except that sequence number 0,
  a jump back by more than :data:`SEQ_RESET_GAP`, or a source that was stale is taken as
  the sender restarting.
- One task per performer takes the latest frame and retargets it onto every avatar bound to
  that performer, then hands each :class:`StreamPose` (the performer's own pose first, as
  stream ``performer:<name>``) to the sinks (broadcast hub, outputs), on the event loop.
- Where the step runs is decided with numbers (this machine: 2 cores, numba 0.68, demo clip
  onto child/ogre/longarms, frames fed at 120 Hz; median / p99 from frame to the last
  avatar's pose, and the loop's wake-up lag p99, inline / thread):

  - 3 x ``copy`` (3.4 us/step): inline 195 / 330 us, thread 347 / 3900 us; loop lag
    180 / 114 us;
  - 3 x ``egonorm`` (~200 us/step): inline 420-600 / 620-980 us, thread 620-1015 us /
    1.5-4.8 ms; loop lag 410-570 / ~100 us;
  - 2 performers x 3 ``egonorm``: inline 630-670 / 940-2800 us, thread 1060-1100 us /
    8.6-45 ms; loop lag 670-900 / 150 us.

  A ``run_in_executor`` round trip alone costs ~70 us (p99 ~140 us), and the kernels are
  ``nogil`` but the Python glue between them is not: the worker waits for the GIL while the
  loop runs Python (up to the 5 ms switch interval), which is the thread's latency tail.
  So the step runs inline on the loop: lower latency, median and tail, for every workload
  measured, at the price of the loop being busy ~0.5 ms per frame (7 % at 120 Hz). A
  performer whose measured step cost exceeds :data:`THREAD_THRESHOLD_S` (a quarter of a
  120 Hz frame) would starve the loop's I/O, so with ``retarget_place = "auto"`` it gets a
  worker thread instead (chosen per performer at warm-up); ``"loop"``/``"thread"`` force
  it. ``/healthz`` reports the choice and the measured cost.
- Recalibration swaps the performer's character and retargeters between two frames (the
  swap is installed by the performer task itself, so it is never concurrent with a step).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egonorm_core.character import Character
from egonorm_core.fk import fk_into
from egonorm_core.retarget import Retargeter

from .config import PERFORMER_PREFIX
from .frames import Frame
from .metrics import Metrics
from .tasks import cancel_and_wait

log = logging.getLogger("egonorm.pipeline")

_F32_MAX = float(np.finfo(np.float32).max)
#: A sequence number this far behind the last accepted one means the sender restarted.
SEQ_RESET_GAP = 1000
#: Steps costing more than this per frame (all avatars of a performer) go to a thread [s]:
#: a quarter of the 8.3 ms budget of a 120 Hz frame.
THREAD_THRESHOLD_S = 2e-3

Clock = Callable[[], float]
Sink = Callable[["StreamPose"], None]


@dataclass(frozen=True, slots=True, eq=False)
class StreamPose:
    """One published pose of an avatar or of a performer (owned copies, float64).

    Attributes:
        stream: avatar name, or ``performer:<name>`` for the performer's own pose.
        seq: the performer frame's sequence number.
        t_capture: capture time, sender clock [s] (None when the wire format has none).
        t_ingest: receive time, server monotonic clock [s].
        t_retarget: when the retargeted pose was ready, server monotonic clock [s].
        rotations: (J, 4) local quaternions (w, x, y, z).
        translations: (J, 3) local translations [m] (root: world position).
        world_rotations: (J, 4); world_positions: (J, 3) [m].
    """

    stream: str
    seq: int
    t_capture: float | None
    t_ingest: float
    t_retarget: float
    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    world_rotations: NDArray[np.float64]
    world_positions: NDArray[np.float64]


def pose_is_finite(pose: StreamPose) -> bool:
    """Whether every number of the pose is finite as the float32 clients receive (NaN
    fails the comparison)."""
    return all(-_F32_MAX < float(a.min(initial=0.0)) and float(a.max(initial=0.0)) < _F32_MAX
               for a in (pose.rotations, pose.translations, pose.world_rotations,
                         pose.world_positions))


def poses_are_finite(poses: Sequence[StreamPose]) -> bool:
    """Whether every pose is :func:`pose_is_finite`, checked at once: one concatenation and
    two reductions for the whole frame instead of eight numpy calls per pose."""
    flat = np.concatenate([a for p in poses for a in (p.rotations, p.translations,
                                                      p.world_rotations, p.world_positions)],
                          axis=None) if poses else np.zeros(0)
    return not flat.size or bool(-_F32_MAX < float(flat.min()) and float(flat.max()) < _F32_MAX)


def performer_stream(name: str) -> str:
    """The stream name of a performer's own pose."""
    return PERFORMER_PREFIX + name


class LatestSlot:
    """The latest unread frame of one performer (see the module rules).

    Args:
        stale_after_s: a gap this long since the last accepted frame accepts any sequence
            number (the sender restarted) [s].
        reset_gap: see :data:`SEQ_RESET_GAP`.
    """

    def __init__(self, stale_after_s: float = 1.0, reset_gap: int = SEQ_RESET_GAP) -> None:
        self.stale_after_s = stale_after_s
        self.reset_gap = reset_gap
        self._frame: Frame | None = None
        self._seq = 0
        self._offered_at = 0.0
        self._last_seq: int | None = None
        self._last_accept = -np.inf
        self._event: asyncio.Event | None = None

    @property
    def last_seq(self) -> int | None:
        """Sequence number of the last accepted frame."""
        return self._last_seq

    def offer(self, frame: Frame, seq: int, now: float) -> str | None:
        """Offer a frame with sequence number ``seq`` at time ``now`` [s].

        Returns:
            None when accepted into an empty slot, ``"superseded"`` when accepted and an
            unread frame was dropped, ``"old_seq"`` when this frame was dropped.
        """
        last = self._last_seq
        if last is not None and seq <= last:
            restart = (seq == 0 or last - seq > self.reset_gap
                       or now - self._last_accept > self.stale_after_s)
            if not restart:
                return "old_seq"
        replaced = self._frame is not None
        self._frame, self._seq, self._offered_at = frame, seq, now
        self._last_seq, self._last_accept = seq, now
        if self._event is not None:
            self._event.set()
        return "superseded" if replaced else None

    def take_nowait(self) -> tuple[Frame, int, float] | None:
        """The unread frame, its sequence number and when it was offered [s], or None;
        empties the slot."""
        f = self._frame
        if f is None:
            return None
        self._frame = None
        return f, self._seq, self._offered_at

    async def take(self) -> tuple[Frame, int, float]:
        """Wait for a frame (see :meth:`take_nowait`)."""
        if self._event is None:
            self._event = asyncio.Event()
        while True:
            got = self.take_nowait()
            if got is not None:
                return got
            self._event.clear()
            await self._event.wait()


def measure_step_cost(retargeter: Retargeter, repeats: int = 30) -> float:
    """Median wall time of one ``step`` on the calibration pose [s] (after warm-up)."""
    r = np.ascontiguousarray(retargeter.source.rest_rotations, dtype=np.float64)
    t = np.ascontiguousarray(retargeter.source.rest_translations, dtype=np.float64)
    retargeter.step(r, t)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        retargeter.step(r, t)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class PerformerRuntime:
    """A performer's character, slot, retargeters and where its step runs.

    Args:
        name: performer name.
        character: the performer's character (its rest pose is the calibration pose).
        retargeters: (avatar name, retargeter) pairs, source ``character``.
        clock: server monotonic clock [s].
        stale_after_s: see :class:`LatestSlot`.
    """

    def __init__(self, name: str, character: Character,
                 retargeters: Sequence[tuple[str, Retargeter]], clock: Clock,
                 stale_after_s: float = 1.0) -> None:
        self.name = name
        self.stream = performer_stream(name)
        self.clock = clock
        self.slot = LatestSlot(stale_after_s)
        self.last_frame: Frame | None = None
        self.last_seq = -1
        self.place = "loop"
        self.step_cost_s = 0.0
        self._next_seq = 0
        self._executor: ThreadPoolExecutor | None = None
        self._pending: tuple[Character, list[tuple[str, Retargeter]]] | None = None
        self._install(character, list(retargeters))

    def _install(self, character: Character, retargeters: list[tuple[str, Retargeter]]) -> None:
        self.character = character
        self.retargeters = retargeters
        n = character.skeleton.num_joints
        self._G = np.zeros((n, 4))
        self._P = np.zeros((n, 3))

    def replace(self, character: Character, retargeters: Sequence[tuple[str, Retargeter]]
                ) -> None:
        """Use a new character and retargeters from the next frame on (warm them up first)."""
        self._pending = (character, list(retargeters))

    def warmup(self, place: str = "auto") -> None:
        """Compile/load every kernel, measure the step cost and choose loop or thread."""
        for _, rt in self.retargeters:
            rt.warmup()
        self.step_cost_s = sum(measure_step_cost(rt) for _, rt in self.retargeters)
        if place == "auto":
            place = "thread" if self.step_cost_s > THREAD_THRESHOLD_S else "loop"
        self.place = place
        if place == "thread" and self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix=f"retarget-{self.name}")
        log.info("performer %s: %d avatar(s), step %.1f us per frame -> %s", self.name,
                 len(self.retargeters), self.step_cost_s * 1e6, place)

    def assign_seq(self, frame: Frame) -> int:
        """The frame's sequence number, or the next local one when it has none."""
        if frame.seq is not None:
            self._next_seq = frame.seq + 1
            return frame.seq
        seq = self._next_seq
        self._next_seq += 1
        return seq

    def process(self, frame: Frame, seq: int) -> list[StreamPose]:
        """Retarget one frame onto every avatar (pure computation; thread-safe w.r.t. the
        loop because only this performer's task calls it). The performer's pose comes first.

        Raises:
            ValueError: the frame's arrays do not match the performer skeleton.
        """
        n = self.character.skeleton.num_joints
        r = np.ascontiguousarray(frame.rotations, dtype=np.float64)
        t = np.ascontiguousarray(frame.translations, dtype=np.float64)
        if r.shape != (n, 4) or t.shape != (n, 3):
            raise ValueError(f"frame has shapes {r.shape} {t.shape}, performer {self.name!r} "
                             f"has {n} joints")
        poses = []
        for avatar, rt in self.retargeters:
            p = rt.step(r, t)
            poses.append(StreamPose(avatar, seq, frame.capture_time, frame.ingest_time,
                                    self.clock(), p.rotations.copy(), p.translations.copy(),
                                    p.world_rotations.copy(), p.world_positions.copy()))
        if self.retargeters:
            G, P = self.retargeters[0][1].source_world
        else:
            fk_into(self.character.skeleton.parents, r, t, self._G, self._P)
            G, P = self._G, self._P
        poses.insert(0, StreamPose(self.stream, seq, frame.capture_time, frame.ingest_time,
                                   self.clock(), r.copy(), t.copy(), G.copy(), P.copy()))
        return poses

    async def step(self, frame: Frame, seq: int) -> list[StreamPose]:
        """:meth:`process` inline or in the worker thread, per :attr:`place`."""
        if self._pending is not None:
            self._install(*self._pending)
            self._pending = None
        if self._executor is not None and self.place == "thread":
            loop = asyncio.get_running_loop()
            return await loop.run_in_executor(self._executor, self.process, frame, seq)
        return self.process(frame, seq)

    def close(self) -> None:
        """Stop the worker thread (if any)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None


class Pipeline:
    """Routes frames from the sources to the performers' slots and poses to the sinks.

    Args:
        performers: the runtimes by performer name.
        metrics: where counts and stage latencies go.
        clock: server monotonic clock [s] (the ingest adapters' clock).
        sinks: called on the loop with every :class:`StreamPose`.
    """

    def __init__(self, performers: Sequence[PerformerRuntime], metrics: Metrics,
                 clock: Clock = time.monotonic, sinks: Sequence[Sink] = ()) -> None:
        self.performers = {p.name: p for p in performers}
        self.metrics = metrics
        self.clock = clock
        self.sinks: list[Sink] = list(sinks)
        #: called after all poses of a frame went to the sinks (the hub writes bundles)
        self.frame_done: list[Callable[[], None]] = []
        self.last_frame_time: dict[str, float] = {}
        self._tasks: list[asyncio.Task[None]] = []

    def warmup(self, place: str = "auto") -> None:
        """Warm up every performer's retargeters (see :meth:`PerformerRuntime.warmup`)."""
        for p in self.performers.values():
            p.warmup(place)

    def on_frame(self, performer: str, frame: Frame) -> None:
        """Called by a source (on the loop) with every decoded frame of ``performer``."""
        rt = self.performers.get(performer)
        m = self.metrics
        if rt is None:
            m.frames_dropped.inc("unknown_performer")
            return
        now = self.clock()
        if frame.ingest_time:
            m.stage.observe(max(0.0, now - frame.ingest_time), "decode")
        seq = rt.assign_seq(frame)
        verdict = rt.slot.offer(frame, seq, now)
        if verdict == "old_seq":
            m.frames_dropped.inc("old_seq")
            return
        if verdict == "superseded":
            m.frames_dropped.inc("superseded")
        m.frames_in.inc(performer)
        self.last_frame_time[performer] = now

    def frame_handler(self, performer: str) -> Callable[[Frame], None]:
        """``on_frame`` bound to one performer (what a source adapter calls)."""
        return lambda frame: self.on_frame(performer, frame)

    async def _run_performer(self, rt: PerformerRuntime) -> None:
        m = self.metrics
        while True:
            frame, seq, offered = await rt.slot.take()
            t0 = self.clock()
            m.stage.observe(max(0.0, t0 - offered), "queue")
            try:
                poses = await rt.step(frame, seq)
            except ValueError as e:
                m.frames_dropped.inc("bad_frame")
                log.warning("performer %s: %s", rt.name, e)
                continue
            m.stage.observe(self.clock() - t0, "retarget")
            if not poses_are_finite(poses):  # never a NaN/inf to a client or output
                m.frames_dropped.inc("nonfinite_pose")
                continue
            rt.last_frame, rt.last_seq = frame, seq
            for pose in poses:
                m.frames_out.inc(pose.stream)
                for sink in self.sinks:
                    try:
                        sink(pose)
                    except Exception:  # a broken output must not stop the performer
                        log.exception("sink failed for %s", pose.stream)
            for done in self.frame_done:
                try:
                    done()
                except Exception:
                    log.exception("frame-done hook failed")

    def start(self) -> None:
        """Start one task per performer (on the running loop)."""
        for rt in self.performers.values():
            self._tasks.append(asyncio.create_task(self._run_performer(rt),
                                                   name=f"performer-{rt.name}"))

    async def stop(self) -> None:
        """Cancel the performer tasks and stop their worker threads."""
        await cancel_and_wait(self._tasks)
        self._tasks.clear()
        for rt in self.performers.values():
            rt.close()
