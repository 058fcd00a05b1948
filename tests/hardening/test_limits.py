"""Class 1: every count read from input is checked against a limit before anything of its
size is allocated or parsed (BVH ``Frames:``, joints, depth, channels; native skeleton
declarations and frame arrays); beyond a limit the CLI exits 2 with one line and the
server counts a decode error."""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path

import msgpack
import numpy as np
import pytest
from egonorm_cli.cli import main
from egonorm_server.ingest.native import DECLARE_LIMITS, NativeDecoder, encode_skeleton

from egonorm_core.bvh import DEFAULT_LIMITS, BvhError, BvhLimits, parse_bvh, read_bvh

HEAD = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS %d%s\n}\nMOTION\n"
ROT = " Xrotation Yrotation Zrotation"


def zero_channels(frames: str) -> str:
    """The issue's example: no channels at all and a huge ``Frames:`` (157 bytes)."""
    return HEAD % (0, "") + f"Frames: {frames}\nFrame Time: 0.01\n"


def chain(depth: int) -> str:
    """Joints nested ``depth`` deep (the root is depth 1), one frame."""
    s = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS" + " 3" + ROT]
    for i in range(depth - 1):
        s += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
    s += ["}"] * depth + ["MOTION", "Frames: 1", "Frame Time: 0.1", "0 0 0"]
    return "\n".join(s) + "\n"


def wide(joints: int) -> str:
    """A root with ``joints - 1`` children, no channels, no frames."""
    s = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS 0"]
    for i in range(joints - 1):
        s += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 0", "}"]
    s += ["}", "MOTION", "Frames: 0", "Frame Time: 0.1"]
    return "\n".join(s) + "\n"


HOSTILE = [
    ("frames-zero-channels", zero_channels("999999999999"), "the limit max_frames"),
    ("frames-5000-digits", zero_channels("9" * 5000), "the limit max_frames"),
    ("frames-times-channels", HEAD % (6, ROT + ROT.replace("rotation", "position"))
     + "Frames: 9000000\nFrame Time: 0.01\n", "the limit max_values"),
    ("frames-declared-absent", HEAD % (3, ROT) + "Frames: 6000000\nFrame Time: 0.01\n0 0 0\n",
     "after 1 of 6000000 frames"),
    ("channels-count-huge", HEAD % (10**30, ""), "CHANNELS count of 0..6"),
    ("channels-count-7", HEAD % (7, ROT * 3), "CHANNELS count of 0..6"),
    ("deep", chain(DEFAULT_LIMITS.max_depth + 1), "the limit max_depth"),
    ("deep-20000", chain(20000), "the limit max_depth"),
    ("joints", wide(DEFAULT_LIMITS.max_joints + 1), "the limit max_joints"),
]


@pytest.mark.parametrize(("text", "expected"), [pytest.param(t, e, id=i) for i, t, e in HOSTILE])
def test_declared_sizes_are_refused_before_allocating(text: str, expected: str) -> None:
    tracemalloc.start()
    try:
        with pytest.raises(BvhError) as info:
            parse_bvh(text, source="x.bvh")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert expected in str(info.value)
    assert str(info.value).startswith("x.bvh:")
    # the text itself is the largest thing held: nothing of the declared size was built
    assert peak < 40 * len(text) + 2**20, peak


def test_limits_are_exact_boundaries_and_configurable() -> None:
    assert parse_bvh(chain(DEFAULT_LIMITS.max_depth)).num_joints == DEFAULT_LIMITS.max_depth
    assert parse_bvh(wide(DEFAULT_LIMITS.max_joints)).num_joints == DEFAULT_LIMITS.max_joints
    small = BvhLimits(max_joints=3, max_depth=2, max_frames=2, max_values=6)
    with pytest.raises(BvhError, match="max_depth"):
        parse_bvh(chain(3), limits=small)
    with pytest.raises(BvhError, match="max_joints"):
        parse_bvh(wide(4), limits=small)
    two = HEAD % (3, ROT) + "Frames: 2\nFrame Time: 0.01\n0 0 0\n1 1 1\n"
    assert parse_bvh(two, limits=small).num_frames == 2
    with pytest.raises(BvhError, match="max_frames"):
        parse_bvh(two, limits=dataclasses.replace(small, max_frames=1))
    with pytest.raises(BvhError, match="max_values"):
        parse_bvh(two, limits=dataclasses.replace(small, max_values=5))
    bigger = dataclasses.replace(DEFAULT_LIMITS, max_frames=10**12, max_values=10**13)
    assert parse_bvh(zero_channels("999999999999"), limits=bigger).num_frames == 999999999999
    with pytest.raises(ValueError, match="max_depth"):
        BvhLimits(max_depth=0)


