"""Server configuration: defaults, paths, safety rules and errors that name file + key path."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pytest
from egonorm_server.config import (
    BvhOutputConfig,
    ReplaySourceConfig,
    UdpSourceConfig,
    VmcOutputConfig,
    default_config_path,
    is_loopback,
    load_config,
    parse_config,
    resolve_path,
)
from egonorm_server.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"
TOKEN = "0123456789abcdef-token"


def minimal(**server: Any) -> dict[str, Any]:
    return {"server": server,
            "performers": [{"name": "p", "source": {"type": "replay", "file": str(DEMO)}}],
            "avatars": [{"name": "a", "character": "child"}]}


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "server.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_default_config_is_the_demo() -> None:
    cfg = load_config(default_config_path(), env={})
    assert cfg.server.host == "127.0.0.1" and cfg.server.port == 8765
    assert cfg.server.token is None
    (perf,) = cfg.performers
    assert isinstance(perf.source, ReplaySourceConfig)
    assert perf.source.file.samefile(DEMO) and perf.skeleton.samefile(DEMO)
    assert perf.source.loop and perf.source.rate == 1.0
    assert [a.character for a in cfg.avatars] == ["child", "ogre", "longarms"]
    assert {a.performer for a in cfg.avatars} == {perf.name}
    assert cfg.path == default_config_path().resolve()


def test_defaults_and_types() -> None:
    cfg = parse_config(minimal(), "x.toml", REPO, env={})
    s = cfg.server
    assert (s.host, s.port, s.token, s.allowed_origins) == ("127.0.0.1", 8765, None, ())
    assert s.max_message_bytes == 65536 and s.max_datagram_bytes == 65507
    assert s.stale_after_s == 1.0 and s.retarget_place == "auto"
    a = cfg.avatars[0]
    assert (a.method, a.performer) == ("egonorm", "p")
    assert cfg.performers[0].calibration_frame == "auto" and cfg.performers[0].units == "auto"


def test_paths_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "clips").mkdir()
    p = write(tmp_path, """
