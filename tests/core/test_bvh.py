"""BVH parsing, writing, the portable form and conversion to metres/radians."""

from __future__ import annotations

import csv
import functools
import io
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from egonorm_core.bvh import (
    BvhClip,
    BvhError,
    clip_height,
    clip_to_motion,
    motion_to_clip,
    parse_bvh,
    portable,
    read_bvh,
    rest_positions,
    write_bvh,
)
from egonorm_core.conventions import CMU_ASF_UNIT_M, guess_unit_scale
from egonorm_core.skeleton import Motion, Skeleton

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "tests" / "data"
SHARED = REPO.parent / "shared" / "mocap"
CONFORMANCE = SHARED / "conformance"
DEMO = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"
NO_SHARED = f"shared mocap corpus not found at {SHARED}"

SHARED_FILES = (sorted(SHARED.glob("*.bvh")) + sorted(CONFORMANCE.glob("*.bvh"))
                if SHARED.is_dir() else [])
BUNDLED_FILES = sorted(DATA.glob("*.bvh")) + [DEMO]

#: (non-End-Site joints, frames) of the bundled files, from the manifests.
BUNDLED_COUNTS = {
    "cmu_74_12_thinker.bvh": (31, 303),
    "cmu_141_18_peekaboo.bvh": (31, 389),
    "cmu_143_35_macarena.bvh": (31, 1280),
    "pybvh_rotation_first_root.bvh": (4, 4),
    "pybvh_full_precision_frame_time.bvh": (2, 3),
    "pybvh_bvh_test1_mixed_orders_zup.bvh": (24, 75),
    "bvhio_example_2frames.bvh": (18, 2),
    "mocapbank_crlf_tab_header.bvh": (19, 455),
    "bvhtools_test3_nonroot_6ch_first40.bvh": (19, 40),
}


def _params(paths: list[Path], reason: str = NO_SHARED) -> list[Any]:
    if not paths:
        return [pytest.param(None, marks=pytest.mark.skip(reason=reason))]
    where = {SHARED: "shared/", CONFORMANCE: "shared/conformance/"}
    return [pytest.param(p, id=where.get(p.parent, "bundled/") + p.name) for p in paths]


def _shared(pattern: str) -> list[Path]:
    return [p for p in SHARED_FILES if re.fullmatch(pattern, p.name)]


def _manifest_counts() -> dict[str, tuple[int | None, int | None]]:
    """file -> (joints, frames) where a manifest gives them."""
    out: dict[str, tuple[int | None, int | None]] = {}
    main = SHARED / "MANIFEST.tsv"
    if main.is_file():
        for row in csv.DictReader(main.open(encoding="utf-8"), delimiter="\t"):
            out[row["file"]] = (int(row["joints"]), int(row["frames"]))
    conf = CONFORMANCE / "MANIFEST.tsv"
    if conf.is_file():
        for row in csv.DictReader(conf.open(encoding="utf-8"), delimiter="\t"):
            text = row["what it exercises"]
            j, f = re.search(r"\b(\d+) joints", text), re.search(r"\b(\d+) frames", text)
            out[row["file"]] = (int(j[1]) if j else None, int(f[1]) if f else None)
    return out


@functools.cache
def _read(path: Path) -> BvhClip:
    return read_bvh(path)


def _bundled(name: str) -> BvhClip:
    return _read(DATA / name)


def _same_rotation(q: np.ndarray, r: np.ndarray, tol: float) -> bool:
    """Quaternions (..., 4) equal up to sign."""
    d = np.minimum(np.abs(q - r).max(axis=-1), np.abs(q + r).max(axis=-1))
    return bool(np.all(d < tol))


def _scipy_wxyz(order: str, degrees: ArrayLike) -> np.ndarray:
    xyzw = Rotation.from_euler(order.upper(), degrees, degrees=True).as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


def _added_translations(clip: BvhClip) -> np.ndarray:
    """Translations as three.js's BVHLoader reads them: OFFSET + position channels."""
    t = np.repeat(clip.offsets[None], clip.num_frames, axis=0)
    for j, sl in enumerate(clip.channel_slices()):
        for k, c in enumerate(clip.channels[j]):
            if c.endswith("position"):
                t[:, j, "XYZ".index(c[0])] += clip.values[:, sl.start + k]
    return t


