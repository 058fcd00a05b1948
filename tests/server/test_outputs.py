"""VMC output (checked with python-osc, over a real UDP socket) and the BVH recorder."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np
import pytest
from egonorm_server.characters import calibration_pose, load_character, performer_from_clip
from egonorm_server.metrics import Metrics
from egonorm_server.outputs import (
    UNITY_BONES,
    BvhRecorder,
    VmcBones,
    VmcSender,
    calibration_origin,
    free_path,
    to_unity_position,
    to_unity_rotation,
)
from egonorm_server.pipeline import StreamPose
from live_helpers import DATA_DIR, DEMO_BVH, FakeClock, demo_motion
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import Character
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion


@pytest.fixture(scope="module")
def motion() -> Motion:
    return demo_motion(60)


@pytest.fixture(scope="module")
def performer() -> Character:
    return performer_from_clip(read_bvh(DEMO_BVH), "auto", 0, name="p")


def poses(performer: Character, avatar: Character, motion: Motion, name: str = "a",
          method: str = "copy") -> list[StreamPose]:
    rt = Retargeter(performer, avatar, method)
    out = []
    for f in range(motion.num_frames):
        p = rt.step(motion.rotations[f], motion.translations[f])
        out.append(StreamPose(name, f, None, 0.0, 0.0, p.rotations.copy(),
                              p.translations.copy(), p.world_rotations.copy(),
                              p.world_positions.copy()))
    return out


# ----------------------------------------------------------------------------- VMC

def test_unity_conventions() -> None:
    np.testing.assert_array_equal(to_unity_position(np.array([1.0, 2.0, 3.0])), [-1, 2, 3])
    np.testing.assert_array_equal(to_unity_rotation(np.array([0.5, 0.1, 0.2, 0.3])),
                                  [0.1, -0.2, -0.3, 0.5])
    # a rotation about +Y by a turns the other way in the mirrored frame: same axis, -a
    q = quat.from_axis_angle([0.0, 1.0, 0.0], 0.4)
    u = to_unity_rotation(q)
    assert u[1] == pytest.approx(-np.sin(0.2)) and u[3] == pytest.approx(np.cos(0.2))
    assert UNITY_BONES["leftUpperArm"] == "LeftUpperArm" and UNITY_BONES["hips"] == "Hips"
    assert UNITY_BONES["rightToes"] == "RightToes" and UNITY_BONES["upperChest"] == "UpperChest"


def _osc(addr: str, *args: str | int | float) -> bytes:
    m = OscMessageBuilder(addr)
    for a in args:
        m.add_arg(a, "s" if isinstance(a, str) else "i" if isinstance(a, int) else "f")
    return bytes(m.build().dgram)


@pytest.mark.parametrize("max_datagram", [1200, 600, 65507])
def test_bundles_are_byte_identical_to_python_osc(performer: Character, motion: Motion,
                                                  max_datagram: int) -> None:
    """The frame's messages, in order, across datagrams of at most ``max_datagram`` bytes,
    each a bundle python-osc builds byte for byte the same; ``/VMC/Ext/OK`` last."""
    avatar = load_character("child")
    sender = VmcSender("a", avatar, "127.0.0.1", 9, Metrics(), FakeClock(),
                       max_datagram=max_datagram)
    pose = poses(performer, avatar, motion)[20]
    data = sender.encode(pose)
    pos, rot = sender.bones.local(pose.world_rotations, pose.world_positions)
    want = [_osc("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)]
    for name, p, q in zip(sender.bones.unity, to_unity_position(pos), to_unity_rotation(rot),
                          strict=True):
        want.append(_osc("/VMC/Ext/Bone/Pos", name, *map(float, p), *map(float, q)))
    want += [_osc("/VMC/Ext/T", 0.0), _osc("/VMC/Ext/OK", 1)]
    got = []
    for dg in data:
        assert len(dg) <= max_datagram
        bundle = OscBundle(dg)
        msgs = [bytes(bundle.content(i).dgram) for i in range(bundle.num_contents)]
        b = OscBundleBuilder(IMMEDIATELY)
        for m in bundle:
            b.add_content(m)
        assert dg == b.build().dgram
        got += msgs
    assert got == want
    # 22 bones of ~80 bytes: one datagram without a limit, two at VirtualMotionCapture's 1200
    assert len(data) == {65507: 1, 1200: 2, 600: 4}[max_datagram]
    with pytest.raises(ValueError, match="too small"):
        VmcSender("a", avatar, "127.0.0.1", 9, Metrics(), FakeClock(), max_datagram=100)


def test_origin_moves_the_hips_only(performer: Character, motion: Motion) -> None:
    avatar = load_character("child")
    pose = poses(performer, avatar, motion)[20]
    plain = VmcSender("a", avatar, "127.0.0.1", 9, Metrics(), FakeClock())
    moved = VmcSender("a", avatar, "127.0.0.1", 9, Metrics(), FakeClock(),
                      origin=np.array([0.84, 0.0, 0.2]))

    def bones(sender: VmcSender) -> dict[str, list[float]]:
        out = {}
        for dg in sender.encode(pose):
            for m in OscBundle(dg):
                if m.address == "/VMC/Ext/Bone/Pos":
                    out[m.params[0]] = m.params[1:]
        return out

    a, b = bones(plain), bones(moved)
    for name in a:
        d = np.subtract(a[name], b[name])
        # Unity X is egonorm -X: the origin's x = 0.84 shifts Unity X by -0.84
        want = [-0.84, 0, 0.2, 0, 0, 0, 0] if name == "Hips" else [0.0] * 7
        np.testing.assert_allclose(d, want, atol=1e-6)


def test_vmc_over_udp_parsed_by_python_osc(performer: Character, motion: Motion) -> None:
    avatar = load_character("ogre")
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    clock = FakeClock()
    sender = VmcSender("a", avatar, "127.0.0.1", rx.getsockname()[1], Metrics(), clock)
    try:
        ps = poses(performer, avatar, motion)
        other = StreamPose("b", 0, None, 0, 0, *(np.zeros(1),) * 4)
        sender(other)                                  # another avatar's stream: ignored
        clock.advance(0.5)
        sender(ps[30])
        msgs = []
        while not msgs or msgs[-1].address != "/VMC/Ext/OK":
            dg = rx.recv(65536)
            assert len(dg) <= 1200
            msgs += list(OscBundle(dg))
    finally:
        rx.close()
        sender.close()
    addrs = [m.address for m in msgs]
    assert addrs[0] == "/VMC/Ext/Root/Pos" and addrs[-2:] == ["/VMC/Ext/T", "/VMC/Ext/OK"]
    assert msgs[-1].params == [1] and msgs[-2].params[0] == pytest.approx(0.5)
    bones = {m.params[0]: np.array(m.params[1:], dtype=np.float64) for m in msgs[1:-2]}
    expected = [UNITY_BONES[c] for c in VmcBones(avatar).canonical]
    assert list(bones) == expected and "Hips" in bones and "LeftLowerArm" in bones
    # the Hips carry the avatar's world position (Unity axes, float32)
    h = avatar.humanoid.index("hips")
    hips_pos = ps[30].world_positions[h]
    np.testing.assert_allclose(bones["Hips"][:3], [-hips_pos[0], hips_pos[1], hips_pos[2]],
                               atol=1e-6)
    # converting back gives the normalized local rotations; composing them down the chain
    # gives each bone's world rotation relative to its rest: G * G0^-1
    G0, _ = avatar.rest_world()
    world: dict[str, np.ndarray] = {}
    vb = VmcBones(avatar)
    for i, c in enumerate(vb.canonical):
        x, y, z, w = bones[UNITY_BONES[c]][3:]
        local = np.array([w, x, -y, -z])
        parent = vb.parent[i]
        world[c] = local if parent < 0 else quat.mul(world[vb.canonical[parent]], local)
        j = vb.joint[i]
        ref = quat.mul(ps[30].world_rotations[j], quat.conj(G0[j]))
        assert abs(float(np.dot(world[c], ref))) == pytest.approx(1.0, abs=1e-5), c


def test_rest_pose_sends_identity_rotations(performer: Character) -> None:
    avatar = load_character("longarms")
    G, P = avatar.rest_world()
    pos, rot = VmcBones(avatar).local(G, P)
    np.testing.assert_allclose(np.abs(rot[:, 0]), 1.0, atol=1e-12)


# ----------------------------------------------------------------------------- BVH

def read_motion(path: Path, scale: float) -> Motion:
    return clip_to_motion(read_bvh(path), scale)[0]


def quat_error(a: np.ndarray, b: np.ndarray) -> float:
    """Largest component difference of two quaternion arrays, up to sign."""
    return float(np.max(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))))


def test_recording_round_trips_in_the_avatars_units(tmp_path: Path, performer: Character,
                                                    motion: Motion) -> None:
    # a BVH avatar in CMU units (0.0564 m each): the file keeps its units and joint names
    avatar = load_character(DATA_DIR / "cmu_141_18_peekaboo.bvh")
    assert avatar.unit_scale != 1.0
    ps = poses(performer, avatar, motion, method="copy")
    rec = BvhRecorder("a", avatar, tmp_path / "take.bvh", 1 / 60, "0.0166667")
    for p in ps:
        rec(p)
    rec(StreamPose("other", 0, None, 0, 0, *(np.zeros(1),) * 4))  # not this avatar: ignored
    rec.close()
    rec.close()
    clip = read_bvh(rec.path)
    assert clip.num_frames == len(ps) and clip.frame_time_text == "0.0166667"
    assert clip.names == avatar.skeleton.names
    assert clip.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert all(not any(c.endswith("position") for c in ch) for ch in clip.channels[1:])
    np.testing.assert_array_equal(clip.offsets[0], 0.0)
    np.testing.assert_allclose(clip.offsets[1:], avatar.skeleton.offsets[1:] / avatar.unit_scale,
                               rtol=1e-12)
    back = read_motion(rec.path, avatar.unit_scale)
    rot = np.stack([p.rotations for p in ps])
    trans = np.stack([p.translations for p in ps])
    assert quat_error(back.rotations, rot) < 1e-10
    np.testing.assert_allclose(back.translations, trans, atol=1e-9)


def test_recording_is_valid_after_every_frame(tmp_path: Path, performer: Character,
                                              motion: Motion) -> None:
    """A file cut at any point between frames (kill -9) parses with the frames so far."""
    avatar = load_character("child")
    ps = poses(performer, avatar, motion)
    rec = BvhRecorder("a", avatar, tmp_path / "live.bvh", 1 / 60)
    try:
        assert read_bvh(rec.path).num_frames == 0
        for k, p in enumerate(ps[:12], 1):
            rec(p)
            snapshot = tmp_path / f"cut{k}.bvh"
            snapshot.write_bytes(rec.path.read_bytes())  # what a kill -9 now would leave
            assert read_bvh(snapshot).num_frames == k
        big = ps * 10
        for p in big:                                     # the count field outgrows 2 digits
            rec(p)
        assert read_bvh(rec.path).num_frames == 12 + len(big)
    finally:
        rec.close()


def test_existing_recordings_are_never_overwritten(tmp_path: Path) -> None:
    avatar = load_character("child")
    first = BvhRecorder("a", avatar, tmp_path / "take.bvh", 1 / 30)
    second = BvhRecorder("a", avatar, tmp_path / "take.bvh", 1 / 30)
    first.close()
    second.close()
    assert (first.path.name, second.path.name) == ("take.bvh", "take-1.bvh")
    assert free_path(tmp_path / "take.bvh").name == "take-2.bvh"


def test_server_sends_vmc_to_a_python_osc_server(tmp_path: Path, performer: Character) -> None:
    """The configured VMC output of a running server, received by python-osc's own
    ThreadingOSCUDPServer + Dispatcher, is the avatar's pose in Unity conventions."""
    import asyncio
    import threading

    from egonorm_server.ingest.native import NativeDecoder, encode_frame
    from live_helpers import started, udp_config
    from pythonosc.dispatcher import Dispatcher
    from pythonosc.osc_server import ThreadingOSCUDPServer

    got: dict[str, list[float]] = {}
    ok = threading.Event()
    disp = Dispatcher()
    disp.map("/VMC/Ext/Bone/Pos", lambda addr, name, *v: got.__setitem__(name, list(v)))
    disp.map("/VMC/Ext/OK", lambda addr, *v: ok.set())
    osc = ThreadingOSCUDPServer(("127.0.0.1", 0), disp)
    thread = threading.Thread(target=osc.serve_forever, daemon=True)
    thread.start()
    motion = demo_motion(200)
    cfg = udp_config(tmp_path, avatars=[{"name": "ogre", "character": "ogre", "method": "copy"}],
                     outputs=[{"type": "vmc", "avatar": "ogre", "host": "127.0.0.1",
                               "port": osc.server_address[1]}])

    async def main() -> bytes:
        app = await started(cfg)
        try:
            sk = app.pipeline.performers["p"].character.skeleton  # type: ignore[union-attr]
            data = encode_frame("p", sk, motion.rotations[150], motion.translations[150], seq=1)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(data, app.source_addresses["p"])
            assert await asyncio.to_thread(ok.wait, 10)
            assert app.vmc[0].sent == 1
            return data
        finally:
            await app.stop()

    try:
        data = asyncio.run(main())
    finally:
        osc.shutdown()
        osc.server_close()
    avatar = load_character("ogre")
    frame = NativeDecoder({"p": performer.skeleton}).feed(data)[0]
    ref = Retargeter(performer, avatar, "copy").step(frame.rotations, frame.translations)
    bones = VmcBones(avatar)
    pos, rot = bones.local(ref.world_rotations, ref.world_positions)
    # the default origin: where the avatar's hips stood in the calibration pose (frame 0 of
    # the demo clip, the performer 0.84 m to the side), so the avatar arrives at the origin
    origin = calibration_origin(performer, avatar, *calibration_pose(read_bvh(DEMO_BVH),
                                                                     "auto", 0))
    assert np.hypot(origin[0], origin[2]) > 0.5 and origin[1] == 0.0
    pos[bones.canonical.index("hips")] -= origin
    assert list(got) == bones.unity
    for i, name in enumerate(bones.unity):
        np.testing.assert_allclose(got[name][:3], to_unity_position(pos[i]), atol=2e-6)
        np.testing.assert_allclose(got[name][3:], to_unity_rotation(rot[i]), atol=2e-6)
