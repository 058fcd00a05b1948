"""``egonorm relay --nats URL [--listen HOST:PORT]``: serve the server's clients protocol from
NATS (docs/operations.md, "Relays").

The listen address is ``--listen``, else ``127.0.0.1:8766`` with ``EGONORM_HOST`` and
``EGONORM_PORT`` replacing its parts (for containers, as for ``egonorm serve``). Off
loopback a token is required (``--token`` or ``EGONORM_TOKEN``, at least 16 characters), as
for ``egonorm serve``. SIGINT and SIGTERM stop the relay.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys

from egonorm_server.config import MIN_TOKEN_LENGTH, TOKEN_ENV, is_loopback
from egonorm_server.config_cluster import check_nats_url
from egonorm_server.errors import UserError
from egonorm_server.nats_link import DEFAULT_PREFIX, PREFIX_RE

from egonorm_cli.cmd_serve import HOST_ENV, PORT_ENV

NAME = "relay"
HELP = "serve WebSocket clients from a server's NATS feed (scale-out)"
DEFAULT_LISTEN = "127.0.0.1:8766"
DEFAULT_MAX_CLIENTS = 64
MAX_CLIENTS_LIMIT = 100_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("--nats", required=True, metavar="URL",
                   help="NATS server URL(s), comma-separated (nats://host:4222)")
    p.add_argument("--listen", default=None, metavar="HOST:PORT",
                   help=f"WebSocket/HTTP address (default {DEFAULT_LISTEN}, its parts "
                        "replaced by $EGONORM_HOST and $EGONORM_PORT)")
    p.add_argument("--prefix", default=DEFAULT_PREFIX,
                   help=f"NATS subject prefix, the server's [cluster] subject_prefix "
                        f"(default {DEFAULT_PREFIX})")
    p.add_argument("--max-clients", type=int, default=DEFAULT_MAX_CLIENTS, metavar="N",
                   help=f"WebSocket clients served at once, more are refused (default "
                        f"{DEFAULT_MAX_CLIENTS}, as the server's max_clients)")
    p.add_argument("--token", default=None,
                   help=f"client token (default ${TOKEN_ENV}); required off loopback")
    p.add_argument("--log-level", default="info",
                   choices=("debug", "info", "warning", "error"), help="logging level")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` for IPv6) into its parts."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UserError(f"--listen: expected HOST:PORT (port 0..65535), got {text!r}")
    return host.strip("[]"), int(port)


def resolve(args: argparse.Namespace) -> dict[str, object]:
    """The relay's keyword arguments from the options and the environment."""
    check_nats_url(args.nats, lambda expected, got: UserError(
        f"--nats: expected {expected}, got {got!r}"))
    if not PREFIX_RE.match(args.prefix):
        raise UserError(f"--prefix: expected dot-separated tokens of A-Z a-z 0-9 _ -, "
                        f"got {args.prefix!r}")
    host, port = parse_listen(args.listen or DEFAULT_LISTEN)
    if args.listen is None:  # containers: the same variables as egonorm serve
        host = os.environ.get(HOST_ENV) or host
        text = os.environ.get(PORT_ENV)
        if text:
            if not text.isdigit() or not 0 <= int(text) <= 65535:
                raise UserError(f"${PORT_ENV}: expected a port number, got {text!r}")
            port = int(text)
    if not 1 <= args.max_clients <= MAX_CLIENTS_LIMIT:
        raise UserError(f"--max-clients: expected 1..{MAX_CLIENTS_LIMIT}, got "
                        f"{args.max_clients}")
    token = args.token or os.environ.get(TOKEN_ENV) or None
    if token is not None and len(token) < MIN_TOKEN_LENGTH:
        raise UserError(f"--token: expected at least {MIN_TOKEN_LENGTH} characters")
    if not is_loopback(host) and token is None:
        raise UserError(f"--listen: {host!r} is not a loopback address, so a token is "
                        f"required: --token or ${TOKEN_ENV}")
    return {"url": args.nats, "host": host, "port": port, "prefix": args.prefix,
            "token": token, "max_clients": args.max_clients}


async def relay(options: dict[str, object]) -> int:
    """Run until SIGINT/SIGTERM."""
    from egonorm_server.relay import Relay

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    r = Relay(**options)  # type: ignore[arg-type]
    try:
        try:
            await r.start()
        except OSError as e:
            raise UserError(f"cannot listen on {options['host']}:{options['port']}: "
                            f"{e.strerror or e}") from None
        print(f"egonorm relay: clients at {r.url_ws} (NATS {options['url']}, prefix "
              f"{options['prefix']})", flush=True)
        await stop.wait()
    finally:
        await r.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("egonorm relay: stopped", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    """Start the relay in the foreground."""
    try:
        import nats  # noqa: F401
    except ImportError:
        raise UserError("the relay needs nats-py: pip install 'egonorm[cluster]'") from None
    options = resolve(args)
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    return asyncio.run(relay(options))