def test_rows_parse_into_the_same_values_as_a_reference(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    vals = rng.normal(0, 50, (40, 6))
    text = (HEAD % (6, " Xposition Yposition Zposition" + ROT)
            + f"Frames: {len(vals)}\nFrame Time: 0.01\n"
            + "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in vals))
    clip = parse_bvh(text)
    assert np.array_equal(clip.values, vals)  # repr round-trips float64 exactly


@pytest.mark.parametrize("command", ["inspect", "retarget"])
def test_cli_exits_2_with_one_line(tmp_path: Path, command: str,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "huge.bvh"
    f.write_text(zero_channels("999999999999"), encoding="utf-8")
    argv = [command, str(f)] + (["-t", "child", "-o", str(tmp_path / "o.bvh")]
                                if command == "retarget" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "huge.bvh:8: 'Frames: 999999999999' is more than" in err
    assert "Traceback" not in err
    # the limits are options: a file within them is read, the same file beyond them is not
    small = tmp_path / "small.bvh"
    small.write_text(zero_channels("50"), encoding="utf-8")
    assert main(["inspect", str(small), "--max-frames", "50"]) == 0
    assert "frames:    50 at" in capsys.readouterr().out
    assert main(["inspect", str(small), "--max-frames", "49"]) == 2
    assert "more than 49 frames" in capsys.readouterr().err
    assert main(["inspect", str(f), "--max-frames", "0"]) == 2
    assert "--max-frames / --max-values" in capsys.readouterr().err


def test_server_counts_an_oversized_declaration_as_a_decode_error() -> None:
    dec = NativeDecoder(allow_declare=True)
    tracemalloc.start()
    try:
        for text in (zero_channels("999999999999"), chain(DECLARE_LIMITS.max_depth + 1),
                     wide(DECLARE_LIMITS.max_joints + 1)):
            assert dec.feed(encode_skeleton("x", text, "m")) == []
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert dec.stats.decode_errors["bad_skeleton"] == 3
    assert "x" not in dec.skeletons
    assert peak < 16 * 2**20, peak
    assert len(encode_skeleton("x", zero_channels("999999999999"), "m")) < 200


def test_native_frame_arrays_must_have_the_declared_length() -> None:
    dec = NativeDecoder(allow_declare=True)
    dec.feed(encode_skeleton("x", chain(3), "m"))
    assert "x" in dec.skeletons
    for rot in (b"", b"\0" * 4, b"\0" * (4 * 4 * 3 + 4), b"\0" * 60000):
        msg = {"v": 1, "type": "frame", "performer": "x", "rot": rot,
               "pos": np.zeros(3, "<f4").tobytes()}
        assert dec.feed(msgpack.packb(msg)) == []
    assert dec.stats.decode_errors["wrong_count"] == 4


def test_a_line_longer_than_the_limit_is_refused_before_it_is_read(tmp_path: Path) -> None:
    f = tmp_path / "long.bvh"
    with open(f, "w", encoding="utf-8") as fh:
        fh.write(HEAD % (3, ROT) + "Frames: 1\nFrame Time: 0.01\n")
        fh.write("0 " * (10 * 2**20) + "\n")  # a 20 MB motion line
    tracemalloc.start()
    try:
        with pytest.raises(BvhError, match="line longer than 1048576 characters"):
            read_bvh(f)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20, peak  # neither the line nor its 10 M tokens were built
    text = f.read_text(encoding="utf-8")
    with pytest.raises(BvhError, match=r"x.bvh:10: line longer"):
        parse_bvh(text, source="x.bvh")
    roomy = dataclasses.replace(DEFAULT_LIMITS, max_line_chars=2 * len(text))
    with pytest.raises(BvhError, match="expected 3 values on motion line"):
        parse_bvh(text, limits=roomy)
