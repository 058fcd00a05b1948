"""The docs are checked against the tree and the CLI: every relative link in README.md and
docs/*.md resolves (file and ``#anchor``), every ``egonorm ...`` command they show parses
with the current command line (argparse only, nothing is run), and every dotted name
docs/architecture.md gives for a step of the frame's path exists."""

from __future__ import annotations

import argparse
import importlib
import re
import shlex
from pathlib import Path

import pytest
from egonorm_cli.cli import build_parser, subparser, unknown_option

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
INLINE = re.compile(r"`(egonorm [^`]+)`")
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*$")
SHELL_BREAKS = {"|", "||", "&&", ";", "&", ">", ">>", "<", "2>", "2>&1"}


def _ids(paths: list[Path]) -> list[str]:
    return [str(p.relative_to(ROOT)) for p in paths]


def slugs(markdown: str) -> set[str]:
    """GitHub's heading anchors of a markdown text (``-1``, ``-2`` for repeats)."""
    out: set[str] = set()
    for text in re.findall(r"^#{1,6}\s+(.*?)\s*#*\s*$", FENCE.sub("", markdown), re.M):
        base = re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")
        slug, n = base, 0
        while slug in out:
            n += 1
            slug = f"{base}-{n}"
        out.add(slug)
    return out


def test_slugs_follow_github() -> None:
    assert slugs("# A b\n## Perception Neuron / Axis \"BVH\"\n# A b\n") == {
        "a-b", "perception-neuron--axis-bvh", "a-b-1"}


#: docs whose links are known to be broken, with the reason (shown by ``pytest -ra``)
KNOWN_BROKEN: dict[str, str] = {}


@pytest.mark.parametrize("doc", [pytest.param(d, marks=pytest.mark.xfail(
    reason=KNOWN_BROKEN[d.name])) if d.name in KNOWN_BROKEN else d for d in DOCS],
    ids=_ids(DOCS))
def test_relative_links_resolve(doc: Path) -> None:
    text = FENCE.sub("", doc.read_text(encoding="utf-8"))
    bad = []
    for m in LINK.finditer(text):
        target = m.group(1) or m.group(2)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):
            continue   # http:, https:, mailto: (not checked here)
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in slugs(
                dest.read_text(encoding="utf-8")):
            bad.append(f"{target}: no heading with that anchor")
    assert bad == []


def _commands(text: str) -> list[str]:
    """The ``egonorm`` command lines of the fenced code blocks (continuations joined)."""
    out = []
    for block in FENCE.findall(text):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = line.strip()
            line = re.sub(r"^(\$ |\.venv/bin/)", "", line)
            if line.startswith("egonorm "):
                out.append(line)
    return out


def _tokens(line: str) -> list[str]:
    """The command's words with the usage notation resolved: ``[...]`` optional parts kept,
    ``a|b`` alternatives as their first, the comment and any shell continuation dropped."""
    words = shlex.split(line.replace("[", " ").replace("]", " "), comments=True)
    for i, w in enumerate(words):
        if w in SHELL_BREAKS:
            words = words[:i]
            break
    return [w.split("|")[0] if "|" in w and not w.startswith(("-", "'", '"')) else w
            for w in words[1:]]


def _fill_placeholders(parser: argparse.ArgumentParser, words: list[str]) -> list[str]:
    """``N``-style placeholders of numeric options become ``1`` (argparse checks types)."""
    command = next((w for w in words if not w.startswith("-")), None)
    sub = subparser(parser, command) if command else None
    if sub is None:
        return words
    out = list(words)
    for i in range(1, len(out)):
        action = sub._option_string_actions.get(out[i - 1])
        if action is not None and action.type in (int, float) and PLACEHOLDER.match(out[i]):
            out[i] = "1"
    return out


COMMAND_LINES = [(doc, line) for doc in DOCS
                 for line in _commands(doc.read_text(encoding="utf-8"))]


def test_docs_show_commands() -> None:
    assert len(COMMAND_LINES) > 20


@pytest.mark.parametrize(("doc", "line"), COMMAND_LINES,
                         ids=[f"{d.relative_to(ROOT)}:{line[:60]}" for d, line in COMMAND_LINES])
def test_shown_commands_parse(doc: Path, line: str, capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    words = _fill_placeholders(parser, _tokens(line))
    assert unknown_option(parser, words) is None, line
    try:
        parser.parse_args(words)
    except SystemExit:
        pytest.fail(f"{doc.name}: {line!r} does not parse: {capsys.readouterr().err}")


@pytest.mark.parametrize("doc", DOCS, ids=_ids(DOCS))
def test_inline_commands_name_real_commands_and_options(doc: Path) -> None:
    parser = build_parser()
    bad = []
    for snippet in INLINE.findall(doc.read_text(encoding="utf-8")):
        if re.match(r"egonorm [\w-]+:", snippet):
            continue   # a message egonorm prints ("egonorm inspect: error: ..."), not a command
        words = _tokens(snippet.replace("…", ""))
        command = next((w for w in words if not w.startswith("-")), None)
        if command is None or subparser(parser, command) is None:
            bad.append(f"{snippet}: no command {command!r}")
        elif (problem := unknown_option(parser, words)) is not None:
            bad.append(f"{snippet}: {problem}")
    assert bad == []


def test_parse_check_catches_a_wrong_command(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    assert unknown_option(parser, _tokens("egonorm retarget a.bvh --taget child")) is not None
    with pytest.raises(SystemExit):
        parser.parse_args(_tokens("egonorm retarget a.bvh -o b.bvh"))   # --target missing
    assert _fill_placeholders(parser, _tokens(
        "egonorm send F.bvh --to udp://h:1 --frames N [--format native|vmc]")) == [
        "send", "F.bvh", "--to", "udp://h:1", "--frames", "1", "--format", "native"]


def _resolve(dotted: str) -> object:
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


def test_architecture_names_exist() -> None:
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    names = sorted(set(re.findall(r"`((?:egonorm_\w+)(?:\.\w+)+)`", text)))
    assert len(names) > 30
    missing = []
    for name in names:
        try:
            _resolve(name)
        except (ModuleNotFoundError, AttributeError):
            missing.append(name)
    assert missing == []
