"""``egonorm calibrate-body TAKE.bvh -o BODY.toml``: fit the performer's body model from a
calibration take (touch protocol: docs/calibration.md).

Prints the holds found, the fitted numbers beside the typical ones, what the motion bounds
changed and each hold's residual (mm), then writes ``BODY.toml``
(:mod:`egonorm_server.body_file`). A take without detectable holds prints what was looked
for and exits with status 2 without writing, unless ``--motion-only`` asks for the fit from
the motion alone (legs apart where they pass, arms clear of the torso, typical proportions
elsewhere), which never needs holds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from egonorm_server.body_file import write_body_file
from egonorm_server.characters import performer_from_clip
from egonorm_server.errors import UserError

from egonorm_core.body_fit import FIT_KEYS, BodyFitError, FitResult, FitSettings, fit_body
from egonorm_core.body_holds import (
    PLACES,
    HoldSettings,
    StillHand,
    describe,
    find_holds,
    take_pose,
)
from egonorm_core.bvh import clip_to_motion, read_bvh

from .progress import Progress

NAME = "calibrate-body"
HELP = "fit the performer's body model from a take of touch-and-hold poses"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("take", metavar="TAKE.bvh", help="calibration take (docs/calibration.md)")
    p.add_argument("-o", "--output", required=True, metavar="BODY.toml",
                   help="body file to write")
    p.add_argument("--units", default="auto",
                   help="units of TAKE: m, cm, mm, inch, auto (default) or metres per unit")
    p.add_argument("--calibration-frame", type=int, default=None, metavar="N",
                   help="frame holding the calibration (T-)pose (default: frame 0 when it is "
                        "a T-pose, else the OFFSET pose); use the same one when retargeting")
    p.add_argument("--motion-only", action="store_true",
                   help="ignore touches: fit from the motion alone (written even without "
                        "holds)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")


def _still_summary(still: list[StillHand]) -> str:
    """``3 still hands were not touches: hanging at the side (2), holding the other hand``."""
    counts: dict[str, int] = {}
    for s in still:
        key = s.reason.split(" (")[0]
        counts[key] = counts.get(key, 0) + 1
    parts = [f"{k} ({n})" if n > 1 else k for k, n in counts.items()]
    return (f"{len(still)} still hand{'s were' if len(still) != 1 else ' was'} not "
            f"touch{'es' if len(still) != 1 else ''}: {', '.join(parts)}")


def looked_for(hs: HoldSettings, height: float) -> str:
    """One line naming what a hold is."""
    return (f"looked for a hand (its palm point) still for >= {hs.min_duration:g} s (slower "
            f"than {hs.speed_threshold:g} m/s relative to the hips) within "
            f"{100 * hs.near_distance * height:.0f} cm of the body, on: {', '.join(PLACES)}")


def _report(r: FitResult, dt: float) -> list[str]:
    lines = ["fitted body (cm; typical for this skeleton in brackets):"]
    for k in FIT_KEYS:
        new, old = 100 * r.values[k], 100 * r.typical[k]
        mark = "" if abs(new - old) < 0.05 else "  *"
        lines.append(f"  {k:<17} {new:6.1f}  ({old:5.1f}){mark}")
    lines += [f"motion: {n}" for n in r.notes]
    if r.leg_overlap_frames:
        lines.append(f"warning: the leg capsules still intersect on {r.leg_overlap_frames} "
                     "frames")
    if r.holds:
        res = "; ".join(f"{h.place} ({h.hand} hand at {h.start * dt:.1f} s) {1000 * g:+.1f}"
                        for h, g in zip(r.holds, r.residuals, strict=True))
        lines.append(f"residual per hold (mm): {res}")
        bad = [h for h, g in zip(r.holds, r.residuals, strict=True) if abs(g) > 0.005]
        if bad:
            lines.append(f"warning: {len(bad)} hold(s) more than 5 mm off the fitted surface: "
                         + ", ".join(f"{h.place} ({h.hand})" for h in bad)
                         + " (holds that disagree, or a place the model cannot reach)")
    return lines


def run(args: argparse.Namespace) -> int:
    """Find the holds, fit, print and write; 2 when nothing usable was found."""
    path = Path(args.take)
    clip = read_bvh(path)
    if clip.num_frames == 0:
        raise UserError(f"{path}: the clip has no frames")
    out = Path(args.output)
    if out.parent and not out.parent.exists():
        raise UserError(f"{out}: the folder {out.parent} does not exist")
    # the performer first: its errors (units, calibration frame) name the file
    performer = performer_from_clip(clip, args.units, args.calibration_frame, name=path.stem)
    motion, _scale, reason = clip_to_motion(clip, args.units)
    take = take_pose(performer, motion)
    dt = take.frame_time
    print(f"take {path.name}: {take.num_frames} frames at {1.0 / dt:.0f} Hz ({reason}), "
          f"performer height {performer.body.height:.2f} m")
    hs = HoldSettings()
    holds, still = ([], []) if args.motion_only else find_holds(performer, take, hs)
    if not args.motion_only:
        print(describe(holds))
        if still:
            print(_still_summary(still))
        if not holds:
            print(looked_for(hs, performer.body.height))
            print(f"egonorm {NAME}: no detectable holds in {path}; nothing written (pass "
                  "--motion-only to fit from the motion alone)", file=sys.stderr)
            return 2
    progress = None if args.quiet else Progress(f"{NAME} {path.name}")
    try:
        result = fit_body(performer, take, holds, FitSettings(), progress)
    except BodyFitError as e:
        raise UserError(f"{path}: {e}") from None
    for line in _report(result, dt):
        print(line)
    holds_info = [{"hand": h.hand, "place": h.place, "seconds": round(h.duration, 2),
                   "start_s": round(h.start * dt, 2),
                   "residual_mm": round(float(1000 * g), 2)}
                  for h, g in zip(result.holds, result.residuals, strict=True)]
    kind = "motion-only fit" if not holds else f"fit to {len(holds)} holds"
    write_body_file(out, result.params, performer.skeleton.names, path.name, holds_info,
                    header=f"performer body from egonorm {NAME} ({kind}); metres")
    worst = float(np.max(np.abs(result.residuals))) if holds else 0.0
    print(f"wrote {out} ({kind}" + (f", worst residual {1000 * worst:.1f} mm" if holds else "")
          + ")")
    return 0
