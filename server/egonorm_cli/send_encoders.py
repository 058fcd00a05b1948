"""The datagrams ``egonorm send`` makes of each BVH frame, per wire format.

Every format is produced by the encoder next to its decoder in :mod:`egonorm_server.ingest`,
so what is sent is exactly what the server reads:

- ``native``: a ``skeleton`` declaration (the file's hierarchy, metres) at start and then
  once per second of media, and one ``frame`` per BVH frame (``trans`` included when a
  non-root joint's translation is animated).
- ``axis-bin`` / ``axis-str``: rows for the fixed 59-joint Axis Neuron skeleton. A file on
  the Axis skeleton (every Axis joint present by name) is sent exactly. Any other humanoid
  goes through the automatic humanoid map of both skeletons: each mapped Axis joint takes
  the world rotation of the same canonical joint of the file, turned so that the Axis
  bone points where the file's bone points (rest rotations are the identity in BVH, so a
  bone's rest direction is its child's offset), the Axis joints in between and the
  fingers follow their parents, and the root position is the file's hips position scaled
  by the ratio of the two skeletons' hip heights. A file without a humanoid is refused
  with the joints it lacks.
- ``vmc``: one OSC bundle per frame (``Root/Pos`` at the origin, a ``Bone/Pos`` per mapped
  bone, ``/VMC/Ext/T``, ``/VMC/Ext/OK``). Joints named like Unity HumanBodyBones are used
  as they are; otherwise the automatic humanoid map picks the 22 body bones and each
  bone's rotation is taken relative to its nearest mapped ancestor (world rotations, so
  skipped in-between joints are folded in).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from egonorm_server.errors import UserError
from egonorm_server.ingest.axis import AxisLayout, encode_axis_binary, encode_axis_string
from egonorm_server.ingest.native import encode_frame, encode_skeleton
from egonorm_server.ingest.vmc import HUMAN_BODY_BONES, encode_vmc
from numpy.typing import NDArray

from egonorm_core import quat
from egonorm_core.fk import fk_frames_into
from egonorm_core.humanoid import CANONICAL, HumanoidMapError, find_humanoid_map
from egonorm_core.skeleton import Motion, Skeleton

#: frame index in the file, frames sent so far -> datagrams
Encoder = Callable[[int, int], list[bytes]]

#: canonical joint -> the canonical joints that give its bone direction, nearest first
_BONE_CHILD: dict[str, tuple[str, ...]] = {
    "spine": ("chest", "upperChest", "neck", "head"), "chest": ("upperChest", "neck", "head"),
    "upperChest": ("neck", "head"), "neck": ("head",)} | {
    s + a: tuple(s + b for b in bs) for s in ("left", "right") for a, bs in (
        ("Shoulder", ("UpperArm",)), ("UpperArm", ("LowerArm",)), ("LowerArm", ("Hand",)),
        ("UpperLeg", ("LowerLeg",)), ("LowerLeg", ("Foot",)), ("Foot", ("Toes",)))}

_VMC_REQUIRED = ("Hips", "Spine", "Head") + tuple(
    s + p for s in ("Left", "Right")
    for p in ("UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot"))


def world(motion: Motion) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World rotations (F, J, 4) and positions (F, J, 3) [m] of every frame."""
    world_rot = np.empty_like(motion.rotations)
    world_pos = np.empty_like(motion.translations)
    fk_frames_into(motion.skeleton.parents, np.ascontiguousarray(motion.rotations),
                   np.ascontiguousarray(motion.translations), world_rot, world_pos)
    return world_rot, world_pos


def rest_positions(skel: Skeleton) -> NDArray[np.float64]:
    """(J, 3) joint positions [m] of the rest pose (offsets summed down the hierarchy)."""
    rest = np.zeros((skel.num_joints, 3))
    for j in range(skel.num_joints):
        p = int(skel.parents[j])
        rest[j] = skel.offsets[j] + (rest[p] if p >= 0 else 0.0)
    return rest


def native(motion: Motion, performer: str, header: str, scale: float) -> Encoder:
    """Native ``skeleton`` + ``frame`` datagrams for ``performer``."""
    skel = motion.skeleton
    moving = motion.translations[:, 1:] - skel.offsets[None, 1:]
    with_trans = bool(np.any(np.abs(moving) > 1e-9))
    declare = encode_skeleton(performer, header, units=scale)
    every = max(1, round(motion.fps))

    def enc(i: int, n: int) -> list[bytes]:
        out = [declare] if n % every == 0 else []
        out.append(encode_frame(performer, skel, motion.rotations[i], motion.translations[i],
                                seq=n, capture_time=time.monotonic(),
                                include_translations=with_trans))
        return out
    return enc


def _on_axis_skeleton(src: Skeleton, ax: Skeleton) -> bool:
    return all(n in src.names and not src.is_end[src.index(n)]
               for j, n in enumerate(ax.names) if not ax.is_end[j])


