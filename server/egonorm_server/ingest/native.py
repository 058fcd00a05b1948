"""The egonorm native ingest frame: one msgpack map per UDP datagram (docs/protocol.md).

Everything that decides whether a datagram becomes a frame lives here: the version check,
field types, value counts, finiteness, the per-performer skeletons (configured ones are
authoritative; others may be declared at runtime by a ``skeleton`` message). The decoder
is sans-I/O: ``feed(datagram) -> frames``; it never raises on input, it counts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

import msgpack
import numpy as np
from numpy.typing import NDArray

from egonorm_core._jit import njit
from egonorm_core.bvh import BvhError, BvhLimits, motion_to_clip, write_bvh
from egonorm_core.skeleton import Motion, Skeleton, SkeletonError

from ..frames import Frame
from ._channels import channel_joints, parse_bvh_header
from ._stats import INTERNAL, NONFINITE, OVERSIZED, UNKNOWN_PERFORMER, WRONG_COUNT, IngestStats

PROTOCOL_VERSION = 1
#: Largest UDP payload over IPv4.
DEFAULT_MAX_DATAGRAM = 65507
#: What a runtime ``skeleton`` declaration's BVH may declare: only its hierarchy is used
#: (and its frames by ``units = "auto"``), so the counts are far below a file's.
DECLARE_LIMITS = BvhLimits(max_joints=1024, max_depth=128, max_frames=1000,
                           max_values=200_000)


#: decode_native_into status codes (index into _FIELDS for the non-finite field)
_OK, _BAD_QUATERNION = 0, 4
_FIELDS = ("", "rot", "pos", "trans")
_NO_TRANS: NDArray[np.float32] = np.zeros(0, dtype="<f4")


@njit
def decode_native_into(rot: NDArray[np.float32], pos: NDArray[np.float32],
                       trans: NDArray[np.float32], idx: NDArray[np.intp],
                       offsets: NDArray[np.float64], rotations: NDArray[np.float64],
                       translations: NDArray[np.float64]) -> int:
    """One native frame's values into the frame arrays, in one pass.

    Args:
        rot: ``4 * n`` float32, (w, x, y, z) of the ``n`` data joints ``idx``.
        pos: 3 float32, the root position [m].
        trans: ``3 * n`` float32 local translations of the data joints [m], or empty.
        idx: (n,) data joint indices into the skeleton.
        offsets: (J, 3) skeleton offsets [m].
        rotations: (J, 4) out: normalised rotations, identity on End Sites.
        translations: (J, 3) out: the offsets, the data joints' replaced by ``trans``
            (when given), the root's by ``pos``.

    Returns:
        0, or 1/2/3 when ``rot``/``pos``/``trans`` holds a non-finite value, 4 when a
        quaternion's norm is below 1e-6 (the outputs are then partly written).
    """
    nj = offsets.shape[0]
    for j in range(nj):
        rotations[j, 0] = 1.0
        rotations[j, 1] = 0.0
        rotations[j, 2] = 0.0
        rotations[j, 3] = 0.0
        translations[j, 0] = offsets[j, 0]
        translations[j, 1] = offsets[j, 1]
        translations[j, 2] = offsets[j, 2]
    for k in range(idx.shape[0]):
        w = np.float64(rot[4 * k])
        x = np.float64(rot[4 * k + 1])
        y = np.float64(rot[4 * k + 2])
        z = np.float64(rot[4 * k + 3])
        if not (np.isfinite(w) and np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            return 1
        norm = np.sqrt(w * w + x * x + y * y + z * z)
        if norm < 1e-6:
            return _BAD_QUATERNION
        j = idx[k]
        rotations[j, 0] = w / norm
        rotations[j, 1] = x / norm
        rotations[j, 2] = y / norm
        rotations[j, 3] = z / norm
    if trans.shape[0] > 0:
        for k in range(idx.shape[0]):
            j = idx[k]
            for c in range(3):
                v = np.float64(trans[3 * k + c])
                if not np.isfinite(v):
                    return 3
                translations[j, c] = v
    for c in range(3):
        v = np.float64(pos[c])
        if not np.isfinite(v):
            return 2
        translations[0, c] = v
    return _OK


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _same_shape(a: Skeleton, b: Skeleton) -> bool:
    return a.names == b.names and bool(np.array_equal(a.parents, b.parents))


class NativeDecoder:
    """Decoder of native ``frame`` and ``skeleton`` datagrams.

    Args:
        skeletons: performer name -> skeleton, from the configuration (authoritative: a
            runtime ``skeleton`` message for one of them must match its joints or is
            counted as ``skeleton_conflict``).
        max_datagram: larger datagrams are dropped (``oversized``), bytes.
        allow_declare: accept ``skeleton`` messages for performers not configured.
        max_performers: at most this many performers declared at runtime
            (``too_many_performers`` beyond), so a sender cannot grow memory without bound.
        declare_units: units of a ``skeleton`` message without ``"units"``.
        declare_limits: what a ``skeleton`` message's BVH may declare (default
            :data:`DECLARE_LIMITS`; beyond: ``bad_skeleton``, nothing allocated).

    Frames: ``performer``, ``seq`` and ``capture_time`` from the message (seq/t None when
    absent); rotations ``(J, 4)`` normalised, identity on End Sites; translations the
    skeleton offsets, the root's replaced by ``pos`` and, when ``trans`` is present, every
    data joint's by ``trans`` (the root still takes ``pos``).
    """

    def __init__(self, skeletons: Mapping[str, Skeleton] | None = None, *,
                 max_datagram: int = DEFAULT_MAX_DATAGRAM, allow_declare: bool = True,
                 max_performers: int = 16, declare_units: str | float = "auto",
                 declare_limits: BvhLimits = DECLARE_LIMITS) -> None:
        self.stats = IngestStats()
        self.max_datagram = int(max_datagram)
        self.allow_declare = allow_declare
        self.max_performers = int(max_performers)
        self.declare_units = declare_units
        self.declare_limits = declare_limits
        self._configured: dict[str, Skeleton] = dict(skeletons or {})
        self._declared: dict[str, Skeleton] = {}
        self._last_text: dict[str, tuple[str, object]] = {}  # accepted declarations
        self._pending: list[tuple[str, Skeleton]] = []
        self._data_joints: dict[str, NDArray[np.intp]] = {
            p: channel_joints(s) for p, s in self._configured.items()}

    @property
    def skeletons(self) -> Mapping[str, Skeleton]:
        """Every known performer's skeleton (configured and declared), read-only."""
        return MappingProxyType({**self._declared, **self._configured})

    def pop_declared(self) -> list[tuple[str, Skeleton]]:
        """Performers declared or re-declared since the last call, in arrival order."""
        out, self._pending = self._pending, []
        return out

    def feed(self, data: bytes) -> list[Frame]:
        """Decode one datagram; returns zero or one frame (bad input is counted)."""
        try:
            return self._feed(bytes(data))
        except Exception as exc:  # a decoder never raises on input
            self.stats.error(INTERNAL, repr(exc))
            return []

    def _feed(self, data: bytes) -> list[Frame]:
        if len(data) > self.max_datagram:
            self.stats.error(OVERSIZED, f"{len(data)} bytes > {self.max_datagram}")
            return []
        try:
            msg = msgpack.unpackb(data, raw=False, strict_map_key=False)
        except Exception as exc:
            self.stats.error("not_msgpack", f"{type(exc).__name__}: {exc}")
            return []
        if not isinstance(msg, dict):
            self.stats.error("not_a_map", f"top level is {type(msg).__name__}")
            return []
        v = msg.get("v")
        if not _is_int(v) or v != PROTOCOL_VERSION:
            self.stats.error("unknown_version", f"v={v!r}, this server speaks "
                                                f"v={PROTOCOL_VERSION}")
            return []
        kind = msg.get("type")
        if kind == "frame":
            frame = self._frame(msg)
            return [frame] if frame is not None else []
        if kind == "skeleton":
            self._skeleton(msg)
            return []
        self.stats.error("unknown_type", f"type={kind!r}")
        return []

    def _bad(self, detail: str) -> None:
        self.stats.error("bad_field", detail)

    def _frame(self, msg: dict[object, object]) -> Frame | None:
        performer = msg.get("performer")
        if not isinstance(performer, str):
            self._bad("performer must be a string")
            return None
        skel = self._configured.get(performer) or self._declared.get(performer)
        if skel is None:
            self.stats.error(UNKNOWN_PERFORMER, f"{performer!r}: no skeleton configured or "
                                                "declared")
            return None
        seq = msg.get("seq")
        if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int) or seq < 0):
            self._bad(f"seq must be a non-negative integer, got {seq!r}")
            return None
        t = msg.get("t")
        if t is not None:
            if isinstance(t, bool) or not isinstance(t, int | float):
                self._bad(f"t must be a number, got {type(t).__name__}")
                return None
            if not math.isfinite(t):
                self.stats.error(NONFINITE, "t is not finite")
                return None
        idx = self._data_joints[performer]
        n = idx.size
        rot_v = self._bytes(msg, "rot", 4 * n, performer)
        pos_v = self._bytes(msg, "pos", 3, performer)
        if rot_v is None or pos_v is None:
            return None
        trans_v: NDArray[np.float32] | None = _NO_TRANS
        if msg.get("trans") is not None:
            trans_v = self._bytes(msg, "trans", 3 * n, performer)
        if trans_v is None:
            return None
        rotations = np.empty((skel.num_joints, 4))
        translations = np.empty((skel.num_joints, 3))
        status = decode_native_into(rot_v, pos_v, trans_v, idx, skel.offsets, rotations,
                                    translations)
        if status == _BAD_QUATERNION:
            self.stats.error("bad_quaternion", f"zero quaternion in rot of {performer!r}")
            return None
        if status != _OK:
            self.stats.error(NONFINITE, f"{_FIELDS[status]} of {performer!r}")
            return None
        self.stats.frames += 1
        return Frame(performer, seq, None if t is None else float(t), rotations, translations)

    def _bytes(self, msg: dict[object, object], key: str, width: int,
               performer: str) -> NDArray[np.float32] | None:
        """``msg[key]`` as a zero-copy float32 view of ``width`` values, or None (counted);
        finiteness is checked by the decode kernel."""
        raw = msg.get(key)
        if not isinstance(raw, bytes):
            self._bad(f"{key} must be bytes (float32), got {type(raw).__name__}")
            return None
        if len(raw) != 4 * width:
            self.stats.error(WRONG_COUNT, f"{key}: {len(raw)} bytes, expected {4 * width} "
                                          f"({width} float32) for {performer!r}")
            return None
        return np.frombuffer(raw, dtype="<f4")

    def _skeleton(self, msg: dict[object, object]) -> None:
        performer, text = msg.get("performer"), msg.get("bvh")
        units = msg.get("units", self.declare_units)
        if not isinstance(performer, str) or not isinstance(text, str):
            self._bad("skeleton needs performer and bvh strings")
            return
        if isinstance(units, bool) or not isinstance(units, str | int | float):
            self._bad(f"units must be a string or a number, got {type(units).__name__}")
            return
        if self._last_text.get(performer) == (text, units):
            self.stats.counters["skeleton_repeats"] += 1
            return
        if performer not in self._configured and not self.allow_declare:
            self.stats.error("declare_disabled", f"skeleton for {performer!r} ignored")
            return
        try:
            _, skel, _ = parse_bvh_header(text, source=f"skeleton of {performer!r}",
                                          units=units, limits=self.declare_limits)
        except (BvhError, SkeletonError, ValueError) as exc:
            self.stats.error("bad_skeleton", str(exc).splitlines()[0])
            return
        configured = self._configured.get(performer)
        if configured is not None:
            if _same_shape(configured, skel):
                self.stats.counters["skeleton_repeats"] += 1
                self._last_text[performer] = (text, units)
            else:
                self.stats.error("skeleton_conflict", f"{performer!r} is configured with "
                                 f"{configured.num_joints} joints; declaration ignored")
            return
        if performer not in self._declared and len(self._declared) >= self.max_performers:
            self.stats.error("too_many_performers", f"{performer!r}: already "
                                                    f"{self.max_performers} declared")
            return
        self._declared[performer] = skel
        self._last_text[performer] = (text, units)
        self._data_joints[performer] = channel_joints(skel)
        self._pending.append((performer, skel))
        self.stats.counters["skeletons_declared"] += 1


