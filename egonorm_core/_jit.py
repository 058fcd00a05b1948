"""The one place numba options live.

``cache=True`` everywhere: a warm start loads compiled kernels from ``__pycache__`` instead
of compiling for seconds. ``nogil=True`` so the server may run a step in a worker thread.
``error_model="numpy"``: a division by zero gives inf/nan instead of raising
ZeroDivisionError inside a kernel; every division on the hot path is guarded explicitly, and
tests check that no NaN leaves a kernel. ``fastmath`` only with the flags that keep IEEE
NaN/inf semantics: ``contract`` (fused multiply-add), ``arcp`` (x / y as x * (1 / y)) and
``reassoc`` (sums reordered); they change results in the last bits only, and made
``egonorm bench core`` about 5 % faster. ``nnan``/``ninf`` (and so ``fastmath=True``) stay
off: they let the compiler assume no NaN/inf, which would defeat the guards.

Set ``NUMBA_DISABLE_JIT=1`` to run every kernel as plain Python (for coverage/debugging).

:func:`njit_inline` is for the small scalar helpers of the hot loops (closest points,
quaternion products, segment parameters, the IK's middle joint): numba inlines them into
each caller, which saves the call and the tuple returned through memory (``egonorm bench
core`` about 7 % faster) at the price of a longer cold compile.

:func:`compiled_entry` gives the compiled entry point of a kernel for one argument signature:
calling it skips the dispatcher's per-call type resolution of every argument (for the
per-frame kernel's four records ~2 us per call, a structref's type being resolved in Python).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

JIT_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy",
                               "fastmath": {"contract", "arcp", "reassoc"}}


def compiled_entry(kernel: Any, args: tuple[Any, ...]) -> Callable[..., Any] | None:
    """The compiled entry point of the jitted ``kernel`` for the types of ``args`` (it must
    have been called with such arguments), or None (not compiled for them, or the JIT off).

    The entry point unboxes its arguments as the signature says without checking their
    types: call it only with arguments of exactly those types (same dtypes, dimensions,
    layouts and record types), else call ``kernel``.
    """
    overloads = getattr(kernel, "overloads", None)
    if overloads is None:
        return None
    cres = overloads.get(tuple(numba.typeof(a) for a in args))
    # (numba's compile result; None from a numba without it: the dispatcher is used)
    return getattr(cres, "entry_point", None)


def njit(fn: F) -> F:
    """Compile ``fn`` in nopython mode with egonorm's options."""
    return numba.njit(**JIT_OPTIONS)(fn)  # type: ignore[no-any-return]


def njit_inline(fn: F) -> F:
    """As :func:`njit`, inlined into its callers at numba-IR level (small scalar helpers of
    the hot loops: no call, no tuple return through memory)."""
    return numba.njit(inline="always", **JIT_OPTIONS)(fn)  # type: ignore[no-any-return]
