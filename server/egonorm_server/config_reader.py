"""Typed access to parsed TOML tables for :mod:`egonorm_server.config`.

Every accessor raises :class:`~egonorm_server.errors.ConfigError` with the file, the key path
(``avatars[1].method``) and what was expected; unknown keys are refused when the reader is
made.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .errors import ConfigError

#: marks a key without a default
REQUIRED = object()


def number_range(positive: bool, lo: float, hi: float) -> str:
    """The text of an allowed range of :meth:`Reader.number` (``a number in (0, 100]``)."""
    if positive and lo <= 0:
        return "a positive number" if math.isinf(hi) else f"a number in (0, {hi:g}]"
    if math.isinf(lo) and math.isinf(hi):
        return "a finite number"
    if math.isinf(hi):
        return f"a number >= {lo:g}"
    return f"a number in [{lo:g}, {hi:g}]"


class Reader:
    """Typed access to one TOML table with errors naming file, key path and expectation."""

    def __init__(self, where: str, table: Mapping[str, Any], keypath: str,
                 allowed: tuple[str, ...]) -> None:
        self.where, self.table, self.keypath = where, table, keypath
        unknown = sorted(k for k in table if k not in allowed)
        if unknown:
            raise ConfigError(f"{where}: {self._key(unknown[0])}: unknown key; valid keys are: "
                              f"{', '.join(allowed)}")

    def _key(self, key: str) -> str:
        return f"{self.keypath}.{key}" if self.keypath else key

    def fail(self, key: str, expected: str, got: Any = REQUIRED) -> ConfigError:
        tail = "" if got is REQUIRED else f", got {got!r}"
        return ConfigError(f"{self.where}: {self._key(key)}: expected {expected}{tail}")

    def get(self, key: str, default: Any = REQUIRED) -> Any:
        if key in self.table:
            return self.table[key]
        if default is REQUIRED:
            raise ConfigError(f"{self.where}: {self._key(key)}: missing (required)")
        return default

    def string(self, key: str, default: Any = REQUIRED, choices: tuple[str, ...] = ()) -> Any:
        v = self.get(key, default)
        if v is default and default is not REQUIRED:
            return v
        if not isinstance(v, str) or not v:
            raise self.fail(key, "a non-empty string", v)
        if choices and v not in choices:
            raise self.fail(key, f"one of {', '.join(map(repr, choices))}", v)
        return v

    def integer(self, key: str, default: Any = REQUIRED, lo: int = 0,
                hi: int = 2**31 - 1) -> int:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.fail(key, f"an integer in {lo}..{hi}", v)
        return v

    def number(self, key: str, default: Any = REQUIRED, positive: bool = True,
               lo: float = -math.inf, hi: float = math.inf) -> float:
        """A finite number (an integer is accepted), > 0 when ``positive``, in ``lo..hi``."""
        v = self.get(key, default)
        ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
        if not ok or (positive and v <= 0) or not lo <= v <= hi:
            raise self.fail(key, number_range(positive, lo, hi), v)
        return float(v)

    def boolean(self, key: str, default: Any = REQUIRED) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, "true or false", v)
        return v

    def path(self, key: str, base_dir: Path, resolve: Callable[[str, Path], Path],
             default: Any = REQUIRED) -> Path:
        v = self.string(key, default)
        if isinstance(v, Path):
            return v
        try:
            return resolve(v, base_dir)
        except ValueError as e:
            raise self.fail(key, f"a file path ({e})") from None

    def sub(self, key: str, allowed: tuple[str, ...], default: Any = REQUIRED) -> Reader:
        v = self.get(key, default)
        if not isinstance(v, dict):
            raise self.fail(key, "a table", v)
        return Reader(self.where, v, self._key(key), allowed)

    def tables(self, key: str) -> list[dict[str, Any]]:
        v = self.get(key, [])
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            raise self.fail(key, f"an array of tables ([[{key}]])", v)
        return v
