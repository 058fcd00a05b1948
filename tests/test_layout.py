"""The layout rules: packages ship whole, no import cycles, the server does not depend on the
command line or the evaluation, the core on nothing of ours, modules under 500 lines."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest
import setuptools

ROOT = Path(__file__).resolve().parents[1]
#: package -> its folder
PACKAGES = {
    "egonorm_core": ROOT / "egonorm_core",
    "egonorm_server": ROOT / "server" / "egonorm_server",
    "egonorm_cli": ROOT / "server" / "egonorm_cli",
    "egonorm_eval": ROOT / "server" / "egonorm_eval",
    "egonorm_client": ROOT / "clients" / "python" / "egonorm_client",
}
#: modules allowed over the limit (none)
LONG_ALLOWED: set[str] = set()
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            parts = [pkg, *rel.parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Our modules that ``name`` imports anywhere (top level, functions, TYPE_CHECKING)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = base[: len(base) - node.level + 1]
                mod = ".".join(head + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {n: _imports(n, p, set(mods)) for n, p in mods.items()}


def test_every_package_is_discovered_by_the_build() -> None:
    """``pip install .`` ships every sub-package (setuptools discovery, not a fixed list)."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    find = cfg["packages"]["find"]
    shipped = {p for where in find["where"]
               for p in setuptools.find_packages(str(ROOT / where), include=find["include"])}
    ours = {n for n, p in _modules().items() if p.name == "__init__.py"}
    assert ours - shipped == set()
    assert {"egonorm_server.ingest", "egonorm_cli", "egonorm_eval"} <= shipped
    assert not any(p.startswith("tests") for p in shipped)


def _cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle (a list of modules, first == last), or [] when there is none.
    A package importing its own sub-modules (re-exports in ``__init__``) does not count."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str]:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if m.startswith(n + "."):
                continue
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return []

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return []


def test_no_import_cycles() -> None:
    assert _cycle(_graph()) == []


def test_cycle_finder_finds_a_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize(("package", "must_not_import"), [
    ("egonorm_core", ("egonorm_server", "egonorm_cli", "egonorm_eval", "egonorm_client")),
    ("egonorm_server", ("egonorm_cli", "egonorm_eval")),
    ("egonorm_client", ("egonorm_server", "egonorm_cli", "egonorm_eval")),
])
def test_layers(package: str, must_not_import: tuple[str, ...]) -> None:
    bad = {f"{n} -> {m}" for n, deps in _graph().items() if n.split(".")[0] == package
           for m in deps if m.split(".")[0] in must_not_import}
    assert bad == set()


def test_modules_are_short() -> None:
    long = {n: len(p.read_text(encoding="utf-8").splitlines()) for n, p in _modules().items()}
    assert {n: k for n, k in long.items() if k > MAX_LINES and n not in LONG_ALLOWED} == {}


def test_cli_modules_live_in_the_cli_package() -> None:
    server = PACKAGES["egonorm_server"]
    assert not list(server.glob("cmd_*.py")) and not (server / "cli.py").exists()
    assert not (server / "evaluate.py").exists() and not (server / "report_plots.py").exists()


def test_test_module_names_are_unique() -> None:
    """Test folders are not packages, so two test files may not share a name."""
    names = [p.name for p in (ROOT / "tests").rglob("test_*.py")]
    assert sorted(n for n in set(names) if names.count(n) > 1) == []
