"""The built wheel, installed (not editable) into a fresh virtual environment, runs
``egonorm retarget`` and ``egonorm serve``.

The editable install of ``make test`` maps the source folders, so a package missing from the
wheel (``egonorm_server.ingest`` once) goes unnoticed there. Here the wheel is built from a
copy of the files the Dockerfile copies, installed with ``--no-deps`` into a new venv whose
dependencies (numpy, numba, websockets, ...) come from this interpreter's site-packages
through a ``.pth`` path line (a path line is not a site dir: the editable install's own
``.pth`` hooks there are not run), and the commands run from an unrelated working directory.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
import urllib.request
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: what the Dockerfile copies before ``pip install .``
SOURCES = ("pyproject.toml", "README.md", "egonorm_core", "server", "clients/python",
           "benchmarks")
DEMO = "egonorm_core/data/cmu_143_35_macarena.bvh"


def _copy_sources(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info",
                                    "node_modules")
    for name in SOURCES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore)
        else:
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fresh venv's folder, with the wheel installed."""
    root = tmp_path_factory.mktemp("wheel")
    src, dist, env_dir = root / "src", root / "dist", root / "venv"
    _copy_sources(src)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--quiet", "-w", str(dist), str(src)], check=True, cwd=root, timeout=600)
    wheels = list(dist.glob("egonorm-*.whl"))
    assert len(wheels) == 1, wheels
    names = zipfile.ZipFile(wheels[0]).namelist()
    for module in ("egonorm_server/ingest/native.py", "egonorm_cli/cli.py",
                   "egonorm_core/data/cmu_143_35_macarena.bvh", "egonorm_client/__init__.py",
                   "benchmarks/warmup.py"):
        assert module in names, f"{module} missing from the wheel"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], check=True, capture_output=True,
                             text=True).stdout.strip()
    # dependencies from this interpreter (a path line only: no editable hooks)
    here = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(purelib, "egonorm_test_deps.pth").write_text("\n".join(sorted(here)) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                    "--quiet", str(wheels[0])], check=True, timeout=600)
    return env_dir


def _env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "EGONORM_HOST", "EGONORM_TOKEN", "EGONORM_PORT",
                        "EGONORM_NATS")}
    env["NUMBA_CACHE_DIR"] = str(tmp / "numba")
    # configs/ (characters) from the checkout, as the image's EGONORM_HOME=/app
    env["EGONORM_HOME"] = str(REPO)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_the_installed_package_is_the_wheels(installed: Path, tmp_path: Path) -> None:
    out = subprocess.run([str(installed / "bin" / "python"), "-c",
                          "import egonorm_server.ingest.native as n, egonorm_core as c; "
                          "print(n.__file__); print(c.__file__)"],
                         check=True, capture_output=True, text=True, cwd=tmp_path,
                         env=_env(tmp_path)).stdout.split()
    for f in out:
        assert Path(f).resolve().is_relative_to(installed.resolve()), f


def test_retarget_from_the_wheel(installed: Path, tmp_path: Path) -> None:
    out = tmp_path / "child.bvh"
    r = subprocess.run([str(installed / "bin" / "egonorm"), "retarget", str(REPO / DEMO),
                        "--target", "child", "--method", "copy", "-o", str(out), "-q"],
                       capture_output=True, text=True, cwd=tmp_path, env=_env(tmp_path),
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    text = out.read_text()
    assert text.startswith("HIERARCHY") and "MOTION" in text
    frames = int(text.split("Frames:")[1].split()[0])
    src_frames = int((REPO / DEMO).read_text().split("Frames:")[1].split()[0])
    assert frames == src_frames


def cache_files(directory: Path) -> set[Path]:
    return {p for p in directory.rglob("*") if p.suffix in (".nbi", ".nbc")}


def test_warmup_fills_the_cache_that_serve_loads(installed: Path, tmp_path: Path) -> None:
    """The Dockerfile's warm-up run from the installed package: ``egonorm serve`` with the
    same cache directory then compiles nothing (no new cache files)."""
    env = _env(tmp_path)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "baked")
    r = subprocess.run([str(installed / "bin" / "python"), "-m", "benchmarks.warmup",
                        "--require-cache"], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    baked = cache_files(tmp_path / "baked")
    assert baked
    _serve(installed, tmp_path, env, method="egonorm")
    assert cache_files(tmp_path / "baked") == baked, "serve compiled kernels the warm-up missed"


def test_serve_from_the_wheel(installed: Path, tmp_path: Path) -> None:
    _serve(installed, tmp_path, _env(tmp_path), method="copy")


def _serve(installed: Path, tmp_path: Path, env: dict[str, str], method: str) -> None:
    cfg = tmp_path / "serve.toml"
    cfg.write_text(f"""
[server]
host = "127.0.0.1"
port = 0

[[performers]]
name = "cmu"
calibration_frame = 0
source = {{ type = "replay", file = "package:{DEMO}", rate = 1.0 }}

[[avatars]]
name = "child"
character = "child"
method = "{method}"
""")
    proc = subprocess.Popen([str(installed / "bin" / "egonorm"), "serve", "--config", str(cfg),
                             "--log-level", "warning"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    try:
        assert proc.stdout is not None
        url = None
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            if "viewer at " in line:
                url = line.split("viewer at ", 1)[1].strip()
                break
        assert url is not None, f"serve did not start: {proc.stderr.read()[-2000:]}" \
            if proc.poll() is not None else "serve did not print its URL"
        health: dict[str, object] = {}
        for _ in range(100):
            with urllib.request.urlopen(url + "healthz", timeout=10) as resp:
                health = json.loads(resp.read())
            perf = health["performers"]
            assert isinstance(perf, dict)
            if perf["cmu"]["seq"] >= 3:
                break
            time.sleep(0.1)
        assert health["status"] == "ok"
        assert health["performers"]["cmu"]["seq"] >= 3  # type: ignore[index]
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
