"""``egonorm send`` into a UDP socket on 127.0.0.1, decoded back with the server decoders."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from egonorm_cli.cli import main
from egonorm_server.frames import Frame
from egonorm_server.ingest import (
    AxisBinaryDecoder,
    AxisStringDecoder,
    NativeDecoder,
    VmcDecoder,
    axis_skeleton,
    vmc_skeleton,
)
from egonorm_server.ingest._stats import IngestStats
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, motion_to_clip, read_bvh, write_bvh
from egonorm_core.fk import forward
from egonorm_core.humanoid import HumanoidMap, find_humanoid_map
from egonorm_core.skeleton import Motion, Skeleton

DATA = Path(__file__).resolve().parents[2] / "tests" / "data"
THINKER = DATA / "cmu_74_12_thinker.bvh"


def angle(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    d = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return float(np.max(2.0 * np.arccos(d)))


@pytest.fixture
def receiver() -> Iterator[socket.socket]:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.05)  # loopback datagrams are queued by the time sendto returns
        yield s


def drain(sock: socket.socket) -> list[bytes]:
    out = []
    try:
        while True:
            out.append(sock.recv(65535))
    except TimeoutError:
        return out


def send(sock: socket.socket, path: Path, fmt: str, *extra: str) -> list[bytes]:
    port = sock.getsockname()[1]
    rc = main(["send", str(path), "--to", f"udp://127.0.0.1:{port}", "--format", fmt,
               "--rate", "0", *extra])
    assert rc == 0
    return drain(sock)


def decode(dec: NativeDecoder | AxisBinaryDecoder | AxisStringDecoder | VmcDecoder,
           datagrams: list[bytes]) -> list[Frame]:
    frames = [f for d in datagrams for f in dec.feed(d)]
    stats: IngestStats = dec.stats
    assert stats.errors_total == 0, stats.as_dict()
    return frames


def random_motion(skel: Skeleton, frames: int = 8, seed: int = 0) -> Motion:
    rng = np.random.default_rng(seed)
    rot = quat.normalize(rng.normal(size=(frames, skel.num_joints, 4)))
    rot[:, skel.is_end] = (1.0, 0.0, 0.0, 0.0)
    trans = np.repeat(skel.offsets[None], frames, axis=0)
    trans[:, 0] = rng.uniform(-1, 1, (frames, 3)) + (0, 1, 0)
    return Motion(skel, rot, trans, 1 / 60)


def write_motion(tmp: Path, name: str, motion: Motion, scale: float, order: str) -> Path:
    path = tmp / name
    path.write_text(write_bvh(motion_to_clip(motion, scale=scale, orders=order)))
    return path


def test_native_round_trip(receiver: socket.socket, capsys: pytest.CaptureFixture[str]) -> None:
    motion = clip_to_motion(read_bvh(THINKER))[0]
    datagrams = send(receiver, THINKER, "native", "--frames", "30", "--performer", "thinker")
    assert "sent 30 frames" in capsys.readouterr().out
    dec = NativeDecoder()
    frames = decode(dec, datagrams)
    assert [p for p, _ in dec.pop_declared()] == ["thinker"]
    assert np.allclose(dec.skeletons["thinker"].offsets, motion.skeleton.offsets, atol=1e-9)
    assert [f.seq for f in frames] == list(range(30))
    for k, f in enumerate(frames):
        assert f.performer == "thinker"
        assert angle(f.rotations, motion.rotations[k]) < 1e-6
        assert np.allclose(f.translations, motion.translations[k], atol=1e-5)


def test_native_loop(receiver: socket.socket) -> None:
    path = DATA / "pybvh_rotation_first_root.bvh"
    motion = clip_to_motion(read_bvh(path))[0]
    frames = decode(NativeDecoder(), send(receiver, path, "native", "--loop", "--frames", "10"))
    assert [f.seq for f in frames] == list(range(10))
    for k, f in enumerate(frames):
        assert angle(f.rotations, motion.rotations[k % 4]) < 1e-6


@pytest.mark.parametrize("fmt", ["axis-bin", "axis-str"])
def test_axis_round_trip(receiver: socket.socket, tmp_path: Path, fmt: str) -> None:
    motion = random_motion(axis_skeleton())
    path = write_motion(tmp_path, "axis.bvh", motion, 0.01, "YXZ")
    datagrams = send(receiver, path, fmt, "--units", "cm", "--performer", "neuron")
    dec = AxisBinaryDecoder() if fmt == "axis-bin" else AxisStringDecoder()
    frames = decode(dec, datagrams)
    assert len(frames) == motion.num_frames
    for k, f in enumerate(frames):
        assert f.performer == "neuron"
        assert angle(f.rotations, motion.rotations[k]) < 1e-5
        assert np.allclose(f.translations, motion.translations[k], atol=1e-5)


def _bones(G: NDArray[np.float64], P: NDArray[np.float64], hmap: HumanoidMap
           ) -> dict[str, NDArray[np.float64]]:
    """Unit world directions (F, 3) of the body's long bones, by canonical name."""
    out = {}
    for a, b in (("hips", "head"), ("leftUpperArm", "leftLowerArm"),
                 ("leftLowerArm", "leftHand"), ("rightUpperArm", "rightLowerArm"),
                 ("rightLowerArm", "rightHand"), ("leftUpperLeg", "leftLowerLeg"),
                 ("leftLowerLeg", "leftFoot"), ("rightUpperLeg", "rightLowerLeg"),
                 ("rightLowerLeg", "rightFoot")):
        d = P[:, hmap.index(b)] - P[:, hmap.index(a)]
        out[f"{a}->{b}"] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def test_axis_from_another_skeleton_goes_through_the_humanoid_map(
        receiver: socket.socket, capsys: pytest.CaptureFixture[str]) -> None:
    """A CMU clip sent as Axis data: decoded by the server's decoder onto the Axis skeleton,
    every long bone points where the CMU bone points, and the hips stand at the Axis
    skeleton's hip height (not lying, not huge)."""
    motion = clip_to_motion(read_bvh(THINKER))[0]
    frames = decode(AxisBinaryDecoder(), send(receiver, THINKER, "axis-bin", "--frames", "40"))
    assert "through the humanoid map" in capsys.readouterr().err
    ax = axis_skeleton()
    got = Motion(ax, np.stack([f.rotations for f in frames]),
                 np.stack([f.translations for f in frames]), motion.frame_time)
    G_ax, P_ax = forward(got)
    G_s, P_s = forward(Motion(motion.skeleton, motion.rotations[:40],
                              motion.translations[:40], motion.frame_time))
    src_bones = _bones(G_s, P_s, find_humanoid_map(motion.skeleton))
    ax_bones = _bones(G_ax, P_ax, find_humanoid_map(ax))
    for name, d in src_bones.items():
        cos = np.sum(d * ax_bones[name], axis=-1)
        assert cos.min() > 0.97, f"{name}: {np.degrees(np.arccos(cos.min())):.1f} deg off"
    rest_y = P_ax[0, :, 1] - P_ax[0, :, 1].min()
    hips = find_humanoid_map(ax).index("hips")
    assert 0.8 < rest_y[hips] / 0.01 / 100 < 1.2   # about 1 m of leg, like the Axis skeleton


