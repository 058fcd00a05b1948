"""The ``egonorm`` command line: ``main(argv=None)``.

Each subcommand lives in its own ``cmd_<name>`` module exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Errors the user can fix (bad files,
bad options) print one clear line on stderr and exit with status 2, without a traceback.
Options are matched exactly (no abbreviations), and an option the command does not have
is reported as unknown, with the closest ones it has, before anything else is checked
(``--taget`` is "unknown option", not "--target is missing").
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import re
import sys
from collections.abc import Sequence

from egonorm_server.characters import CharacterFileError
from egonorm_server.errors import UserError

from egonorm_core.body import BodyParamsError
from egonorm_core.bvh import BvhError, UnitsError
from egonorm_core.character import CharacterError
from egonorm_core.humanoid import HumanoidMapError
from egonorm_core.skeleton import SkeletonError

#: errors a user can fix: printed as one line, exit status 2
USER_ERRORS = (UserError, BvhError, UnitsError, HumanoidMapError, SkeletonError, CharacterError,
               CharacterFileError, BodyParamsError, FileNotFoundError, IsADirectoryError,
               PermissionError, NotADirectoryError)

#: exit status when stdout's reader closed the pipe (128 + SIGPIPE, as a shell reports it)
BROKEN_PIPE_STATUS = 141

COMMANDS = ("retarget", "inspect", "characters", "serve", "send", "calibrate", "client",
            "bench", "evaluate", "calibrate_body", "relay")


_NUMBER = re.compile(r"^-\d|^-\.\d")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="egonorm", allow_abbrev=False,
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
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, allow_abbrev=False)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser | None:
    """The parser of ``command`` (None when there is no such command)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            found = action.choices.get(command)
            return found if isinstance(found, argparse.ArgumentParser) else None
    return None


def unknown_option(parser: argparse.ArgumentParser, argv: Sequence[str]) -> str | None:
    """The message for the first option in ``argv`` that its command does not have, or None.

    ``argv`` is the whole command line after ``egonorm``; a value such as ``-1`` is not an
    option, nor is anything after ``--``.
    """
    command = next((a for a in argv if not a.startswith("-")), None)
    sub = subparser(parser, command) if command else None
    if sub is None:
        return None
    known = set(sub._option_string_actions)
    for tok in argv[list(argv).index(command) + 1:] if command else ():
        if tok == "--":
            break
        if not tok.startswith("-") or tok == "-" or _NUMBER.match(tok):
            continue
        name = tok.split("=", 1)[0] if tok.startswith("--") else tok[:2]
        if name not in known:
            close = difflib.get_close_matches(name, sorted(known), n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(close)}?" if close else ""
            return f"unknown option {name}{hint}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = build_parser()
    words = list(argv) if argv is not None else sys.argv[1:]
    problem = unknown_option(parser, words)
    if problem is not None:
        command = next(a for a in words if not a.startswith("-"))
        sub = subparser(parser, command)
        assert sub is not None
        sub.error(problem)  # exits with status 2
    args = parser.parse_args(words)
    try:
        return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"egonorm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"egonorm {args.command}: error: out of memory (a BVH file's size is checked "
              "against --max-frames / --max-values where the command has them)",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"egonorm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (``egonorm inspect x.bvh | head``): not an error worth a
        # traceback; stdout goes to /dev/null so the interpreter's final flush is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return BROKEN_PIPE_STATUS


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
