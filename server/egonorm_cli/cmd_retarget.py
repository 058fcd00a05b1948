"""``egonorm retarget SRC.bvh --target CHAR -o OUT.bvh``: offline retargeting of a clip."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from egonorm_server.body_file import apply_body_file
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.errors import UserError

from egonorm_core.body_fit import BodyFitError, fit_from_motion
from egonorm_core.bvh import clip_to_motion, motion_to_clip, read_bvh, write_bvh
from egonorm_core.character import Character
from egonorm_core.methods import DEFAULT_METHOD, METHODS
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion

from .cmd_inspect import add_limit_arguments, limits_of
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
    p.add_argument("--performer-body", default="motion", metavar="motion|typical|BODY.toml",
                   help="the performer's body model: fitted from SRC's motion (default; a "
                        ".bvh target is then fitted from its own file's motion too), the "
                        "skeleton's typical proportions, or a fitted body file (egonorm "
                        "calibrate-body) whose skeleton must be SRC's")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    add_limit_arguments(p)


def _fitted(ch: Character, motion: Motion, where: Path) -> Character:
    """``ch`` with its body fitted from ``motion``; an absurd fit keeps the typical body."""
    try:
        return fit_from_motion(ch, motion)[0]
    except BodyFitError as e:
        print(f"egonorm {NAME}: {where}: typical body kept: {e}", file=sys.stderr)
        return ch


def run(args: argparse.Namespace) -> int:
    """Retarget and write; prints where the output went."""
    src_path = Path(args.source)
    clip = read_bvh(src_path, limits_of(args))
    if clip.num_frames == 0:
        raise UserError(f"{src_path}: the clip has no frames")
    # the performer first: its errors (units, calibration frame) name the file
    performer = performer_from_clip(clip, args.units, args.calibration_frame,
                                    name=src_path.stem)
    motion, _scale, reason = clip_to_motion(clip, args.units)
    target = load_character(args.target, units=args.target_units)
    if args.performer_body == "motion":
        # nothing but the motion is known of this performer: fit its body from it (the legs
        # apart where they pass, the arms clear of the torso; docs/calibration.md); a BVH
        # target is fitted from its own motion the same way, so that SRC onto SRC is exact
        performer = _fitted(performer, motion, src_path)
        if Path(args.target).suffix.lower() == ".bvh":
            tclip = read_bvh(Path(args.target), limits_of(args))
            tmotion, _, _ = clip_to_motion(tclip, target.unit_scale)
            target = _fitted(target, tmotion, Path(args.target))
    elif args.performer_body != "typical":
        performer = apply_body_file(performer, Path(args.performer_body))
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
