"""``egonorm inspect FILE.bvh``: joints, channels, frames, fps, unit guess, humanoid map."""

from __future__ import annotations

import argparse
from collections import Counter

from egonorm_core.bvh import clip_to_motion, read_bvh, resolve_units
from egonorm_core.humanoid import CANONICAL, HumanoidMapError, find_humanoid_map

NAME = "inspect"
HELP = "describe a BVH file: skeleton, channels, frames, units and the humanoid map found"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("file", metavar="FILE.bvh")
    p.add_argument("--units", default="auto", help="override the unit guess")
    p.add_argument("--joints", action="store_true", help="list every joint with its channels")


def run(args: argparse.Namespace) -> int:
    """Print the description."""
    clip = read_bvh(args.file)
    n_end = int(clip.is_end.sum())
    print(f"file:      {args.file}")
    print(f"joints:    {clip.num_joints - n_end} (+{n_end} End Sites), root {clip.names[0]!r}")
    layouts = Counter(" ".join(c) for c, e in zip(clip.channels, clip.is_end, strict=True)
                      if not e)
    print(f"channels:  {clip.num_channels} per frame; layouts: "
          + "; ".join(f"{k or '(none)'} x{v}" for k, v in layouts.most_common()))
    fps = 1.0 / clip.frame_time if clip.frame_time > 0 else float("nan")
    print(f"frames:    {clip.num_frames} at {clip.frame_time_text} s ({fps:.3f} fps), "
          f"{clip.num_frames * clip.frame_time:.2f} s")
    scale, reason = resolve_units(clip, args.units)
    print(f"units:     {scale:g} m per unit ({reason})")
    if args.joints:
        for j, name in enumerate(clip.names):
            if not clip.is_end[j]:
                parent = clip.names[clip.parents[j]] if clip.parents[j] >= 0 else "-"
                print(f"  {j:3d} {name:<32} parent {parent:<28} {' '.join(clip.channels[j])}")
    motion, _, _ = clip_to_motion(clip, args.units)
    try:
        hmap = find_humanoid_map(motion.skeleton)
    except HumanoidMapError as exc:
        print(f"humanoid:  not found: {exc}")
        return 0
    print(f"humanoid:  {len(hmap.joints)}/{len(CANONICAL)} canonical joints mapped")
    for name in CANONICAL:
        j = hmap.get(name, -1)
        print(f"  {name:<14} {clip.names[j] if j >= 0 else '-'}")
    return 0
