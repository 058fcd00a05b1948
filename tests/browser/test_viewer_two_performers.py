"""Two performers in the viewer at 1000 px: each gets a row, every figure's label is on
screen, no two labels cover each other, and the HUD ends with its advice line."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_viewer import TIMEOUT_MS, Page
from viewer_server import REPO, ServerProcess

CLIPS = {"thinker": REPO / "tests" / "data" / "cmu_74_12_thinker.bvh",
         "peekaboo": REPO / "tests" / "data" / "cmu_141_18_peekaboo.bvh"}
AVATARS = {"thinker": ("ogre", "child"), "peekaboo": ("longarms", "giant")}


@pytest.fixture(scope="module")
def two_performers(browser: Any, tmp_path_factory: pytest.TempPathFactory
                   ) -> Iterator[ServerProcess]:
    lines = ["[server]", 'host = "127.0.0.1"', "port = 0", ""]
    for name, clip in CLIPS.items():
        lines += ["[[performers]]", f'name = "{name}"',
                  f'source = {{ type = "replay", file = "{clip.as_posix()}", loop = true }}', ""]
        for avatar in AVATARS[name]:
            lines += ["[[avatars]]", f'name = "{name}-{avatar}"', f'character = "{avatar}"',
                      'method = "copy"', f'performer = "{name}"', ""]
    cfg: Path = tmp_path_factory.mktemp("two") / "two.toml"
    cfg.write_text("\n".join(lines), encoding="utf-8")
    s = ServerProcess(cfg)
    yield s
    s.stop()


LABELS_JS = """() => [...document.querySelectorAll('.label')]
  .filter((el) => el.style.display !== 'none')
  .map((el) => { const r = el.getBoundingClientRect();
                 return { name: el.querySelector('.label-name').textContent,
                          left: r.left, top: r.top, right: r.right, bottom: r.bottom }; })"""


def test_two_performers_side_by_side_labels_apart(browser: Any,
                                                  two_performers: ServerProcess) -> None:
    width, height = 1000, 700
    page = Page(browser, two_performers.url, width, height)
    try:
        page.wait("s.rendered >= 4 && Object.keys(s.lastSeq).length === 6", TIMEOUT_MS)
        frames = page.stats()["rendered"]
        page.wait(f"s.rendered >= {frames + 3}", TIMEOUT_MS)
        labels = page.page.evaluate(LABELS_JS)
        names = sorted(lab["name"] for lab in labels)
        assert names == sorted(["thinker", "peekaboo", "thinker-ogre", "thinker-child",
                                "peekaboo-longarms", "peekaboo-giant"]), labels
        for lab in labels:
            assert 0 <= lab["left"] and lab["right"] <= width, lab
            assert 0 <= lab["top"] and lab["bottom"] <= height, lab
        for i, a in enumerate(labels):
            for b in labels[i + 1:]:
                apart = (a["right"] <= b["left"] or b["right"] <= a["left"]
                         or a["bottom"] <= b["top"] or b["bottom"] <= a["top"])
                assert apart, (a, b)
        advice = page.page.evaluate("() => document.querySelector('.hud-advice').textContent")
        # headless Chromium draws in software, about a frame a second: the HUD says so
        assert advice.startswith(("rendering slower than the stream", "every pose on time",
                                  "poses arrive")), advice
        assert page.errors == [], page.errors
    finally:
        page.close()
