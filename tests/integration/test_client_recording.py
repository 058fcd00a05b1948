"""``egonorm client --record`` against the real server equals offline ``egonorm retarget``.

The server (``egonorm serve``, a subprocess on 127.0.0.1, a free port) replays
``tests/data/cmu_74_12_thinker.bvh`` once, without loop, onto two avatars: ``adult`` with
``copy`` and ``ogre`` with ``egonorm``. The client records every stream while it plays. Each
recorded avatar frame must equal the same frame of ``egonorm retarget`` (the CLI, written to
BVH) and of ``Retargeter.run``, to the float32 precision of the wire.

Matching frames: a recorded frame carries its ``seq`` (``.frames.tsv``). The replay's
``seq`` counts *emitted* frames, which equals the clip's frame index only while the replay
skipped none (a late wake-up skips frames), so the frame index of each ``seq`` is read off
the performer's own recorded stream: its pose is the clip frame itself.
"""

from __future__ import annotations

import csv
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pytest
from egonorm_cli.cli import build_parser, main
from egonorm_server.characters import load_character, performer_from_clip
from process_helpers import reaped

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.fk import forward
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion

REPO = Path(__file__).resolve().parents[2]
CLIP = REPO / "tests" / "data" / "cmu_74_12_thinker.bvh"
AVATARS = (("adult_copy", "adult", "copy"), ("ogre", "ogre", "egonorm"))
START_TIMEOUT_S = 240.0   # the first start compiles the numba kernels (later: cached)


def _config(path: Path, loop: bool, rate: float) -> Path:
    lines = ['[server]', 'host = "127.0.0.1"', 'port = 0', '',
             '[[performers]]', 'name = "thinker"',
             f'source = {{ type = "replay", file = "{CLIP.as_posix()}", rate = {rate}, '
             f'loop = {str(loop).lower()} }}', '']
    for name, character, method in AVATARS:
        lines += ['[[avatars]]', f'name = "{name}"', f'character = "{character}"',
                  f'method = "{method}"', 'performer = "thinker"', '']
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _pump(stream: Iterable[str], lines: queue.Queue[str]) -> None:
    for line in stream:
        lines.put(line)


