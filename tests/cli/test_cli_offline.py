"""The offline CLI commands through ``main(argv)`` on real clips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_cli.cli import main
from egonorm_server.characters import load_character, performer_from_clip

from egonorm_core.body_fit import fit_from_motion
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.retarget import Retargeter, world_positions

DATA = Path(__file__).resolve().parents[1] / "data"
THINKER = DATA / "cmu_74_12_thinker.bvh"


@pytest.mark.parametrize("method", ["copy", "egonorm"])
def test_retarget_writes_target_skeleton_with_same_frames(tmp_path: Path, method: str,
                                                          capsys) -> None:
    out = tmp_path / "out.bvh"
    assert main(["retarget", str(THINKER), "--target", "ogre", "-o", str(out),
                 "--method", method, "-q"]) == 0
    assert "wrote" in capsys.readouterr().out
    src = read_bvh(THINKER)
    got = read_bvh(out)
    ogre = load_character("ogre")
    assert got.num_frames == src.num_frames
    assert got.frame_time_text == src.frame_time_text
    names = [n for n, e in zip(got.names, got.is_end, strict=True) if not e]
    assert names == [n for n, e in zip(ogre.skeleton.names, ogre.skeleton.is_end,
                                       strict=True) if not e]
    # the file holds exactly what the Retargeter computes (write precision aside)
    motion, _, _ = clip_to_motion(src)
    perf = performer_from_clip(src, "auto", None, name="thinker")
    # the CLI's default body: fitted from the clip's motion
    perf = fit_from_motion(perf, motion)[0]
    want = world_positions(Retargeter(perf, ogre, method).run(motion))
    back, _, _ = clip_to_motion(got, "m")
    assert np.abs(world_positions(back) - want).max() < 1e-9


def test_retarget_onto_a_bvh_target_keeps_its_units(tmp_path: Path) -> None:
    """A target given as a BVH in CMU units gives output in that file's units."""
    out = tmp_path / "out.bvh"
    target = DATA / "cmu_141_18_peekaboo.bvh"
    assert main(["retarget", str(THINKER), "--target", str(target), "-o", str(out), "-q"]) == 0
    got = read_bvh(out)
    tgt = read_bvh(target)
    assert got.names == tgt.names
    # same rest offsets as the target file, in its units (position channels only on root)
    assert np.allclose(got.offsets[1:], tgt.offsets[1:], atol=1e-9)
    assert got.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert all(not any(c.endswith("position") for c in ch) for ch in got.channels[1:])


def test_inspect_prints_map_and_units(capsys) -> None:
    assert main(["inspect", str(THINKER)]) == 0
    out = capsys.readouterr().out
    assert "frames:    303" in out
    assert "CMU ASF units" in out
    assert "leftUpperArm   LeftArm" in out
    assert "rightHand      RightHand" in out


def test_characters_lists_the_shipped_avatars(capsys) -> None:
    assert main(["characters"]) == 0
    out = capsys.readouterr().out
    for name in ("adult", "child", "giant", "longarms", "shortarms", "ogre", "slim"):
        assert f"\n{name} " in out


def test_bad_input_is_one_line_without_traceback(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.bvh"
    bad.write_text(THINKER.read_text().replace("Frame Time:", "Frame Tme:"))
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("egonorm inspect: error: bad.bvh:")
    assert "Traceback" not in err
    assert main(["retarget", str(THINKER), "--target", "nobody", "-o",
                 str(tmp_path / "x.bvh")]) == 2
    err = capsys.readouterr().err
    assert "nobody" in err and "adult" in err  # names what exists
    assert main(["retarget", str(tmp_path / "missing.bvh"), "--target", "adult", "-o",
                 str(tmp_path / "x.bvh")]) == 2
