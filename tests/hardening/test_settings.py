"""Class 3: every configuration value is validated at load (type, finite, range) with an
error naming the file, the key and the allowed range; and the server stops soon after
SIGTERM whatever its clients do and whatever rates are configured."""

from __future__ import annotations

import base64
import dataclasses
import http.client
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from egonorm_server.calibration import token_path
from egonorm_server.config import ServerConfig, load_config
from egonorm_server.config_settings import SETTING_RANGES
from egonorm_server.errors import ConfigError
from hardening_helpers import DEMO_BVH, end, replay_config, serve

from egonorm_core.methods import MethodSettings

AVATAR_SETTINGS = "\n[avatars.settings]\n{}\n"


def write(tmp: Path, **kw: object) -> Path:
    return replay_config(tmp, **kw)  # type: ignore[arg-type]


BAD_SETTINGS = [
    ("swivel_steps = \"6\"", "avatars[0].settings.swivel_steps", "an integer in 0..64"),
    ("swivel_steps = 1000000000", "avatars[0].settings.swivel_steps", "an integer in 0..64"),
    ("swivel_steps = 6.0", "avatars[0].settings.swivel_steps", "an integer"),
    ("importance_power = nan", "avatars[0].settings.importance_power",
     "a number in [0, 8]"),
    ("proximity_eps = inf", "avatars[0].settings.proximity_eps", "a number in [1e-06, 1]"),
    ("proximity_eps = 0", "avatars[0].settings.proximity_eps", "a number in [1e-06, 1]"),
    ("sweep = 1", "avatars[0].settings.sweep", "true or false"),
    ("clearance_keep = \"a lot\"", "avatars[0].settings.clearance_keep", "a number in"),
    ("bogus = 1", "avatars[0].settings.bogus", "unknown key"),
    ("far_start = 0.2\nfar_end = 0.1", "avatars[0].settings",
     "expected consistent settings: far_start (0.2) must be >= 0 and at most far_end (0.1)"),
]


@pytest.mark.parametrize(("line", "key", "expected"), BAD_SETTINGS)
def test_method_settings_are_validated_at_load(tmp_path: Path, line: str, key: str,
                                               expected: str) -> None:
    cfg = write(tmp_path, extra=AVATAR_SETTINGS.format(line))
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    msg = str(e.value)
    assert msg.startswith(f"{cfg}: {key}: "), msg
    assert expected in msg and "\n" not in msg


def test_every_setting_has_a_type_and_range_check(tmp_path: Path) -> None:
    # every field of MethodSettings: the default loads; a string, nan and 1e300 do not
    for f in dataclasses.fields(MethodSettings):
        ok = write(tmp_path, extra=AVATAR_SETTINGS.format(
            f"{f.name} = {str(f.default).lower()}"))
        assert getattr(load_config(ok).avatars[0].settings, f.name) == f.default
        for bad in ('"x"', "nan", "1e300", "-1e300"):
            cfg = write(tmp_path, extra=AVATAR_SETTINGS.format(f"{f.name} = {bad}"))
            with pytest.raises(ConfigError, match=f"settings.{f.name}: expected"):
                load_config(cfg)
    assert set(SETTING_RANGES) <= {f.name for f in dataclasses.fields(MethodSettings)}


def _numeric_server_keys() -> list[str]:
    return [f.name for f in dataclasses.fields(ServerConfig)
            if f.type in ("int", "float", int, float) and f.name != "port"]


@pytest.mark.parametrize("key", _numeric_server_keys())
@pytest.mark.parametrize("bad", ["nan", "inf", "-1", "1e300", '"5"', "true"])
def test_every_numeric_server_key_is_range_checked(tmp_path: Path, key: str, bad: str) -> None:
    cfg = write(tmp_path, server=f"{key} = {bad}")
    with pytest.raises(ConfigError) as e:
        load_config(cfg)
    assert f": server.{key}: expected " in str(e.value)
    assert (" in " in str(e.value) or "positive" in str(e.value)), str(e.value)