class ServerProcess:
    """``egonorm serve`` in a subprocess; ``url`` is its viewer URL once started."""

    def __init__(self, config: Path) -> None:
        self.log = config.with_suffix(".log")
        self._err = open(self.log, "w", encoding="utf-8")  # closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "egonorm_cli", "serve", "--config", str(config)],
            stdout=subprocess.PIPE, stderr=self._err, text=True, cwd=config.parent)
        lines: queue.Queue[str] = queue.Queue()
        assert self.proc.stdout is not None
        stdout = self.proc.stdout
        threading.Thread(target=_pump, args=(stdout, lines), daemon=True).start()
        deadline = time.monotonic() + START_TIMEOUT_S
        self.url = ""
        while not self.url:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                self.stop()
                pytest.fail(f"server did not start in {START_TIMEOUT_S} s:\n{self._tail()}")
            if "viewer at " in line:
                self.url = line.split("viewer at ", 1)[1].strip()
            elif self.proc.poll() is not None:
                pytest.fail(f"server exited with {self.proc.returncode}:\n{self._tail()}")

    def _tail(self) -> str:
        self._err.flush()
        return self.log.read_text(encoding="utf-8")[-3000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()


@pytest.fixture
def replay_once(tmp_path: Path) -> Iterator[ServerProcess]:
    build_parser()   # import every subcommand now: the replay starts with the server
    server = ServerProcess(_config(tmp_path / "once.toml", loop=False, rate=1.0))
    yield server
    server.stop()


@pytest.fixture(scope="module")
def looping(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    d = tmp_path_factory.mktemp("loop")
    server = ServerProcess(_config(d / "loop.toml", loop=True, rate=1.0))
    yield server
    server.stop()


def _frame_log(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8") as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


def _recorded(path: Path, unit_scale: float) -> Motion:
    return clip_to_motion(read_bvh(path), unit_scale)[0]


def test_recording_equals_offline_retarget(replay_once: ServerProcess, tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    assert main(["client", replay_once.url, "--record", str(rec), "--idle", "3",
                 "--duration", "60", "--quiet"]) == 0

    clip = read_bvh(CLIP)
    motion = clip_to_motion(clip)[0]
    performer = performer_from_clip(clip, name="thinker")
    clip_pos = forward(motion)[1]

    # seq -> clip frame index, from the performer's recorded stream
    perf_log = _frame_log(rec / "performer_thinker.frames.tsv")
    perf_pos = forward(_recorded(rec / "performer_thinker.bvh", performer.unit_scale))[1]
    index_of_seq: dict[int, int] = {}
    for row, pos in zip(perf_log, perf_pos, strict=True):
        if row["filled"] == "1":
            continue
        err = np.abs(clip_pos - pos[None]).max(axis=(1, 2))
        best = int(np.argmin(err))
        assert err[best] < 1e-4, f"performer frame seq {row['seq']} is no clip frame"
        index_of_seq[int(row["seq"])] = best
    indices = list(index_of_seq.values())
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    print(f"recorded clip frames {indices[0]}..{indices[-1]} ({len(indices)} frames)")
    assert len(indices) >= 250, f"only {len(indices)} of {motion.num_frames} frames recorded"

    for name, character, method in AVATARS:
        target = load_character(character)
        offline = tmp_path / f"offline_{name}.bvh"
        # the live server's performer has the typical body (no clip to fit it from)
        assert main(["retarget", str(CLIP), "--target", character, "--method", method,
                     "-o", str(offline), "--quiet", "--performer-body", "typical"]) == 0
        offline_motion = _recorded(offline, target.unit_scale)
        reference = Retargeter(performer, target, method).run(motion)
        got = _recorded(rec / f"{name}.bvh", target.unit_scale)
        assert got.skeleton.names == target.skeleton.names
        log = _frame_log(rec / f"{name}.frames.tsv")
        assert len(log) == got.num_frames
        rows = [(k, index_of_seq[int(r["seq"])]) for k, r in enumerate(log)
                if r["filled"] == "0" and int(r["seq"]) in index_of_seq]
        assert len(rows) >= 250
        k_rec, k_clip = (np.array(x) for x in zip(*rows, strict=True))
        got_pos = forward(got)[1][k_rec]
        for ref in (offline_motion, reference):
            err = np.abs(got_pos - forward(ref)[1][k_clip]).max()
            assert err < 2e-5, f"{name}: recorded joints off by {err * 1e3:.4f} mm"
            dots = np.abs(np.sum(got.rotations[k_rec] * ref.rotations[k_clip], axis=-1))
            assert dots.min() > 1 - 1e-6, f"{name}: rotations differ"
        assert np.allclose(got.translations[k_rec, 0], reference.translations[k_clip, 0],
                           atol=2e-6)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # as a shell's background job starts it


@pytest.mark.parametrize(("sig", "parent_ignores_sigint", "reason"), [
    (signal.SIGINT, False, "interrupted"),
    (signal.SIGINT, True, "interrupted"),
    (signal.SIGTERM, False, "terminated (SIGTERM)"),
], ids=["ctrl-c", "ctrl-c-sigint-ignored-by-parent", "sigterm"])
def test_signal_leaves_valid_files_and_a_summary(looping: ServerProcess, tmp_path: Path,
                                                 sig: int, parent_ignores_sigint: bool,
                                                 reason: str) -> None:
    rec = tmp_path / "rec"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with reaped(subprocess.Popen(
            [sys.executable, "-m", "egonorm_cli", "client", looping.url, "--record", str(rec),
             "--avatars", "ogre"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=env, preexec_fn=_ignore_sigint if parent_ignores_sigint else None)) as proc:
        log = rec / "ogre.frames.tsv"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (not log.is_file() or len(_frame_log(log)) < 100):
            time.sleep(0.2)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "wrote" in out and "ogre.bvh" in out and "stream(s)" in out   # the summary
    assert f"stopped: {reason}" in err
    assert sorted(p.name for p in rec.glob("*.bvh")) == ["ogre.bvh"]   # subscribed to one
    clip = read_bvh(rec / "ogre.bvh")
    assert clip.num_frames == len(_frame_log(log)) >= 100
    assert clip.frame_time == pytest.approx(1 / 120)


def test_frames_option_and_status(looping: ServerProcess, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["client", looping.url, "--frames", "30", "--duration", "30", "-q"]) == 0
    out = capsys.readouterr()
    assert "3 stream(s)" in out.out
    assert "30 frames received per stream" in out.err


def test_unknown_avatar_is_a_clear_error(looping: ServerProcess,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["client", looping.url, "--avatars", "nobody", "-q"]) == 2
    err = capsys.readouterr().err
    assert "nobody" in err and "adult_copy" in err and "performer:thinker" in err
