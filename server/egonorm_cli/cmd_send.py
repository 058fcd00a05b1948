"""``egonorm send``: a traffic generator that plays a BVH file as live mocap over UDP.

Every format is produced by the encoder next to its decoder in :mod:`egonorm_server.ingest`,
so what this sends is exactly what the server reads:

- ``native``: a ``skeleton`` declaration (the file's hierarchy, metres) at start and then
  once per second of media, and one ``frame`` per BVH frame (``trans`` included when a
  non-root joint's translation is animated).
- ``axis-bin`` / ``axis-str``: rows for the fixed 59-joint Axis Neuron skeleton. Joints are
  matched by name; Axis joints the file lacks get zero rotations (and their Axis offsets),
  the root position is the file's root position. A file on the Axis skeleton itself is
  sent exactly.
- ``vmc``: one OSC bundle per frame (``Root/Pos`` at the origin, a ``Bone/Pos`` per mapped
  bone, ``/VMC/Ext/T``, ``/VMC/Ext/OK``). Joints named like Unity HumanBodyBones are used
  as they are; otherwise the automatic humanoid map picks the 22 body bones and each
  bone's rotation is taken relative to its nearest mapped ancestor (world rotations, so
  skipped in-between joints are folded in).

Frames are paced on ``time.monotonic`` at the file's frame rate times ``--rate``
(``--rate 0``: as fast as possible).
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from egonorm_server.errors import UserError
from egonorm_server.ingest.axis import AxisLayout, encode_axis_binary, encode_axis_string
from egonorm_server.ingest.native import encode_frame, encode_skeleton
from egonorm_server.ingest.vmc import HUMAN_BODY_BONES, encode_vmc

from egonorm_core import quat
from egonorm_core.bvh import clip_to_motion, read_bvh, write_bvh
from egonorm_core.fk import fk_frames_into
from egonorm_core.humanoid import find_humanoid_map
from egonorm_core.skeleton import Motion

NAME = "send"
HELP = "Play a BVH file as live mocap traffic over UDP (native, Axis Neuron or VMC format)."
FORMATS = ("native", "axis-bin", "axis-str", "vmc")

#: frame index in the file, frames sent so far -> datagrams
Encoder = Callable[[int, int], list[bytes]]

_VMC_REQUIRED = ("Hips", "Spine", "Head") + tuple(
    s + p for s in ("Left", "Right")
    for p in ("UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``egonorm send``."""
    parser.add_argument("file", metavar="FILE.bvh", help="the motion to play")
    parser.add_argument("--to", required=True, metavar="udp://HOST:PORT",
                        help="destination (only udp:// URLs)")
    parser.add_argument("--format", choices=FORMATS, default="native",
                        help="wire format (default: native)")
    parser.add_argument("--rate", type=float, default=1.0, metavar="R",
                        help="playback speed factor (default 1; 0 sends as fast as possible)")
    parser.add_argument("--loop", action="store_true", help="restart at the end of the file")
    parser.add_argument("--performer", metavar="NAME",
                        help="performer / avatar name (default: the file's stem)")
    parser.add_argument("--frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--units", default="auto",
                        help="BVH units: m, cm, mm, inch, auto or metres per unit (default auto)")
    parser.add_argument("--axis-order", default="YXZ", metavar="ORDER",
                        help="Axis formats: rotation order (default YXZ)")
    parser.add_argument("--with-displacement", action="store_true",
                        help="Axis formats: send every joint's translation (354 values)")


