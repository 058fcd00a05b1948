"""The viewer's layout and HUD decisions (``clients/web/js/layout.js`` and ``hud.js``'s
statistics), run in node: avatar colours stay clear of the contact highlight, two
performers get a row each, labels make room for each other, and the HUD reports the
stream's own rate and says what a user can act on.

Skips without ``node`` (fails under ``CI=true``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parent / "js" / "viewer_layout.mjs"


@pytest.fixture(scope="module")
def out() -> dict[str, Any]:
    node = shutil.which("node")
    if node is None:
        reason = "the viewer's JS modules are checked in node, and `node` is not on PATH"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason + " (CI=true: this must not be skipped)")
        pytest.skip(reason)
    proc = subprocess.run([node, str(SCRIPT)], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    result: dict[str, Any] = json.loads(proc.stdout)
    return result


def test_no_figure_colour_near_the_contact_highlight(out: dict[str, Any]) -> None:
    pal = out["palette"]
    assert min(pal["avatarHueDistances"]) >= pal["minHueDistance"] >= 40
    assert pal["performerSaturation"] < 0.2          # the performer is a pale grey
    colours = dict(pal["colors"])
    assert len({colours["x"], colours["y"], colours["z"]}) == 3


def test_two_performers_get_a_row_each(out: dict[str, Any]) -> None:
    lay, hips = out["layout"], out["hips"]
    first, second = hips
    assert max(first) + 0.5 < min(second)             # the rows do not overlap
    everything = first + second
    half = lay["width"] / 2 + 1e-9
    assert -half <= min(everything) and max(everything) <= half
    assert all(s["z"] == pytest.approx(-0.2) for row in lay["slots"] for s in row)
    spacing = first[1] - first[0]
    assert spacing == pytest.approx(0.9 * 1.8) and second[1] - second[0] == pytest.approx(spacing)


def test_labels_make_room(out: dict[str, Any]) -> None:
    offsets = out["offsets"]
    assert out["overlaps"] == []
    assert offsets[0] == 0 and offsets[2] == 0       # the leftmost and a lone label stay
    assert offsets[1] > 0 and offsets[3] > offsets[1]


def test_stream_rate_is_the_source_rate_under_slow_rendering(out: dict[str, Any]) -> None:
    st = out["stream"]
    assert st["sourceRate"] == pytest.approx(120, rel=1e-6)
    assert st["arrivalRate"] > 140                     # arrivals while the browser catches up
    assert st["jitterMs"] > 100                        # and they arrive late
    assert out["durations"] == ["12 ms", "2.5 s", "–"]


def test_advice_says_what_to_do(out: dict[str, Any]) -> None:
    adv = out["advice"]
    assert adv["slow"]["level"] == "warn"
    assert adv["slow"]["text"].startswith("rendering slower than the stream (15 of 120 fps)")
    assert adv["late"]["text"] == "poses arrive 300 ms late: this browser or the network is busy"
    assert "12 frames lost upstream" in adv["lost"]["text"]
    assert adv["fine"] == {"level": "ok", "text": "every pose on time"}
    assert "no poses" in adv["idle"]["text"] and adv["off"]["level"] == "bad"
