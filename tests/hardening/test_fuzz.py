"""The fuzzers, seeded and bounded: mutated BVH text raises nothing but BvhError; mutated
datagrams and byte streams never make a decoder raise, and what they decode either passes
the range check or is refused by it; random configuration values raise nothing but
ConfigError."""

from __future__ import annotations

import copy
import random
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from egonorm_server.config import parse_config
from egonorm_server.errors import ConfigError
from egonorm_server.ingest import (
    AxisBinaryDecoder,
    AxisLayout,
    AxisStringDecoder,
    BvhLinesDecoder,
    NativeDecoder,
    VmcDecoder,
    encode_axis_binary,
    encode_axis_string,
    encode_bvh_line,
    encode_frame,
    encode_skeleton,
    encode_vmc,
    skeleton_to_bvh,
)
from egonorm_server.ingest._bounds import FrameBounds
from egonorm_server.ingest._channels import ChannelLayout
from hardening_helpers import DEMO_BVH, REPO

from egonorm_core.bvh import BvhError, clip_to_motion, parse_bvh, read_bvh

SEED = 20261222
MUTANTS = 1500
TOKENS = ["{", "}", "JOINT", "ROOT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:",
          "Frame", "Time:", "1e308", "-1e308", "nan", "inf", "9" * 40, "0", "-0", "1_0",
          "99999999999", "Xrotation", "Zposition", "\ufeff", "\t", "", "7", "٣"]
BASE_BVH = (REPO / "tests" / "data" / "bvhio_example_2frames.bvh").read_text(encoding="utf-8")


def mutate(rng: random.Random, text: str) -> str:
    lines = text.split("\n")
    for _ in range(rng.randint(1, 4)):
        if not lines:
            lines = [""]
        op = rng.randrange(6)
        i = rng.randrange(len(lines))
        if op == 0:
            del lines[i]
        elif op == 1:
            lines.insert(i, lines[rng.randrange(len(lines))])
        elif op == 2:
            toks = lines[i].split() or [""]
            toks[rng.randrange(len(toks))] = rng.choice(TOKENS)
            lines[i] = " ".join(toks)
        elif op == 3:
            lines[i] = lines[i][:rng.randrange(len(lines[i]) + 1)]
        elif op == 4:
            lines[i:i] = [rng.choice(TOKENS) + " " + rng.choice(TOKENS)]
        else:
            lines = lines[:i] if rng.random() < 0.5 else lines + lines[i:]
    return "\n".join(lines)


def test_mutated_bvh_raises_only_bvh_error() -> None:
    rng = random.Random(SEED)
    parsed = failed = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(MUTANTS):
            text = mutate(rng, BASE_BVH)
            try:
                clip = parse_bvh(text, source="m.bvh")
            except BvhError as e:
                assert str(e).startswith("m.bvh"), str(e)
                failed += 1
                continue
            parsed += 1
            assert np.isfinite(clip.values).all() and np.isfinite(clip.offsets).all()
    assert parsed > 20 and failed > 500  # both outcomes were exercised


def _bytes_mutants(rng: random.Random, good: list[bytes], n: int) -> list[bytes]:
    out = []
    for _ in range(n):
        b = bytearray(rng.choice(good))
        op = rng.randrange(6)
        if op == 0 and b:
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 1:
            b = b[:rng.randrange(len(b) + 1)]
        elif op == 2:
            b += bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        elif op == 3:
            b = bytearray(rng.randbytes(rng.randint(0, 300)))
        elif op == 4 and len(b) >= 8:
            i = rng.randrange(len(b) - 4)
            b[i:i + 4] = rng.choice([b"\x7f\x7f\xff\xff", b"\xff\xff\x7f\x7f", b"\x7f\xc0\0\0",
                                     b"\0\0\xc0\x7f", b"\xff\xff\xff\xff"])
        else:
            b = b + b
        out.append(bytes(b))
    return out


@pytest.fixture(scope="module")
def demo() -> tuple[Any, Any]:
    clip = read_bvh(DEMO_BVH)
    motion, _, _ = clip_to_motion(clip, "auto")
    return clip, motion


