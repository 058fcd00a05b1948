"""The kernel cache is keyed by every kernel module's source (egonorm_core._jit): an edit of
one module recompiles the kernels of the others that call it."""

from __future__ import annotations

from pathlib import Path

import numba
import pytest

from egonorm_core import _jit


def test_the_key_follows_any_kernel_module(tmp_path: Path) -> None:
    a, b = tmp_path / "geometry.py", tmp_path / "pair.py"
    a.write_text("X = 1\n")
    b.write_text("from ._jit import njit\n")
    k0 = _jit.source_key([a, b])
    assert _jit.source_key([a, b]) == k0 and len(k0) == 12
    a.write_text("X = 2\n")                       # only the callee's module changes
    k1 = _jit.source_key([a, b])
    assert k1 != k0
    b.rename(tmp_path / "pair2.py")                # a rename counts too
    assert _jit.source_key([a, tmp_path / "pair2.py"]) != k1


def test_every_kernel_module_is_in_the_key() -> None:
    names = {p.name for p in _jit.kernel_sources()}
    for name in ("_jit.py", "pair.py", "geometry.py", "egocentric.py", "decode.py",
                 "limb_relax.py", "ik.py", "records.py"):
        assert name in names, name
    assert "metrics.py" not in names               # pure numpy: not a kernel module
    assert _jit.CACHE_KEY == _jit.source_key(_jit.kernel_sources())


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="no cache without the JIT")
def test_kernels_are_cached_under_the_key_and_the_user_setting_is_kept() -> None:
    from egonorm_core.pair import ego_step
    path = Path(ego_step._cache._cache_path)       # numba's cache of the per-frame step
    assert f"numba-{_jit.CACHE_KEY}" in path.parts
    before = numba.config.CACHE_DIR
    _jit.njit(lambda x: x + 1)                     # decorating puts the setting back
    assert numba.config.CACHE_DIR == before
