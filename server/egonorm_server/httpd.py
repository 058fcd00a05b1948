"""HTTP on the WebSocket port (websockets' ``process_request`` hook) and the access checks.

Routes:

- ``GET /healthz``: 200, JSON ``{"status": "ok", "uptime_s", "sources", "clients", ...}``.
- ``GET /metrics``: Prometheus text (``text/plain; version=0.0.4``).
- Off loopback both need the token (``?token=`` or ``Authorization: Bearer``; Prometheus'
  ``authorization`` setting); without it ``/healthz`` answers only ``{"status": "ok"}``
  (enough for a liveness probe) and ``/metrics`` 401, so client addresses and traffic
  figures are not shown to the network.
- ``POST /control/calibrate?performer=NAME`` with ``Authorization: Bearer <token>``:
  re-capture that performer's calibration pose from its current frame (see app).
- ``POST /control/calibrate-body?performer=NAME&seconds=S`` (same token): record S seconds
  of the performer and fit its body model from the touches in them (docs/calibration.md);
  answers when the fit is in use (200), 409 when the recording had no holds or the fit was
  refused.
- ``GET /``, ``GET /<file>``: the viewer from ``web_root`` (``/`` is ``index.html``);
  ``/node_modules/three/...`` is served from ``web_root/node_modules/three`` so the viewer
  works offline; other ``node_modules`` paths, dot-files, ``..``, NUL, backslashes and
  symlinks leaving ``web_root`` are refused (404).
- ``GET /avatars/index.json``: ``{stream: {"url", "kind", "nodes"}}`` for every avatar read
  from a VRM/glTF file (``kind`` ``vrm1``/``vrm0``/``gltf``; ``nodes`` the glTF node index
  of each skeleton joint, in the stream's joint order); ``GET /avatars/<stream>/<file>``
  that file. Only those files are served, under the same rule as ``/metrics`` (loopback, or
  the token off loopback): a user's avatar is theirs.
- ``/node_modules/@pixiv/three-vrm/...`` is served like three (the VRM loader).
- A WebSocket upgrade on ``/`` or ``/ws``: checked here, then handed to the hub.

Access rules:

- Origin: a handshake without ``Origin`` (a non-browser client) passes; otherwise the
  Origin must be in ``allowed_origins`` or be the server's own address
  (``http://127.0.0.1:PORT``, ``http://localhost:PORT``, ``http://[::1]:PORT`` on a loopback
  bind, ``http://HOST:PORT`` for a named bind host); on a non-loopback bind also the page's
  own ``Host`` (the token is required there, so a DNS-rebinding page still gets nothing).
- WebSocket token: required whenever the server has a configured token (always off
  loopback): ``?token=`` in the URL or ``Authorization: Bearer``; compared in constant time.
- Control token: the configured token, else a per-run random token only accepted from a
  loopback peer (the app writes it to a 0600 file beside the config).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import urllib.parse
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path
from typing import Any

from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from .config import is_loopback
from .metrics import Metrics

CONTENT_TYPES: dict[str, str] = {
    ".html": "text/html; charset=utf-8", ".htm": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8", ".mjs": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8", ".json": "application/json",
    ".map": "application/json", ".png": "image/png", ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg", ".gif": "image/gif", ".svg": "image/svg+xml",
    ".ico": "image/x-icon", ".wasm": "application/wasm", ".txt": "text/plain; charset=utf-8",
    ".md": "text/plain; charset=utf-8", ".bvh": "text/plain; charset=utf-8",
    ".glb": "model/gltf-binary", ".gltf": "model/gltf+json", ".woff2": "font/woff2",
    ".vrm": "model/gltf-binary",
}
#: npm packages under ``web_root/node_modules`` the viewer may load
SERVED_PACKAGES: tuple[tuple[str, ...], ...] = (("three",), ("@pixiv", "three-vrm"))
MAX_STATIC_BYTES = 32 * 2**20
MAX_AVATAR_BYTES = 512 * 2**20

Control = Callable[[str], Awaitable[dict[str, Any]]]
ControlBody = Callable[[str, float], Awaitable[dict[str, Any]]]


@dataclass(frozen=True)
class AvatarFile:
    """An avatar's model file for the viewer: path, kind and the joint -> node indices."""

    path: Path
    kind: str
    nodes: tuple[int, ...]


def response(status: int, body: bytes | str, content_type: str = "text/plain; charset=utf-8",
             extra: tuple[tuple[str, str], ...] = ()) -> Response:
    """An HTTP response (the connection closes after it, as websockets does)."""
    data = body.encode() if isinstance(body, str) else body
    st = HTTPStatus(status)
    headers = Headers([("Content-Type", content_type), ("Content-Length", str(len(data))),
                       ("Cache-Control", "no-cache"), ("X-Content-Type-Options", "nosniff"),
                       ("Connection", "close"), *extra])
    return Response(st.value, st.phrase, headers, data)


