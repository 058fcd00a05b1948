"""Class 4: each error names the thing that is wrong (file, key, port) in one line: a
missing replay, skeleton or recorder file is not a listen error; a taken UDP port is named
as such; a non-UTF-8 config; an unknown unit; a closed stdout."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from egonorm_cli.cli import BROKEN_PIPE_STATUS, main
from hardening_helpers import DEMO_BVH, REPO, replay_config

UDP_TOML = """
[server]
port = {port}

[[performers]]
name = "p"
skeleton = "{skeleton}"
calibration_frame = 0
source = {{ type = "udp", host = "127.0.0.1", port = {udp}, format = "native" }}

[[avatars]]
name = "child"
character = "child"
method = "copy"
{extra}
"""


def udp_toml(tmp: Path, *, port: int = 0, udp: int = 0, skeleton: str = str(DEMO_BVH),
             extra: str = "") -> Path:
    p = tmp / "udp.toml"
    p.write_text(UDP_TOML.format(port=port, udp=udp, skeleton=skeleton, extra=extra),
                 encoding="utf-8")
    return p


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_missing_replay_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = replay_config(tmp_path, file="nowhere/take.bvh")
    err = one_line_error(capsys, ["serve", "--config", str(cfg)])
    assert "performers[0].skeleton: cannot read" in err and "take.bvh" in err
    assert "listen" not in err


def test_missing_replay_file_with_a_skeleton(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    cfg = replay_config(tmp_path, file="nowhere/take.bvh")
    text = cfg.read_text().replace('calibration_frame = 0',
                                   f'calibration_frame = 0\nskeleton = "{DEMO_BVH}"')
    cfg.write_text(text)
    err = one_line_error(capsys, ["serve", "--config", str(cfg)])
    assert "performers[0].source.file: cannot read" in err and "No such file" in err
    assert "listen" not in err


def test_unreadable_skeleton_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = udp_toml(tmp_path, skeleton=str(tmp_path))  # a folder, not a file
    err = one_line_error(capsys, ["serve", "--config", str(cfg)])
    assert "performers[0].skeleton: cannot read" in err and "listen" not in err


def test_recorder_path_that_cannot_be_created(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "afile").write_text("not a folder")
    cfg = udp_toml(tmp_path, extra='[[outputs]]\ntype = "bvh"\navatar = "child"\n'
                                   'path = "afile/take.bvh"\n')
    err = one_line_error(capsys, ["serve", "--config", str(cfg)])
    assert "outputs[0].path: cannot create" in err and "listen" not in err


def test_taken_udp_port_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        udp = taken.getsockname()[1]
        err = one_line_error(capsys, ["serve", "--config", str(udp_toml(tmp_path, udp=udp))])
    assert f"performers[0].source: cannot listen on udp 127.0.0.1:{udp}" in err


def test_taken_websocket_port_is_named(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        err = one_line_error(capsys, ["serve", "--config", str(udp_toml(tmp_path, port=port))])
    assert f"cannot listen on 127.0.0.1:{port} (WebSocket and HTTP, server.port)" in err


def test_non_utf8_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes('[server]\nhost = "caf\xe9"\n'.encode("latin-1"))
    err = one_line_error(capsys, ["serve", "--config", str(cfg)])
    assert "latin1.toml: expected UTF-8 text (TOML), got byte 0xe9 at offset 20" in err


@pytest.mark.parametrize("argv", [
    ["inspect", str(DEMO_BVH), "--units", "furlong"],
    ["retarget", str(DEMO_BVH), "-t", "child", "-o", "OUT", "--units", "furlong"],
    ["retarget", str(DEMO_BVH), "-t", "child", "-o", "OUT", "--units", "-3"],
])
def test_unknown_units(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                       argv: list[str]) -> None:
    argv = [str(tmp_path / "o.bvh") if a == "OUT" else a for a in argv]
    err = one_line_error(capsys, argv)
    assert "BVH unit" in err and ("'furlong'" in err or "'-3'" in err)


def test_inspect_into_a_closed_pipe() -> None:
    """``egonorm inspect FILE --joints | head -1``: no BrokenPipeError traceback."""
    cmd = [sys.executable, "-m", "egonorm_cli", "inspect", str(DEMO_BVH), "--joints"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()  # what head does after its line
    err = proc.stderr.read().decode()
    rc = proc.wait(60)
    assert first.startswith(b"file:")
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert rc in (0, BROKEN_PIPE_STATUS)
