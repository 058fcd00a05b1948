"""``egonorm bench core|e2e [--quick] [--json FILE] [--clients N...] [--relays K]``: the
benchmarks in ``benchmarks/``."""

from __future__ import annotations

import argparse
import importlib

from egonorm_server.errors import UserError

NAME = "bench"
HELP = "run a benchmark (core: per-frame cost; e2e: datagram-to-client latency)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("which", choices=("core", "e2e"), help="which benchmark")
    p.add_argument("--quick", action="store_true", help="a short run (CI)")
    p.add_argument("--json", metavar="FILE", help="write the records as JSON")
    p.add_argument("--clients", type=int, nargs="+", metavar="N",
                   help="e2e: client counts (default 1 32 128; --quick 1 32)")
    p.add_argument("--relays", type=int, default=0, metavar="K",
                   help="e2e: also measure through a local nats-server and K relays")


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark."""
    try:
        mod = importlib.import_module(f"benchmarks.{args.which}")
    except ModuleNotFoundError as exc:
        raise UserError(f"benchmark {args.which!r} is not available ({exc})") from None
    if args.which != "e2e" and (args.clients or args.relays):
        raise UserError("--clients and --relays apply to the e2e benchmark only")
    if args.relays < 0 or any(n < 1 for n in args.clients or ()):
        raise UserError("--relays: expected K >= 0; --clients: expected counts >= 1")
    extra = {"client_counts": args.clients, "relays": args.relays} if args.which == "e2e" \
        else {}
    mod.run(quick=args.quick, json_path=args.json, **extra)
    return 0