def json_response(status: int, obj: Any) -> Response:
    """A JSON response."""
    return response(status, json.dumps(obj, indent=1) + "\n", "application/json")


def resolve_static(root: Path, url_path: str) -> Path | None:
    """The file under ``root`` a URL path names, or None when refused or missing."""
    path = urllib.parse.unquote(urllib.parse.urlsplit(url_path).path, errors="strict")
    if "\x00" in path or "\\" in path:
        return None
    parts = [p for p in path.split("/") if p not in ("", ".")]
    if any(p == ".." or p.startswith(".") for p in parts):
        return None
    if parts and parts[0] == "node_modules" and not any(
            tuple(parts[1:1 + len(pkg)]) == pkg and len(parts) > 1 + len(pkg)
            for pkg in SERVED_PACKAGES):
        return None
    base = root.resolve()
    target = base.joinpath(*parts) if parts else base
    try:
        real = target.resolve()
    except (OSError, RuntimeError):
        return None
    if not real.is_relative_to(base):
        return None
    if real.is_dir():
        real = real / "index.html"
    return real if real.is_file() else None


def bearer(headers: Headers) -> str | None:
    """The token of an ``Authorization: Bearer`` header."""
    auth = headers.get("Authorization")
    if auth and auth[:7].lower() == "bearer ":
        return auth[7:].strip()
    return None


def token_ok(given: str | None, expected: str | None) -> bool:
    """Constant-time token comparison (False when either is missing)."""
    if not given or not expected:
        return False
    return hmac.compare_digest(given.encode(), expected.encode())


