"""Cost of decoding one native ingest frame: ``python -m benchmarks.decode [--calls N]``.

``NativeDecoder.feed`` on datagrams of the bundled CMU clip (31 joints; every frame's
``encode_frame`` output with ``seq`` and ``t``), after one pass to compile or load the
kernel. Prints the median and p99 per call in microseconds; never fails on a number.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from egonorm_server.config import resolve_path
from egonorm_server.ingest.native import NativeDecoder, encode_frame

from egonorm_core.bvh import clip_to_motion, read_bvh

REPO = Path(__file__).resolve().parents[1]
CLIP = "package:egonorm_core/data/cmu_143_35_macarena.bvh"


def measure(calls: int = 5000) -> dict[str, float]:
    """Median / p99 of one ``feed`` [us], the datagram size [bytes] and the joint count."""
    motion, _, _ = clip_to_motion(read_bvh(resolve_path(CLIP, REPO)), "auto")
    sk = motion.skeleton
    datagrams = [encode_frame("p", sk, motion.rotations[k], motion.translations[k], seq=k,
                              capture_time=k / 120.0) for k in range(motion.num_frames)]
    dec = NativeDecoder({"p": sk}, allow_declare=False)
    for d in datagrams:
        if len(dec.feed(d)) != 1:
            raise RuntimeError("a datagram of the clip did not decode")
    times = np.empty(calls)
    clock = time.perf_counter
    for i in range(calls):
        d = datagrams[i % len(datagrams)]
        t0 = clock()
        dec.feed(d)
        times[i] = clock() - t0
    return {"median_us": float(np.median(times) * 1e6),
            "p99_us": float(np.percentile(times, 99) * 1e6),
            "bytes": float(len(datagrams[0])), "joints": float(sk.num_joints)}


def main(argv: Sequence[str] | None = None) -> int:
    """Print the measurement."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.decode", description=__doc__)
    p.add_argument("--calls", type=int, default=5000)
    a = p.parse_args(argv)
    r = measure(a.calls)
    print(f"native decode: {r['joints']:.0f} joints, {r['bytes']:.0f}-byte datagram: median "
          f"{r['median_us']:.1f} us, p99 {r['p99_us']:.1f} us per frame ({a.calls} calls)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
