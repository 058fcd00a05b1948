"""Class 7: on a loopback bind, /healthz, /metrics, the control request and the WebSocket
refuse a Host header that does not name this server (a DNS-rebinding page sends its own
site's name); localhost, loopback literals, the bind host and ``allowed_hosts`` pass."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from egonorm_server.httpd import host_name
from live_helpers import http, metric, parse_prometheus, started, udp_config

AVATARS = [{"name": "child", "character": "child", "method": "copy"}]
PATHS = ("/healthz", "/metrics")


def handshake(port: int, host: str | None) -> bytes:
    lines = ["GET /ws HTTP/1.1", "Upgrade: websocket", "Connection: Upgrade",
             "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13"]
    if host is not None:
        lines.insert(1, f"Host: {host}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


async def status(port: int, path: str, host: str | None) -> int:
    raw = handshake(port, host) if path == "/ws" else (
        f"GET {path} HTTP/1.1\r\n" + (f"Host: {host}\r\n" if host is not None else "")
        + "\r\n").encode()
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(raw)
    await writer.drain()
    line = await asyncio.wait_for(reader.readline(), 10)
    writer.close()
    return int(line.split()[1])


def test_host_header_check(tmp_path: Path) -> None:
    async def main() -> tuple[dict[tuple[str, str | None], int], str]:
        app = await started(udp_config(tmp_path, avatars=AVATARS,
                                       server={"allowed_hosts": ["Studio.Local"]}))
        p = app.port
        hosts = [f"127.0.0.1:{p}", f"localhost:{p}", f"[::1]:{p}", "LOCALHOST", f"127.0.0.2:{p}",
                 f"studio.local:{p}", None, f"evil.example:{p}", "evil.example",
                 f"localhost.evil.example:{p}", f"127.0.0.1.nip.io:{p}", "[::2]"]
        try:
            out = {}
            for path in (*PATHS, "/ws", "/control/calibrate"):
                for h in hosts:
                    if path == "/control/calibrate":
                        continue
                    out[(path, h)] = await status(p, path, h)
            r = await http(p, "POST", "", raw=b"POST /control/calibrate?performer=p HTTP/1.1"
                           b"\r\nHost: evil.example\r\nContent-Length: 0\r\n\r\n")
            out[("/healthz", "twice")] = (await http(p, "GET", "/healthz",
                                                     {"Host": "127.0.0.1"})).status
            out[("/control/calibrate", "evil.example")] = r.status
            out[("/", "evil.example")] = await status(p, "/", "evil.example")
            text = (await http(p, "GET", "/metrics")).body.decode()
            return out, text
        finally:
            await app.stop()

    out, text = asyncio.run(asyncio.wait_for(main(), 60))
    good = {"127.0.0.1", "localhost", "[::1]", "LOCALHOST", "127.0.0.2", "studio.local",
            None}
    for (path, h), st in out.items():
        if path in ("/control/calibrate", "/") or h == "twice":
            continue
        name = None if h is None else h.rsplit(":", 1)[0] if not h.startswith("[") or "]:" in h \
            else h
        accepted = name in good or h in good
        expected = (101 if path == "/ws" else 200) if accepted else 403
        assert st == expected, (path, h, st)
    assert out[("/control/calibrate", "evil.example")] == 403
    assert out[("/healthz", "twice")] == 403  # two Host headers: refused, not a 500
    assert out[("/", "evil.example")] == 200  # the viewer's public files are not guarded
    refused = metric(parse_prometheus(text), "egonorm_http_refused_total", reason="host")
    assert refused == 3 * 5 + 2


@pytest.mark.parametrize(("header", "name"), [
    ("127.0.0.1:8765", "127.0.0.1"), ("[::1]:8765", "::1"), ("[::1]", "::1"),
    ("LocalHost.", "localhost"), ("evil.example:80", "evil.example"), ("::1", "::1"),
])
def test_host_name(header: str, name: str) -> None:
    assert host_name(header) == name


def test_no_host_check_off_loopback(tmp_path: Path) -> None:
    """Off loopback the token guards the private pages (the Host check would only break
    clients reaching the server by an address it does not know)."""
    async def main() -> int:
        cfg = udp_config(tmp_path, avatars=AVATARS,
                         server={"host": "0.0.0.0", "token": "t" * 20})
        app = await started(cfg)
        try:
            return await status(app.port, "/healthz", "evil.example")
        finally:
            await app.stop()

    assert asyncio.run(asyncio.wait_for(main(), 60)) == 200
