"""The native msgpack ingest frame: round trips, runtime skeletons, and every bad input."""

from __future__ import annotations

import math
from pathlib import Path

import msgpack
import numpy as np
import pytest
from egonorm_server.ingest import (
    NativeDecoder,
    axis_skeleton,
    encode_frame,
    encode_skeleton,
    skeleton_to_bvh,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.skeleton import Skeleton

DATA = Path(__file__).resolve().parents[2] / "tests" / "data"
F32_ANGLE = 1e-6  # rad: float32 quaternion components round-trip within ~6e-8


def angle(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """Largest rotation angle [rad] between corresponding quaternions."""
    d = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return float(np.max(2.0 * np.arccos(d)))


def random_pose(skel: Skeleton, seed: int = 0) -> tuple[NDArray[np.float64],
                                                       NDArray[np.float64]]:
    rng = np.random.default_rng(seed)
    rot = quat.normalize(rng.normal(size=(skel.num_joints, 4)))
    rot[skel.is_end] = (1.0, 0.0, 0.0, 0.0)
    trans = skel.offsets.copy()
    trans[0] = rng.uniform(-1, 1, 3)
    return rot, trans


@pytest.fixture(scope="module")
def cmu() -> Skeleton:
    return clip_to_motion(read_bvh(DATA / "cmu_74_12_thinker.bvh"))[0].skeleton


def test_frame_round_trip_within_float32(cmu: Skeleton) -> None:
    rot, trans = random_pose(cmu)
    dec = NativeDecoder({"alice": cmu})
    frames = dec.feed(encode_frame("alice", cmu, rot, trans, seq=41, capture_time=12.5))
    assert len(frames) == 1
    f = frames[0]
    assert (f.performer, f.seq, f.capture_time) == ("alice", 41, 12.5)
    assert f.rotations.shape == (cmu.num_joints, 4)
    assert angle(f.rotations, rot) < F32_ANGLE
    assert np.allclose(f.translations, trans, atol=1e-6)
    assert np.all(f.rotations[cmu.is_end] == (1.0, 0.0, 0.0, 0.0))
    assert dec.stats.frames == 1 and dec.stats.errors_total == 0


def test_optional_fields_and_translations(cmu: Skeleton) -> None:
    rot, trans = random_pose(cmu, 1)
    trans[5] += (0.01, -0.02, 0.03)  # an animated non-root translation
    dec = NativeDecoder({"a": cmu})
    f = dec.feed(encode_frame("a", cmu, rot, trans, include_translations=True))[0]
    assert f.seq is None and f.capture_time is None
    assert np.allclose(f.translations, trans, atol=1e-6)
    g = dec.feed(encode_frame("a", cmu, rot, trans))[0]  # without trans: offsets
    assert np.allclose(g.translations[5], cmu.offsets[5])
    assert np.allclose(g.translations[0], trans[0], atol=1e-6)


def test_runtime_skeleton_declaration() -> None:
    skel = axis_skeleton()
    rot, trans = random_pose(skel, 2)
    dec = NativeDecoder()
    frame_msg = encode_frame("bob", skel, rot, trans, seq=0)
    assert dec.feed(frame_msg) == []
    assert dec.stats.decode_errors["unknown_performer"] == 1
    assert dec.feed(encode_skeleton("bob", skeleton_to_bvh(skel))) == []
    declared = dec.pop_declared()
    assert [p for p, _ in declared] == ["bob"]
    assert declared[0][1].names == skel.names
    assert np.allclose(declared[0][1].offsets, skel.offsets)
    f = dec.feed(frame_msg)[0]
    assert angle(f.rotations, rot) < F32_ANGLE
    # the sender repeats its declaration: no new event, counted as a repeat
    dec.feed(encode_skeleton("bob", skeleton_to_bvh(skel)))
    assert dec.pop_declared() == []
    assert dec.stats.counters["skeleton_repeats"] == 1
    assert "bob" in dec.skeletons


def test_declaration_in_centimetres_and_bare_hierarchy() -> None:
    text = ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
            "Zrotation Xrotation Yrotation\n JOINT Head\n {\n  OFFSET 0 50 0\n  CHANNELS 3 "
            "Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\n")
    dec = NativeDecoder()
    dec.feed(encode_skeleton("c", text, units="cm"))
    (_, skel), = dec.pop_declared()
    assert skel.names == ("Hips", "Head", "Head_end")
    assert np.allclose(skel.offsets[1], (0, 0.5, 0))


def test_configured_skeleton_is_authoritative(cmu: Skeleton) -> None:
    dec = NativeDecoder({"alice": cmu})
    dec.feed(encode_skeleton("alice", skeleton_to_bvh(axis_skeleton())))
    assert dec.stats.decode_errors["skeleton_conflict"] == 1
    assert dec.skeletons["alice"] is cmu
    dec.feed(encode_skeleton("alice", skeleton_to_bvh(cmu)))
    assert dec.stats.counters["skeleton_repeats"] == 1
    assert dec.pop_declared() == []


def test_declaration_limits(cmu: Skeleton) -> None:
    text = skeleton_to_bvh(cmu)
    dec = NativeDecoder(max_performers=2)
    for name in ("p1", "p2", "p3"):
        dec.feed(encode_skeleton(name, text))
    assert [p for p, _ in dec.pop_declared()] == ["p1", "p2"]
    assert dec.stats.decode_errors["too_many_performers"] == 1
    closed = NativeDecoder(allow_declare=False)
    closed.feed(encode_skeleton("p1", text))
    assert closed.stats.decode_errors["declare_disabled"] == 1
    bad = NativeDecoder()
    bad.feed(encode_skeleton("p1", "HIERARCHY\nROOT x\n{\n"))
    assert bad.stats.decode_errors["bad_skeleton"] == 1


def _msg(skel: Skeleton, **changes: object) -> bytes:
    rot, trans = random_pose(skel, 3)
    base = msgpack.unpackb(encode_frame("a", skel, rot, trans, seq=1, capture_time=0.5))
    base.update(changes)
    for k in [k for k, v in changes.items() if v is ...]:
        del base[k]
    return msgpack.packb(base, use_bin_type=True)


def _bad_cases(skel: Skeleton) -> list[tuple[bytes, str]]:
    n = int((~skel.is_end).sum())
    good = _msg(skel)
    nan_rot = np.ones(4 * n, "<f4")
    nan_rot[7] = np.nan
    zero_rot = np.zeros(4 * n, "<f4")
    return [
        (b"", "not_msgpack"),
        (b"\xc1garbage", "not_msgpack"),
        (good[:-5], "not_msgpack"),  # truncated
        (good + b"\x00", "not_msgpack"),  # trailing bytes
        (msgpack.packb([1, 2, 3]), "not_a_map"),
        (_msg(skel, v=2), "unknown_version"),
        (_msg(skel, v=True), "unknown_version"),
        (_msg(skel, v=...), "unknown_version"),
        (_msg(skel, type="pose"), "unknown_type"),
        (_msg(skel, performer=...), "bad_field"),
        (_msg(skel, performer=7), "bad_field"),
        (_msg(skel, performer="nobody"), "unknown_performer"),
        (_msg(skel, seq=-1), "bad_field"),
        (_msg(skel, seq=True), "bad_field"),
        (_msg(skel, seq=1.5), "bad_field"),
        (_msg(skel, t="now"), "bad_field"),
        (_msg(skel, t=math.nan), "nonfinite"),
        (_msg(skel, t=math.inf), "nonfinite"),
        (_msg(skel, rot=...), "bad_field"),
        (_msg(skel, rot=[1.0, 0.0, 0.0, 0.0]), "bad_field"),
        (_msg(skel, rot=np.ones(4 * (n - 1), "<f4").tobytes()), "wrong_count"),
        (_msg(skel, rot=np.ones(4 * n + 1, "<f4").tobytes()), "wrong_count"),
        (_msg(skel, pos=np.ones(2, "<f4").tobytes()), "wrong_count"),
        (_msg(skel, trans=np.ones(3 * n - 3, "<f4").tobytes()), "wrong_count"),
        (_msg(skel, rot=nan_rot.tobytes()), "nonfinite"),
        (_msg(skel, pos=np.array([0, np.inf, 0], "<f4").tobytes()), "nonfinite"),
        (_msg(skel, rot=zero_rot.tobytes()), "bad_quaternion"),
    ]


def test_bad_datagrams_are_counted_by_reason_and_never_raise(cmu: Skeleton) -> None:
    cases = _bad_cases(cmu)
    dec = NativeDecoder({"a": cmu})
    expected: dict[str, int] = {}
    for data, reason in cases:
        assert dec.feed(data) == [], reason
        expected[reason] = expected.get(reason, 0) + 1
        assert dict(dec.stats.decode_errors) == expected, reason
        assert dec.stats.last_error is not None and dec.stats.last_error.startswith(reason)
    assert dec.stats.nonfinite == expected["nonfinite"]
    # and it keeps going
    assert len(dec.feed(_msg(cmu))) == 1


def test_oversized_datagram(cmu: Skeleton) -> None:
    good = _msg(cmu)
    dec = NativeDecoder({"a": cmu}, max_datagram=len(good) - 1)
    assert dec.feed(good) == []
    assert dec.stats.oversized == 1
    assert len(NativeDecoder({"a": cmu}, max_datagram=len(good)).feed(good)) == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_arbitrary_bytes_never_raise(data: bytes) -> None:
    dec = NativeDecoder({"a": axis_skeleton()})
    assert dec.feed(data) == [] or dec.stats.frames == 1
    assert dec.stats.decode_errors.get("internal", 0) == 0


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "type", "performer", "seq", "t", "rot", "pos",
                                        "trans", "bvh", "units"]),
                       st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                                 st.floats(), st.text(max_size=8), st.binary(max_size=64)),
                       max_size=10))
