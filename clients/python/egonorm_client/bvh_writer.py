"""A BVH file written while frames arrive; a valid BVH after every :meth:`flush`.

Layout (the portable one egonorm writes offline, see :func:`egonorm_core.bvh.motion_to_clip`):
the root has ``Xposition Yposition Zposition`` + 3 rotation channels and a zero OFFSET;
other joints have 3 rotation channels and their OFFSET, except a joint whose translation
differs from its offset, which gets 6 channels and a zero OFFSET. That choice is made on the
first frame; when a later frame moves another joint off its offset, the file written so far
is re-read and rewritten with 6 channels for that joint too (rare: egonorm's methods keep
non-root translations at the rest pose).

The ``Frames:`` and ``Frame Time:`` values are fixed-width fields (padded with trailing
spaces) that :meth:`flush` rewrites in place after appending the new motion lines, so an
interrupted recording is a complete file up to its last flush (a kill between the lines and
the count update leaves lines beyond the count, which egonorm's parser reads with a
warning). A new header (the first frame's layout, a re-layout) is written to a hidden
temporary file that then replaces the take, so the take is readable at every instant.
Values are written with 9 significant digits (float32 is what the wire carries).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core.bvh import BvhClip, clip_to_motion, read_bvh, write_bvh
from egonorm_core.bvh_write import depth_first_order

from .messages import SkeletonInfo

_FRAMES_WIDTH = 12
_FTIME_WIDTH = 22
_POS = ("Xposition", "Yposition", "Zposition")


def depth_first(parents: NDArray[np.int32]) -> list[int]:
    """Joint indices in the order a BVH file lists them (pre-order, children by index)."""
    return depth_first_order(parents)


def _fmt(row: NDArray[np.float64]) -> str:
    return " ".join(f"{v:.9g}" for v in row.tolist())


class BvhStreamWriter:
    """Append frames of one skeleton to a BVH file.

    Args:
        path: output file (created or truncated).
        skeleton: the stream's skeleton (offsets in metres).
        scale: metres per file unit (1.0 writes metres, 0.01 centimetres).
        order: rotation order of every joint (default ``"ZYX"``).
        frame_time: seconds per frame (changeable with :attr:`frame_time` until closed).
    """

    def __init__(self, path: str | Path, skeleton: SkeletonInfo, scale: float = 1.0,
                 order: str = "ZYX", frame_time: float = 1.0 / 60.0) -> None:
        if not scale > 0:
            raise ValueError(f"scale must be positive metres per unit, got {scale!r}")
        self.path = Path(path)
        self.skeleton = skeleton
        self.scale = float(scale)
        self.order = order
        self.frame_time = float(frame_time)
        self.frames = 0
        self._order = depth_first(skeleton.parents)
        self._offsets = np.asarray(skeleton.offsets, dtype=np.float64)
        self._moving: set[int] | None = None   # non-root joints written with positions
        self._pending: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        self._fh: io.BufferedRandom | None = None
        self._count_at = self._ftime_at = 0
        self._open()

    # ------------------------------------------------------------------ layout and header
    def _channels(self) -> list[tuple[str, ...]]:
        rot = tuple(f"{a}rotation" for a in self.order)
        moving = self._moving or set()
        return [() if self.skeleton.is_end[j] else
                (_POS + rot if j == 0 or j in moving else rot)
                for j in range(self.skeleton.num_joints)]

    def _header(self) -> bytes:
        sk = self.skeleton
        offsets = self._offsets / self.scale
        offsets[0] = 0.0
        for j in self._moving or ():
            offsets[j] = 0.0
        chans = self._channels()
        clip = BvhClip(sk.names, sk.parents, offsets, sk.is_end, tuple(chans),
                       np.zeros((0, sum(map(len, chans)))), 1.0, "1", str(self.path))
        text = write_bvh(clip)
        head = text[:text.index("\nMOTION\n") + len("\nMOTION\n")]
        return head.encode()

    def _open(self) -> None:
        self._write_header()

    def _write_header(self, rows: bytes = b"") -> None:
        """Replace the take by the current header followed by ``rows`` (``frames`` lines):
        written to a temporary file first, then renamed over the take (atomic)."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        fh = open(tmp, "w+b")  # kept open while recording (as the take, once renamed)
        try:
            fh.write(self._header())
            fh.write(b"Frames: ")
            count_at = fh.tell()
            fh.write(str(self.frames if rows else 0).encode().ljust(_FRAMES_WIDTH)
                     + b"\nFrame Time: ")
            ftime_at = fh.tell()
            fh.write(self._ftime_text() + b"\n" + rows)
            fh.flush()
            os.replace(tmp, self.path)
        except BaseException:
            fh.close()
            tmp.unlink(missing_ok=True)
            raise
        if self._fh is not None:
            self._fh.close()
        self._fh, self._count_at, self._ftime_at = fh, count_at, ftime_at

    def _ftime_text(self) -> bytes:
        return f"{self.frame_time:.12g}".encode().ljust(_FTIME_WIDTH)

    def _deviating(self, trans: NDArray[np.float64]) -> set[int]:
        d = np.abs(trans - self._offsets).max(axis=1)
        tol = 1e-7 + 1e-6 * np.maximum(np.abs(self._offsets).max(axis=1),
                                       np.abs(trans).max(axis=1))
        return {j for j in np.nonzero(d > tol)[0].tolist()
                if j != 0 and not self.skeleton.is_end[j]}

    # ------------------------------------------------------------------ frames
    def write(self, rotations: NDArray[np.floating], translations: NDArray[np.floating]
              ) -> None:
        """Queue one frame: (J, 4) local quaternions (w, x, y, z), (J, 3) local
        translations in metres (the root's is its world position). Written at flush."""
        r = np.asarray(rotations, dtype=np.float64).reshape(-1, 4)
        t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
        n = self.skeleton.num_joints
        if r.shape[0] != n or t.shape[0] != n:
            raise ValueError(f"{self.path.name}: frame has {r.shape[0]} rotations and "
                             f"{t.shape[0]} translations for {n} joints")
        new = self._deviating(t)
        if self._moving is None:
            self._moving = new
            self._write_header()
        elif not new <= self._moving:
            self._relayout(self._moving | new)
        self._pending.append((r, t))

    def _rows(self, rot: NDArray[np.float64], trans: NDArray[np.float64]) -> list[str]:
        """Motion lines for (F, J, 4) rotations and (F, J, 3) translations (metres)."""
        moving = self._moving or set()
        euler = np.degrees(quat.to_euler(rot, self.order))
        cols = []
        for j in self._order:
            if self.skeleton.is_end[j]:
                continue
            if j == 0 or j in moving:
                cols.append(trans[:, j] / self.scale)
            cols.append(euler[:, j])
        values = np.concatenate(cols, axis=1)
        return [_fmt(row) for row in values]

    def _relayout(self, moving: set[int]) -> None:
        """Rewrite the file so far with position channels on ``moving`` joints."""
        self.flush()
        old = clip_to_motion(read_bvh(self.path), self.scale)[0] if self.frames else None
        self._moving = moving
        if old is None:
            self._write_header()
            return
        lines = self._rows(old.rotations, old.translations)
        self._write_header(("\n".join(lines) + "\n").encode())

    def _update_counts(self) -> None:
        assert self._fh is not None
        fh = self._fh
        fh.flush()
        end = fh.tell()
        fh.seek(self._count_at)
        fh.write(str(self.frames).encode().ljust(_FRAMES_WIDTH))
        fh.seek(self._ftime_at)
        fh.write(self._ftime_text())
        fh.seek(end)
        fh.flush()

    def flush(self) -> None:
        """Append the queued frames and update the frame count: the file is valid now."""
        if self._fh is None:
            return
        if self._pending:
            rot = np.stack([p[0] for p in self._pending])
            trans = np.stack([p[1] for p in self._pending])
            self._pending.clear()
            self._fh.seek(0, io.SEEK_END)
            self._fh.write(("\n".join(self._rows(rot, trans)) + "\n").encode())
            self.frames += rot.shape[0]
        self._update_counts()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None
