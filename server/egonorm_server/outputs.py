"""Outputs besides the WebSocket hub: a VMC (OSC over UDP) sender and a BVH recorder.

Both are pipeline sinks: called on the loop with every :class:`StreamPose`, they act on
their own avatar's stream only, never block (a UDP ``sendto`` that would block drops the
bundle and counts it) and never raise into the pipeline.

VMC (the Virtual Motion Capture protocol, e.g. VSeeFace, Warudo): per frame and avatar
``/VMC/Ext/Root/Pos "root" 0 0 0 0 0 0 1`` (the avatar root at the origin),
``/VMC/Ext/Bone/Pos <UnityBone> px py pz qx qy qz qw`` for every mapped canonical joint,
``/VMC/Ext/T <seconds since start>`` and ``/VMC/Ext/OK 1`` last (receivers, egonorm's own
VMC ingest included, end a frame at ``OK``), in as many OSC bundles as it takes to keep
each datagram at most ``max_datagram`` bytes (1200 by default, as VirtualMotionCapture
does: a datagram over the path MTU is fragmented, and one lost fragment loses it all; 22
bones take two datagrams). Bone names are Unity
HumanBodyBones (``Hips``, ``Spine``, ... ``LeftToes``). Rotations follow the normalized-bone
convention of VRM/Unity humanoids: identity in the avatar's rest pose (a T-pose) and
relative to the nearest mapped canonical ancestor; positions are the bone's position in that
parent's (normalized) frame, the Hips' its world position minus ``origin`` (metres; the
server sets ``origin`` to where the avatar's hips stand, on the floor, in the performer's
calibration pose, so the avatar starts at the receiver's origin wherever the performer
calibrated in the capture volume: :func:`calibration_origin`). Both are converted from
egonorm's right-handed Y-up frame to Unity's left-handed one: position ``(x, y, z) ->
(-x, y, z)``, quaternion ``(w, x, y, z) -> (x, -y, -z, w)``. For an avatar read from a VRM
file this is the import convention of UniVRM, which VSeeFace and Warudo use: a VRM 1.0 file
(facing +Z, read as is) maps glTF ``(x, y, z)`` to Unity ``(-x, y, z)``; a VRM 0.x file
(facing -Z, turned half round on reading) maps it to ``(x, y, -z)``; so a receiver with the
same model shows the pose egonorm computed. Packets are built from
precomputed byte templates (python-osc's builders cost ~600 us per bundle here, the
templates a few tens); tests check them byte for byte against python-osc.

BVH recorder: writes the avatar in its own units, joint names and rotation orders
(``Character.unit_scale``, ``rotation_orders``) in the portable layout of
:func:`egonorm_core.bvh.motion_to_clip` (position channels on the root only, zero root
OFFSET). The file is valid after every frame: the ``Frames:`` count is a fixed-width field
rewritten in place (``pwrite``) after each frame line is written, so a recording cut by
Ctrl-C, SIGTERM or even ``kill -9`` parses up to its last full frame. An existing file is
never overwritten: ``take.bvh`` becomes ``take-1.bvh``, ``take-2.bvh``...
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core.bvh import motion_to_clip, write_bvh
from egonorm_core.bvh_write import depth_first_order, format_number
from egonorm_core.character import Character
from egonorm_core.humanoid import CANONICAL, canonical_parent
from egonorm_core.skeleton import Motion

from .metrics import Metrics
from .pipeline import StreamPose

log = logging.getLogger("egonorm.outputs")

Clock = Callable[[], float]

#: canonical (VRM) joint name -> Unity HumanBodyBones name
UNITY_BONES: dict[str, str] = {c: c[0].upper() + c[1:] for c in CANONICAL}

_IMMEDIATELY = struct.pack(">Q", 1)
_F7 = struct.Struct(">7f")
_F1 = struct.Struct(">f")


def osc_string(s: str) -> bytes:
    """An OSC string: UTF-8, NUL-terminated, padded to a multiple of 4 bytes."""
    b = s.encode() + b"\x00"
    return b + b"\x00" * (-len(b) % 4)


def _message_template(address: str, typetags: str, *strings: str) -> bytes:
    return osc_string(address) + osc_string("," + typetags) + b"".join(map(osc_string, strings))


def to_unity_position(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 3) egonorm positions -> Unity ``(-x, y, z)``."""
    out = np.array(p, dtype=np.float64)
    out[..., 0] *= -1.0
    return out


