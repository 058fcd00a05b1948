"""``egonorm serve [--config FILE] [--host H] [--port P]``: run the live server.

The bind host is, in order of precedence: ``--host``, the environment variable
``EGONORM_HOST`` (for containers), ``[server] host``; the port likewise ``--port``,
``EGONORM_PORT``, ``[server] port``; ``EGONORM_NATS`` replaces ``[cluster] nats``. A non-
loopback host needs a token (``[server] token`` or ``EGONORM_TOKEN``). SIGINT and SIGTERM
stop the server gracefully: sources stop, recordings are closed with their final frame
count.

``--check`` reads and checks the configuration (files, ports, characters, settings; see
:mod:`egonorm_server.config_check`) without starting: it prints one line per problem on
stderr and exits 2, or a summary on stdout and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import os
import resource
import signal
import sys
from pathlib import Path

from egonorm_server import lograte
from egonorm_server.app import App, url_host
from egonorm_server.characters import CharacterFileError
from egonorm_server.config import Config, default_config_path, load_config
from egonorm_server.config_check import check_config
from egonorm_server.config_cluster import check_nats_url
from egonorm_server.errors import UserError

from egonorm_core.character import CharacterError

NAME = "serve"
HELP = "run the live server: sources -> retargeting -> WebSocket viewer, VMC, BVH"

HOST_ENV = "EGONORM_HOST"
#: the TCP port when ``--port`` is not given (containers: the HEALTHCHECK reads it too)
PORT_ENV = "EGONORM_PORT"
#: NATS URL(s) overriding ``[cluster] nats`` (containers)
NATS_ENV = "EGONORM_NATS"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("--config", "-c", type=Path, default=default_config_path(),
                   help="server configuration (default: configs/default.toml)")
    p.add_argument("--host", default=None,
                   help=f"bind address (default: ${HOST_ENV}, else the config's)")
    p.add_argument("--port", type=int, default=None, help="TCP port (0: any free port)")
    p.add_argument("--log-level", default="info",
                   choices=("debug", "info", "warning", "error"), help="logging level")
    p.add_argument("--check", action="store_true",
                   help="check the configuration (files, ports, characters, settings) and "
                        "exit: 0 when it is fine, 2 with one line per problem")


def resolve(args: argparse.Namespace) -> Config:
    """The configuration with the command-line and environment overrides applied."""
    cfg = load_config(args.config)
    host = args.host or os.environ.get(HOST_ENV) or None
    port = args.port
    if port is None and os.environ.get(PORT_ENV):
        text = os.environ[PORT_ENV]
        if not text.isdigit():
            raise UserError(f"${PORT_ENV}: expected a port number, got {text!r}")
        port = int(text)
    if port is not None and not 0 <= port <= 65535:
        raise UserError(f"--port / ${PORT_ENV}: expected 0..65535, got {port}")
    nats = os.environ.get(NATS_ENV)
    if nats:
        check_nats_url(nats, lambda expected, got: UserError(
            f"${NATS_ENV}: expected {expected}, got {got!r}"))
        cfg = dataclasses.replace(cfg, cluster=dataclasses.replace(cfg.cluster, nats=nats))
    return cfg.with_overrides(host=host, port=port)


async def serve(cfg: Config) -> int:
    """Run until SIGINT/SIGTERM; returns the exit status."""
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(lograte.loop_exception_handler())
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    app = App(cfg)
    try:
        try:
            await app.start()  # a file or port it cannot use is a UserError naming it
        except (CharacterFileError, CharacterError) as e:
            raise UserError(str(e)) from None
        print(f"egonorm: viewer at {app.url}", flush=True)
        if cfg.server.token:
            print("egonorm: clients need the token (?token=... or Authorization: Bearer)",
                  flush=True)
        elif app.token_file is not None:
            print(f"egonorm: control token in {app.token_file}", flush=True)
        for name, (host, port) in app.source_addresses.items():
            print(f"egonorm: performer {name} listening on udp {host}:{port}", flush=True)
        await stop.wait()
    finally:
        await app.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("egonorm: stopped", flush=True)
    return 0


def raise_fd_limit() -> None:
    """Raise the soft limit of open files to the hard limit (each client is a descriptor)."""
    try:
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        if hard == resource.RLIM_INFINITY or hard > soft:
            resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, 1 << 20), hard))
    except (OSError, ValueError):
        pass


def check(args: argparse.Namespace) -> int:
    """``--check``: report every problem of the configuration; 0 when there is none."""
    where = str(args.config)
    try:
        cfg = resolve(args)
    except UserError as e:
        print(str(e).splitlines()[0], file=sys.stderr)
        return 2
    res = check_config(cfg)
    for line in res.problems:
        print(f"{where}: {line}", file=sys.stderr)
    for line in res.notes:
        print(f"{where}: note: {line}")
    if not res.ok:
        print(f"{where}: {len(res.problems)} problem(s)", file=sys.stderr)
        return 2
    host, port = cfg.server.host, cfg.server.port
    at = f"http://{url_host(host)}:{port}/" if port else f"a free port on {host}"
    print(f"{where}: ok: {len(cfg.performers)} performer(s), {len(cfg.avatars)} avatar(s), "
          f"{len(cfg.outputs)} output(s); the viewer would be at {at}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Start the server in the foreground (or only check its configuration)."""
    if args.check:
        return check(args)
    cfg = resolve(args)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s"))
    lograte.install(handler)
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), handlers=[handler])
    raise_fd_limit()
    logging.getLogger("websockets").setLevel(logging.WARNING)
    return asyncio.run(serve(cfg))
