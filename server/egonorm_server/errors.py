"""Errors the user can fix; the CLI prints them as one line without a traceback."""

from collections.abc import Iterator
from contextlib import contextmanager


class UserError(Exception):
    """Bad input or configuration (the message names the file, key or value)."""


class ConfigError(UserError):
    """A configuration file is invalid (message: file, key, what was expected)."""


@contextmanager
def os_error_as(what: str) -> Iterator[None]:
    """Turn an OSError raised in the block into a :class:`UserError` ``"<what>: <reason>"``
    (``what`` names the key and the file or port, e.g. ``"outputs[0].path: cannot create
    take.bvh"``)."""
    try:
        yield
    except OSError as e:
        raise UserError(f"{what}: {e.strerror or e}") from None
