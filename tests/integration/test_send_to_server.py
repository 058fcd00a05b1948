"""``egonorm send`` against a real ``egonorm serve`` (subprocess, 127.0.0.1): the README's
native example works with the config it names, and the sender says so — or says loudly
that the server dropped the frames."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest
from egonorm_cli import cmd_send
from egonorm_cli.cli import main
from process_helpers import reaped

REPO = Path(__file__).resolve().parents[2]
NATIVE = REPO / "configs" / "examples" / "native.toml"
AXIS = REPO / "configs" / "examples" / "axis_binary.toml"
DEMO = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"
THINKER = REPO / "tests" / "data" / "cmu_74_12_thinker.bvh"


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _copy_with_free_ports(src: Path, tmp: Path, udp_port: int) -> tuple[Path, int, int]:
    """The example config with its server and UDP ports replaced by free ones (the shared
    test machine may run other servers); relative paths keep working from the copy."""
    http, udp = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    text = src.read_text().replace("port = 8765", f"port = {http}").replace(
        f"port = {udp_port}", f"port = {udp}").replace('host = "0.0.0.0"', 'host = "127.0.0.1"')
    cfg = tmp / src.name
    cfg.write_text(text)
    return cfg, http, udp


def _serve(cfg: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "egonorm_cli", "serve", "--config", str(cfg),
                             "--log-level", "warning"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    for _ in range(10):
        line = proc.stdout.readline()
        if "listening on udp" in line or not line:
            break
    assert "listening on udp" in line, proc.stderr.read() if proc.stderr else ""
    return proc


def _healthz(port: int) -> dict[str, object]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
        return json.loads(r.read())  # type: ignore[no-any-return]


def test_readme_native_example_works_with_its_config(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    readme = (REPO / "README.md").read_text()
    assert "egonorm serve --config configs/examples/native.toml" in readme
    assert ("egonorm send egonorm_core/data/cmu_143_35_macarena.bvh --to udp://127.0.0.1:7000 "
            "--format native --performer alice") in readme
    cfg, http, udp = _copy_with_free_ports(NATIVE, tmp_path, 7000)
    with reaped(_serve(cfg)):
        # as written in the README (with the free port)
        assert main(["send", str(DEMO), "--to", f"udp://127.0.0.1:{udp}", "--format", "native",
                     "--performer", "alice", "--frames", "30", "--rate", "0"]) == 0
        src = _healthz(http)["sources"]["alice"]  # type: ignore[index]
        assert src["frames"] == 30 and src["decode_errors"] == 0
        # the --config form verifies with the server itself
        assert main(["send", str(DEMO), "--config", str(cfg), "--frames", "20",
                     "--rate", "0"]) == 0
        err = capsys.readouterr().err
        assert "the server took 20 of the first 20 frames for performer 'alice'" in err
        # a wrong performer name: the sender warns before, the server counts the drops
        assert main(["send", str(DEMO), "--to", f"udp://127.0.0.1:{udp}", "--frames", "5",
                     "--rate", "0"]) == 0
        assert "sending as performer 'cmu_143_35_macarena'" in capsys.readouterr().err
        src = _healthz(http)["sources"]["alice"]  # type: ignore[index]
        assert src["frames"] == 50 and src["decode_errors"] >= 5   # + the declaration


def test_config_refuses_a_file_with_other_joints(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    cfg, _, _ = _copy_with_free_ports(NATIVE, tmp_path, 7000)
    other = REPO / "tests" / "data" / "bvhio_example_2frames.bvh"
    assert main(["send", str(other), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "joints differ from performer alice's skeleton" in err and "drop" in err


def test_axis_config_and_a_cmu_clip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A non-Axis clip sent to the Axis example: mapped, taken by the server."""
    cfg, http, _ = _copy_with_free_ports(AXIS, tmp_path, 7001)
    with reaped(_serve(cfg)):
        assert main(["send", str(THINKER), "--config", str(cfg), "--frames", "15",
                     "--rate", "0"]) == 0
        err = capsys.readouterr().err
        assert "through the humanoid map" in err
        assert "the server took 15 of the first 15 frames for performer 'neuron'" in err


def test_verifier_says_loudly_when_nothing_arrived(capsys: pytest.CaptureFixture[str]) -> None:
    counts = iter([(100, 0), (100, 7)])
    v = cmd_send.Verifier("http://127.0.0.1:1", "alice", lambda url, p: next(counts))
    v.check(60)
    assert v.ok is False
    err = capsys.readouterr().err
    assert "THE SERVER DROPPED ALL 60 FRAMES" in err and "7 decode errors" in err


def test_no_server_is_said_and_sending_goes_on(capsys: pytest.CaptureFixture[str]) -> None:
    v = cmd_send.Verifier("http://127.0.0.1:1", "alice", lambda url, p: None)
    assert v.done and v.ok is None
    assert "cannot read performer 'alice'" in capsys.readouterr().err