def to_unity_rotation(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 4) egonorm ``(w, x, y, z)`` -> Unity ``(x, -y, -z, w)``."""
    q = np.asarray(q, dtype=np.float64)
    return np.stack([q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]], axis=-1)


class VmcBones:
    """The canonical joints of a character and their normalized-bone (VRM) local transforms.

    Args:
        character: the avatar; its rest pose is taken as the normalized (identity) pose.
    """

    def __init__(self, character: Character) -> None:
        h = character.humanoid
        self.canonical = [c for c in CANONICAL if h.get(c, -1) >= 0]
        self.unity = [UNITY_BONES[c] for c in self.canonical]
        self.joint = np.array([h.index(c) for c in self.canonical], dtype=np.int64)
        pos = {c: i for i, c in enumerate(self.canonical)}
        self.parent = np.array([pos[p] if (p := canonical_parent(c, h)) is not None else -1
                                for c in self.canonical], dtype=np.int64)
        G0, _ = character.rest_world()
        self._rest_inv = quat.conj(G0[self.joint])

    def local(self, G: NDArray[np.float64], P: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Normalized local positions (B, 3) [m] and rotations (B, 4) (w, x, y, z), egonorm
        axes, of the bones for world rotations ``G`` (J, 4) and positions ``P`` (J, 3)."""
        N = quat.mul(G[self.joint], self._rest_inv)  # normalized world rotations
        Pb = P[self.joint]
        par = self.parent
        has = par >= 0
        Npar = np.where(has[:, None], N[np.maximum(par, 0)], np.array([1.0, 0.0, 0.0, 0.0]))
        Ppar = np.where(has[:, None], Pb[np.maximum(par, 0)], 0.0)
        inv = quat.conj(Npar)
        return quat.rotate(inv, Pb - Ppar), quat.mul(inv, N)


#: Largest VMC datagram sent by default, bytes (VirtualMotionCapture's limit).
VMC_MAX_DATAGRAM = 1200


def calibration_origin(performer: Character, avatar: Character,
                       rotations: NDArray[np.float64], translations: NDArray[np.float64]
                       ) -> NDArray[np.float64]:
    """Where the avatar's hips stand (x, 0, z), metres, egonorm axes, when the performer
    holds the calibration frame ``rotations`` (J, 4) / ``translations`` (J, 3) (its raw
    frame: the root where it was in the capture volume)."""
    from egonorm_core.retarget import Retargeter

    pose = Retargeter(performer, avatar, "copy").step(
        np.ascontiguousarray(rotations, dtype=np.float64),
        np.ascontiguousarray(translations, dtype=np.float64))
    hips = pose.world_positions[avatar.humanoid.index("hips")]
    return np.array([hips[0], 0.0, hips[2]])


