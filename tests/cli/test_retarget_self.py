"""``egonorm retarget X.bvh --target X.bvh`` gives back X (the performer's body fitted from
its motion by default, the BVH target's from its own: the same body), for each
``--performer-body`` choice; the written file's joints are X's within 1 mm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from egonorm_cli.cli import main

from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.fk import forward

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "mocap"
CLIPS = [REPO / "tests" / "data" / "cmu_74_12_thinker.bvh",
         SHARED / "bn1_walk_proud_002.bvh"]


@pytest.mark.parametrize("body", ["motion", "typical"])
@pytest.mark.parametrize("clip", CLIPS, ids=[c.stem for c in CLIPS])
def test_clip_onto_itself_is_itself(tmp_path: Path, clip: Path, body: str) -> None:
    if not clip.is_file():
        pytest.skip(f"{clip.name}: shared mocap corpus (../shared/mocap) absent")
    out = tmp_path / "out.bvh"
    assert main(["retarget", str(clip), "--target", str(clip), "-o", str(out),
                 "--performer-body", body, "-q"]) == 0
    src, _, _ = clip_to_motion(read_bvh(clip))
    got, _, _ = clip_to_motion(read_bvh(out))
    assert got.skeleton.names == src.skeleton.names
    err = np.linalg.norm(forward(got)[1] - forward(src)[1], axis=2)
    assert err.max() <= 1e-3, f"moved by {err.max() * 1e3:.2f} mm"


def test_an_unknown_body_choice_is_one_line(tmp_path: Path, capsys) -> None:
    clip = CLIPS[0]
    assert main(["retarget", str(clip), "--target", "child", "-o", str(tmp_path / "o.bvh"),
                 "--performer-body", str(tmp_path / "missing.toml"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.toml" in err[0]
