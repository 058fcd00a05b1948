"""Latest-frame slots, drop counting, where the step runs, and equality with offline
retargeting (the pipeline adds no arithmetic of its own)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from egonorm_server import pipeline as pl
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.frames import Frame
from egonorm_server.metrics import Metrics
from egonorm_server.pipeline import LatestSlot, PerformerRuntime, Pipeline, StreamPose
from live_helpers import DEMO_BVH, FakeClock, demo_motion

from egonorm_core.bvh import read_bvh
from egonorm_core.character import Character
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion


@pytest.fixture(scope="module")
def motion() -> Motion:
    return demo_motion(80)


@pytest.fixture(scope="module")
def performer() -> Character:
    return performer_from_clip(read_bvh(DEMO_BVH), "auto", 0, name="p")


@pytest.fixture(scope="module")
def avatars() -> dict[str, Character]:
    return {n: load_character(n) for n in ("child", "ogre")}


def frame(motion: Motion, f: int, seq: int | None = None, t: float = 0.0) -> Frame:
    return Frame("p", f if seq is None else seq, None, motion.rotations[f].copy(),
                 motion.translations[f].copy(), ingest_time=t)


# ----------------------------------------------------------------------------- slot

def test_slot_newer_replaces_unread_and_old_is_dropped(motion: Motion) -> None:
    s = LatestSlot(stale_after_s=1.0)
    a, b, c = frame(motion, 0), frame(motion, 1), frame(motion, 2)
    assert s.offer(a, 5, now=0.0) is None
    assert s.offer(b, 6, now=0.01) == "superseded"         # a was unread: dropped
    assert s.offer(c, 6, now=0.02) == "old_seq"            # duplicate
    assert s.offer(c, 4, now=0.03) == "old_seq"            # older
    got = s.take_nowait()
    assert got is not None and got[0] is b and got[1] == 6
    assert s.take_nowait() is None
    assert s.offer(c, 7, now=0.04) is None                 # slot was read: nothing dropped


def test_slot_accepts_a_sender_restart(motion: Motion) -> None:
    s = LatestSlot(stale_after_s=1.0, reset_gap=100)
    f = frame(motion, 0)
    assert s.offer(f, 500, now=0.0) is None
    s.take_nowait()
    assert s.offer(f, 0, now=0.01) is None                 # seq 0: a restart
    s.take_nowait()
    assert s.offer(f, 1000, now=0.02) is None
    s.take_nowait()
    assert s.offer(f, 850, now=0.03) is None               # > reset_gap back
    s.take_nowait()
    assert s.offer(f, 800, now=0.04) == "old_seq"          # within the gap
    assert s.offer(f, 800, now=2.0) is None                # but the source was stale


def test_slot_take_waits_for_a_frame(motion: Motion) -> None:
    async def main() -> tuple[Frame, int, float]:
        s = LatestSlot()
        task = asyncio.create_task(s.take())
        await asyncio.sleep(0)
        assert not task.done()
        s.offer(frame(motion, 3), 3, now=1.5)
        return await asyncio.wait_for(task, 5)

    f, seq, t = asyncio.run(main())
    assert seq == 3 and t == 1.5


# ----------------------------------------------------------------------------- pipeline

def run_pipeline(performer: Character, avatars: dict[str, Character], methods: dict[str, str],
                 frames: list[Frame], place: str) -> tuple[list[StreamPose], Metrics,
                                                         PerformerRuntime]:
    """Feed frames one at a time (each processed before the next) and collect the poses."""
    clock = FakeClock()

    async def main() -> tuple[list[StreamPose], Metrics, PerformerRuntime]:
        rts = [(n, Retargeter(performer, avatars[n], methods[n])) for n in methods]
        rt = PerformerRuntime("p", performer, rts, clock)
        rt.warmup(place)
        metrics = Metrics()
        out: list[StreamPose] = []
        p = Pipeline([rt], metrics, clock, [out.append])
        p.start()
        per_frame = 1 + len(methods)
        for i, f in enumerate(frames):
            p.on_frame("p", f)
            deadline = asyncio.get_running_loop().time() + 10
            while len(out) < per_frame * (i + 1):
                assert asyncio.get_running_loop().time() < deadline
                await asyncio.sleep(0.001)
        await p.stop()
        return out, metrics, rt

    return asyncio.run(main())


@pytest.mark.parametrize("place", ["loop", "thread"])
def test_poses_equal_offline_retargeting(performer: Character, avatars: dict[str, Character],
                                         motion: Motion, place: str) -> None:
    methods = {"child": "copy", "ogre": "egonorm"}
    frames = [frame(motion, f) for f in range(0, 40)]
    out, metrics, rt = run_pipeline(performer, avatars, methods, frames, place)
    assert rt.place == place
    offline = {n: Retargeter(performer, avatars[n], m) for n, m in methods.items()}
    by_stream: dict[str, list[StreamPose]] = {}
    for pose in out:
        by_stream.setdefault(pose.stream, []).append(pose)
    assert set(by_stream) == {"performer:p", "child", "ogre"}
    for name, r in offline.items():
        poses = by_stream[name]
        assert [p.seq for p in poses] == list(range(40))
        for f, pose in zip(frames, poses, strict=True):
            ref = r.step(f.rotations, f.translations)
            np.testing.assert_array_equal(pose.rotations, ref.rotations)
            np.testing.assert_array_equal(pose.translations, ref.translations)
            np.testing.assert_array_equal(pose.world_positions, ref.world_positions)
    perf = by_stream["performer:p"]
    np.testing.assert_array_equal(perf[5].rotations, frames[5].rotations)
    assert metrics.frames_in.get("p") == 40
    assert metrics.frames_out.get("ogre") == 40
    assert metrics.stage.count("retarget") == 40


def test_drops_are_counted(performer: Character, motion: Motion) -> None:
    clock = FakeClock()

    async def main() -> Metrics:
        rt = PerformerRuntime("p", performer, [], clock)
        m = Metrics()
        p = Pipeline([rt], m, clock, [])
        p.on_frame("p", frame(motion, 0, seq=10))
        p.on_frame("p", frame(motion, 1, seq=11))  # replaces 10 unread
        p.on_frame("p", frame(motion, 2, seq=11))  # duplicate
        p.on_frame("p", frame(motion, 2, seq=9))   # older
        p.on_frame("nobody", frame(motion, 0))
        return m

    m = asyncio.run(main())
    assert m.frames_in.get("p") == 2
    assert m.frames_dropped.get("superseded") == 1
    assert m.frames_dropped.get("old_seq") == 2
    assert m.frames_dropped.get("unknown_performer") == 1


def test_bad_frame_is_dropped_and_the_performer_goes_on(performer: Character,
                                                        motion: Motion) -> None:
    clock = FakeClock()

    async def main() -> tuple[Metrics, list[StreamPose]]:
        rt = PerformerRuntime("p", performer, [], clock)
        m = Metrics()
        out: list[StreamPose] = []
        p = Pipeline([rt], m, clock, [out.append])
        p.start()
        p.on_frame("p", Frame("p", 1, None, np.zeros((3, 4)), np.zeros((3, 3))))
        await asyncio.sleep(0.01)
        p.on_frame("p", frame(motion, 2, seq=2))
        while not out:
            await asyncio.sleep(0.001)
        await p.stop()
        return m, out

    m, out = asyncio.run(main())
    assert m.frames_dropped.get("bad_frame") == 1
    assert out[0].seq == 2 and out[0].stream == "performer:p"


def test_frames_without_seq_are_numbered(performer: Character, motion: Motion) -> None:
    rt = PerformerRuntime("p", performer, [], FakeClock())
    f = Frame("p", None, None, motion.rotations[0], motion.translations[0])
    assert [rt.assign_seq(f) for _ in range(3)] == [0, 1, 2]


def test_place_follows_the_measured_cost(performer: Character, avatars: dict[str, Character],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    rts = [("child", Retargeter(performer, avatars["child"], "copy"))]
    for cost, place in ((5e-6, "loop"), (pl.THREAD_THRESHOLD_S * 2, "thread")):
        monkeypatch.setattr(pl, "measure_step_cost", lambda rt, c=cost: c)
        rt = PerformerRuntime("p", performer, rts, FakeClock())
        rt.warmup("auto")
        assert rt.place == place
        rt.close()
    rt = PerformerRuntime("p", performer, rts, FakeClock())
    rt.warmup("thread")  # forced, whatever the cost
    assert rt.place == "thread"
    rt.close()


def test_replace_takes_effect_on_the_next_frame(performer: Character,
                                                avatars: dict[str, Character],
                                                motion: Motion) -> None:
    other = performer_from_clip(read_bvh(DEMO_BVH), "auto", 30, name="p")
    old = Retargeter(performer, avatars["child"], "copy")
    new = Retargeter(other, avatars["child"], "copy")

    async def main() -> list[StreamPose]:
        rt = PerformerRuntime("p", performer, [("child", old)], FakeClock())
        a = await rt.step(frame(motion, 50), 0)
        rt.replace(other, [("child", new)])
        b = await rt.step(frame(motion, 50), 1)
        return [a[1], b[1]]

    a, b = asyncio.run(main())
    ref_old = Retargeter(performer, avatars["child"], "copy").step(
        motion.rotations[50], motion.translations[50])
    np.testing.assert_array_equal(a.rotations, ref_old.rotations)
    ref_new = Retargeter(other, avatars["child"], "copy").step(
        motion.rotations[50], motion.translations[50])
    np.testing.assert_array_equal(b.rotations, ref_new.rotations)
    assert not np.allclose(a.rotations, b.rotations)


def test_poses_are_finite_agrees_with_the_per_pose_check() -> None:
    rng = np.random.default_rng(7)
    f32max = float(np.finfo(np.float32).max)

    def pose(j: int) -> StreamPose:
        return StreamPose("s", 0, None, 0.0, 0.0, rng.normal(size=(j, 4)),
                          rng.normal(size=(j, 3)), rng.normal(size=(j, 4)),
                          rng.normal(size=(j, 3)) * 100)

    assert pl.poses_are_finite([])
    assert pl.poses_are_finite([pose(0)])
    for bad in (np.nan, np.inf, -np.inf, 4e38, -4e38, f32max, 3.0e38, -1.0):
        for trial in range(12):
            poses = [pose(int(rng.integers(1, 40))) for _ in range(int(rng.integers(1, 6)))]
            if trial % 2:
                k = int(rng.integers(len(poses)))
                arr = (poses[k].rotations, poses[k].translations, poses[k].world_rotations,
                       poses[k].world_positions)[int(rng.integers(4))]
                arr.flat[int(rng.integers(arr.size))] = bad
            assert pl.poses_are_finite(poses) == all(map(pl.pose_is_finite, poses))
