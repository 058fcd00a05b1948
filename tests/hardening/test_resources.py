"""Class 5: ``max_clients`` (refused politely with 503, counted in /metrics), repeated log
lines rate-limited, connected clients kept when file descriptors run out, and a long URL
path answered 404."""

from __future__ import annotations

import asyncio
import logging
import resource
import signal
import socket
from pathlib import Path
from typing import Any

import pytest
from egonorm_server.lograte import RepeatFilter, loop_exception_handler
from hardening_helpers import end, replay_config, serve
from live_helpers import FakeClock, http, metric, parse_prometheus, recv, started, udp_config
from live_helpers import ws_connect as connect_ws
from websockets.exceptions import InvalidStatus

AVATARS = [{"name": "child", "character": "child", "method": "copy"}]


def test_max_clients_refuses_politely_and_counts(tmp_path: Path) -> None:
    async def main() -> tuple[int, str, str, dict[str, Any]]:
        app = await started(udp_config(tmp_path, avatars=AVATARS,
                                       server={"max_clients": 2}))
        try:
            a, b = await connect_ws(app.port), await connect_ws(app.port)
            await recv(a)
            await recv(b)
            with pytest.raises(InvalidStatus) as e:
                await connect_ws(app.port)
            status = e.value.response.status_code
            retry = e.value.response.headers.get("Retry-After", "")
            body = e.value.response.body.decode()
            text = (await http(app.port, "GET", "/metrics")).body.decode()
            health = (await http(app.port, "GET", "/healthz")).body
            await a.close()
            # a place is free again
            c = await connect_ws(app.port)
            hello = await recv(c)
            await c.close()
            await b.close()
            assert b'"clients"' in health
            return status, retry + body, text, hello
        finally:
            await app.stop()

    status, msg, text, hello = asyncio.run(asyncio.wait_for(main(), 60))
    assert status == 503 and "5" in msg and "max_clients" in msg
    samples = parse_prometheus(text)
    assert metric(samples, "egonorm_http_refused_total", reason="max_clients") == 1
    assert metric(samples, "egonorm_clients") == 2
    assert hello["type"] == "hello"


def test_repeat_filter_lets_a_burst_through_and_reports_the_rest() -> None:
    clock = FakeClock(0.0)
    f = RepeatFilter(interval=10.0, burst=3, clock=clock)

    def rec(msg: str, *args: object) -> logging.LogRecord:
        return logging.LogRecord("egonorm.x", logging.WARNING, __file__, 1, msg, args, None)

    passed = [f.filter(rec("client %d failed", i)) for i in range(1000)]
    assert sum(passed) == 3 and passed[:3] == [True] * 3
    assert f.filter(rec("another message"))  # another kind has its own budget
    clock.advance(10.0)
    r = rec("client %d failed", 1)
    assert f.filter(r)
    assert "(997 similar line(s) suppressed in the last 10 s)" in r.getMessage()


def test_loop_exception_handler_is_rate_limited(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock(0.0)
    handle = loop_exception_handler(10.0, 2, clock)
    loop = asyncio.new_event_loop()
    try:
        with caplog.at_level(logging.ERROR, logger="asyncio"):
            for _ in range(500):
                handle(loop, {"message": "socket.accept() out of system resource",
                              "exception": OSError(24, "Too many open files")})
            clock.advance(11.0)
            handle(loop, {"message": "socket.accept() out of system resource",
                          "exception": OSError(24, "Too many open files")})
    finally:
        loop.close()
    lines = [r for r in caplog.records if "accept" in r.getMessage()]
    assert len(lines) == 3 and "498 similar error(s) suppressed" in lines[-1].getMessage()


def test_long_url_path_is_404(tmp_path: Path) -> None:
    async def main() -> list[int]:
        app = await started(udp_config(tmp_path, avatars=AVATARS))
        try:
            out = []
            for n in (256, 300, 4000):
                out.append((await http(app.port, "GET", "/" + "a" * n)).status)
                out.append((await http(app.port, "GET", "/" + "/".join(["b" * 255] * 3))
                            ).status)
            return out
        finally:
            await app.stop()

    assert asyncio.run(asyncio.wait_for(main(), 60)) == [404] * 6


LIMIT = 40


def _low_fd_limit() -> None:
    resource.setrlimit(resource.RLIMIT_NOFILE, (LIMIT, LIMIT))


def test_running_out_of_file_descriptors(tmp_path: Path) -> None:
    """With few descriptors and a flood of connections, the log stays small and the client
    already connected keeps receiving poses."""
    cfg = replay_config(tmp_path, rate=1.0)
    log = tmp_path / "stderr.log"
    with open(log, "w") as err:
        proc, port = serve(cfg, "--log-level", "info", preexec=_low_fd_limit, stderr=err.fileno())

    async def client_and_flood() -> tuple[int, int]:
        ws = await connect_ws(port)
        await recv(ws)
        before = 0
        for _ in range(5):
            before += (await recv(ws))["type"] == "pose"
        flood = []
        for _ in range(2 * LIMIT):
            s = socket.socket()
            s.setblocking(False)
            try:
                s.connect(("127.0.0.1", port))
            except BlockingIOError:
                pass
            flood.append(s)
        await asyncio.sleep(2.5)  # the server keeps failing to accept during this time
        after = 0
        for _ in range(20):
            after += (await recv(ws, timeout=5))["type"] == "pose"
        for s in flood:
            s.close()
        ws.transport.abort()  # (its unread poses would make a closing handshake slow)
        return before, after

    try:
        before, after = asyncio.run(asyncio.wait_for(client_and_flood(), 60))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        end(proc)
    assert before == 5 and after == 20
    size = log.stat().st_size
    text = log.read_text()
    assert "Too many open files" in text  # the condition happened and was reported...
    assert size < 64 * 1024, size  # ...without thousands of tracebacks (1.6 MB before)
    assert text.count("Traceback") < 20
