"""``[cluster]`` in the configuration, the NATS environment variables and ``egonorm relay``'s
options: valid values parse, bad ones give one line naming the key and what was expected."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from egonorm_cli import cmd_relay, cmd_serve
from egonorm_cli.cli import main
from egonorm_server.config import parse_config
from egonorm_server.config_cluster import ClusterConfig
from egonorm_server.errors import ConfigError, UserError
from egonorm_server.nats_link import frames_subject, subject_token

REPO = Path(__file__).resolve().parents[2]
BASE = {"performers": [{"name": "p", "skeleton": "package:egonorm_core/data/"
                        "cmu_143_35_macarena.bvh", "source": {"type": "udp", "port": 0,
                                                           "format": "native"}}],
        "avatars": [{"name": "child", "character": "child", "method": "copy"}]}


def parse(cluster: object) -> ClusterConfig:
    return parse_config({**BASE, "cluster": cluster}, "x.toml", REPO, env={}).cluster


def test_default_is_no_nats() -> None:
    assert parse_config(BASE, "x.toml", REPO, env={}).cluster == ClusterConfig(None, "egonorm")


def test_valid_cluster() -> None:
    c = parse({"nats": "nats://a:4222,tls://b:4222", "subject_prefix": "show.one"})
    assert c == ClusterConfig("nats://a:4222,tls://b:4222", "show.one")


@pytest.mark.parametrize("cluster, key", [
    ({"nats": "127.0.0.1:4222"}, "cluster.nats"),
    ({"nats": ""}, "cluster.nats"),
    ({"nats": 4222}, "cluster.nats"),
    ({"nats": "http://a:1"}, "cluster.nats"),
    ({"subject_prefix": "a..b"}, "cluster.subject_prefix"),
    ({"subject_prefix": "a b"}, "cluster.subject_prefix"),
    ({"subject_prefix": "a.>"}, "cluster.subject_prefix"),
    ({"natz": "nats://a:1"}, "cluster"),
])
def test_bad_cluster_names_the_key(cluster: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse(cluster)
    msg = str(e.value)
    assert msg.startswith("x.toml: ") and key in msg and "\n" not in msg


def test_subject_tokens() -> None:
    assert subject_token("alice") == "alice"
    assert subject_token("a.b c>*") == "a_b_c__"
    assert frames_subject("egonorm", "stage 1") == "egonorm.frames.stage_1"


def _relay_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cmd_relay.add_arguments(p)
    return p.parse_args(list(argv))


def test_relay_options(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("EGONORM_HOST", "EGONORM_PORT", "EGONORM_TOKEN"):
        monkeypatch.delenv(var, raising=False)
    o = cmd_relay.resolve(_relay_args("--nats", "nats://127.0.0.1:4222"))
    assert (o["host"], o["port"], o["prefix"], o["token"]) == ("127.0.0.1", 8766, "egonorm",
                                                                None)
    assert o["max_clients"] == 64
    assert cmd_relay.resolve(_relay_args("--nats", "nats://x:1", "--max-clients",
                                         "1024"))["max_clients"] == 1024
    o = cmd_relay.resolve(_relay_args("--nats", "nats://x:1", "--listen", "[::1]:0"))
    assert (o["host"], o["port"]) == ("::1", 0)
    monkeypatch.setenv("EGONORM_PORT", "9001")
    monkeypatch.setenv("EGONORM_HOST", "0.0.0.0")
    monkeypatch.setenv("EGONORM_TOKEN", "t" * 16)
    o = cmd_relay.resolve(_relay_args("--nats", "nats://x:1"))
    assert (o["host"], o["port"], o["token"]) == ("0.0.0.0", 9001, "t" * 16)


@pytest.mark.parametrize("argv, fragment", [
    (["--nats", "x:1"], "--nats"),
    (["--nats", "nats://x:1", "--listen", "nohost"], "--listen"),
    (["--nats", "nats://x:1", "--listen", "h:99999"], "--listen"),
    (["--nats", "nats://x:1", "--listen", "0.0.0.0:8766"], "token"),
    (["--nats", "nats://x:1", "--token", "short"], "--token"),
    (["--nats", "nats://x:1", "--prefix", "a..b"], "--prefix"),
    (["--nats", "nats://x:1", "--max-clients", "0"], "--max-clients: expected 1..100000"),
])
def test_relay_bad_options(argv: list[str], fragment: str,
                           monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("EGONORM_HOST", "EGONORM_PORT", "EGONORM_TOKEN"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(UserError) as e:
        cmd_relay.resolve(_relay_args(*argv))
    assert fragment in str(e.value)


def test_relay_cli_error_is_one_line(capsys: pytest.CaptureFixture[str],
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("EGONORM_TOKEN", raising=False)
    assert main(["relay", "--nats", "localhost:4222"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("egonorm relay: error: --nats") and "\n" not in err


def test_serve_environment_overrides(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text('[[performers]]\nname = "p"\nskeleton = "package:egonorm_core/data/'
                   'cmu_143_35_macarena.bvh"\n'
                   'source = { type = "udp", port = 0, format = "native" }\n'
                   '[[avatars]]\nname = "child"\ncharacter = "child"\nmethod = "copy"\n')
    args = argparse.Namespace(config=cfg, host=None, port=None)
    monkeypatch.setenv("EGONORM_PORT", "9100")
    monkeypatch.setenv("EGONORM_NATS", "nats://n:4222")
    c = cmd_serve.resolve(args)
    assert c.server.port == 9100 and c.cluster.nats == "nats://n:4222"
    monkeypatch.setenv("EGONORM_PORT", "http")
    with pytest.raises(UserError, match="EGONORM_PORT"):
        cmd_serve.resolve(args)
    monkeypatch.setenv("EGONORM_PORT", "9100")
    monkeypatch.setenv("EGONORM_NATS", "n:4222")
    with pytest.raises(UserError, match="EGONORM_NATS"):
        cmd_serve.resolve(args)
