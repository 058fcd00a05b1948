"""Child processes that a test always ends, even when it fails half-way.

``with reaped(subprocess.Popen(...)) as proc:`` terminates the process on the way out (and
kills it after ``grace`` seconds), so a failing assertion never leaves a server or client
running after the test. Importable from every test folder (``tests/`` is on ``sys.path``
through its conftest).
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TypeVar

P = TypeVar("P", bound=subprocess.Popen)  # type: ignore[type-arg]


def end(proc: subprocess.Popen, grace: float = 10.0) -> None:  # type: ignore[type-arg]
    """SIGTERM, then SIGKILL after ``grace`` seconds; waits until the process is gone."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for stream in (proc.stdout, proc.stderr, proc.stdin):
        if stream is not None:
            stream.close()


@contextmanager
def reaped(proc: P, grace: float = 10.0) -> Iterator[P]:
    """``proc``, ended by :func:`end` when the block exits (normally or not)."""
    try:
        yield proc
    finally:
        end(proc, grace)
