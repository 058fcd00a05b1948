"""``egonorm bench core|e2e [--quick] [--json FILE]``: the benchmarks in ``benchmarks/``."""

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


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmark."""
    try:
        mod = importlib.import_module(f"benchmarks.{args.which}")
    except ModuleNotFoundError as exc:
        raise UserError(f"benchmark {args.which!r} is not available ({exc})") from None
    mod.run(quick=args.quick, json_path=args.json)
    return 0