def parse_udp_url(text: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); anything else is a UserError."""
    parts = urlsplit(text)
    if parts.scheme != "udp":
        raise UserError(f"--to {text!r}: only udp://HOST:PORT destinations are supported")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536 or parts.path not in ("",
                                                                                       "/"):
        raise UserError(f"--to {text!r}: expected udp://HOST:PORT with a port in 1-65535")
    return parts.hostname, port


def _native(motion: Motion, performer: str, header: str, scale: float) -> Encoder:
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


def _axis(motion: Motion, performer: str, binary: bool, order: str,
          displacement: bool) -> Encoder:
    layout = AxisLayout(order=order)
    ax, src = layout.skeleton, motion.skeleton
    pairs = [(src.index(n), j) for j, n in enumerate(ax.names)
             if not ax.is_end[j] and n in src.names and not src.is_end[src.index(n)]]
    if len(pairs) < layout.num_data_joints:
        print(f"egonorm send: {len(pairs)} of {layout.num_data_joints} Axis joints found by "
              "name; the others are sent with zero rotations", file=sys.stderr)
    s_idx = np.array([p[0] for p in pairs], dtype=np.intp)
    d_idx = np.array([p[1] for p in pairs], dtype=np.intp)
    rot = quat.identity(ax.num_joints)
    trans = ax.offsets.copy()

    def enc(i: int, n: int) -> list[bytes]:
        rot[d_idx] = motion.rotations[i, s_idx]
        if displacement:
            trans[d_idx] = motion.translations[i, s_idx]
        trans[0] = motion.translations[i, 0]
        if binary:
            return [encode_axis_binary(layout, rot, trans, frame_index=n,
                                       avatar_name=performer,
                                       with_displacement=displacement)]
        return [encode_axis_string(layout, rot, trans, avatar_name=performer,
                                   with_displacement=displacement)]
    return enc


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


def _vmc(motion: Motion) -> Encoder:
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
    world_rot = np.empty_like(motion.rotations)
    world_pos = np.empty_like(motion.translations)
    fk_frames_into(skel.parents, np.ascontiguousarray(motion.rotations),
                   np.ascontiguousarray(motion.translations), world_rot, world_pos)
    rest = np.zeros((skel.num_joints, 3))
    for j in range(skel.num_joints):
        p = int(skel.parents[j])
        rest[j] = skel.offsets[j] + (rest[p] if p >= 0 else 0.0)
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


def run(args: argparse.Namespace) -> int:
    """Send the file; prints one status line (updated in place on a terminal)."""
    host, port = parse_udp_url(args.to)
    if args.rate < 0:
        raise UserError(f"--rate must be >= 0, got {args.rate}")
    if args.frames is not None and args.frames < 0:
        raise UserError(f"--frames must be >= 0, got {args.frames}")
    clip = read_bvh(args.file)
    try:
        motion, scale, _ = clip_to_motion(clip, args.units)
    except ValueError as exc:
        raise UserError(f"--units: {exc}") from None
    if motion.num_frames == 0:
        raise UserError(f"{args.file}: the file has no frames to send")
    performer = args.performer or Path(args.file).stem
    fmt = args.format
    if fmt == "native":
        header = write_bvh(dataclasses.replace(clip, values=clip.values[:0]))
        enc = _native(motion, performer, header, scale)
    elif fmt in ("axis-bin", "axis-str"):
        try:
            enc = _axis(motion, performer, fmt == "axis-bin", args.axis_order,
                        args.with_displacement)
        except ValueError as exc:
            raise UserError(f"--axis-order: {exc}") from None
    else:
        enc = _vmc(motion)
    limit = args.frames
    if not args.loop:
        limit = motion.num_frames if limit is None else min(limit, motion.num_frames)
    return _pace(enc, motion, host, port, args.rate, limit, f"{fmt} -> {args.to}")


def _pace(enc: Encoder, motion: Motion, host: str, port: int, rate: float,
          limit: int | None, label: str) -> int:
    period = motion.frame_time / rate if rate > 0 else 0.0
    tty = sys.stderr.isatty()
    sent = datagrams = nbytes = 0
    start = last_status = time.monotonic()
    try:
        addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except OSError as exc:
        raise UserError(f"cannot resolve {host!r}: {exc}") from None
    with socket.socket(addr[0], socket.SOCK_DGRAM) as sock:
        while limit is None or sent < limit:
            if period:
                delay = start + sent * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            for dgram in enc(sent % motion.num_frames, sent):
                try:
                    sock.sendto(dgram, addr[4])
                except OSError as exc:
                    raise UserError(f"sending to {host}:{port} failed: {exc}") from None
                datagrams += 1
                nbytes += len(dgram)
            sent += 1
            now = time.monotonic()
            if tty and now - last_status >= 0.25:
                last_status = now
                sys.stderr.write(f"\r{label}: {sent} frames, {nbytes / 1024:.0f} KiB ")
                sys.stderr.flush()
    if tty:
        sys.stderr.write("\r")
    took = time.monotonic() - start
    print(f"{label}: sent {sent} frames in {datagrams} datagrams ({nbytes} bytes) "
          f"in {took:.2f} s")
    return 0
