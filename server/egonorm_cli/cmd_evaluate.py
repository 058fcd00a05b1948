"""``egonorm evaluate``: baselines and metrics on real mocap, as a reproducible report.

The options become :class:`~egonorm_eval.evaluate.EvalOptions`; which clips run is
:mod:`egonorm_eval.clips`, the setting overrides :mod:`egonorm_eval.overrides`.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Sequence
from pathlib import Path

from egonorm_eval.clips import QUICK_FRAMES, QUICK_TARGETS, default_clips, quick_pick, resolve_clips
from egonorm_eval.evaluate import EvalOptions, evaluate
from egonorm_eval.overrides import parse_settings, parse_sweep
from egonorm_server.characters import list_characters
from egonorm_server.errors import UserError

from egonorm_core.methods import METHODS

from .progress import Progress

NAME = "evaluate"
HELP = "evaluate egonorm and the baselines on mocap clips; write report.md, PNGs and JSON"


def _names(text: str | None, valid: Sequence[str] | None, what: str) -> list[str] | None:
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if valid is not None and n not in valid]
    if bad or not names:
        raise UserError(f"--{what}: unknown {', '.join(bad) or '(none given)'}; "
                        f"valid: {', '.join(valid or ())}")
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options."""
    p.add_argument("--clips", nargs="+", metavar="DIR_OR_FILE",
                   help="clip folders (manifest rows or every .bvh) and/or files "
                        "(default: the manifest clips of ../shared/mocap, else bundled ones)")
    p.add_argument("--targets", metavar="NAMES",
                   help="comma-separated avatars (default: every shipped character)")
    p.add_argument("--methods", metavar="NAMES",
                   help=f"comma-separated methods (default: {','.join(METHODS)})")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--json", metavar="FILE", help="also write the JSON here")
    p.add_argument("--max-frames", type=int, metavar="N",
                   help="subsample each clip with the smallest stride leaving <= N frames")
    p.add_argument("--stride", type=int, default=1, metavar="S", help="minimum frame stride")
    p.add_argument("--settings", action="append", default=[], metavar="KEY=VALUE",
                   help="MethodSettings override (repeatable)")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2",
                   help="evaluate every combination of these settings (repeatable; no figures)")
    p.add_argument("--no-plots", action="store_true", help="no PNG figures")
    p.add_argument("--no-snapshots", action="store_true", help="no body snapshots")
    p.add_argument("--performer-body", choices=("motion", "typical"), default="motion",
                   help="each performer's body model: fitted from its clip (default) or "
                        "typical proportions of its skeleton")
    p.add_argument("--quick", action="store_true",
                   help=f"smoke run: 3 clips, avatars {','.join(QUICK_TARGETS)}, "
                        f"<= {QUICK_FRAMES} frames each")


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces ``args`` (options in a fixed order)."""
    words = ["egonorm", NAME]
    if args.clips:
        words += ["--clips", *args.clips]
    for opt in ("targets", "methods", "out", "json", "max_frames"):
        if getattr(args, opt) is not None:
            words += ["--" + opt.replace("_", "-"), str(getattr(args, opt))]
    if args.stride != 1:
        words += ["--stride", str(args.stride)]
    if args.performer_body != "motion":
        words += ["--performer-body", args.performer_body]
    for opt in ("settings", "sweep"):
        for v in getattr(args, opt):
            words += ["--" + opt, v]
    for opt in ("no_plots", "no_snapshots", "quick"):
        if getattr(args, opt):
            words.append("--" + opt.replace("_", "-"))
    return " ".join(shlex.quote(w) for w in words)


def options(args: argparse.Namespace) -> EvalOptions:
    """The evaluation options of parsed arguments."""
    if args.clips:
        clips, note = resolve_clips(args.clips)
    else:
        clips, note = default_clips()
    targets = _names(args.targets, list_characters(), "targets") or list_characters()
    methods = _names(args.methods, METHODS, "methods") or list(METHODS)
    max_frames = args.max_frames
    if max_frames is not None and max_frames < 4:
        raise UserError("--max-frames: need at least 4 frames")
    if args.stride < 1:
        raise UserError("--stride: must be >= 1")
    if args.quick:
        clips = quick_pick(clips)
        note += f" (--quick: {', '.join(c.name for c in clips)})"
        targets = [t for t in targets if t in QUICK_TARGETS] or targets[:2]
        max_frames = min(max_frames or QUICK_FRAMES, QUICK_FRAMES)
    command = _command(args)
    return EvalOptions(clips=clips, targets=targets, methods=methods,
                       settings=parse_settings(args.settings), sweep=parse_sweep(args.sweep),
                       max_frames=max_frames, stride=args.stride, plots=not args.no_plots,
                       snapshots=not args.no_snapshots, command=command, clip_note=note,
                       performer_body=args.performer_body)


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the report; prints where it went and the headline totals."""
    opts = options(args)
    out = Path(args.out)
    doc = evaluate(opts, out, Path(args.json) if args.json else None,
                   Progress("evaluate", force=True))
    print(f"wrote {out / 'report.md'} ({len(doc['clips'])} clips, "
          f"{len(opts.targets)} avatars, {len(opts.methods)} methods, {doc['runtime_s']} s)")
    for m, s in doc["totals"].items():
        print(f"  {m:8s} recall {s['contact_recall']:.3f}  penetration "
              f"{s['penetration_mean_m'] * 100:.2f} cm  proximity {s['proximity_error']:.4f}  "
              f"jerk ratio {s['jerk_ratio']:.2f}")
    for t in doc["targets"]:
        print(f"  target {t['target']}: {t['value']:.3f} "
              f"({ {True: 'met', False: 'MISSED', None: 'n/a'}[t['pass']] })")
    return 0