class HttpRoutes:
    """The ``process_request`` hook.

    Args:
        web_root: the viewer's directory.
        metrics: rendered at ``/metrics``.
        health: returns the ``/healthz`` JSON body.
        control: ``await control(performer)`` recalibrates (KeyError: unknown performer,
            LookupError / ValueError: not possible now, with a message).
        control_body: ``await control_body(performer, seconds)`` records and fits the
            performer's body (same errors); None: the route answers 400.
        host: the bind host.
        ws_token: token WebSocket clients must present (None: none needed).
        control_token: token the control endpoint needs.
        control_loopback_only: accept control requests only from loopback peers.
        allowed_origins: extra browser origins (lower case, no trailing slash).
        avatar_files: stream name -> its model file (see ``/avatars/`` above).
    """

    def __init__(self, *, web_root: Path, metrics: Metrics,
                 health: Callable[[], dict[str, Any]], control: Control, host: str,
                 ws_token: str | None, control_token: str, control_loopback_only: bool,
                 allowed_origins: tuple[str, ...] = (),
                 avatar_files: Mapping[str, AvatarFile] | None = None,
                 control_body: ControlBody | None = None) -> None:
        self.web_root = web_root
        self.metrics = metrics
        self.health = health
        self.control = control
        self.control_body = control_body
        self.host = host
        self.ws_token = ws_token
        self.control_token = control_token
        self.control_loopback_only = control_loopback_only
        self.allowed_origins = set(allowed_origins)
        self.avatar_files = dict(avatar_files or {})
        self.port = 0
        self.rejected: dict[str, int] = {}

    def set_port(self, port: int) -> None:
        """The bound port (known only after listening; the same-origin check needs it)."""
        self.port = port

    def own_origins(self) -> set[str]:
        """Origins of pages served by this server itself."""
        p = self.port
        if is_loopback(self.host):
            return {f"http://127.0.0.1:{p}", f"http://localhost:{p}", f"http://[::1]:{p}",
                    f"http://{self.host.lower()}:{p}"}
        if self.host in ("0.0.0.0", "::", ""):
            return set()
        return {f"http://{self.host.lower()}:{p}"}

    def origin_ok(self, request: Request) -> bool:
        """The Origin rule of the module docstring."""
        origin = request.headers.get("Origin")
        if origin is None:
            return True
        o = origin.strip().rstrip("/").lower()
        if o in self.allowed_origins or o in self.own_origins():
            return True
        host = request.headers.get("Host")
        return not is_loopback(self.host) and host is not None and o == f"http://{host.lower()}"

    def _reject(self, why: str, status: int, text: str) -> Response:
        self.rejected[why] = self.rejected.get(why, 0) + 1
        return response(status, text + "\n")

    async def process_request(self, connection: ServerConnection, request: Request
                              ) -> Response | None:
        """Answer HTTP requests; return None to let a checked WebSocket handshake go on."""
        method = getattr(request, "method", "GET")
        split = urllib.parse.urlsplit(request.path)
        path = split.path
        query = urllib.parse.parse_qs(split.query)
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if upgrade:
            if method != "GET" or path not in ("/", "/ws"):
                return self._reject("path", 404, "no WebSocket endpoint here (use /ws)")
            if not self.origin_ok(request):
                return self._reject("origin", 403, "origin not allowed")
            if self.ws_token is not None:
                given = query.get("token", [None])[0] or bearer(request.headers)
                if not token_ok(given, self.ws_token):
                    return self._reject("token", 401, "token required")
            return None
        if path in ("/control/calibrate", "/control/calibrate-body"):
            if method != "POST":
                return response(405, "use POST\n", extra=(("Allow", "POST"),))
            return await self._calibrate(connection, request, query,
                                         body=path.endswith("-body"))
        if method != "GET":
            return response(405, "method not allowed\n", extra=(("Allow", "GET"),))
        authorized = is_loopback(self.host) or token_ok(
            query.get("token", [None])[0] or bearer(request.headers), self.ws_token)
        if path.startswith("/avatars/"):
            if not authorized:
                return self._reject("avatar_token", 401, "token required")
            return await self._avatar(path)
        if path in ("/healthz", "/metrics"):
            if path == "/healthz":
                return json_response(200, self.health() if authorized else {"status": "ok"})
            if not authorized:
                return self._reject("metrics_token", 401, "token required")
            return response(200, self.metrics.render(), "text/plain; version=0.0.4; "
                                                        "charset=utf-8")
        try:
            file = resolve_static(self.web_root, request.path)
        except UnicodeDecodeError:
            file = None
        if file is None:
            return response(404, "not found\n")
        try:
            data = await asyncio.to_thread(_read_capped, file)
        except OSError:
            return response(404, "not found\n")
        ctype = CONTENT_TYPES.get(file.suffix.lower(), "application/octet-stream")
        return response(200, data, ctype)

    def avatar_url(self, stream: str) -> str:
        """Where the viewer fetches ``stream``'s model file."""
        f = self.avatar_files[stream]
        return (f"/avatars/{urllib.parse.quote(stream, safe='')}/"
                f"{urllib.parse.quote(f.path.name, safe='')}")

    async def _avatar(self, path: str) -> Response:
        if path == "/avatars/index.json":
            return json_response(200, {s: {"url": self.avatar_url(s), "kind": f.kind,
                                           "nodes": list(f.nodes)}
                                       for s, f in self.avatar_files.items()})
        parts = path.split("/")
        stream = urllib.parse.unquote(parts[2]) if len(parts) == 4 else ""
        f = self.avatar_files.get(stream)
        if f is None or self.avatar_url(stream) != path:
            return response(404, "not found\n")
        try:
            data = await asyncio.to_thread(_read_capped, f.path, MAX_AVATAR_BYTES)
        except OSError:
            return response(404, "not found\n")
        return response(200, data, CONTENT_TYPES.get(f.path.suffix.lower(),
                                                     "application/octet-stream"))

    async def _calibrate(self, connection: ServerConnection, request: Request,
                         query: dict[str, list[str]], body: bool = False) -> Response:
        peer = connection.remote_address
        if self.control_loopback_only and not (peer and is_loopback(str(peer[0]))):
            return self._reject("control_peer", 403, "control requests only from loopback")
        if not token_ok(bearer(request.headers), self.control_token):
            return self._reject("control_token", 401, "Authorization: Bearer <token> required")
        names = query.get("performer", [])
        if len(names) != 1 or not names[0]:
            return json_response(400, {"error": "expected ?performer=NAME"})
        try:
            if body:
                seconds = _seconds(query)
                if seconds is None or self.control_body is None:
                    return json_response(400, {"error": "expected ?performer=NAME&seconds=S"})
                result = await self.control_body(names[0], seconds)
            else:
                result = await self.control(names[0])
        except KeyError as e:
            return json_response(404, {"error": str(e.args[0]) if e.args else str(e)})
        except (LookupError, ValueError) as e:
            return json_response(409, {"error": str(e)})
        return json_response(200, result)


def _seconds(query: dict[str, list[str]]) -> float | None:
    values = query.get("seconds", [])
    try:
        return float(values[0]) if len(values) == 1 else None
    except ValueError:
        return None


def _read_capped(path: Path, cap: int = MAX_STATIC_BYTES) -> bytes:
    if path.stat().st_size > cap:
        raise OSError("file too large")
    return path.read_bytes()
