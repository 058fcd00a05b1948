"""Class 6: a recording is readable after a kill at any instant. A process records takes
as fast as it can and is killed (SIGKILL) at many seeded random instants, for the server's
recorder and for the Python client's writer; every take left behind parses. The two
states a kill can leave (a frame line beyond the count; a cut last line) are also built
exactly."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from egonorm_core.bvh import BvhWarning, parse_bvh, read_bvh

KILLS = 24

HARNESS = r"""
import os, random, signal, sys, time
from pathlib import Path
import numpy as np
from egonorm_server.characters import load_character
from egonorm_server.outputs import BvhRecorder
from egonorm_client.bvh_writer import BvhStreamWriter
from egonorm_client.messages import SkeletonInfo

kind, root, kills, seed = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
ch = load_character("child")
sk = ch.skeleton
info = SkeletonInfo(sk.names, sk.parents, sk.offsets.astype(np.float32), sk.is_end)
rng = random.Random(seed)

def kill_at(point):
    # kill this process just before (even point) or after (odd) the recorder's
    # point//2-th file system call
    import egonorm_server.outputs as out
    calls = [0]
    def wrap(fn):
        def inner(*a, **k):
            if calls[0] * 2 == point:
                os.kill(os.getpid(), signal.SIGKILL)
            r = fn(*a, **k)
            if calls[0] * 2 + 1 == point:
                os.kill(os.getpid(), signal.SIGKILL)
            calls[0] += 1
            return r
        return inner
    class Os:
        def __getattr__(self, name):
            f = getattr(os, name)
            return wrap(f) if name in ("open", "write", "pwrite", "link", "unlink",
                                       "fsync", "close") else f
    out.os = Os()

def record(folder):
    r0, t0 = ch.rest_rotations, ch.rest_translations
    i = 0
    if kind == "syscalls":
        rec = BvhRecorder("child", ch, folder / "take.bvh", 1 / 60)
        for i in range(10):
            rec.write(r0, t0)
        rec.close()
        return
    if kind == "server":
        rec = BvhRecorder("child", ch, folder / "take.bvh", 1 / 60)
        while True:
            t = t0.copy(); t[0, 0] = i * 1e-3
            rec.write(r0, t); i += 1
    w = BvhStreamWriter(folder / "take.bvh", info, scale=0.01)
    while True:
        t = t0.copy(); t[0, 0] = i * 1e-3
        if i == 50:
            t[3] += 0.01   # a joint moves off its offset: the file is re-laid out
        w.write(r0, t); i += 1
        if i % 7 == 0:
            w.flush()

for k in range(kills):
    folder = root / f"{k:03d}"
    folder.mkdir()
    pid = os.fork()
    if pid == 0:
        try:
            if kind == "syscalls":
                kill_at(k)
            record(folder)
        finally:
            os._exit(0)
    if kind != "syscalls":
        time.sleep(rng.uniform(0.0, 0.12) if k % 4 else rng.uniform(0.0, 0.003))
        os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
print("done", flush=True)
"""


def _run(tmp_path: Path, kind: str, kills: int) -> None:
    proc = subprocess.run([sys.executable, "-c", HARNESS, kind, str(tmp_path), str(kills),
                           "20261222"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", proc.stderr


def _read_all(tmp_path: Path, kills: int) -> tuple[list[int], int, int]:
    """Frames of every take left (each must parse), takes repaired, takes never created."""
    frames, repaired, missing = [], 0, 0
    for k in range(kills):
        takes = [p for p in (tmp_path / f"{k:03d}").iterdir() if not p.name.startswith(".")]
        if not takes:
            missing += 1
            continue
        assert [p.name for p in takes] == ["take.bvh"]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            clip = read_bvh(takes[0])  # never raises
        repaired += any(issubclass(w.category, BvhWarning) for w in caught)
        frames.append(clip.num_frames)
    return frames, repaired, missing


SYSCALL_POINTS = 2 * (6 + 2 * 10 + 3)  # header, 10 frames (write + pwrite), close


def test_takes_parse_after_a_kill_at_every_file_system_call(tmp_path: Path) -> None:
    """The server's recorder killed before and after each of its system calls in turn."""
    _run(tmp_path, "syscalls", SYSCALL_POINTS)
    frames, repaired, missing = _read_all(tmp_path, SYSCALL_POINTS)
    print(f"syscalls: {len(frames)} takes, {repaired} repaired, {missing} not created")
    assert repaired >= 10       # each kill between a frame line and its count update
    assert frames[-1] == 10 and sorted(frames) == frames  # later kills keep more frames
    assert missing < 8          # only kills before the take is linked into place


