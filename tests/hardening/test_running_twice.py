"""Class 8: a second server on the same configuration that cannot bind leaves the first
server's control token alone (a process only removes files it created), so calibrating the
running server still works."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from egonorm_server.app import App
from egonorm_server.calibration import read_token_file, token_path
from egonorm_server.config import load_config
from egonorm_server.errors import UserError
from hardening_helpers import replay_config
from live_helpers import http


def test_second_server_keeps_the_first_ones_token(tmp_path: Path) -> None:
    cfg_path = replay_config(tmp_path, rate=1.0)

    async def main() -> tuple[str | None, str | None, int, str]:
        first = App(load_config(cfg_path))
        await first.start()
        try:
            tok = token_path(cfg_path)
            assert read_token_file(tok) == first.control_token
            cfg = load_config(cfg_path).with_overrides(port=first.port)  # the same port
            second = App(cfg)
            with pytest.raises(UserError, match=f"cannot listen on 127.0.0.1:{first.port}"):
                await second.start()
            await second.stop()
            after = read_token_file(tok)
            # what `egonorm calibrate` does with the token file: the first server answers
            r = await http(first.port, "POST", "", raw=(
                f"POST /control/calibrate?performer=cmu HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                f"Authorization: Bearer {after}\r\nContent-Length: 0\r\n\r\n").encode())
            return first.control_token, after, r.status, r.body.decode()
        finally:
            await first.stop()
            assert not token_path(cfg_path).exists()  # the first removes its own file

    token, after, status, body = asyncio.run(asyncio.wait_for(main(), 90))
    assert after == token
    assert status == 200, body


def test_a_token_file_replaced_by_another_run_is_not_removed(tmp_path: Path) -> None:
    cfg_path = replay_config(tmp_path, rate=1.0)

    async def main() -> str | None:
        app = App(load_config(cfg_path))
        await app.start()
        tok = token_path(cfg_path)
        tok.write_text("another-run-s-token\n")  # e.g. a later server took over the file
        await app.stop()
        return read_token_file(tok)

    assert asyncio.run(asyncio.wait_for(main(), 90)) == "another-run-s-token"