def _tiny(child_offset: str, child_channels: str, rows: list[str],
          root_offset: str = "0 0 0",
          root_channels: str = "6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
          ) -> str:
    return "\n".join([
        "HIERARCHY", "ROOT Hips", "{", f"\tOFFSET {root_offset}",
        f"\tCHANNELS {root_channels}", "\tJOINT Arm", "\t{", f"\t\tOFFSET {child_offset}",
        f"\t\tCHANNELS {child_channels}", "\t\tEnd Site", "\t\t{", "\t\t\tOFFSET 0 1 0",
        "\t\t}", "\t}", "}", "MOTION", f"Frames: {len(rows)}", "Frame Time: 0.5", *rows, ""])


# ----------------------------------------------------------------------------- parsing files

@pytest.mark.parametrize("path", _params(SHARED_FILES))
def test_shared_file_parses_with_manifest_counts(path: Path) -> None:
    clip = _read(path)
    joints, frames = _manifest_counts()[path.name]
    assert clip.source == path.name
    if joints is not None:
        assert int((~clip.is_end).sum()) == joints
    if frames is not None:
        assert clip.num_frames == frames
    assert clip.values.shape == (clip.num_frames, sum(map(len, clip.channels)))
    if path.parent == SHARED:
        assert joints is not None and frames is not None  # the main manifest has both


@pytest.mark.parametrize("path", _params(BUNDLED_FILES))
def test_bundled_file_counts(path: Path) -> None:
    clip = _read(path)
    joints, frames = BUNDLED_COUNTS[path.name]
    assert int((~clip.is_end).sum()) == joints
    assert clip.num_frames == frames


def test_bundled_data_is_redistributable_only() -> None:
    found = [p for d in ("tests", "egonorm_core", "configs", "clients", "docs", "benchmarks")
             for p in (REPO / d).rglob("bn[12]_*")]
    assert found == []
    ack = "The data used in this project was obtained from mocap.cs.cmu.edu."
    assert ack in (DATA / "README.md").read_text(encoding="utf-8")
    assert ack in (DEMO.parent / "README.md").read_text(encoding="utf-8")


# ----------------------------------------------------------------------------- round trip

@pytest.mark.parametrize("path", _params(SHARED_FILES) + _params(BUNDLED_FILES))
def test_write_read_round_trip_is_exact(path: Path) -> None:
    clip = _read(path)
    text = write_bvh(clip)
    back = parse_bvh(text)
    assert back.names == clip.names
    assert back.channels == clip.channels
    assert np.array_equal(back.parents, clip.parents)
    assert np.array_equal(back.is_end, clip.is_end)
    assert np.array_equal(back.offsets, clip.offsets)
    assert np.array_equal(back.values, clip.values)
    assert back.frame_time_text == clip.frame_time_text
    assert back.frame_time == clip.frame_time
    assert "\n\tJOINT " in text or clip.num_joints == 1
    assert write_bvh(back) == text


def test_frame_time_text_of_23976_fps_survives() -> None:
    clip = _bundled("pybvh_full_precision_frame_time.bvh")
    assert clip.frame_time_text == "0.0417083750417"
    assert clip.frame_time == 0.0417083750417
    text = write_bvh(clip)
    assert "\nFrame Time: 0.0417083750417\n" in text
    assert parse_bvh(text).frame_time_text == "0.0417083750417"
    motion, scale, _ = clip_to_motion(clip, "cm")
    assert motion_to_clip(motion, scale).frame_time_text == "0.0417083750417"
    other = motion_to_clip(motion, scale, frame_time_text=".04170837504170")
    assert other.frame_time_text == ".04170837504170"
    assert parse_bvh(write_bvh(other)).frame_time_text == ".04170837504170"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=9, max_size=9),
       st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=6, max_size=6))
def test_any_finite_numbers_round_trip_bit_exactly(vals: list[float], offs: list[float]) -> None:
    clip = parse_bvh(_tiny("0 1 0", "3 Zrotation Xrotation Yrotation", ["0 " * 9]))
    clip = BvhClip(clip.names, clip.parents,
                   np.array([offs[:3], offs[3:], [0.0, 1.0, 0.0]]), clip.is_end,
                   clip.channels, np.array([vals]), clip.frame_time)
    back = parse_bvh(write_bvh(clip))
    assert back.values.tobytes() == clip.values.tobytes()  # -0.0 keeps its sign too
    assert back.offsets.tobytes() == clip.offsets.tobytes()


