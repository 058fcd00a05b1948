"""Class 2: finite but huge input (1e308 in an Axis string frame, float32's maximum in a
binary or native frame, doubles of 1e308 in a VMC message) is dropped by the physical-range
check and counted by reason; no client ever receives a non-finite number."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from egonorm_server.app import App
from egonorm_server.ingest._bounds import FrameBounds
from egonorm_server.ingest.axis import encode_axis_binary
from egonorm_server.ingest.native import encode_frame
from egonorm_server.ingest.vmc import BONE_POS, OK
from live_helpers import (
    demo_motion,
    f32,
    http,
    metric,
    parse_prometheus,
    recv,
    started,
    udp_config,
    ws_connect,
)
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

MOTION = demo_motion(4)
F32_MAX = float(np.finfo(np.float32).max)
AVATARS = [{"name": "child", "character": "child", "method": "copy"}]


def _sk(app: App) -> Any:
    return app.pipeline.performers["p"].character.skeleton  # type: ignore[union-attr]


def native_good(app: App, seq: int) -> bytes:
    return encode_frame("p", _sk(app), MOTION.rotations[0], MOTION.translations[0], seq=seq)


def native_bad(app: App) -> list[bytes]:
    t = MOTION.translations[0].copy()
    t[0, 1] = F32_MAX
    r = MOTION.rotations[0].copy()
    r[3] = (F32_MAX, F32_MAX, 0.0, 0.0)  # normalizes fine in float64: not a range error
    return [encode_frame("p", _sk(app), MOTION.rotations[0], t, seq=1),
            encode_frame("p", _sk(app), r, MOTION.translations[0] * 1e30, seq=2)]


def _layout(app: App) -> Any:
    return app.sources["p"].decoder.layout  # type: ignore[union-attr]


def axis_str_good(app: App, seq: int) -> bytes:
    v = _layout(app).encode(MOTION.rotations[0], MOTION.translations[0])
    return (" ".join(repr(float(x)) for x in v) + " ||").encode()


def axis_str_bad(app: App) -> list[bytes]:
    out = []
    for col in (0, 1):  # the root's X and Y positions
        v = _layout(app).encode(MOTION.rotations[0], MOTION.translations[0])
        v[col] = 1e308
        out.append((" ".join(repr(float(x)) for x in v) + " ||").encode())
    return out


def axis_bin_good(app: App, seq: int) -> bytes:
    return encode_axis_binary(_layout(app), MOTION.rotations[0], MOTION.translations[0],
                              frame_index=seq)


def axis_bin_bad(app: App) -> list[bytes]:
    pkt = bytearray(axis_bin_good(app, 1))
    pkt[64 + 8:64 + 12] = np.float32(F32_MAX).tobytes()  # the root's Z position
    return [bytes(pkt)]


def _vmc(values: list[float]) -> bytes:
    b = OscBundleBuilder(IMMEDIATELY)
    m = OscMessageBuilder(BONE_POS)
    m.add_arg("Hips", "s")
    for v in values:
        m.add_arg(v, "d")
    b.add_content(m.build())
    ok = OscMessageBuilder(OK)
    ok.add_arg(1, "i")
    b.add_content(ok.build())
    return b.build().dgram


def vmc_good(app: App, seq: int) -> bytes:
    return _vmc([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def vmc_bad(app: App) -> list[bytes]:
    return [_vmc([1e308, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            _vmc([0.0, 1.0, 0.0, 1e308, 1e308, 0.0, 1.0])]


CASES: list[tuple[str, Callable[[App, int], bytes], Callable[[App], list[bytes]],
                  dict[str, int]]] = [
    ("native", native_good, native_bad, {"out_of_range": 2}),
    ("axis-str", axis_str_good, axis_str_bad, {"out_of_range": 2}),
    ("axis-bin", axis_bin_good, axis_bin_bad, {"out_of_range": 1}),
    ("vmc", vmc_good, vmc_bad, {"out_of_range": 1, "bad_quaternion": 1}),
]


def all_finite(msg: dict[str, Any]) -> bool:
    return all(np.isfinite(f32(msg[k], w)).all() for k, w in (("rot", 4), ("trans", 3),
                                                               ("pos", 3)))


@pytest.mark.parametrize(("fmt", "good", "bad", "reasons"),
                         [pytest.param(*c, id=c[0]) for c in CASES])
def test_huge_values_are_dropped_counted_and_never_sent(
        tmp_path: Path, fmt: str, good: Callable[[App, int], bytes],
        bad: Callable[[App], list[bytes]], reasons: dict[str, int]) -> None:
    async def main() -> tuple[list[dict[str, Any]], str]:
        app = await started(udp_config(tmp_path, avatars=AVATARS, fmt=fmt,
                                       server={"max_position_m": 100.0}))
        try:
            async with await ws_connect(app.port) as ws:
                assert (await recv(ws))["type"] == "hello"
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    for d in bad(app):
                        s.sendto(d, app.source_addresses["p"])
                    await asyncio.sleep(0.2)
                    s.sendto(good(app, 10), app.source_addresses["p"])
                got = [await recv(ws), await recv(ws)]  # the performer's pose and child's
                text = (await http(app.port, "GET", "/metrics")).body.decode()
                return got, text
        finally:
            await app.stop()

    got, text = asyncio.run(asyncio.wait_for(main(), 60))
    assert {m["avatar"] for m in got} == {"performer:p", "child"}
    assert all(all_finite(m) for m in got)
    samples = parse_prometheus(text)
    for reason, n in reasons.items():
        assert metric(samples, "egonorm_decode_errors_total", source="p", reason=reason) == n
    assert metric(samples, "egonorm_frames_in_total", source="p") == 1


def test_range_check_reasons() -> None:
    b = FrameBounds(10.0)
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    pos = np.zeros((3, 3))
    assert b.check(rot, pos) is None
    pos[2, 1] = -10.5
    assert b.check(rot, pos)[0] == "out_of_range"  # type: ignore[index]
    pos[2, 1] = np.nan
    assert b.check(rot, pos)[0] == "nonfinite"  # type: ignore[index]
    pos[2, 1] = 0.0
    for q in ([0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [np.inf, 0, 0, 0]):
        rot[1] = q
        assert b.check(rot, pos) is not None
    with pytest.raises(ValueError, match="max_position_m"):
        FrameBounds(float("inf"))


def test_nonfinite_poses_never_reach_a_client(tmp_path: Path) -> None:
    """The output guard: a frame that bypasses ingest (straight into the pipeline) and
    retargets to numbers beyond float32 is dropped and counted, not sent as inf."""
    from egonorm_server.frames import Frame

    async def main() -> tuple[dict[str, Any], str]:
        app = await started(udp_config(tmp_path, avatars=AVATARS))
        try:
            async with await ws_connect(app.port) as ws:
                await recv(ws)
                assert app.pipeline is not None
                t = MOTION.translations[0].copy()
                t[0] = 1e300
                app.pipeline.on_frame("p", Frame("p", 1, None, MOTION.rotations[0].copy(), t))
                await asyncio.sleep(0.2)
                app.pipeline.on_frame("p", Frame("p", 2, None, MOTION.rotations[0].copy(),
                                                 MOTION.translations[0].copy()))
                msg = await recv(ws)
                text = (await http(app.port, "GET", "/metrics")).body.decode()
                return msg, text
        finally:
            await app.stop()

    msg, text = asyncio.run(asyncio.wait_for(main(), 60))
    assert msg["seq"] == 2 and all_finite(msg)
    assert metric(parse_prometheus(text), "egonorm_frames_dropped_total",
                  reason="nonfinite_pose") == 1