def test_arbitrary_maps_never_raise(msg: dict[str, object]) -> None:
    dec = NativeDecoder({"a": axis_skeleton()})
    dec.feed(msgpack.packb(msg, use_bin_type=True))
    assert dec.stats.decode_errors.get("internal", 0) == 0


def _reference_decode(skel: Skeleton, rot: NDArray[np.float32], pos: NDArray[np.float32],
                      trans: NDArray[np.float32] | None) -> tuple[NDArray[np.float64],
                                                                   NDArray[np.float64]]:
    """The frame arrays by plain numpy (the format's definition in docs/protocol.md)."""
    from egonorm_server.ingest._channels import channel_joints

    idx = channel_joints(skel)
    q = rot.astype(np.float64).reshape(-1, 4)
    r = np.zeros((skel.num_joints, 4))
    r[:, 0] = 1.0
    r[idx] = q / np.linalg.norm(q, axis=1)[:, None]
    t = skel.offsets.copy()
    if trans is not None:
        t[idx] = trans.astype(np.float64).reshape(-1, 3)
    t[0] = pos.astype(np.float64)
    return r, t


@pytest.mark.parametrize("with_trans", [False, True])
def test_decode_kernel_matches_a_numpy_reference(cmu: Skeleton, with_trans: bool) -> None:
    from egonorm_server.ingest._channels import channel_joints

    n = channel_joints(cmu).size
    rng = np.random.default_rng(7)
    dec = NativeDecoder({"a": cmu})
    for _ in range(20):
        rot = rng.normal(size=4 * n).astype("<f4")  # not normalised: the decoder does it
        pos = rng.uniform(-2, 2, 3).astype("<f4")
        trans = rng.uniform(-0.5, 0.5, 3 * n).astype("<f4") if with_trans else None
        msg = {"v": 1, "type": "frame", "performer": "a", "rot": rot.tobytes(),
               "pos": pos.tobytes()}
        if trans is not None:
            msg["trans"] = trans.tobytes()
        f = dec.feed(msgpack.packb(msg, use_bin_type=True))[0]
        r, t = _reference_decode(cmu, rot, pos, trans)
        np.testing.assert_allclose(f.rotations, r, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(f.translations, t)
        assert f.rotations.flags.c_contiguous and f.rotations.dtype == np.float64


def test_decoded_frames_own_their_arrays(cmu: Skeleton) -> None:
    """Frames sit in the latest-frame slot while the next datagram is decoded."""
    r1, t1 = random_pose(cmu, 1)
    r2, t2 = random_pose(cmu, 2)
    dec = NativeDecoder({"a": cmu})
    f1 = dec.feed(encode_frame("a", cmu, r1, t1))[0]
    keep = f1.rotations.copy(), f1.translations.copy()
    dec.feed(encode_frame("a", cmu, r2, t2))
    np.testing.assert_array_equal(f1.rotations, keep[0])
    np.testing.assert_array_equal(f1.translations, keep[1])


def test_nonfinite_trans_is_counted(cmu: Skeleton) -> None:
    from egonorm_server.ingest._channels import channel_joints

    n = channel_joints(cmu).size
    trans = np.zeros(3 * n, "<f4")
    trans[5] = np.nan
    dec = NativeDecoder({"a": cmu})
    assert dec.feed(_msg(cmu, trans=trans.tobytes())) == []
    assert dec.stats.decode_errors == {"nonfinite": 1}
    assert dec.stats.last_error is not None and "trans" in dec.stats.last_error
