"""``[cluster]``: the optional NATS scale-out's part of the configuration (the rest of the
file is :mod:`egonorm_server.config`), and the NATS URL check the CLI shares."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .config_reader import Reader
from .errors import UserError
from .nats_link import PREFIX_RE


@dataclass(frozen=True, slots=True)
class ClusterConfig:
    """``[cluster]``: the optional NATS scale-out (docs/operations.md, "Relays").

    Attributes:
        nats: NATS server URL(s), comma-separated (``nats://host:4222``); None (the
            default): no NATS, the server serves its own clients only.
        subject_prefix: subjects are ``<prefix>.frames.<performer>``, ``<prefix>.hello``
            (see :mod:`egonorm_server.nats_link`).
    """

    nats: str | None = None
    subject_prefix: str = "egonorm"


def check_nats_url(url: object, fail: Callable[[str, object], UserError]) -> str:
    """A NATS URL list (``nats://``, ``tls://``, ``ws://`` or ``wss://`` URLs, comma-separated);
    ``fail(expected, got)`` builds the error."""
    if not isinstance(url, str) or not url:
        raise fail("a NATS URL like 'nats://127.0.0.1:4222'", url)
    for part in url.split(","):
        scheme, sep, rest = part.strip().partition("://")
        if not sep or scheme not in ("nats", "tls", "ws", "wss") or not rest:
            raise fail("NATS URLs like 'nats://127.0.0.1:4222' (comma-separated)", url)
    return url


def parse_cluster(r: Reader) -> ClusterConfig:
    """The ``[cluster]`` table (``r`` reads it; errors name the key)."""
    d = ClusterConfig()
    url = r.get("nats", None)
    if url is not None:
        url = check_nats_url(url, lambda expected, got: r.fail("nats", expected, got))
    prefix = r.string("subject_prefix", d.subject_prefix)
    if not PREFIX_RE.match(prefix):
        raise r.fail("subject_prefix", "dot-separated tokens of A-Z a-z 0-9 _ -", prefix)
    return ClusterConfig(url, prefix)
