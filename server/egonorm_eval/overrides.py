"""Method-setting overrides from the command line: ``key=value`` and ``key=v1,v2,...``.

Values are typed like the :class:`~egonorm_core.methods.MethodSettings` field defaults; an
unknown key or a badly typed value raises a one-line :class:`UserError`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import fields
from typing import Any

from egonorm_server.errors import UserError

from egonorm_core.methods import MethodSettings


def _typed(key: str, text: str) -> Any:
    defaults = MethodSettings()
    typ = {f.name: type(getattr(defaults, f.name)) for f in fields(MethodSettings)}.get(key)
    if typ is None:
        raise UserError(f"setting {key!r}: unknown; valid: "
                        f"{', '.join(f.name for f in fields(MethodSettings))}")
    try:
        if typ is bool:
            if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(text)
            return text.lower() in ("true", "1", "yes")
        return typ(text)
    except ValueError:
        raise UserError(f"setting {key}={text!r}: expected a {typ.__name__}") from None


def parse_settings(pairs: Iterable[str]) -> dict[str, Any]:
    """``key=value`` strings -> MethodSettings overrides typed like the field defaults."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep:
            raise UserError(f"--settings {pair!r}: expected key=value")
        out[key.strip()] = _typed(key.strip(), text.strip())
    return out


def parse_sweep(pairs: Iterable[str]) -> dict[str, list[Any]]:
    """``key=v1,v2,...`` strings -> key -> typed values."""
    out: dict[str, list[Any]] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not text.strip():
            raise UserError(f"--sweep {pair!r}: expected key=v1,v2,...")
        out[key.strip()] = [_typed(key.strip(), v.strip()) for v in text.split(",")]
    return out
