"""``egonorm serve --config F --check``: every shipped config passes; each problem of a broken
config is one line naming its key, and the exit status is 2."""

from __future__ import annotations

import json
import socket
import tomllib
from pathlib import Path

import pytest
from egonorm_cli.cli import main

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "configs" / "examples").glob("*.toml"))
SOURCES = {"axis-bin", "axis-str", "vmc", "serial", "replay", "native"}


def _busy(host: str, port: int, kind: int) -> bool:
    """Whether another process holds the port now (probed with our own socket)."""
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def _expected_busy(path: Path) -> set[str]:
    """Keys whose port is taken right now on this (shared) machine."""
    doc = tomllib.loads(path.read_text())
    srv = doc.get("server", {})
    keys = set()
    if _busy(srv.get("host", "127.0.0.1"), srv.get("port", 8765), socket.SOCK_STREAM):
        keys.add("server.port")
    for i, p in enumerate(doc["performers"]):
        s = p["source"]
        if s["type"] == "udp" and _busy(s.get("host", "127.0.0.1"), s["port"],
                                        socket.SOCK_DGRAM):
            keys.add(f"performers[{i}].source.port")
    return keys


def test_one_example_per_real_source() -> None:
    kinds = set()
    for path in EXAMPLES:
        for p in tomllib.loads(path.read_text())["performers"]:
            s = p["source"]
            kinds.add(s["format"] if s["type"] == "udp" else s["type"])
    assert kinds == SOURCES


@pytest.mark.parametrize("path", [ROOT / "configs" / "default.toml", *EXAMPLES],
                         ids=lambda p: p.name)
def test_shipped_configs_pass(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    busy = _expected_busy(path)
    status = main(["serve", "--config", str(path), "--check"])
    out, err = capsys.readouterr()
    if not busy:
        assert status == 0, err
        assert "ok: 1 performer(s)" in out and err == ""
    else:  # another server on this machine holds a port: exactly that is reported
        reported = {line.split(": ")[1] for line in err.splitlines()[:-1]}
        assert status == 2 and reported == busy, err


def _write(tmp: Path, text: str) -> Path:
    cfg = tmp / "bad.toml"
    cfg.write_text(text)
    return cfg


def test_every_problem_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    taken = holder.getsockname()[1]
    (tmp_path / "a_file").write_text("not a folder")
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    cfg = _write(tmp_path, f"""
[server]
port = 0
web_root = "nowhere"

[[performers]]
name = "a"
skeleton = "missing.bvh"
source = {{ type = "udp", port = {taken}, format = "native" }}

[[performers]]
name = "b"
skeleton = "broken.bvh"
source = {{ type = "udp", port = 39541, format = "native" }}

[[performers]]
name = "c"
source = {{ type = "udp", port = 39541, format = "vmc" }}

[[avatars]]
name = "x"
character = "nobody.toml"
performer = "c"

[[avatars]]
name = "y"
character = "child"
performer = "c"

[[outputs]]
type = "bvh"
avatar = "y"
path = "a_file/y.bvh"

[[outputs]]
type = "vmc"
avatar = "y"
port = 39541
""")
    try:
        status = main(["serve", "--config", str(cfg), "--check"])
    finally:
        holder.close()
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert status == 2
    assert lines[-1] == f"{cfg}: {len(lines) - 1} problem(s)"
    by_key = {line.split(": ")[1]: line for line in lines[:-1]}
    assert set(by_key) >= {"server.web_root", "performers[0].skeleton",
                           "performers[0].source.port", "performers[1].skeleton",
                           "performers[2].source.port", "avatars[0].character",
                           "outputs[0].path", "outputs[1].port"}, err
    assert "missing.bvh" in by_key["performers[0].skeleton"]
    assert f":{taken}: in use" in by_key["performers[0].source.port"]
    assert "broken.bvh" in by_key["performers[1].skeleton"]
    assert "also the source of performer 'b'" in by_key["performers[2].source.port"]
    assert "nobody.toml" in by_key["avatars[0].character"]
    assert "not a folder" in by_key["outputs[0].path"]
    assert "its own input" in by_key["outputs[1].port"]
    assert "index.html" in by_key["server.web_root"]
    assert "Traceback" not in err and out == ""


def test_busy_server_port(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        status = main(["serve", "--config", str(ROOT / "configs" / "examples" / "replay.toml"),
                       "--port", str(port), "--check"])
    err = capsys.readouterr().err
    assert status == 2 and f"server.port: cannot bind 127.0.0.1:{port}: in use" in err


def test_invalid_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = _write(tmp_path, "[server]\nprot = 1\n")
    assert main(["serve", "--config", str(cfg), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "server" in err and "prot" in err


@pytest.mark.parametrize(("example", "performer", "said"), [
    ("native.toml", "alice", "is used instead of calibration_frame"),
    ("replay.toml", "take", "is ignored (a replayed source"),
])
def test_stored_calibration_is_a_note(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      example: str, performer: str, said: str) -> None:
    cfg, _, _ = _free_copy(ROOT / "configs" / "examples" / example, tmp_path)
    (tmp_path / f"{example}.calibration.json").write_text(json.dumps({"performers": {
        performer: {"joints": ["Hips"], "rotations": [[1, 0, 0, 0]],
                    "translations": [[0, 1, 0]]}}}))
    assert main(["serve", "--config", str(cfg), "--check"]) == 0
    out = capsys.readouterr().out
    assert f"note: performer {performer}: the calibration stored in" in out and said in out


def _free_copy(src: Path, tmp: Path) -> tuple[Path, int, int]:
    """``src`` with port 0 for the server and a free UDP port for its source."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp = s.getsockname()[1]
    text = src.read_text().replace("port = 8765", "port = 0")
    text = text.replace("port = 7000,", f"port = {udp},")
    cfg = tmp / src.name
    cfg.write_text(text)
    return cfg, 0, udp
