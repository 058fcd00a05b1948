"""Options are matched exactly; an option a command lacks is reported as unknown first."""

from __future__ import annotations

from pathlib import Path

import pytest
from egonorm_cli.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"
CLIP = str(DATA / "cmu_74_12_thinker.bvh")


def _err(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_misspelt_option_is_unknown_not_a_missing_one(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    err = _err(["retarget", CLIP, "--taget", "child", "-o", "out.bvh"], capsys)
    assert "unknown option --taget; did you mean --target" in err
    assert "required" not in err


def test_abbreviations_are_not_accepted(capsys: pytest.CaptureFixture[str]) -> None:
    err = _err(["retarget", CLIP, "--tar", "child", "-o", "out.bvh"], capsys)
    assert "unknown option --tar" in err


def test_equals_form_and_short_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert "unknown option --formta" in _err(["send", CLIP, "--formta=vmc"], capsys)
    assert "unknown option -x" in _err(["inspect", CLIP, "-x"], capsys)


def test_values_that_look_like_options_are_values(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    # "-1" is --rate's value: the command itself refuses it, in its own words
    assert main(["send", CLIP, "--to", "udp://127.0.0.1:9", "--rate", "-1"]) == 2
    assert "--rate must be >= 0" in capsys.readouterr().err
    out = tmp_path / "o.bvh"
    assert main(["retarget", CLIP, "--target=child", "-o", str(out), "--quiet"]) == 0
    assert out.is_file()
