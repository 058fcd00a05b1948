"""``make demo`` installs the runtime only; ``make test`` everything; and the runtime is
enough for the server (it imports nothing from the test or dev extras)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: packages only the extras install (scipy is left out: numba imports it when it is there)
EXTRAS_ONLY = ("matplotlib", "pytest", "hypothesis", "playwright", "ruff", "mypy")


def _dry_run(target: str) -> list[str]:
    """The pip commands ``make -n -B target`` would run (nothing is run)."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", "-B", target], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    return [line for line in out.splitlines() if "pip install" in line]


def test_demo_installs_the_runtime_only() -> None:
    pips = _dry_run("demo")
    assert any(line.rstrip().endswith("install --quiet -e .") for line in pips), pips
    assert not any("[" in line for line in pips), pips


def test_test_installs_the_extras() -> None:
    assert any("-e '.[test,dev]'" in line for line in _dry_run("test"))


def test_the_server_and_cli_need_no_extra() -> None:
    code = ("import sys\n"
            "from egonorm_cli.cli import build_parser\n"
            "build_parser()\n"
            "import egonorm_server.app, egonorm_server.config_check\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(EXTRAS_ONLY)!r}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "[]"