@pytest.mark.parametrize("kind", ["server", "client"])
def test_takes_parse_after_kills_at_random_instants(tmp_path: Path, kind: str) -> None:
    _run(tmp_path, kind, KILLS)
    frames, repaired, missing = _read_all(tmp_path, KILLS)
    print(f"{kind}: {len(frames)} takes, frames {min(frames)}..{max(frames)}, "
          f"{repaired} repaired, {missing} killed before creation")
    assert frames  # every take left parsed (how many exist depends on the machine's speed)


def _take(n: int) -> str:
    head = ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
            "}\nMOTION\nFrames: %d\nFrame Time: 0.01\n")
    return head % n + "".join(f"{i}.5 {i}.25 -{i}.125\n" for i in range(4))


def test_a_line_beyond_the_count_is_a_frame_with_a_warning() -> None:
    with pytest.warns(BvhWarning, match="1 complete frame line"):
        clip = parse_bvh(_take(3))
    assert clip.num_frames == 4 and clip.values[3, 2] == -3.125
    with pytest.warns(BvhWarning, match="4 complete frame line"):
        assert parse_bvh(_take(0)).num_frames == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parse_bvh(_take(4)).num_frames == 4


def test_a_line_cut_at_every_byte_beyond_the_count_is_dropped() -> None:
    text = _take(3)
    last = text.rindex("\n", 0, len(text) - 1) + 1
    for cut in range(last + 1, len(text)):
        piece = text[:cut]
        with pytest.warns(BvhWarning, match="has no newline and was dropped"):
            clip = parse_bvh(piece)
        assert clip.num_frames == 3, repr(piece[last:])
    # with its newline the line is a frame; a bad line with a newline is an error
    with pytest.warns(BvhWarning, match="1 complete frame line"):
        assert parse_bvh(text).num_frames == 4
    from egonorm_core.bvh import BvhError
    with pytest.raises(BvhError, match="more frame lines than 'Frames: 3'"):
        parse_bvh(text[:last] + "3.5 3.2\n")


def test_within_the_count_a_cut_file_is_still_an_error() -> None:
    from egonorm_core.bvh import BvhError

    text = _take(4)
    with pytest.raises(BvhError, match="after 3 of 4 frames"):
        parse_bvh(text[:text.rindex("3.5")])
    with pytest.raises(BvhError, match="expected 3 values on motion line, got 2"):
        parse_bvh(text[:text.rindex(" -3.125")])


def test_the_recorder_never_leaves_a_headerless_take(tmp_path: Path) -> None:
    """The take appears with its header (linked into place); no temporary file remains."""
    from egonorm_server.characters import load_character
    from egonorm_server.outputs import BvhRecorder

    ch = load_character("child")
    seen = []
    real_link = os.link

    def spy(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        seen.append(Path(src).read_bytes())
        real_link(src, dst)

    import egonorm_server.outputs as outputs
    orig = outputs.os.link
    outputs.os.link = spy  # type: ignore[assignment]
    try:
        (tmp_path / "take.bvh").write_text("someone else's")
        rec = BvhRecorder("child", ch, tmp_path / "take.bvh", 1 / 60)
    finally:
        outputs.os.link = orig  # type: ignore[assignment]
    rec.write(ch.rest_rotations, ch.rest_translations)
    rec.close()
    assert rec.path.name == "take-1.bvh" and (tmp_path / "take.bvh").read_text() == \
        "someone else's"
    assert len(seen) == 1 and parse_bvh(seen[0].decode()).num_frames == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take-1.bvh", "take.bvh"]
    assert read_bvh(rec.path).num_frames == 1
    assert np.isfinite(read_bvh(rec.path).values).all()