class VmcSender:
    """Sends one avatar's poses as VMC bundles to ``host:port`` over UDP.

    Args:
        avatar: the avatar stream to send.
        character: its character.
        host, port: the receiver (VMC's usual port is 39539).
        metrics: drop counts (``vmc_send`` reason).
        clock: seconds for ``/VMC/Ext/T`` (relative to the sender's creation).
        max_datagram: largest datagram, bytes (at least one bone message and the header).
        origin: (3,) metres subtracted from the Hips position (None: the world origin);
            :meth:`set_origin` changes it.
    """

    def __init__(self, avatar: str, character: Character, host: str, port: int,
                 metrics: Metrics, clock: Clock, max_datagram: int = VMC_MAX_DATAGRAM,
                 origin: NDArray[np.float64] | None = None) -> None:
        self.avatar = avatar
        self.address = (host, port)
        self.metrics = metrics
        self.clock = clock
        self.t0 = clock()
        self.bones = VmcBones(character)
        self.sent = 0
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        root = _message_template("/VMC/Ext/Root/Pos", "sfffffff", "root") + \
            _F7.pack(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        ok = _message_template("/VMC/Ext/OK", "i") + struct.pack(">i", 1)
        self._bundle = b"#bundle\x00" + _IMMEDIATELY
        self._root = _sized(root)
        self._ok = _sized(ok)
        self._time = _message_template("/VMC/Ext/T", "f")
        self._bones = []
        for name in self.bones.unity:
            t = _message_template("/VMC/Ext/Bone/Pos", "sfffffff", name)
            self._bones.append(struct.pack(">i", len(t) + _F7.size) + t)
        self._hips = self.bones.canonical.index("hips")
        self.origin = np.zeros(3)
        if origin is not None:
            self.set_origin(origin)
        # datagram plan: which bones go in which bundle (root first, T and OK last)
        tail = 4 + len(self._time) + _F1.size + len(self._ok)
        need = len(self._bundle) + max(len(self._root), tail) + max(
            (len(b) + _F7.size for b in self._bones), default=0)
        if max_datagram < need:
            raise ValueError(f"VMC max_datagram {max_datagram} is too small: one bundle "
                             f"needs {need} bytes")
        self.max_datagram = max_datagram
        self._plan: list[tuple[int, int]] = []
        start, size = 0, len(self._bundle) + len(self._root)
        for i, b in enumerate(self._bones):
            if size + len(b) + _F7.size > max_datagram:
                self._plan.append((start, i))
                start, size = i, len(self._bundle)
            size += len(b) + _F7.size
        self._tail_alone = size + tail > max_datagram
        self._plan.append((start, len(self._bones)))

    def set_origin(self, origin: NDArray[np.float64]) -> None:
        """Subtract ``origin`` (3,) metres, egonorm axes, from the sent Hips position."""
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(o)):
            raise ValueError(f"VMC origin must be finite, got {o.tolist()}")
        self.origin = o

    def encode(self, pose: StreamPose) -> list[bytes]:
        """The datagrams (OSC bundles, each at most ``max_datagram`` bytes) of one pose."""
        pos, rot = self.bones.local(pose.world_rotations, pose.world_positions)
        pos[self._hips] -= self.origin
        values = np.concatenate([to_unity_position(pos), to_unity_rotation(rot)], axis=1)
        rows = values.tolist()
        out = []
        for k, (a, b) in enumerate(self._plan):
            parts = [self._bundle, self._root] if k == 0 else [self._bundle]
            for i in range(a, b):
                parts.append(self._bones[i])
                parts.append(_F7.pack(*rows[i]))
            out.append(parts)
        tail = [_sized(self._time + _F1.pack(self.clock() - self.t0)), self._ok]
        if self._tail_alone:
            out.append([self._bundle])
        out[-1].extend(tail)
        return [b"".join(p) for p in out]

    def __call__(self, pose: StreamPose) -> None:
        """Pipeline sink."""
        if pose.stream != self.avatar:
            return
        try:
            for datagram in self.encode(pose):
                self._sock.sendto(datagram, self.address)
            self.sent += 1
        except OSError as e:  # full buffer, unreachable receiver (ICMP), ...
            self.metrics.frames_dropped.inc("vmc_send")
            if e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                log.warning("VMC %s -> %s:%d: %s", self.avatar, *self.address, e)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


def _sized(message: bytes) -> bytes:
    return struct.pack(">i", len(message)) + message


# ----------------------------------------------------------------------------- BVH

def free_path(path: Path) -> Path:
    """``path`` if it does not exist, else ``<stem>-<n><suffix>`` with the smallest free n."""
    if not path.exists():
        return path
    n = 1
    while True:
        p = path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not p.exists():
            return p
        n += 1


FRAMES_WIDTH = 12


