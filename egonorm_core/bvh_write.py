"""Writing BVH text and the portable channel layout (re-exported by :mod:`egonorm_core.bvh`)."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from .bvh_clip import BvhClip

_POS = ("Xposition", "Yposition", "Zposition")


def format_number(x: float) -> str:
    """Shortest text that parses back to exactly ``x`` (``"12"`` rather than ``"12.0"``)."""
    s = repr(x)
    return s[:-2] if s.endswith(".0") else s


def depth_first_order(parents: NDArray[np.int32]) -> list[int]:
    """Joint indices in depth-first pre-order, children in index order."""
    children: list[list[int]] = [[] for _ in parents]
    for j in range(1, len(parents)):
        children[int(parents[j])].append(j)
    order, todo = [], [0]
    while todo:
        j = todo.pop()
        order.append(j)
        todo.extend(reversed(children[j]))
    return order


def write_bvh(clip: BvhClip) -> str:
    """BVH text of ``clip``: the same joints, channels and values (tab indentation).

    Numbers use the shortest round-trip form, so ``parse_bvh(write_bvh(c))`` has
    bit-identical offsets and values and the same ``frame_time_text``. Joints are written
    depth-first (children in index order); a clip whose joints are already in that order
    (every parsed clip) comes back unchanged, any other is re-read in that order.
    End Site names are not stored in BVH: the reader derives them from the parent.
    """
    order = depth_first_order(clip.parents)
    depth = np.zeros(clip.num_joints, dtype=np.int64)
    for j in range(1, clip.num_joints):
        depth[j] = depth[clip.parents[j]] + 1
    out = ["HIERARCHY"]
    open_: list[int] = []
    for j in order:
        while open_ and open_[-1] != clip.parents[j]:
            k = open_.pop()
            out.append("\t" * int(depth[k]) + "}")
        ind = "\t" * int(depth[j])
        if clip.is_end[j]:
            out.append(f"{ind}End Site")
        else:
            out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {clip.names[j]}")
        out.append(ind + "{")
        o = clip.offsets[j].tolist()
        out.append(f"{ind}\tOFFSET " + " ".join(format_number(x) for x in o[:3]))
        if not clip.is_end[j]:
            chans = clip.channels[j]
            out.append(f"{ind}\tCHANNELS {len(chans)}{''.join(' ' + c for c in chans)}")
        open_.append(j)
    while open_:
        k = open_.pop()
        out.append("\t" * int(depth[k]) + "}")
    out += ["MOTION", f"Frames: {clip.num_frames}", f"Frame Time: {clip.frame_time_text}"]
    slices = clip.channel_slices()
    cols = np.concatenate([np.arange(slices[j].start, slices[j].stop) for j in order])
    values = clip.values[:, cols] if clip.num_channels else clip.values
    for row in values.tolist():
        out.append(" ".join(map(format_number, row)))
    return "\n".join(out) + "\n"


def portable(clip: BvhClip) -> BvhClip:
    """The layout every reader agrees on, with the same motion under :func:`clip_to_motion`.

    - The root gets ``Xposition Yposition Zposition`` followed by its rotation channels
      in their order, and a zero OFFSET (the OFFSET, or the channel values where the
      root had position channels, become the position values).
    - A non-root joint with position channels whose translation is constant over all
      frames loses them: the translation becomes its OFFSET.
    - A non-root joint whose translation varies keeps 6 channels (positions first) with
      a zero OFFSET, so readers that add channels to OFFSET and readers that replace
      agree.
    """
    slices = clip.channel_slices()
    nf = clip.num_frames
    offsets = clip.offsets.copy()
    channels: list[tuple[str, ...]] = []
    columns: list[NDArray[np.float64]] = []
    for j, chans in enumerate(clip.channels):
        sl = slices[j]
        rot = tuple(c for c in chans if c.endswith("rotation"))
        rot_cols = [sl.start + k for k, c in enumerate(chans) if c.endswith("rotation")]
        has_pos = any(c.endswith("position") for c in chans)
        if j == 0 or has_pos:
            t = np.repeat(clip.offsets[j][None], nf, axis=0)
            for k, c in enumerate(chans):
                if c.endswith("position"):
                    t[:, "XYZ".index(c[0])] = clip.values[:, sl.start + k]
            if j != 0 and (nf == 0 or bool(np.all(t == t[:1]))):
                if nf:
                    offsets[j] = t[0]
                channels.append(rot)
            else:
                offsets[j] = 0.0
                channels.append(_POS + rot)
                columns.append(t)
        else:
            channels.append(rot)
        columns.append(clip.values[:, rot_cols])
    values = np.concatenate(columns, axis=1) if columns else np.zeros((nf, 0))
    return dataclasses.replace(clip, offsets=offsets, channels=tuple(channels), values=values)