# ------------------------------------------------------------------------------- encoders

def skeleton_to_bvh(skeleton: Skeleton) -> str:
    """BVH text (metres, one rest frame) of ``skeleton``, for a ``skeleton`` message."""
    nj = skeleton.num_joints
    rot = np.zeros((1, nj, 4))
    rot[..., 0] = 1.0
    motion = Motion(skeleton, rot, skeleton.offsets[None].copy(), 1.0 / 60.0)
    return write_bvh(motion_to_clip(motion, scale=1.0))


def encode_skeleton(performer: str, bvh_text: str, units: str | float = "m") -> bytes:
    """A ``skeleton`` datagram declaring ``performer``'s hierarchy."""
    return msgpack.packb({"v": PROTOCOL_VERSION, "type": "skeleton", "performer": performer,
                          "bvh": bvh_text, "units": units}, use_bin_type=True)


def encode_frame(performer: str, skeleton: Skeleton, rotations: NDArray[np.float64],
                 translations: NDArray[np.float64], *, seq: int | None = None,
                 capture_time: float | None = None,
                 include_translations: bool = False) -> bytes:
    """A ``frame`` datagram.

    Args:
        performer: performer name.
        skeleton: the performer's skeleton (its data joints are sent, End Sites skipped).
        rotations: ``(J, 4)`` local quaternions (w, x, y, z).
        translations: ``(J, 3)`` local translations [m]; the root's is sent as ``pos``.
        seq: sequence number (omitted when None).
        capture_time: capture time [s] (omitted when None).
        include_translations: also send every data joint's translation (``trans``).
    """
    idx = channel_joints(skeleton)
    msg: dict[str, object] = {"v": PROTOCOL_VERSION, "type": "frame", "performer": performer}
    if seq is not None:
        msg["seq"] = int(seq)
    if capture_time is not None:
        msg["t"] = float(capture_time)
    msg["rot"] = np.ascontiguousarray(rotations[idx], dtype="<f4").tobytes()
    msg["pos"] = np.ascontiguousarray(translations[0], dtype="<f4").tobytes()
    if include_translations:
        msg["trans"] = np.ascontiguousarray(translations[idx], dtype="<f4").tobytes()
    return msgpack.packb(msg, use_bin_type=True)