def axis_pose(motion: Motion, layout: AxisLayout, source: str = "the file"
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], str]:
    """The motion as local poses of the Axis skeleton: rotations (F, Ja, 4), translations
    (F, Ja, 3) [m], and a sentence saying how it was mapped (see the module docstring).

    Raises:
        UserError: the file's skeleton is not on the Axis skeleton and has no humanoid.
    """
    ax, src = layout.skeleton, motion.skeleton
    frames = motion.num_frames
    rot = np.tile(quat.identity(ax.num_joints), (frames, 1, 1))
    trans = np.repeat(ax.offsets[None], frames, axis=0)
    if _on_axis_skeleton(src, ax):
        for j, n in enumerate(ax.names):
            if not ax.is_end[j]:
                rot[:, j] = motion.rotations[:, src.index(n)]
                trans[:, j] = motion.translations[:, src.index(n)]
        trans[:, 0] = motion.translations[:, 0]
        return rot, trans, "on the Axis skeleton: sent as it is"
    try:
        hs = find_humanoid_map(src)
    except HumanoidMapError as e:
        missing = ", ".join(e.missing) or e.canonical or "?"
        raise UserError(f"--format axis: {source} is neither on the Axis skeleton nor a "
                        f"humanoid (missing: {missing}), so it cannot be sent as Axis "
                        "data") from None
    ha = find_humanoid_map(ax)
    common = [c for c in CANONICAL if c in hs and c in ha]
    # each Axis joint takes the world rotation of its nearest mapped ancestor-or-self
    # (parents come before children), which takes that of the same canonical file joint
    by_axis = {ha.index(c): hs.index(c) for c in common}
    owner = np.empty(ax.num_joints, dtype=np.intp)
    for j in range(ax.num_joints):
        p = int(ax.parents[j])
        owner[j] = j if j in by_axis or p < 0 else owner[p]
    take = np.array([by_axis.get(int(o), hs.index("hips")) for o in owner], dtype=np.intp)
    # per mapped Axis joint: the turn carrying its rest bone onto the file's rest bone
    rest_s, rest_a = rest_positions(src), rest_positions(ax)
    align = quat.identity(ax.num_joints)
    for c in common:
        for child in _BONE_CHILD.get(c, ()):
            if child in hs and child in ha:
                d_s = rest_s[hs.index(child)] - rest_s[hs.index(c)]
                d_a = rest_a[ha.index(child)] - rest_a[ha.index(c)]
                align[ha.index(c)] = quat.qbetween_s(*d_a, *d_s)
                break
    g_src, p_src = world(motion)
    g_ax = quat.mul(g_src[:, take], align[owner])
    par = np.maximum(ax.parents, 0)
    rot = quat.mul(quat.conj(g_ax[:, par]), g_ax)
    rot[:, 0] = g_ax[:, 0]
    rot[:, ax.is_end] = quat.identity()

    def hip_height(skel: Skeleton, hips: int) -> float:
        rest = rest_positions(skel)
        return float(rest[hips, 1] - rest[:, 1].min())

    ratio = hip_height(ax, ha.index("hips")) / max(hip_height(src, hs.index("hips")), 1e-9)
    trans[:, 0] = p_src[:, hs.index("hips")] * ratio
    how = (f"not on the Axis skeleton: {len(common)} body joints sent through the humanoid "
           "map (world rotations; the Axis fingers and in-between spine joints follow their "
           f"parents; hips position scaled by {ratio:.2f})")
    return rot, trans, how


def axis(motion: Motion, performer: str, binary: bool, order: str, displacement: bool,
         source: str = "the file") -> tuple[Encoder, str]:
    """Axis binary or string datagrams, and how the file was mapped (for the user)."""
    layout = AxisLayout(order=order)
    rot, trans, how = axis_pose(motion, layout, source)

    def enc(i: int, n: int) -> list[bytes]:
        if binary:
            return [encode_axis_binary(layout, rot[i], trans[i], frame_index=n,
                                       avatar_name=performer,
                                       with_displacement=displacement)]
        return [encode_axis_string(layout, rot[i], trans[i], avatar_name=performer,
                                   with_displacement=displacement)]
    return enc, how


def vmc_bone_map(motion: Motion) -> list[tuple[str, int]]:
    """(HumanBodyBones name, joint index) of the bones to send, parents before children."""
    skel = motion.skeleton
    names = {n: j for j, n in enumerate(skel.names) if not skel.is_end[j]}
    if all(n in names for n in _VMC_REQUIRED):
        found = [(n, names[n]) for n in HUMAN_BODY_BONES if n in names]
    else:
        hmap = find_humanoid_map(skel)
        found = [(c[0].upper() + c[1:], j) for c, j in hmap.joints.items()]
    return sorted(found, key=lambda nj: nj[1])


def vmc(motion: Motion) -> Encoder:
    """One VMC bundle per frame."""
    skel = motion.skeleton
    bones = vmc_bone_map(motion)
    idx = np.array([j for _, j in bones], dtype=np.intp)
    mapped = set(idx.tolist())
    parent = []
    for j in idx.tolist():
        p = int(skel.parents[j])
        while p >= 0 and p not in mapped:
            p = int(skel.parents[p])
        parent.append(p)
    par = np.array(parent, dtype=np.intp)
    world_rot, world_pos = world(motion)
    rest = rest_positions(skel)
    has_parent = par >= 0
    pos = np.where(has_parent[:, None], rest[idx] - rest[np.maximum(par, 0)], 0.0)
    root = (np.zeros(3), quat.identity())

    def enc(i: int, n: int) -> list[bytes]:
        g = world_rot[i]
        local = np.where(has_parent[:, None],
                         quat.mul(quat.conj(g[np.maximum(par, 0)]), g[idx]), g[idx])
        p = pos.copy()
        p[~has_parent] = world_pos[i, idx[~has_parent]]
        items = [(name, p[k], local[k]) for k, (name, _) in enumerate(bones)]
        return [encode_vmc(items, root=root, time=n * motion.frame_time)]
    return enc