class BvhRecorder:
    """Records one avatar's poses to a BVH file that is complete after every frame.

    Args:
        avatar: the avatar stream to record.
        character: its character (units, joint names, rotation orders).
        path: requested file (an existing file is not overwritten, see :func:`free_path`).
        frame_time: seconds per frame written to ``Frame Time:``.
    """

    def __init__(self, avatar: str, character: Character, path: Path, frame_time: float,
                 frame_time_text: str | None = None) -> None:
        self.avatar = avatar
        self.character = character
        self.scale = character.unit_scale
        sk = character.skeleton
        rest = Motion(sk, character.rest_rotations[None], character.rest_translations[None],
                      frame_time)
        clip = motion_to_clip(rest, self.scale, character.rotation_orders, frame_time_text)
        self._plan(clip.channels, sk.parents)
        text = write_bvh(clip)
        header = text[:text.index("\nMOTION\n") + len("\nMOTION\n")]
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = free_path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.frames = 0
        head = header.encode()
        self._count_at = len(head) + len("Frames: ")
        os.write(self._fd, head + b"Frames: " + self._count_field(0) + b"\n" +
                 f"Frame Time: {clip.frame_time_text}\n".encode())
        log.info("recording %s to %s", avatar, self.path)

    def _plan(self, channels: tuple[tuple[str, ...], ...], parents: NDArray[np.int32]) -> None:
        """Column layout: per joint its translation / rotation columns in file order."""
        start, starts = 0, []
        for ch in channels:
            starts.append(start)
            start += len(ch)
        order = depth_first_order(parents)
        self._cols = np.concatenate([np.arange(starts[j], starts[j] + len(channels[j]),
                                               dtype=np.int64) for j in order])
        self._ncol = start
        self._pos: list[tuple[int, int]] = []    # (joint, first column)
        groups: dict[str, tuple[list[int], list[int]]] = {}
        for j, ch in enumerate(channels):
            if not ch:
                continue
            if ch[0] == "Xposition":
                self._pos.append((j, starts[j]))
            rot = [c for c in ch if c.endswith("rotation")]
            order_s = "".join(c[0] for c in rot)
            js, cs = groups.setdefault(order_s, ([], []))
            js.append(j)
            cs.append(starts[j] + ch.index(rot[0]))
        self._groups = [(o, np.array(js), np.array(cs)) for o, (js, cs) in groups.items()]

    def _count_field(self, n: int) -> bytes:
        return str(n).ljust(FRAMES_WIDTH).encode()

    def row(self, rotations: NDArray[np.float64], translations: NDArray[np.float64]) -> str:
        """One motion line (without newline) for local rotations (J, 4) and translations
        (J, 3) in metres."""
        v = np.empty(self._ncol)
        for j, c in self._pos:
            v[c:c + 3] = translations[j] / self.scale
        for order, js, cs in self._groups:
            deg = np.degrees(quat.to_euler(rotations[js], order))
            v[cs[:, None] + np.arange(3)] = deg
        return " ".join(map(format_number, v[self._cols].tolist()))

    def write(self, rotations: NDArray[np.float64], translations: NDArray[np.float64]) -> None:
        """Append a frame and update the ``Frames:`` count (a syscall each, no buffering)."""
        if self._fd < 0:
            return
        os.write(self._fd, (self.row(rotations, translations) + "\n").encode())
        self.frames += 1
        os.pwrite(self._fd, self._count_field(self.frames), self._count_at)

    def __call__(self, pose: StreamPose) -> None:
        """Pipeline sink."""
        if pose.stream == self.avatar:
            self.write(pose.rotations, pose.translations)

    def close(self) -> None:
        """Write the final count, fsync and close (idempotent)."""
        if self._fd < 0:
            return
        fd, self._fd = self._fd, -1
        try:
            os.pwrite(fd, self._count_field(self.frames), self._count_at)
            os.fsync(fd)
        finally:
            os.close(fd)
        log.info("recorded %d frames of %s to %s", self.frames, self.avatar, self.path)
