"""The viewer renders an avatar read from a VRM file (headless Chromium, real server).

The server serves the file (``/avatars/...``); the viewer loads it with three.js's
GLTFLoader and @pixiv/three-vrm, skins it and poses it from the stream: the model's bones
stand where the stream's joints are (VRM 0.x: through the half turn), the canvas is not
blank and changes between frames, no console error; the toggle swaps it for the body model.
"""

from __future__ import annotations

import json
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from avatar_builder import write_avatar
from test_viewer import ARTIFACTS, Page, _save
from viewer_server import CLIP, ServerProcess


def _config(path: Path, avatar: Path) -> Path:
    path.write_text("\n".join([
        "[server]", 'host = "127.0.0.1"', "port = 0", "",
        "[[performers]]", 'name = "thinker"',
        f'source = {{ type = "replay", file = "{CLIP.as_posix()}", rate = 1.0, loop = true }}',
        "", "[[avatars]]", 'name = "me"', f'character = "{avatar.as_posix()}"',
        'method = "egonorm"', 'performer = "thinker"', ""]), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def avatar_server(browser: Any, tmp_path_factory: pytest.TempPathFactory
                  ) -> Iterator[ServerProcess]:
    d = tmp_path_factory.mktemp("viewer-avatar")
    s = ServerProcess(_config(d / "avatar.toml", write_avatar(d / "me.vrm", "vrm0")))
    yield s
    s.stop()


def test_avatar_file_is_served(avatar_server: ServerProcess) -> None:
    with urllib.request.urlopen(avatar_server.url + "avatars/index.json", timeout=10) as r:
        index = json.load(r)
    assert list(index) == ["me"] and index["me"]["kind"] == "vrm0"
    with urllib.request.urlopen(avatar_server.url + index["me"]["url"].lstrip("/"),
                                timeout=10) as r:
        assert r.read(4) == b"glTF"
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(avatar_server.url + "avatars/me/other.vrm", timeout=10)


_BONE_GAP = """() => {
  const fig = window.egonormViewer.figures.get('me');
  const m = fig.model;
  m.root.updateWorldMatrix(true, true);
  const names = fig.info.skeleton.names;
  let worst = 0;
  const v = new m.root.position.constructor();
  m.joints.forEach((o, j) => {
    o.getWorldPosition(v);
    const dx = v.x - (fig.P[3 * j] + fig.group.position.x);
    const dy = v.y - (fig.P[3 * j + 1] + fig.group.position.y);
    const dz = v.z - (fig.P[3 * j + 2] + fig.group.position.z);
    worst = Math.max(worst, Math.hypot(dx, dy, dz));
  });
  return {worst, joints: names.length, modelVisible: m.root.visible,
          bodyVisible: fig.body.visible};
}"""


def test_viewer_renders_the_vrm_avatar(browser: Any, avatar_server: ServerProcess) -> None:
    page = Page(browser, avatar_server.url)
    try:
        page.wait("s.models && s.models.me === 'loaded' && s.framesReceived > 30 && "
                  "s.rendered >= 3")
        gap = page.page.evaluate(_BONE_GAP)
        # the model's bones are where the stream puts the joints (float32 poses)
        assert gap["worst"] < 1e-3 and gap["joints"] > 20, gap
        assert gap["modelVisible"] and not gap["bodyVisible"], gap
        first = page.screenshot()
        rendered = page.stats()["rendered"]
        page.wait(f"s.rendered >= {rendered + 2}")
        second = page.screenshot()
        colours = np.unique(second.reshape(-1, 3), axis=0).shape[0]
        assert colours > 300 and second.std() > 8, f"blank canvas? {colours} colours"
        changed = np.mean(np.abs(second - first).max(axis=2) > 24)
        assert changed > 0.001, f"only {changed:.4%} of the pixels changed between frames"
        _save(second, ARTIFACTS / "viewer-avatar.png")
        # the toggle: the body model instead of the avatar's mesh
        page.page.get_by_label("avatar mesh (VRM/glTF)").uncheck()
        gap = page.page.evaluate(_BONE_GAP)
        assert not gap["modelVisible"] and gap["bodyVisible"], gap
        assert page.errors == [], page.errors
        assert page.stats()["errors"] == []
    finally:
        page.close()
