"""The ``[server]`` table of the configuration: bind address, access, caps and limits.

Part of :mod:`egonorm_server.config` (which re-exports these names); every error is a
:class:`~egonorm_server.errors.ConfigError` naming the file, the key and the allowed range.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from egonorm_core.bvh_limits import DEFAULT_LIMITS, BvhLimits

from .config_reader import Reader
from .errors import ConfigError
from .paths import project_root

#: Environment variable holding the access token (overrides ``[server] token``).
TOKEN_ENV = "EGONORM_TOKEN"
#: Shortest accepted token.
MIN_TOKEN_LENGTH = 16
RETARGET_PLACES: tuple[str, ...] = ("auto", "loop", "thread")


@dataclass(frozen=True, slots=True)
class ServerConfig:
    """``[server]``.

    Attributes:
        host: bind address (default ``127.0.0.1``).
        port: TCP port of WebSocket + HTTP (default 8765; 0 picks a free one).
        token: access token, required when ``host`` is not loopback (None otherwise allowed).
        allowed_origins: browser origins accepted besides the server's own address
            (e.g. ``"http://studio.local:8765"``); a connection without Origin (a non-browser
            client) is always accepted (it still needs the token off loopback).
        max_message_bytes: largest WebSocket message a client may send (bigger: closed, 1009).
        max_datagram_bytes: largest UDP datagram decoded (bigger: dropped and counted).
        max_line_bytes: longest serial/text line decoded.
        stale_after_s: a source with no frame for this long is reported stale [s].
        max_clients: WebSocket clients served at once; more are refused (HTTP 503).
        max_position_m: frames with a position coordinate beyond this are dropped [m].
        allowed_hosts: host names accepted in the ``Host`` header on a loopback bind
            besides ``localhost``, loopback IP literals and the bind host.
        max_bvh_frames, max_bvh_joints, max_bvh_values: limits of the BVH files the server
            reads (performer skeletons, replayed files); see
            :class:`egonorm_core.bvh_limits.BvhLimits`.
        retarget_place: where retargeting runs: ``"auto"`` (measured at warm-up), ``"loop"``
            or ``"thread"`` (see :mod:`egonorm_server.pipeline`).
        web_root: directory of the browser viewer (default ``clients/web`` of the checkout).
    """

    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    allowed_origins: tuple[str, ...] = ()
    max_message_bytes: int = 65536
    max_datagram_bytes: int = 65507
    max_line_bytes: int = 65536
    stale_after_s: float = 1.0
    max_clients: int = 64
    max_position_m: float = 1000.0
    allowed_hosts: tuple[str, ...] = ()
    max_bvh_frames: int = 10_000_000
    max_bvh_joints: int = 4096
    max_bvh_values: int = 20_000_000
    retarget_place: str = "auto"
    web_root: Path = field(default_factory=lambda: project_root() / "clients" / "web")

    @property
    def bvh_limits(self) -> BvhLimits:
        """The limits of the BVH files the server reads (depth: the core's default)."""
        return BvhLimits(self.max_bvh_joints, DEFAULT_LIMITS.max_depth, self.max_bvh_frames,
                         self.max_bvh_values)


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP literals (``127.x.y.z``, ``::1``)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_bind(server: ServerConfig, where: str) -> None:
    """Refuse a non-loopback bind without a token (and any token that is too short)."""
    if server.token is not None and len(server.token) < MIN_TOKEN_LENGTH:
        raise ConfigError(f"{where}: server.token: expected at least {MIN_TOKEN_LENGTH} "
                          f"characters, got {len(server.token)}")
    if not is_loopback(server.host) and not server.token:
        raise ConfigError(
            f"{where}: server.host: {server.host!r} is not a loopback address, so a token is "
            f"required: set server.token or the environment variable {TOKEN_ENV} (at least "
            f"{MIN_TOKEN_LENGTH} characters)")


def server_section(r: Reader, base_dir: Path, env: Mapping[str, str],
                   resolve: Callable[[str, Path], Path]) -> ServerConfig:
    """The validated ``[server]`` table (``env``: where :data:`TOKEN_ENV` is read;
    ``resolve``: how a configured path is resolved)."""
    d = ServerConfig()
    token = env.get(TOKEN_ENV) or r.get("token", None)
    if token is not None and (not isinstance(token, str) or not token):
        raise r.fail("token", "a non-empty string", token)
    origins = r.get("allowed_origins", [])
    if not isinstance(origins, list) or not all(isinstance(o, str) and o for o in origins):
        raise r.fail("allowed_origins", "an array of origin strings like "
                     "'http://host:8765'", origins)
    hosts = r.get("allowed_hosts", [])
    if not isinstance(hosts, list) or not all(isinstance(h, str) and h for h in hosts):
        raise r.fail("allowed_hosts", "an array of host names like 'studio.local'", hosts)
    srv = ServerConfig(
        host=r.string("host", d.host),
        port=r.integer("port", d.port, 0, 65535),
        token=token,
        allowed_origins=tuple(o.rstrip("/").lower() for o in origins),
        max_message_bytes=r.integer("max_message_bytes", d.max_message_bytes, 256, 2**26),
        max_datagram_bytes=r.integer("max_datagram_bytes", d.max_datagram_bytes, 64, 65507),
        max_line_bytes=r.integer("max_line_bytes", d.max_line_bytes, 64, 2**24),
        stale_after_s=r.number("stale_after_s", d.stale_after_s, hi=3600.0),
        max_clients=r.integer("max_clients", d.max_clients, 1, 100_000),
        max_position_m=r.number("max_position_m", d.max_position_m, hi=1e6),
        allowed_hosts=tuple(h.lower() for h in hosts),
        max_bvh_frames=r.integer("max_bvh_frames", d.max_bvh_frames, 1, 10**9),
        max_bvh_joints=r.integer("max_bvh_joints", d.max_bvh_joints, 1, 10**6),
        max_bvh_values=r.integer("max_bvh_values", d.max_bvh_values, 1, 10**10),
        retarget_place=r.string("retarget_place", d.retarget_place, RETARGET_PLACES),
        web_root=r.path("web_root", base_dir, resolve, d.web_root),
    )
    return srv