@pytest.mark.parametrize(("rate", "ok"), [(1e9, False), (0.0, False), (float("nan"), False),
                                          (100.0, True), (0.01, True)])
def test_replay_rate_range(tmp_path: Path, rate: float, ok: bool) -> None:
    cfg = write(tmp_path, rate=rate)
    if ok:
        assert load_config(cfg).performers[0].source.rate == rate  # type: ignore[union-attr]
        return
    with pytest.raises(ConfigError, match=r"performers\[0\]\.source\.rate: expected a number "
                                          r"in \[0.01, 100\]"):
        load_config(cfg)


# ----------------------------------------------------------------------------- SIGTERM

def _handshake(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
              f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
              "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    return s


DEAD_LOOP_CLIENT = """
import asyncio, sys, time
from websockets.asyncio.client import connect
keep = []
async def main():
    ws = await connect(sys.argv[1], compression=None)
    keep.append(ws)
    for _ in range(5):
        await ws.recv()
loop = asyncio.new_event_loop()
loop.run_until_complete(main())  # the loop ends mid-stream; the socket stays open
print("ready", flush=True)
time.sleep(120)
"""


def _stop(proc: subprocess.Popen[str]) -> float:
    """SIGTERM, then the seconds until the process ended (it must end by itself)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(20)
    except subprocess.TimeoutExpired:
        end(proc)
        raise AssertionError("the server ignored SIGTERM for 20 s") from None
    assert rc == 0
    return time.monotonic() - t0


def _body_calibration(port: int, token: str) -> threading.Thread:
    """A control request that waits for a 30 s body-calibration recording, in a thread."""
    def post() -> None:
        req = urllib.request.Request(
            f"http://127.0.0.1:{port}/control/calibrate-body?performer=cmu&seconds=30",
            method="POST", headers={"Authorization": f"Bearer {token}"})
        try:
            urllib.request.urlopen(req, timeout=60).read()
        except (OSError, http.client.HTTPException):
            pass  # the server went away mid-request: expected

    th = threading.Thread(target=post, daemon=True)
    th.start()
    return th


def test_sigterm_stops_the_server_with_stuck_clients(tmp_path: Path) -> None:
    """Four clients that stopped reading, a client process whose event loop ended without
    closing its socket and a control request waiting for a 30 s recording: the server still
    stops by itself. (The measured time is printed; the closing handshake gets
    :data:`egonorm_server.tasks.CLOSE_GRACE_S`, then connections are aborted and their
    handlers cancelled.)"""
    # a replay as fast as allowed, of a clip whose frame time is a microsecond
    clip = tmp_path / "fast.bvh"
    text = DEMO_BVH.read_text(encoding="utf-8").replace("Frame Time: .0166667",
                                                       "Frame Time: 0.000001")
    assert "0.000001" in text
    clip.write_text(text, encoding="utf-8")
    cfg = write(tmp_path, rate=100.0, file=clip.name)
    proc, port = serve(cfg, "--log-level", "warning")
    socks: list[socket.socket] = []
    client = None
    try:
        socks = [_handshake(port) for _ in range(4)]
        client = subprocess.Popen([sys.executable, "-c", DEAD_LOOP_CLIENT,
                                   f"ws://127.0.0.1:{port}/ws"], stdout=subprocess.PIPE,
                                  text=True)
        assert client.stdout is not None and client.stdout.readline().strip() == "ready"
        waiting = _body_calibration(port, token_path(cfg).read_text().strip())
        time.sleep(1.0)  # the stuck clients' buffers fill
        took = _stop(proc)
        waiting.join(30)
        assert not waiting.is_alive()
        print(f"stopped {took:.2f} s after SIGTERM")
    finally:
        for s in socks:
            s.close()
        if client is not None:
            end(client)  # type: ignore[arg-type]
        end(proc)
