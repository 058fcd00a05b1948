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

The on-disk cache is keyed by the kernel sources as a whole (:data:`CACHE_KEY`): numba's
own index checks only the file that defines each function, so after an edit of one module
(say ``geometry.py``) a cached caller in another (``pair.py``) kept running the old callee
with no sign of it. Every kernel is therefore cached in ``numba-<CACHE_KEY>`` under
``egonorm_core/__pycache__`` (or under ``$NUMBA_CACHE_DIR/egonorm`` when that is set, as in
the Docker image): any change to a module that defines kernels recompiles them all once.
numba has no per-function cache directory, so :func:`njit` sets ``numba.config.CACHE_DIR``
while it decorates and puts the caller's value back.

:func:`njit_inline` is for the small scalar helpers of the hot loops (closest points,
quaternion products, segment parameters, the IK's middle joint): numba inlines them into
each caller, which saves the call and the tuple returned through memory (``egonorm bench
core`` about 7 % faster) at the price of a longer cold compile.

:func:`compiled_entry` gives the compiled entry point of a kernel for one argument signature:
calling it skips the dispatcher's per-call type resolution of every argument (for the
per-frame kernel's four records ~2 us per call, a structref's type being resolved in Python).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

JIT_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy",
                               "fastmath": {"contract", "arcp", "reassoc"}}


def source_key(paths: Iterable[Path]) -> str:
    """12 hex digits of the SHA-1 of the files' names and contents, in the order given."""
    h = hashlib.sha1()
    for path in paths:
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:12]


def kernel_sources() -> list[Path]:
    """The modules of this package that define kernels (they import this one), sorted."""
    here = Path(__file__).resolve().parent
    return sorted(p for p in here.glob("*.py")
                  if p.name == "_jit.py" or "from ._jit import" in p.read_text(encoding="utf-8"))


#: the key of the kernel cache's directory (see the module docstring)
CACHE_KEY = source_key(kernel_sources())


@contextmanager
def _kernel_cache_dir() -> Iterator[None]:
    config: Any = numba.config
    user = config.CACHE_DIR
    base = Path(user) / "egonorm" if user else Path(__file__).resolve().parent / "__pycache__"
    config.CACHE_DIR = str(base / f"numba-{CACHE_KEY}")
    try:
        yield
    finally:
        config.CACHE_DIR = user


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
    """Compile ``fn`` in nopython mode with egonorm's options, cached under
    :data:`CACHE_KEY`."""
    with _kernel_cache_dir():
        return numba.njit(**JIT_OPTIONS)(fn)  # type: ignore[no-any-return]


def njit_inline(fn: F) -> F:
    """As :func:`njit`, inlined into its callers at numba-IR level (small scalar helpers of
    the hot loops: no call, no tuple return through memory)."""
    with _kernel_cache_dir():
        return numba.njit(inline="always", **JIT_OPTIONS)(fn)  # type: ignore[no-any-return]
