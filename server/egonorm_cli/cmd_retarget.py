"""``egonorm retarget SRC.bvh --target CHAR -o OUT.bvh``: offline retargeting of a clip."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from egonorm_server.body_file import apply_body_file
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.errors import UserError

from egonorm_core.bvh import clip_to_motion, motion_to_clip, read_bvh, write_bvh
from egonorm_core.methods import DEFAULT_METHOD, METHODS
from egonorm_core.retarget import Retargeter

from .progress import Progress

NAME = "retarget"
HELP = "retarget a BVH clip onto an avatar and write the avatar's BVH"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("source", metavar="SRC.bvh", help="performer clip")
    p.add_argument("--target", "-t", required=True, metavar="CHAR",
                   help="avatar: a name from configs/characters, a .toml, .bvh, .vrm, .glb or "
                        ".gltf file")
    p.add_argument("-o", "--output", required=True, metavar="OUT.bvh", help="output BVH")
    p.add_argument("--method", "-m", default=DEFAULT_METHOD, choices=METHODS,
                   help=f"retargeting method (default {DEFAULT_METHOD})")
    p.add_argument("--units", default="auto",
                   help="units of SRC: m, cm, mm, inch, auto (default) or metres per unit")
    p.add_argument("--target-units", default="auto",
                   help="units of a .bvh target (default auto)")
    p.add_argument("--calibration-frame", type=int, default=None, metavar="N",
                   help="frame of SRC holding the calibration (T-)pose "
                        "(default: frame 0 when it is a T-pose, else the OFFSET pose)")
    p.add_argument("--performer-body", type=Path, default=None, metavar="BODY.toml",
                   help="the performer's fitted body (egonorm calibrate-body); its skeleton "
                        "must be SRC's")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    """Retarget and write; prints where the output went."""
    src_path = Path(args.source)
    clip = read_bvh(src_path)
    if clip.num_frames == 0:
        raise UserError(f"{src_path}: the clip has no frames")
    # the performer first: its errors (units, calibration frame) name the file
    performer = performer_from_clip(clip, args.units, args.calibration_frame,
                                    name=src_path.stem)
    motion, _scale, reason = clip_to_motion(clip, args.units)
    if args.performer_body is not None:
        performer = apply_body_file(performer, args.performer_body)
    target = load_character(args.target, units=args.target_units)
    t0 = time.perf_counter()
    rt = Retargeter(performer, target, args.method)
    rt.warmup()
    progress = None if args.quiet else Progress(f"retarget {src_path.name} -> {target.name}")
    out = rt.run(motion, progress)
    out_clip = motion_to_clip(out, scale=target.unit_scale, orders=target.rotation_orders,
                              frame_time_text=clip.frame_time_text, source=str(args.output))
    out_path = Path(args.output)
    if out_path.parent and not out_path.parent.exists():
        raise UserError(f"{out_path}: the folder {out_path.parent} does not exist")
    out_path.write_text(write_bvh(out_clip), encoding="utf-8")
    dt = time.perf_counter() - t0
    if not args.quiet:
        print(f"source units: {reason}", file=sys.stderr)
    print(f"wrote {out_path} ({out.num_frames} frames, {target.skeleton.num_joints} joints, "
          f"method {args.method}, target {target.name}) in {dt:.1f} s")
    return 0
