"""Validation of an avatar's method settings (``[avatars.settings]``) at load time.

Every setting is checked for its type (the type of its default in
:class:`~egonorm_core.methods.MethodSettings`: bool, int or float), finiteness and range
before it can reach a kernel: a string would end in a numba typing traceback, ``nan`` would
make every pose NaN and a huge ``swivel_steps`` would keep a performer's step (and the
server's shutdown) busy for hours. A setting without an entry in :data:`SETTING_RANGES`
(one added to the method later) must be a finite number in ``0..1e6``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from egonorm_core.methods import MethodSettings

from .config_reader import Reader
from .errors import ConfigError

#: Allowed range of each numeric setting (inclusive; units as in MethodSettings).
SETTING_RANGES: dict[str, tuple[float, float]] = {
    "importance_power": (0.0, 8.0),
    "proximity_eps": (1e-6, 1.0),
    "orientation_floor": (0.0, 1.0),
    "tau_floor": (0.0, 1.0),
    "swivel_steps": (0, 64),
    "swivel_step_rad": (0.0, math.pi),
    "clearance_keep": (0.0, 1.0),
    "filter_min_cutoff": (0.0, 1000.0),
    "filter_beta": (0.0, 1000.0),
    "filter_d_cutoff": (1e-3, 1000.0),
    "far_start": (0.0, 10.0),
    "far_end": (0.0, 10.0),
}
#: Range of a numeric setting not listed above.
DEFAULT_RANGE: tuple[float, float] = (0.0, 1e6)


def method_settings(r: Reader) -> MethodSettings:
    """The validated settings of the table ``r`` (its key path ends in ``.settings``).

    Raises:
        ConfigError: naming the file, ``avatars[i].settings.<key>`` and the allowed range.
    """
    values: dict[str, Any] = {}
    for f in dataclasses.fields(MethodSettings):
        if f.name not in r.table:
            continue
        default = f.default
        lo, hi = SETTING_RANGES.get(f.name, DEFAULT_RANGE)
        if isinstance(default, bool):
            values[f.name] = r.boolean(f.name)
        elif isinstance(default, int):
            values[f.name] = r.integer(f.name, lo=int(lo), hi=int(hi))
        else:
            values[f.name] = r.number(f.name, positive=False, lo=lo, hi=hi)
    try:
        return MethodSettings(**values)
    except (TypeError, ValueError) as e:  # a rule between settings (far_start <= far_end)
        raise ConfigError(f"{r.where}: {r.keypath}: expected consistent settings: "
                          f"{e}") from None


def settings_reader(where: str, keypath: str, raw: Mapping[str, Any]) -> Reader:
    """A reader of ``raw`` that refuses unknown setting names (listing the valid ones)."""
    return Reader(where, raw, keypath,
                  tuple(f.name for f in dataclasses.fields(MethodSettings)))
