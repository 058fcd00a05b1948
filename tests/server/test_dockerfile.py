"""The Dockerfile, checked statically (no Docker engine here), and its warm-up step
simulated: the same command with NUMBA_CACHE_DIR in a temporary directory must leave numba
cache files there, and a second run must find them (no new files)."""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from egonorm_cli.cmd_serve import HOST_ENV, PORT_ENV
from egonorm_server.config import TOKEN_ENV

from benchmarks.warmup import cache_files

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"


@dataclass
class Instruction:
    stage: int
    keyword: str
    args: str


def instructions(text: str) -> list[Instruction]:
    """Instructions with continuation lines joined and comments dropped."""
    out: list[Instruction] = []
    stage = -1
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        full = (pending + line).strip()
        pending = ""
        keyword, _, args = full.partition(" ")
        keyword = keyword.upper()
        if keyword == "FROM":
            stage += 1
        out.append(Instruction(stage, keyword, args.strip()))
    assert not pending, "the Dockerfile ends inside a continuation"
    return out


@pytest.fixture(scope="module")
def ins() -> list[Instruction]:
    return instructions(DOCKERFILE.read_text(encoding="utf-8"))


def final(ins: list[Instruction]) -> list[Instruction]:
    last = max(i.stage for i in ins)
    return [i for i in ins if i.stage == last]


def env_of(ins: list[Instruction]) -> dict[str, str]:
    """ENV of the final stage (``KEY=VALUE`` pairs; ``${ARG}`` resolved from ARG defaults)."""
    args: dict[str, str] = {}
    env: dict[str, str] = {}
    for i in final(ins):
        if i.keyword == "ARG":
            k, _, v = i.args.partition("=")
            args[k] = v
        elif i.keyword == "ENV":
            for tok in shlex.split(i.args):
                k, _, v = tok.partition("=")
                env[k] = re.sub(r"\$\{(\w+)\}", lambda m: args.get(m.group(1), ""), v)
    return env


def exec_form(args: str) -> list[str]:
    value = json.loads(args)
    assert isinstance(value, list) and all(isinstance(v, str) for v in value)
    return value


def global_args(ins: list[Instruction]) -> dict[str, str]:
    """ARGs before the first FROM (usable in FROM lines) with their defaults."""
    return dict(i.args.partition("=")[::2] for i in ins if i.stage == -1 and i.keyword == "ARG")


def test_base_image_is_a_build_argument_defaulting_to_python_311_slim(
        ins: list[Instruction]) -> None:
    base = [i for i in ins if i.keyword == "FROM"][-1].args.split()[0]
    assert base == "${BASE}", base
    assert fnmatch.fnmatch(global_args(ins)["BASE"], "python:3.11-slim*")


def test_installs_the_package_not_editable_from_a_removed_copy(
        ins: list[Instruction]) -> None:
    """The sources go to /opt/egonorm-src, are pip-installed (a regular install) and removed in the
    same step, so nothing can import egonorm from the working directory /app."""
    steps = final(ins)
    runs = [i.args for i in steps if i.keyword == "RUN"]
    pattern = (r'\bpip install (\$\{PIP_CERT:\+--cert "\$PIP_CERT"\} )?'
               r'"?/opt/egonorm-src(\[[\w,]+\])?"?(\s|$)')
    install = [r for r in runs if re.search(pattern, r)]
    assert install and "rm -rf /opt/egonorm-src" in install[0], runs
    assert "-e" not in shlex.split(install[0])
    for i in steps:
        if i.keyword == "COPY" and "--from" not in i.args:
            srcs, dst = i.args.split()[:-1], i.args.split()[-1]
            if any(s.split("/")[0] in ("egonorm_core", "server", "benchmarks", "pyproject.toml")
                   or s.startswith("clients/python") for s in srcs):
                assert dst.startswith("/opt/egonorm-src"), i.args


def test_web_stage_takes_a_prepared_base(ins: list[Instruction]) -> None:
    """``WEB_BASE`` may already hold ``/web/node_modules`` (.ci/container's local base)."""
    assert global_args(ins)["WEB_BASE"].startswith("node:")
    web = [i for i in ins if i.stage == 0]
    assert web[0].keyword == "FROM" and web[0].args.startswith("${WEB_BASE}")
    (npm,) = [i.args for i in web if i.keyword == "RUN"]
    assert "[ -d node_modules/three ]" in npm and "npm ci" in npm


def test_healthcheck_reads_the_port_variable(ins: list[Instruction]) -> None:
    (hc,) = [i for i in final(ins) if i.keyword == "HEALTHCHECK"]
    assert "8765" not in hc.args and "EGONORM_PORT" in hc.args
    assert env_of(ins).get(PORT_ENV) == "8765"
    argv = exec_form(hc.args.split("CMD", 1)[1].strip())
    assert argv[:2] == ["python", "-c"]