def _decoders(demo: tuple[Any, Any]) -> list[tuple[str, Any, list[bytes]]]:
    clip, motion = demo
    sk = motion.skeleton
    r, t = motion.rotations[:5], motion.translations[:5]
    layout = AxisLayout(sk, "ZYX", 0.01)
    native = [encode_frame("p", sk, r[i], t[i], seq=i, include_translations=i % 2 == 1)
              for i in range(5)] + [encode_skeleton("q", skeleton_to_bvh(sk), "m")]
    vmc = [encode_vmc([(n, t[i, j], r[i, j]) for j, n in enumerate(sk.names[:8])],
                      root=(t[i, 0], r[i, 0]), time=float(i)) for i in range(5)]
    lines = ChannelLayout.from_clip(clip, sk, 0.0564)
    return [
        ("native", NativeDecoder({"p": sk}, allow_declare=True), native),
        ("axis-bin", AxisBinaryDecoder(sk, order="ZYX", units=0.01),
         [encode_axis_binary(layout, r[i], t[i], frame_index=i) for i in range(5)]),
        ("axis-bin-stream", AxisBinaryDecoder(sk, order="ZYX", units=0.01, stream=True),
         [encode_axis_binary(layout, r[i], t[i], frame_index=i) for i in range(5)]),
        ("axis-str", AxisStringDecoder(sk, order="ZYX", units=0.01),
         [encode_axis_string(layout, r[i], t[i]) for i in range(5)]),
        ("vmc", VmcDecoder(sk), vmc),
        ("bvhlines", BvhLinesDecoder(clip, units="auto"),
         [encode_bvh_line(lines, r[i], t[i]) for i in range(5)]),
    ]


def test_mutated_datagrams_never_raise(demo: tuple[Any, Any]) -> None:
    rng = random.Random(SEED)
    bounds = FrameBounds(1000.0)
    for name, dec, good in _decoders(demo):
        frames = refused = 0
        for data in good + _bytes_mutants(rng, good, MUTANTS // 3):
            out = dec.feed(data)
            assert isinstance(out, list), name
            for f in out:
                nj = f.rotations.shape[0]
                assert f.rotations.shape == (nj, 4) and f.translations.shape == (nj, 3)
                if bounds.check(f.rotations, f.translations) is None:
                    assert np.isfinite(f.rotations).all() and np.isfinite(f.translations).all()
                    frames += 1
                else:
                    refused += 1
        assert dec.stats.decode_errors.get("internal", 0) == 0, (name, dec.stats.last_error)
        assert frames >= 5, name
        assert dec.stats.errors_total + refused > 0, name


def _config_doc(tmp: Path) -> dict[str, Any]:
    return {
        "server": {"port": 0, "max_clients": 8, "max_position_m": 100.0,
                   "stale_after_s": 1.0, "allowed_hosts": ["a.local"]},
        "performers": [{"name": "p", "skeleton": str(DEMO_BVH), "calibration_frame": 0,
                        "units": "auto",
                        "source": {"type": "replay", "file": str(DEMO_BVH), "rate": 1.0,
                                   "loop": True}}],
        "avatars": [{"name": "a", "character": "child", "method": "egonorm",
                     "settings": {"swivel_steps": 6, "importance_power": 2.0,
                                  "sweep": True}}],
        "outputs": [{"type": "bvh", "avatar": "a", "path": str(tmp / "o.bvh")}],
    }


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        out.append(prefix + (k,))
        if isinstance(v, dict | list):
            out += _paths(v, prefix + (k,))
    return out


VALUES: list[Any] = [float("nan"), float("inf"), -1, 0, 10**30, 1e300, "", "x", True, [],
                     {}, [1, "a"], {"type": "udp"}, -0.0, 2**63, "package:", "package:nope/x"]


def test_random_config_values_raise_only_config_error(tmp_path: Path) -> None:
    rng = random.Random(SEED)
    base = _config_doc(tmp_path)
    assert parse_config(base, "f.toml", tmp_path, env={}) is not None
    paths = _paths(base)
    ok = bad = 0
    for _ in range(MUTANTS):
        doc = copy.deepcopy(base)
        for _ in range(rng.randint(1, 2)):
            path = rng.choice(paths)
            node = doc
            try:
                for k in path[:-1]:
                    node = node[k]
                node[path[-1]] = rng.choice(VALUES)
            except (KeyError, IndexError, TypeError):
                continue
        try:
            parse_config(doc, "f.toml", tmp_path, env={})
            ok += 1
        except ConfigError as e:
            assert str(e).startswith("f.toml: ") and "\n" not in str(e), str(e)
            bad += 1
    assert bad > MUTANTS // 2 and ok > 0