def test_axis_from_a_non_humanoid_is_refused(receiver: socket.socket,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    port = receiver.getsockname()[1]
    assert main(["send", str(DATA / "pybvh_rotation_first_root.bvh"), "--to",
                 f"udp://127.0.0.1:{port}", "--format", "axis-str"]) == 2
    err = capsys.readouterr().err
    assert "neither on the Axis skeleton nor a humanoid" in err and "missing:" in err
    assert drain(receiver) == []


def test_vmc_round_trip(receiver: socket.socket, tmp_path: Path) -> None:
    motion = random_motion(vmc_skeleton(), seed=3)
    path = write_motion(tmp_path, "vmc.bvh", motion, 1.0, "ZXY")
    frames = decode(VmcDecoder(performer="v"), send(receiver, path, "vmc", "--units", "m"))
    assert len(frames) == motion.num_frames
    for k, f in enumerate(frames):
        assert angle(f.rotations, motion.rotations[k]) < 1e-5
        assert np.allclose(f.translations, motion.translations[k], atol=1e-5)


def test_vmc_from_a_cmu_skeleton_uses_the_humanoid_map(receiver: socket.socket) -> None:
    motion = clip_to_motion(read_bvh(THINKER))[0]
    dec = VmcDecoder()
    frames = decode(dec, send(receiver, THINKER, "vmc", "--frames", "6"))
    assert len(frames) == 6 and dec.stats.counters["unknown_bone"] == 0
    for k, f in enumerate(frames):
        assert np.allclose(f.translations[0], motion.translations[k, 0], atol=1e-5)


@pytest.mark.parametrize("to, message", [
    ("tcp://127.0.0.1:9000", "only udp://"),
    ("udp://127.0.0.1", "expected udp://HOST:PORT"),
    ("udp://127.0.0.1:0", "expected udp://HOST:PORT"),
    ("127.0.0.1:9000", "only udp://"),
])
def test_bad_destinations(to: str, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["send", str(THINKER), "--to", to]) == 2
    assert message in capsys.readouterr().err


def test_missing_file_and_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["send", str(tmp_path / "nope.bvh"), "--to", "udp://127.0.0.1:9"]) == 2
    assert "nope.bvh" in capsys.readouterr().err
    assert main(["send", str(THINKER), "--to", "udp://127.0.0.1:9", "--rate", "-1"]) == 2
    assert main(["send", str(THINKER), "--to", "udp://127.0.0.1:9", "--format", "axis-bin",
                 "--axis-order", "XXY"]) == 2
    assert "rotation order" in capsys.readouterr().err
