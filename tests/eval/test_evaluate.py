"""``egonorm evaluate`` end to end on a tiny clip: report.md, PNGs and JSON are written and the
markdown tables show the JSON's numbers."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from egonorm_cli.cli import main
from egonorm_eval import clips as clips_mod
from egonorm_eval import overrides
from egonorm_eval.evaluate import COLUMNS
from egonorm_server.errors import UserError

from egonorm_core.bvh import read_bvh, write_bvh

MANIFEST_HEAD = "file\tself_contact\ttpose_frame0\tmotion\n"


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory: pytest.TempPathFactory, data_dir: Path) -> Path:
    """40 frames of the thinker clip with a one-row manifest (a near-contact clip)."""
    d = tmp_path_factory.mktemp("clips")
    clip = read_bvh(data_dir / "cmu_74_12_thinker.bvh")
    (d / "thinker40.bvh").write_text(write_bvh(replace(clip, values=clip.values[:40])))
    (d / "MANIFEST.tsv").write_text(MANIFEST_HEAD + "thinker40.bvh\tnear\tcheck\tthinker\n")
    return d


@pytest.fixture(scope="module")
def report(clip_dir: Path, tmp_path_factory: pytest.TempPathFactory
           ) -> tuple[Path, dict[str, Any], str]:
    out = tmp_path_factory.mktemp("report")
    rc = main(["evaluate", "--clips", str(clip_dir), "--targets", "child,ogre",
               "--methods", "egonorm,copy", "--out", str(out / "eval"),
               "--json", str(out / "numbers.json")])
    assert rc == 0
    doc = json.loads((out / "numbers.json").read_text())
    return out / "eval", doc, (out / "eval" / "report.md").read_text()


def tables(md: str) -> dict[str, list[dict[str, str]]]:
    """Section heading -> rows (header -> cell) of every markdown table under it."""
    out: dict[str, list[dict[str, str]]] = {}
    heading, head = "", None
    for line in md.splitlines():
        if line.startswith("#"):
            heading, head = line.lstrip("# ").strip(), None
        elif line.startswith("|") and head is None:
            head = [c.strip() for c in line.strip("|").split("|")]
        elif line.startswith("|---"):
            continue
        elif line.startswith("|") and head is not None:
            cells = [c.strip() for c in line.strip("|").split("|")]
            out.setdefault(heading, []).append(dict(zip(head, cells, strict=True)))
        else:
            head = None
    return out


def agree(row: dict[str, str], numbers: dict[str, Any]) -> int:
    """Check every metric cell of a table row against the JSON; returns how many."""
    checked = 0
    for header, key, scale, digits in COLUMNS:
        cell, value = row[header], numbers[key]
        if value is None:
            assert cell == "n/a", (header, cell)
        elif digits is None:
            assert int(cell) == value, (header, cell, value)
        else:
            assert float(cell) == pytest.approx(value * scale, abs=0.51 * 10 ** -digits), \
                (header, cell, value)
        checked += 1
    return checked


def test_files_written(report: tuple[Path, dict[str, Any], str]) -> None:
    out, doc, md = report
    assert (out / "report.md").is_file() and (out / "report.json").is_file()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "metrics_contact.png" in pngs
    assert "thinker40_distance.png" in pngs and "thinker40_contact.png" in pngs
    for name in doc["figures"] + doc["clips"][0]["figures"]:
        assert (out / name).stat().st_size > 1000
        assert f"]({name})" in md
    assert json.loads((out / "report.json").read_text()) == doc


def test_command_and_settings_stated(report: tuple[Path, dict[str, Any], str]) -> None:
    _, doc, md = report
    assert doc["command"].startswith("egonorm evaluate --clips ")
    assert doc["command"] in md
    assert "importance_power=" in md and "delta = 1.5 cm" in md
    clip = doc["clips"][0]
    assert clip["kind"] == "near" and clip["frames_used"] == 40 and clip["stride"] == 1


def test_totals_have_the_headline_numbers(report: tuple[Path, dict[str, Any], str]) -> None:
    _, doc, _ = report
    assert set(doc["totals"]) == {"egonorm", "copy"}
    for m in ("egonorm", "copy"):
        t = doc["totals"][m]
        assert t["runs"] == 2 and t["frames"] == 80
        assert "contact_recall" in t and t["penetration_mean_m"] >= 0.0
        assert math.isfinite(t["jerk_ratio"]) and t["fidelity_deg"] >= 0.0
    assert doc["totals"]["copy"]["fidelity_deg"] == pytest.approx(0.0, abs=1e-6)


def test_markdown_tables_agree_with_json(report: tuple[Path, dict[str, Any], str]) -> None:
    _, doc, md = report
    t = tables(md)
    totals = next(v for k, v in t.items() if k.startswith("Totals per method"))
    rows = {r["method"]: r for r in totals}
    checked = sum(agree(rows[m], doc["totals"][m]) for m in doc["totals"])
    clip = doc["clips"][0]
    per_clip = t["thinker40 (near)"]
    assert len(per_clip) == 1 + len(clip["runs"])
    checked += agree(per_clip[0], clip["performer"])
    for row, run in zip(per_clip[1:], clip["runs"], strict=True):
        assert (row["avatar"], row["method"]) == (run["avatar"], run["method"])
        assert float(row["shape diff."]) == pytest.approx(
            clip["shape_difference"][run["avatar"]], abs=0.006)
        checked += agree(row, run)
    group = next(v for k, v in t.items() if k.startswith("Group: contact and near clips x all"))
    for row in group:
        if row["method"] in doc["groups"]["contact"]:
            checked += agree(row, doc["groups"]["contact"][row["method"]])
    assert checked >= len(COLUMNS) * (2 + 1 + 4 + 2)
    targets = t["Targets"]
    assert [r["target"] for r in targets] == [x["target"] for x in doc["targets"]]
    for row, tgt in zip(targets, doc["targets"], strict=True):
        if tgt["value"] is not None:
            assert float(row["value"]) == pytest.approx(tgt["value"], abs=6e-4)


def test_sweep(clip_dir: Path, tmp_path: Path) -> None:
    rc = main(["evaluate", "--clips", str(clip_dir / "thinker40.bvh"), "--targets", "child",
               "--methods", "egonorm", "--out", str(tmp_path), "--max-frames", "20",
               "--sweep", "importance_power=1,2", "--settings", "proximity_eps=0.02"])
    assert rc == 0
    doc = json.loads((tmp_path / "report.json").read_text())
    assert [s["settings"] for s in doc["sweep"]] == [
        {"proximity_eps": 0.02, "importance_power": 1.0},
        {"proximity_eps": 0.02, "importance_power": 2.0}]
    assert doc["clips"][0]["frames_used"] == 20 and doc["clips"][0]["stride"] == 2
    md = (tmp_path / "report.md").read_text()
    assert "## Settings sweep" in md and "importance_power=1.0" in md
    assert not list(tmp_path.glob("*.png"))


def test_default_clips_fall_back_to_bundled(tmp_path: Path) -> None:
    clips, note = clips_mod.default_clips(tmp_path / "absent")
    assert "not found" in note and "bundled" in note
    assert {c.name for c in clips} == {"cmu_143_35_macarena", "cmu_74_12_thinker",
                                       "cmu_141_18_peekaboo"}
    assert all(c.path.is_file() for c in clips)


def test_manifest_kinds_and_calibration(tmp_path: Path) -> None:
    (tmp_path / "MANIFEST.tsv").write_text(
        MANIFEST_HEAD + "a.bvh\tyes\tyes\tx\nb.bvh\tno\tno\ty\nc.bvh\tnear\tcheck\tz\n")
    man = clips_mod.read_manifest(tmp_path)
    assert [(s.kind, s.calibration) for s in man.values()] == [
        ("contact", 0), ("control", "auto"), ("near", "auto")]


def test_bad_options() -> None:
    with pytest.raises(UserError, match="importance_power"):
        overrides.parse_settings(["bogus=1"])
    with pytest.raises(UserError, match="expected a float"):
        overrides.parse_settings(["proximity_eps=abc"])
    assert overrides.parse_settings(["sweep=false", "swivel_steps=3"]) == {
        "sweep": False, "swivel_steps": 3}
    assert overrides.parse_sweep(["proximity_eps=0.005,0.01"]) == {
        "proximity_eps": [0.005, 0.01]}
    with pytest.raises(UserError):
        overrides.parse_sweep(["proximity_eps="])
    assert main(["evaluate", "--out", "/tmp/x", "--targets", "nobody"]) == 2