[[performers]]
name = "p"
skeleton = "clips/skel.bvh"
source = { type = "udp", port = 9000, format = "native" }
[[avatars]]
name = "a"
character = "chars/big.toml"
[[outputs]]
type = "bvh"
avatar = "a"
path = "out/a.bvh"
[[outputs]]
type = "vmc"
avatar = "a"
""")
    cfg = load_config(p, env={})
    assert cfg.performers[0].skeleton == tmp_path / "clips" / "skel.bvh"
    assert cfg.avatars[0].character == str(tmp_path / "chars" / "big.toml")
    bvh, vmc = cfg.outputs
    assert isinstance(bvh, BvhOutputConfig) and bvh.path == tmp_path / "out" / "a.bvh"
    assert isinstance(vmc, VmcOutputConfig) and (vmc.host, vmc.port) == ("127.0.0.1", 39539)
    src = cfg.performers[0].source
    assert isinstance(src, UdpSourceConfig) and (src.host, src.port) == ("127.0.0.1", 9000)


def test_package_prefix() -> None:
    p = resolve_path("package:egonorm_core/data/cmu_143_35_macarena.bvh", Path("/nowhere"))
    assert p.samefile(DEMO)
    with pytest.raises(ValueError, match="no installed package"):
        resolve_path("package:no_such_pkg_xyz/a.bvh", Path("."))


def test_format_implies_skeleton() -> None:
    doc = minimal()
    doc["performers"][0]["source"] = {"type": "udp", "port": 1, "format": "axis-bin"}
    cfg = parse_config(doc, "x.toml", REPO, env={})
    assert cfg.performers[0].skeleton.name == "axis_neuron_59.bvh"


@pytest.mark.parametrize("mutate, key, expected", [
    (lambda d: d["avatars"].append({"name": "b", "character": "ogre", "method": "fast"}),
     "avatars[1].method", "one of 'egonorm', 'copy', 'mkm', 'rd'"),
    (lambda d: d["performers"][0]["source"].update(type="tcp"),
     "performers[0].source.type", "'replay', 'udp' or 'serial'"),
    (lambda d: d["server"].update(port=70000), "server.port", "an integer in 0..65535"),
    (lambda d: d["server"].update(prot=1), "server.prot", "unknown key"),
    (lambda d: d["avatars"][0].update(performer="q"), "avatars[0].performer",
     "one of the performers"),
    (lambda d: d.update(outputs=[{"type": "bvh", "avatar": "zz", "path": "x.bvh"}]),
     "outputs[0].avatar", "one of the avatars"),
    (lambda d: d.update(outputs=[{"type": "vmc", "avatar": "a", "port": "x"}]),
     "outputs[0].port", "an integer"),
    (lambda d: d["avatars"].append({"name": "a", "character": "ogre"}), "avatars[1].name",
     "unique"),
    (lambda d: d["performers"][0].update(calibration_frame=-1),
     "performers[0].calibration_frame", "a frame index"),
    (lambda d: d["performers"][0].update(units="furlong"), "performers[0].units", "'auto'"),
    (lambda d: d["performers"][0]["source"].update(rate=0), "performers[0].source.rate",
     "a positive number"),
    (lambda d: d["performers"][0]["source"].update(loop="yes"), "performers[0].source.loop",
     "true or false"),
    (lambda d: d["avatars"][0].pop("character"), "avatars[0].character", "missing"),
    (lambda d: d["avatars"][0].update(settings={"nope": 1}), "avatars[0].settings",
     "valid method settings"),
    (lambda d: d["server"].update(retarget_place="gpu"), "server.retarget_place", "'auto'"),
    (lambda d: d.update(performers=[]), "performers", "at least one"),
    (lambda d: d["avatars"][0].update(name="performer:x"), "avatars[0].name", "not starting"),
])
def test_errors_name_file_key_and_expectation(mutate: Any, key: str, expected: str) -> None:
    doc = minimal()
    mutate(doc)
    with pytest.raises(ConfigError) as e:
        parse_config(doc, "/etc/egonorm/live.toml", REPO, env={})
    msg = str(e.value)
    assert msg.startswith("/etc/egonorm/live.toml: ") and f" {key}: " in msg, msg
    assert expected in msg, msg


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(write(tmp_path, "[server\nhost = 1"))
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.toml")


def test_non_loopback_bind_needs_a_token() -> None:
    with pytest.raises(ConfigError, match="server.host: '0.0.0.0' is not a loopback address"):
        parse_config(minimal(host="0.0.0.0"), "x.toml", REPO, env={})
    with pytest.raises(ConfigError, match="at least 16"):
        parse_config(minimal(host="0.0.0.0", token="short"), "x.toml", REPO, env={})
    cfg = parse_config(minimal(host="0.0.0.0", token=TOKEN), "x.toml", REPO, env={})
    assert cfg.server.token == TOKEN
    env = parse_config(minimal(host="0.0.0.0"), "x.toml", REPO, env={"EGONORM_TOKEN": TOKEN})
    assert env.server.token == TOKEN
    # the environment wins over the file
    both = parse_config(minimal(token="f" * 20), "x.toml", REPO, env={"EGONORM_TOKEN": TOKEN})
    assert both.server.token == TOKEN


def test_overrides_are_checked_again() -> None:
    cfg = parse_config(minimal(), "x.toml", REPO, env={})
    assert cfg.with_overrides(port=0).server.port == 0
    with pytest.raises(ConfigError, match="token"):
        cfg.with_overrides(host="192.168.1.5")
    assert cfg.with_overrides(host="::1").server.host == "::1"


def test_serve_host_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from egonorm_cli import cmd_serve

    args = argparse.Namespace(config=default_config_path(), host=None, port=None)
    monkeypatch.delenv("EGONORM_TOKEN", raising=False)
    monkeypatch.setenv("EGONORM_HOST", "0.0.0.0")
    with pytest.raises(ConfigError, match="token"):
        cmd_serve.resolve(args)
    monkeypatch.setenv("EGONORM_TOKEN", TOKEN)
    cfg = cmd_serve.resolve(args)
    assert cfg.server.host == "0.0.0.0" and cfg.server.token == TOKEN
    args.host = "127.0.0.1"  # the command line wins over the environment
    assert cmd_serve.resolve(args).server.host == "127.0.0.1"


@pytest.mark.parametrize("host, loop", [("127.0.0.1", True), ("127.3.2.1", True),
                                        ("localhost", True), ("::1", True), ("[::1]", True),
                                        ("0.0.0.0", False), ("::", False),
                                        ("192.168.0.2", False), ("example.org", False)])
def test_is_loopback(host: str, loop: bool) -> None:
    assert is_loopback(host) is loop