def test_write_reorders_a_non_depth_first_skeleton_consistently() -> None:
    # breadth-first order: root, a, b, a's child, b's child
    skel = Skeleton(("root", "a", "b", "a1", "b1"), np.array([-1, 0, 0, 1, 2]),
                    np.arange(15.0).reshape(5, 3), np.array([0, 0, 0, 1, 1], bool))
    rng = np.random.default_rng(3)
    rot = rng.normal(size=(4, 5, 4))
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    rot[:, 3:] = [1, 0, 0, 0]
    trans = np.repeat(skel.offsets[None], 4, axis=0)
    trans[:, 0] = rng.normal(size=(4, 3))
    clip = motion_to_clip(Motion(skel, rot, trans, 0.1))
    back = parse_bvh(write_bvh(clip))
    order = [0, 1, 3, 2, 4]
    assert back.names == ("root", "a", "a_end", "b", "b_end")  # End Site names are derived
    motion, _, _ = clip_to_motion(back, "m")
    assert _same_rotation(motion.rotations[:, :3], rot[:, order][:, :3], 1e-10)
    np.testing.assert_allclose(motion.translations, trans[:, order], rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- channel layouts

def test_rotation_first_root_values_land_in_place() -> None:
    clip = _bundled("pybvh_rotation_first_root.bvh")
    assert clip.names == ("Hips", "Spine", "Head", "Head_end", "LeftLeg", "LeftLeg_end")
    assert clip.channels[0] == ("Zrotation", "Xrotation", "Yrotation",
                                "Xposition", "Yposition", "Zposition")
    assert [s.start for s in clip.channel_slices()] == [0, 6, 9, 12, 12, 15]
    assert clip.values[0, :6].tolist() == [5, -3, 0, 10, 50, -20]
    motion, scale, _ = clip_to_motion(clip, "m")
    assert scale == 1.0
    assert motion.translations[0, 0].tolist() == [10, 50, -20]
    assert motion.translations[3, 0].tolist() == [13, 53, -17]
    assert motion.translations[0, 1].tolist() == [0, 10, 0]   # OFFSET, no position channels
    assert _same_rotation(motion.rotations[:, 0], _scipy_wxyz("ZXY", clip.values[:, :3]), 1e-12)
    assert _same_rotation(motion.rotations[0, 2], _scipy_wxyz("ZYX", [4, 5, 6]), 1e-12)
    assert _same_rotation(motion.rotations[0, 4], _scipy_wxyz("XYZ", [7, 8, 9]), 1e-12)
    p = portable(clip)
    assert p.channels[0] == ("Xposition", "Yposition", "Zposition",
                             "Zrotation", "Xrotation", "Yrotation")
    assert p.values[0, :6].tolist() == [10, 50, -20, 5, -3, 0]


MIXED_ORDER_FILES = (_params(_shared(r"cmumax_131_01.*\.bvh"))
                     + _params([DATA / "pybvh_bvh_test1_mixed_orders_zup.bvh",
                                DATA / "pybvh_rotation_first_root.bvh",
                                DATA / "bvhtools_test3_nonroot_6ch_first40.bvh"]))


@pytest.mark.parametrize("path", MIXED_ORDER_FILES)
def test_rotations_equal_scipy_intrinsic_euler(path: Path) -> None:
    clip = _read(path)
    motion, _, _ = clip_to_motion(clip, "auto")
    orders = set()
    for j, sl in enumerate(clip.channel_slices()):
        cols = [sl.start + k for k, c in enumerate(clip.channels[j]) if c.endswith("rotation")]
        if not cols:
            assert np.all(motion.rotations[:, j] == [1, 0, 0, 0])
            continue
        order = "".join(c[0] for c in clip.channels[j] if c.endswith("rotation"))
        orders.add(order)
        expected = _scipy_wxyz(order, clip.values[:, cols])
        assert _same_rotation(motion.rotations[:, j], expected, 1e-12), clip.names[j]
    assert len(orders) >= 2


def test_partial_rotation_channels_compose_in_listed_order() -> None:
    clip = parse_bvh(_tiny("0 1 0", "2 Yrotation Xrotation", ["0 0 0 0 0 0 30 -50"]))
    motion, _, _ = clip_to_motion(clip, "m")
    assert _same_rotation(motion.rotations[0, 1], _scipy_wxyz("YX", [30, -50]), 1e-12)


def test_joint_without_channels_and_position_only_joint() -> None:
    clip = parse_bvh(_tiny("1 2 3", "3 Zposition Xposition Yposition", ["7 8 9"],
                           root_channels="0"))
    assert clip.channels[0] == ()
    motion, _, _ = clip_to_motion(clip, "m")
    assert motion.translations[0, 0].tolist() == [0, 0, 0]
    assert motion.translations[0, 1].tolist() == [8, 9, 7]
    assert np.all(motion.rotations == [1, 0, 0, 0])


# ----------------------------------------------------------------------------- position channels

def test_position_channels_replace_a_zero_offset() -> None:
    rows = ["0 0 0 0 0 0 1 2 3 0 0 0", "0 0 0 0 0 0 4 5 6 0 0 0"]
    clip = parse_bvh(_tiny("0 0 0", "6 Xposition Yposition Zposition Zrotation Xrotation "
                                    "Yrotation", rows))
    motion, _, _ = clip_to_motion(clip, "m")
    assert motion.translations[:, 1].tolist() == [[1, 2, 3], [4, 5, 6]]
    assert np.array_equal(_added_translations(clip), motion.translations)  # both readings agree


def test_position_channels_replace_a_nonzero_offset() -> None:
    rows = ["0 0 0 0 0 0 1 2 3 0 0 0", "0 0 0 0 0 0 4 5 6 0 0 0"]
    clip = parse_bvh(_tiny("10 20 30", "6 Xposition Yposition Zposition Zrotation Xrotation "
                                       "Yrotation", rows, root_offset="100 0 0"))
    motion, _, _ = clip_to_motion(clip, "m")
    assert motion.translations[:, 1].tolist() == [[1, 2, 3], [4, 5, 6]]  # not 11 22 33
    assert motion.translations[:, 0].tolist() == [[0, 0, 0], [0, 0, 0]]  # not 100 0 0
    assert motion.skeleton.offsets[1].tolist() == [10, 20, 30]


def test_missing_position_axis_comes_from_offset() -> None:
    clip = parse_bvh(_tiny("10 20 30", "4 Yposition Zrotation Xrotation Yrotation",
                           ["0 0 0 0 0 0 5 0 0 0"]))
    motion, _, _ = clip_to_motion(clip, "m")
    assert motion.translations[0, 1].tolist() == [10, 5, 30]


def test_nonroot_six_channels_bvhtools() -> None:
    clip = _bundled("bvhtools_test3_nonroot_6ch_first40.bvh")
    motion, scale, _ = clip_to_motion(clip, "m")
    six = [j for j in range(1, clip.num_joints) if len(clip.channels[j]) == 6]
    assert len(six) == 17
    slices = clip.channel_slices()
    for j in six + [0]:
        assert clip.channels[j][:3] == ("Xposition", "Yposition", "Zposition")
        assert np.array_equal(motion.translations[:, j], clip.values[:, slices[j]][:, :3])
    thigh = clip.names.index("thigh.L")
    assert np.ptp(motion.translations[:, thigh], axis=0).max() > 1e-3  # really varies
    neck = clip.names.index("neck")  # its channels repeat its OFFSET
    np.testing.assert_allclose(motion.translations[:, neck], clip.offsets[neck][None].repeat(40, 0))


@pytest.mark.parametrize("path", _params(_shared(r"bn1_walk_old_002\.bvh")))
def test_nonroot_six_channels_bandai_namco(path: Path) -> None:
    clip = _read(path)
    motion, scale, _ = clip_to_motion(clip, "auto")
    assert scale == 0.01
    hips = clip.names.index("Hips")
    sl = clip.channel_slices()[hips]
    np.testing.assert_array_equal(motion.translations[:, hips], clip.values[:, sl][:, :3] * 0.01)
    # root joint_Root sits at the origin, so the hips height is its own translation
    assert np.all(motion.translations[:, 0] == 0)
    assert 0.8 < motion.translations[0, hips, 1] < 1.0
    assert _added_translations(clip)[0, hips, 1] * 0.01 > 1.7  # three.js: doubled


# ----------------------------------------------------------------------------- portable form

@pytest.mark.parametrize("path", _params(SHARED_FILES) + _params(BUNDLED_FILES))
def test_portable_layout_and_same_motion(path: Path) -> None:
    clip = _read(path)
    p = portable(clip)
    assert p.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert np.all(p.offsets[0] == 0)
    for j in range(1, p.num_joints):
        if any(c.endswith("position") for c in p.channels[j]):
            assert p.channels[j][:3] == ("Xposition", "Yposition", "Zposition")
            assert np.all(p.offsets[j] == 0)
            sl = p.channel_slices()[j]
            assert np.any(p.values[:, sl][:, :3] != p.values[:1, sl][:, :3])  # it varies
    if not any(c.endswith("position") for ch in clip.channels[1:] for c in ch):
        assert not any(c.endswith("position") for ch in p.channels[1:] for c in ch)
    m1, _, _ = clip_to_motion(clip, 1.0)
    m2, _, _ = clip_to_motion(p, 1.0)
    np.testing.assert_allclose(m2.translations, m1.translations, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m2.rotations, m1.rotations, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(_added_translations(p), m2.translations)  # readers agree
    assert np.array_equal(parse_bvh(write_bvh(p)).values, p.values)


def test_portable_folds_constant_and_keeps_varying_translations() -> None:
    rows = ["9 8 7 0 0 0 1 2 3 0 0 0", "9 8 7 0 0 0 1 2 3 5 0 0"]
    six = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
    const = portable(parse_bvh(_tiny("10 20 30", six, rows, root_offset="4 4 4")))
    assert const.channels[:2] == (("Xposition", "Yposition", "Zposition", "Zrotation",
                                   "Yrotation", "Xrotation"), ("Zrotation", "Xrotation",
                                                               "Yrotation"))
    assert const.offsets[:2].tolist() == [[0, 0, 0], [1, 2, 3]]
    assert const.values.tolist() == [[9, 8, 7, 0, 0, 0, 0, 0, 0], [9, 8, 7, 0, 0, 0, 5, 0, 0]]
    rows[1] = "9 8 7 0 0 0 1 2.5 3 5 0 0"
    varying = portable(parse_bvh(_tiny("10 20 30", six, rows)))
    assert varying.channels[1] == ("Xposition", "Yposition", "Zposition",
                                   "Zrotation", "Xrotation", "Yrotation")
    assert varying.offsets[1].tolist() == [0, 0, 0]
    no_pos = portable(parse_bvh(_tiny("0 1 0", "3 Zrotation Xrotation Yrotation",
                                      ["1 2 3 0 0 0"], root_offset="4 5 6",
                                      root_channels="3 Zrotation Xrotation Yrotation")))
    assert no_pos.channels[0] == ("Xposition", "Yposition", "Zposition",
                                  "Zrotation", "Xrotation", "Yrotation")
    assert no_pos.values.tolist() == [[4, 5, 6, 1, 2, 3, 0, 0, 0]]
    assert no_pos.offsets[0].tolist() == [0, 0, 0]


# ----------------------------------------------------------------------------- Motion -> clip

@pytest.mark.parametrize("path", _params(BUNDLED_FILES))
@pytest.mark.parametrize("keep_orders", [True, False], ids=["file-orders", "ZYX"])
def test_motion_to_clip_round_trip(path: Path, keep_orders: bool) -> None:
    clip = _read(path)
    motion, scale, _ = clip_to_motion(clip, "auto")
    orders = None
    if keep_orders:
        orders = ["".join(c[0] for c in ch if c.endswith("rotation")) or "ZYX"
                  for ch in clip.channels]
        orders = [o + "".join(a for a in "XYZ" if a not in o) for o in orders]
    out = motion_to_clip(motion, scale, orders)
    assert out.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert np.all(out.offsets[0] == 0)
    assert all(len(out.channels[j]) in (3, 6) for j in range(out.num_joints)
               if not out.is_end[j])
    back, _, _ = clip_to_motion(parse_bvh(write_bvh(out)), scale)
    body = ~clip.is_end
    assert _same_rotation(back.rotations[:, body], motion.rotations[:, body], 1e-10)
    np.testing.assert_allclose(back.translations, motion.translations, rtol=1e-12, atol=1e-12)
    for j in range(1, out.num_joints):
        if len(out.channels[j]) == 3 and not out.is_end[j]:
            np.testing.assert_allclose(out.offsets[j], clip.offsets[j], rtol=1e-12, atol=1e-12)


def test_motion_to_clip_layout_for_varying_and_constant_translation() -> None:
    skel = Skeleton(("root", "mid", "tip", "tip_end"), np.array([-1, 0, 1, 2]),
                    np.array([[0, 1, 0], [0, 2, 0], [0, 3, 0], [0, 1, 0]], float),
                    np.array([0, 0, 0, 1], bool))
    rng = np.random.default_rng(7)
    rot = rng.normal(size=(5, 4, 4))
    rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
    trans = np.repeat(skel.offsets[None], 5, axis=0)
    trans[:, 0] = rng.normal(size=(5, 3))
    trans[2, 2, 0] = 0.25  # tip slides in one frame
    out = motion_to_clip(Motion(skel, rot, trans, 1 / 30), scale=0.01,
                         orders=["XYZ", "YZX", "ZXY", "XYZ"])
    assert out.channels == (("Xposition", "Yposition", "Zposition",
                             "Xrotation", "Yrotation", "Zrotation"),
                            ("Yrotation", "Zrotation", "Xrotation"),
                            ("Xposition", "Yposition", "Zposition",
                             "Zrotation", "Xrotation", "Yrotation"), ())
    np.testing.assert_allclose(out.offsets, [[0, 0, 0], [0, 200, 0], [0, 0, 0], [0, 100, 0]])
    back, _, _ = clip_to_motion(out, 0.01)
    assert _same_rotation(back.rotations[:, :3], rot[:, :3], 1e-10)
    np.testing.assert_allclose(back.translations, trans, rtol=1e-12, atol=1e-14)
    assert motion_to_clip(Motion(skel, rot, trans, 1 / 30), orders="ZXY").channels[1] == (
        "Zrotation", "Xrotation", "Yrotation")
    with pytest.raises(ValueError, match="permutation"):
        motion_to_clip(Motion(skel, rot, trans, 1 / 30), orders=["XYZ", "XXY", "XYZ", "XYZ"])


# ----------------------------------------------------------------------------- units

UNIT_GUESSES = [(r"bn[12]_.*\.bvh", 0.01), (r"cmucc_.*\.bvh", 0.01), (r"cmudaz_.*\.bvh", 0.01),
                (r"cmumb_.*\.bvh", CMU_ASF_UNIT_M), (r"cmumax_.*\.bvh", CMU_ASF_UNIT_M),
                (r"cmuraw_.*\.bvh", CMU_ASF_UNIT_M), (r"cmu_.*\.bvh", CMU_ASF_UNIT_M),
                (r"mocapbank_.*\.bvh", 0.01), (r"bvhtools_.*\.bvh", 1.0)]


def _unit_cases() -> list[Any]:
    shared = [pytest.param(p, s, id="shared/" + p.name) for pat, s in UNIT_GUESSES
              for p in _shared(pat)]
    bundled = [pytest.param(p, s, id="bundled/" + p.name) for pat, s in UNIT_GUESSES
               for p in BUNDLED_FILES if re.fullmatch(pat, p.name)]
    skip = pytest.param(None, None, marks=pytest.mark.skip(reason=NO_SHARED))
    return bundled + (shared or [skip])


@pytest.mark.parametrize(("path", "expected"), _unit_cases())
def test_auto_units(path: Path, expected: float) -> None:
    clip = _read(path)
    _, scale, reason = clip_to_motion(clip, "auto")
    assert scale == expected, reason
    assert reason.startswith("auto:")
    if expected == CMU_ASF_UNIT_M:
        assert "CMU ASF" in reason


@pytest.mark.parametrize("path", _params(_shared(r"bn1_walk_old_002\.bvh")))
def test_bandai_namco_rest_pose_alone_would_read_as_inches(path: Path) -> None:
    clip = _read(path)
    pos = rest_positions(clip)
    assert guess_unit_scale(pos[:, 1].max() - pos[:, 1].min())[0] == 0.0254
    assert 125 < clip_height(clip) < 140  # standing in frame 0: cm


def test_explicit_units_override() -> None:
    clip = _bundled("cmu_74_12_thinker.bvh")
    base, one, _ = clip_to_motion(clip, "m")
    assert one == 1.0
    cases: list[tuple[str | float, float]] = [
        ("cm", 0.01), ("mm", 0.001), ("inch", 0.0254), (0.0564, 0.0564), ("0.0564", 0.0564),
        (2, 2.0)]
    for units, scale in cases:
        motion, s, reason = clip_to_motion(clip, units)
        assert s == scale, reason
        np.testing.assert_allclose(motion.translations, base.translations * scale, rtol=1e-15)
        np.testing.assert_allclose(motion.skeleton.offsets, clip.offsets * scale, rtol=1e-15)
        assert np.array_equal(motion.rotations, base.rotations)
    bads: list[str | float] = ["ft", "", "-1", "0", "nan", "inf", -2.0]
    for bad in bads:
        with pytest.raises(ValueError, match="m, cm, mm, inch" if bad in ("ft", "") else "unit"):
            clip_to_motion(clip, bad)


def test_motion_skeleton_mirrors_clip() -> None:
    clip = _bundled("pybvh_rotation_first_root.bvh")
    motion, scale, _ = clip_to_motion(clip, "cm")
    assert motion.skeleton.names == clip.names
    assert np.array_equal(motion.skeleton.parents, clip.parents)
    assert np.array_equal(motion.skeleton.is_end, clip.is_end)
    assert np.array_equal(motion.skeleton.offsets, clip.offsets * 0.01)
    assert motion.frame_time == 0.04 and motion.num_frames == 4


# ----------------------------------------------------------------------------- bad input

BASE = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 4 5 6 7 8 9
1 2 3 4 5 6 7 8 10
"""


def _edit(**changes: str | None) -> str:
    """BASE with lines replaced (``L5="..."``), removed (None) or cut after (``cut=N``)."""
    lines = BASE.split("\n")[:-1]
    cut = changes.pop("cut", None)
    for key, new in sorted(changes.items(), key=lambda kv: -int(kv[0][1:])):
        i = int(key[1:]) - 1
        lines[i:i + 1] = [] if new is None else new.split("\n")
    if cut is not None:
        lines = lines[:int(cut)]
    return "\n".join(lines) + "\n"


BAD = [
    ("truncated-motion", _edit(L20=None), 19, "after 1 of 2 frames"),
    ("truncated-after-header", _edit(cut="18"), 18, "after 0 of 2 frames"),
    ("wrong-value-count", _edit(L20="1 2 3 4 5 6 7 8"), 20,
     "expected 9 values on motion line, got 8"),
    ("too-many-values", _edit(L19="1 2 3 4 5 6 7 8 9 10"), 19,
     "expected 9 values on motion line, got 10"),
    ("non-numeric", _edit(L20="1 2 3 4 5 6 7 x 9"), 20, "expected a number, got 'x'"),
    ("comma-decimal", _edit(L19="1 2 3 4 5 6 7 8 9,5"), 19, "expected a number, got '9,5'"),
    ("underscore", _edit(L19="1 2 3 4 5 6 7 8 1_0"), 19, "expected a number, got '1_0'"),
    ("nan", _edit(L19="1 2 3 nan 5 6 7 8 9"), 19, "expected a finite number, got 'nan'"),
    ("inf", _edit(L20="1 2 3 4 5 6 7 8 -inf"), 20, "expected a finite number, got '-inf'"),
    ("missing-close-brace", _edit(L14=None), 15, "expected '}' closing joint 'Hips'"),
    ("extra-close-brace", _edit(L15="}\n}"), 16, "unexpected '}'"),
    ("unknown-channel", _edit(L9="\t\tCHANNELS 3 Zrotation Wrotation Yrotation"), 9,
     "unknown channel 'Wrotation': expected one of Xposition"),
    ("repeated-channel", _edit(L9="\t\tCHANNELS 3 Zrotation Zrotation Yrotation"), 9,
     "listed twice"),
    ("channel-count", _edit(L9="\t\tCHANNELS 3 Zrotation Xrotation"), 9, "lists 2 channel"),
    ("second-root", _edit(L15="}\nROOT Other\n{\n\tOFFSET 0 0 0\n\tCHANNELS 0\n}"), 16,
     "second ROOT"),
    ("missing-frames-line", _edit(L17=None), 17, "expected 'Frames: <count>'"),
    ("bad-frames-count", _edit(L17="Frames: two"), 17, "expected 'Frames: <count>'"),
    ("missing-frame-time", _edit(L18=None), 18, "expected 'Frame Time: <seconds>'"),
    ("negative-frame-time", _edit(L18="Frame Time: -0.04"), 18, "positive number of seconds"),
    ("zero-frame-time", _edit(L18="Frame Time: 0"), 18, "positive number of seconds"),
    ("truncated-header", _edit(cut="9"), 9, "unexpected end of file in the hierarchy: "
                                            "expected '}' closing joint 'Chest'"),
    ("missing-motion", _edit(cut="15"), 15, "expected MOTION"),
    ("missing-offset", _edit(L8=None), 9, "joint 'Chest' (line 6) has no OFFSET"),
    ("missing-channels", _edit(L9=None), 9, "joint 'Chest' (line 6) has no CHANNELS"),
    ("bad-offset", _edit(L8="\t\tOFFSET 0 x 0"), 8, "OFFSET followed by 3 finite numbers"),
    ("text-after-frames", _edit(L20="1 2 3 4 5 6 7 8 10\nend of take"), 21,
     "more frame lines than 'Frames: 2'"),
    ("duplicate-name", _edit(L6="\tJOINT Hips"), 6, "joint name 'Hips' appears twice"),
    ("not-bvh", "hello\n", 1, "expected HIERARCHY"),
    ("empty", "", 1, "expected HIERARCHY"),
]


@pytest.mark.parametrize(("text", "line", "expected"), [pytest.param(*b[1:], id=b[0]) for b in BAD])
def test_bad_input_raises_bvh_error_with_line(text: str, line: int, expected: str) -> None:
    with pytest.raises(BvhError) as info:
        parse_bvh(text, source="t.bvh")
    err = info.value
    assert err.source == "t.bvh"
    assert err.line == line, str(err)
    assert str(err).startswith(f"t.bvh:{line}: "), str(err)
    assert expected in str(err)
    assert isinstance(err, ValueError)


@pytest.mark.parametrize("case", ["wrong-value-count", "missing-close-brace", "nan"])
def test_error_lines_are_the_same_for_crlf_and_line_streams(case: str) -> None:
    _, text, line, expected = next(b for b in BAD if b[0] == case)
    for form in (text.replace("\n", "\r\n"), io.StringIO(text), iter(text.splitlines())):
        with pytest.raises(BvhError) as info:
            parse_bvh(form)
        assert info.value.line == line and expected in str(info.value)


def test_read_bvh_names_the_file_in_errors(tmp_path: Path) -> None:
    path = tmp_path / "broken.bvh"
    path.write_text(_edit(L20="1 2 3"), encoding="utf-8")
    with pytest.raises(BvhError, match=r"^broken\.bvh:20: expected 9 values on motion line, "
                                       r"got 3$"):
        read_bvh(path)


def test_base_text_is_valid() -> None:  # so every BAD case fails for its own reason
    clip = parse_bvh(BASE)
    assert clip.names == ("Hips", "Chest", "Chest_end")
    assert clip.values[1].tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 10]


# ----------------------------------------------------------------------------- input forms

@pytest.mark.parametrize("path", _params(BUNDLED_FILES))
def test_line_streams_give_the_same_clip(path: Path) -> None:
    text = path.read_bytes().decode("utf-8")
    ref = parse_bvh(text, source=path.name)
    forms: list[Any] = [io.StringIO(text), iter(text.splitlines()), text.splitlines(keepends=True),
             read_bvh(path), text.replace("\r\n", "\n").replace("\n", "\r\n")]
    for form in forms:
        clip = form if isinstance(form, BvhClip) else parse_bvh(form, source=path.name)
        assert clip.names == ref.names and clip.channels == ref.channels
        assert np.array_equal(clip.offsets, ref.offsets)
        assert np.array_equal(clip.values, ref.values)
        assert clip.frame_time_text == ref.frame_time_text and clip.source == path.name


def test_crlf_file_has_crlf_and_tabbed_header() -> None:
    raw = (DATA / "mocapbank_crlf_tab_header.bvh").read_bytes()
    assert b"\r\n" in raw and b"Frames:\t455" in raw
    assert _bundled("mocapbank_crlf_tab_header.bvh").frame_time_text == "0.033333"


def test_lenient_spellings() -> None:
    text = ("\ufeffhierarchy\nROOT Hips {\n  offset 0 0 0\n  CHANNELS 3 xposition YPOSITION "
            "zPosition\n  End Site {\n    OFFSET 1e0 2E+0 -3.5e-1\t\n  }\n}\n\nmotion\n\n"
            "Frames:\t1\nFrame Time:\t.5\t\n\n1.5e2\t-2\t3 \t\n\n")
    clip = parse_bvh(text)
    assert clip.names == ("Hips", "Hips_end")
    assert clip.channels[0] == ("Xposition", "Yposition", "Zposition")
    assert clip.offsets[1].tolist() == [1, 2, -0.35]
    assert clip.values.tolist() == [[150, -2, 3]]
    assert clip.frame_time == 0.5 and clip.frame_time_text == ".5"


def test_end_site_names_are_unique() -> None:
    text = _edit(L6="\tJOINT Chest_end")
    clip = parse_bvh(text)
    assert clip.names == ("Hips", "Chest_end", "Chest_end_end")
    text = BASE.replace("\t\tEnd Site", "\t\tJOINT Chest_end\n\t\t{\n\t\t\tOFFSET 0 1 0\n"
                        "\t\t\tCHANNELS 0\n\t\t}\n\t\tEnd Site", 1)
    assert parse_bvh(text).names == ("Hips", "Chest", "Chest_end", "Chest_end2")


def test_clip_validates_its_arrays() -> None:
    clip = parse_bvh(BASE)
    with pytest.raises(BvhError, match="values must be"):
        BvhClip(clip.names, clip.parents, clip.offsets, clip.is_end, clip.channels,
                clip.values[:, :5], clip.frame_time)
    with pytest.raises(BvhError, match="bad channels"):
        BvhClip(clip.names, clip.parents, clip.offsets, clip.is_end,
                (("Xrot",), ("Zrotation",) * 2, ()), clip.values, clip.frame_time)
    assert clip.num_frames == 2 and clip.num_channels == 9
    assert BvhClip(clip.names, clip.parents, clip.offsets, clip.is_end, clip.channels,
                   clip.values, 0.25).frame_time_text == "0.25"