def test_every_copy_source_exists_and_is_not_ignored(ins: list[Instruction]) -> None:
    stages = {i.args.split()[-1] for i in ins
              if i.keyword == "FROM" and " as " in i.args.lower()}
    ignored = [p.strip() for p in DOCKERIGNORE.read_text().splitlines()
               if p.strip() and not p.startswith("#")]
    copies = [i for i in ins if i.keyword in ("COPY", "ADD")]
    assert copies
    for c in copies:
        parts = c.args.split()
        flags = [p for p in parts if p.startswith("--")]
        paths = [p for p in parts if not p.startswith("--")]
        assert len(paths) >= 2, c.args
        frm = [f.split("=", 1)[1] for f in flags if f.startswith("--from=")]
        if frm:
            assert frm[0] in stages, f"COPY --from={frm[0]}: no such stage"
            continue
        for src in paths[:-1]:
            assert (REPO / src).exists(), f"COPY source {src} does not exist"
            for pat in ignored:
                assert not fnmatch.fnmatch(src, pat.removeprefix("**/")), \
                    f"COPY source {src} is excluded by .dockerignore ({pat})"


def test_dockerignore_keeps_out_local_state() -> None:
    entries = {p.strip() for p in DOCKERIGNORE.read_text().splitlines()}
    for must in (".venv", ".git", "tests"):
        assert must in entries, must
    assert {"node_modules", "**/node_modules"} & entries
    assert {"__pycache__", "**/__pycache__"} & entries


def test_numba_cache_dir_is_baked_and_writable(ins: list[Instruction]) -> None:
    env = env_of(ins)
    cache = env.get("NUMBA_CACHE_DIR", "")
    assert cache.startswith("/app/"), cache
    steps = final(ins)
    warm = next(k for k, i in enumerate(steps) if i.keyword == "RUN"
                and "benchmarks.warmup" in i.args)
    user = next(k for k, i in enumerate(steps) if i.keyword == "USER")
    assert warm < user, "the warm-up must run before switching to the runtime user"
    runtime_user = steps[user].args.strip()
    assert runtime_user not in ("root", "0")
    assert any(i.keyword == "RUN" and "chown" in i.args and "NUMBA_CACHE_DIR" in i.args
               for i in steps[:user]), "the runtime user must own the numba cache"


def test_exposes_the_server_port(ins: list[Instruction]) -> None:
    exposed = " ".join(i.args for i in ins if i.keyword == "EXPOSE").split()
    assert "8765" in exposed or "8765/tcp" in exposed, exposed


def test_runs_egonorm_serve_with_the_default_config(ins: list[Instruction]) -> None:
    cmd = [i for i in final(ins) if i.keyword in ("CMD", "ENTRYPOINT")]
    assert cmd
    argv = [a for i in cmd for a in exec_form(i.args)]
    assert argv == ["egonorm", "serve", "--config", "/app/configs/default.toml"], argv
    assert (REPO / "configs" / "default.toml").is_file()
    assert any(i.keyword == "COPY" and i.args.split()[-1].rstrip("/") in ("./configs",
                                                                         "/app/configs")
               for i in final(ins))


def test_binds_beyond_loopback_through_the_server_variable(ins: list[Instruction]) -> None:
    env = env_of(ins)
    assert env.get(HOST_ENV) == "0.0.0.0"
    assert TOKEN_ENV not in env, "never bake a token into the image"
    assert TOKEN_ENV in DOCKERFILE.read_text(), "tell the user the token variable"


def warmup_argv(ins: list[Instruction]) -> list[str]:
    """The Dockerfile's warm-up command (from ``python -m benchmarks.warmup`` to ``&&``)."""
    run = next(i.args for i in final(ins) if i.keyword == "RUN" and "benchmarks.warmup" in i.args)
    part = next(p for p in run.split("&&") if "benchmarks.warmup" in p)
    argv = shlex.split(part)
    assert argv[0] == "python", argv
    return [sys.executable, *argv[1:]]


def test_warmup_step_fills_a_numba_cache(ins: list[Instruction], tmp_path: Path) -> None:
    argv = warmup_argv(ins)
    cache = tmp_path / "numba_cache"
    env = dict(os.environ)
    env.update({k: v for k, v in env_of(ins).items() if k.startswith("NUMBA_")})
    env["NUMBA_CACHE_DIR"] = str(cache)
    env.pop("NUMBA_DISABLE_JIT", None)
    first = subprocess.run(argv, env=env, cwd=REPO, capture_output=True, text=True,
                           timeout=900)
    assert first.returncode == 0, first.stderr
    files = cache_files(cache)
    assert any(f.suffix == ".nbi" for f in files) and any(f.suffix == ".nbc" for f in files)
    assert any("egonorm_core" in str(f) for f in files)
    second = subprocess.run(argv, env=env, cwd=REPO, capture_output=True, text=True,
                            timeout=900)
    assert second.returncode == 0, second.stderr
    assert cache_files(cache) == files, "the second run compiled again instead of loading"
