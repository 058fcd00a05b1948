"""Avatar model files over HTTP (``/avatars/...``, three-vrm under ``/node_modules``) and the
VMC output's configuration keys."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from avatar_builder import write_avatar
from egonorm_server.config import VmcOutputConfig
from egonorm_server.errors import ConfigError
from egonorm_server.httpd import AvatarFile, HttpRoutes, resolve_static
from egonorm_server.metrics import Metrics
from live_helpers import udp_config
from websockets.datastructures import Headers
from websockets.http11 import Request

TOKEN = "t" * 24


def _routes(tmp_path: Path, host: str) -> HttpRoutes:
    async def control(name: str) -> dict[str, Any]:
        return {}

    vrm = write_avatar(tmp_path / "my model.vrm", "vrm0")
    routes = HttpRoutes(web_root=tmp_path, metrics=Metrics(), health=lambda: {},
                        control=control, host=host, ws_token=TOKEN, control_token=TOKEN,
                        control_loopback_only=False,
                        avatar_files={"me": AvatarFile(vrm, "vrm0", (3, 4, 5))})
    routes.set_port(8765)
    return routes


def _get(routes: HttpRoutes, path: str) -> Any:
    req = Request(path, Headers([("Host", "127.0.0.1:8765")]))
    peer = SimpleNamespace(remote_address=("127.0.0.1", 5000))
    return asyncio.run(routes.process_request(peer, req))  # type: ignore[arg-type]


def test_avatar_index_and_file(tmp_path: Path) -> None:
    routes = _routes(tmp_path, "127.0.0.1")
    r = _get(routes, "/avatars/index.json")
    assert r.status_code == 200
    index = json.loads(r.body)
    assert index == {"me": {"url": "/avatars/me/my%20model.vrm", "kind": "vrm0",
                            "nodes": [3, 4, 5]}}
    r = _get(routes, index["me"]["url"])
    assert r.status_code == 200 and r.body[:4] == b"glTF"
    assert r.headers["Content-Type"] == "model/gltf-binary"
    assert r.body == (tmp_path / "my model.vrm").read_bytes()
    for other in ("/avatars/me/other.vrm", "/avatars/you/my%20model.vrm", "/avatars/me",
                  "/avatars/me/my%20model.vrm/x", "/avatars/../my%20model.vrm"):
        assert _get(routes, other).status_code == 404, other


def test_avatar_files_need_the_token_off_loopback(tmp_path: Path) -> None:
    routes = _routes(tmp_path, "0.0.0.0")
    assert _get(routes, "/avatars/index.json").status_code == 401
    assert _get(routes, "/avatars/me/my%20model.vrm").status_code == 401
    assert _get(routes, f"/avatars/me/my%20model.vrm?token={TOKEN}").status_code == 200


def test_three_vrm_is_served_other_packages_are_not(tmp_path: Path) -> None:
    lib = tmp_path / "node_modules" / "@pixiv" / "three-vrm" / "lib"
    lib.mkdir(parents=True)
    (lib / "three-vrm.module.js").write_text("export {};\n", encoding="utf-8")
    other = tmp_path / "node_modules" / "@pixiv" / "other"
    other.mkdir(parents=True)
    (other / "x.js").write_text("", encoding="utf-8")
    assert resolve_static(tmp_path, "/node_modules/@pixiv/three-vrm/lib/three-vrm.module.js")
    assert resolve_static(tmp_path, "/node_modules/@pixiv/other/x.js") is None
    assert resolve_static(tmp_path, "/node_modules/@pixiv/three-vrm") is None


def test_vmc_output_keys(tmp_path: Path) -> None:
    base = {"type": "vmc", "avatar": "child"}
    cfg = udp_config(tmp_path, outputs=[base])
    out = cfg.outputs[0]
    assert isinstance(out, VmcOutputConfig)
    assert (out.origin, out.max_datagram) == ("calibration", 1200)
    cfg = udp_config(tmp_path, outputs=[base | {"origin": "world", "max_datagram": 9000}])
    out = cfg.outputs[0]
    assert isinstance(out, VmcOutputConfig)
    assert (out.origin, out.max_datagram) == ("world", 9000)
    with pytest.raises(ConfigError, match=r"outputs\[0\]\.origin.*calibration.*world"):
        udp_config(tmp_path, outputs=[base | {"origin": "stage"}])
    with pytest.raises(ConfigError, match=r"outputs\[0\]\.max_datagram"):
        udp_config(tmp_path, outputs=[base | {"max_datagram": 100}])
