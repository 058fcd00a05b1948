"""The ``egonorm`` command line: ``main(argv=None)``.

Each subcommand lives in its own ``cmd_<name>`` module exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Errors the user can fix (bad files,
bad options) print one clear line on stderr and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from egonorm_server.characters import CharacterFileError
from egonorm_server.errors import UserError

from egonorm_core.body import BodyParamsError
from egonorm_core.bvh import BvhError
from egonorm_core.character import CharacterError
from egonorm_core.humanoid import HumanoidMapError
from egonorm_core.skeleton import SkeletonError

#: errors a user can fix: printed as one line, exit status 2
USER_ERRORS = (UserError, BvhError, HumanoidMapError, SkeletonError, CharacterError,
               CharacterFileError, BodyParamsError, FileNotFoundError, IsADirectoryError,
               PermissionError, NotADirectoryError)

COMMANDS = ("retarget", "inspect", "characters", "serve", "send", "calibrate", "client",
            "bench", "evaluate", "calibrate_body", "relay")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="egonorm",
        description="Real-time retargeting that keeps self-contact (egocentric normalization).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"egonorm_cli.cmd_{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"egonorm_cli.cmd_{name}":
                continue
            raise
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"egonorm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"egonorm {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
