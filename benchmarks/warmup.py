"""Fill numba's on-disk cache before the first start: ``python -m benchmarks.warmup``.

The Dockerfile runs this at build time with ``NUMBA_CACHE_DIR`` pointing at a directory
baked into the image, so a container's first ``egonorm serve`` loads compiled kernels
(~0.2 s) instead of compiling them (seconds to tens of seconds). Kernels are compiled per
argument types, which are the same for every performer and character, so one performer
(the bundled CMU clip) and one avatar per method cover what the server runs:

- every retargeting method's ``Retargeter.step`` (``warmup()``, as the server does at start);
- what the ``hello`` message computes (rest-pose FK and body vertices of each character);
- the ingest decoders' kernels (one Axis Neuron binary packet, one native frame).

``--require-cache`` exits with status 1 when ``NUMBA_CACHE_DIR`` is unset or holds no cache
files afterwards (a build step must not silently bake an empty cache). numba keys cache
entries by the CPU it compiled for: on another CPU model the kernels compile once more at
start (into the same directory, which must stay writable), unless ``NUMBA_CPU_NAME=generic``
is set both when the cache is built and when it is used.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.config import resolve_path
from egonorm_server.ingest.axis import AxisBinaryDecoder, AxisLayout, encode_axis_binary
from egonorm_server.ingest.native import NativeDecoder, encode_frame
from egonorm_server.protocol import character_info

from egonorm_core.bvh import read_bvh
from egonorm_core.methods import METHODS
from egonorm_core.retarget import Retargeter

REPO = Path(__file__).resolve().parents[1]
DEMO = "package:egonorm_core/data/cmu_143_35_macarena.bvh"
AVATAR = "child"


def cache_files(directory: str | os.PathLike[str]) -> list[Path]:
    """The numba cache files (``.nbi`` index, ``.nbc`` code) under ``directory``."""
    root = Path(directory)
    if not root.is_dir():
        return []
    return sorted(p for p in root.rglob("*") if p.suffix in (".nbi", ".nbc"))


def warm() -> dict[str, float]:
    """Compile or load every kernel listed in the module docstring; seconds per part."""
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    perf = performer_from_clip(read_bvh(resolve_path(DEMO, REPO)), "auto", 0, name="warmup")
    avatar = load_character(AVATAR)
    for method in METHODS:
        t = time.perf_counter()
        Retargeter(perf, avatar, method).warmup()
        times[f"method_{method}_s"] = time.perf_counter() - t
    t = time.perf_counter()
    character_info(perf)
    character_info(avatar)
    times["hello_s"] = time.perf_counter() - t
    t = time.perf_counter()
    layout = AxisLayout()
    nj = layout.skeleton.num_joints
    rot = np.zeros((nj, 4))
    rot[:, 0] = 1.0
    packet = encode_axis_binary(layout, rot, layout.skeleton.offsets.copy())
    if len(AxisBinaryDecoder(layout.skeleton).feed(packet)) != 1:
        raise RuntimeError("the Axis Neuron warm-up packet did not decode to one frame")
    sk = perf.skeleton
    for with_trans in (False, True):
        native = encode_frame("warmup", sk, perf.rest_rotations, perf.rest_translations,
                              include_translations=with_trans)
        if len(NativeDecoder({"warmup": sk}).feed(native)) != 1:
            raise RuntimeError("the native warm-up frame did not decode to one frame")
    times["ingest_s"] = time.perf_counter() - t
    times["total_s"] = time.perf_counter() - t0
    return times


def main(argv: Sequence[str] | None = None) -> int:
    """Warm up, print what was done, and check the cache directory when asked to."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.warmup", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--require-cache", action="store_true",
                   help="fail unless NUMBA_CACHE_DIR is set and holds cache files afterwards")
    args = p.parse_args(argv)
    times = warm()
    parts = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in times.items() if k != "total_s")
    print(f"warm-up: {times['total_s']:.1f} s ({parts})")
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    if cache_dir:
        n = len(cache_files(cache_dir))
        print(f"warm-up: {n} numba cache files in {cache_dir}")
        if args.require_cache and n == 0:
            print("warm-up: error: no cache files were written", file=sys.stderr)
            return 1
    elif args.require_cache:
        print("warm-up: error: NUMBA_CACHE_DIR is not set", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
