"""The evaluation (METHOD.md §5-§6): every clip x avatar x method, measured with
:mod:`egonorm_core.metrics`, written as ``report.md``, PNG figures and JSON.

Each run retargets the (possibly subsampled) clip with :class:`Retargeter`, poses the
avatar's body model, and measures it against the performer on the performer's own body
model. "Contact clips" are the ``contact`` and ``near`` ones; the controls ``control``.
Retargeting is per frame, so a long clip may be subsampled with a frame stride
(``max_frames``) without changing what a frame gets. The JSON holds every number the
markdown tables show (NaN -> null), rounded only in the markdown.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from egonorm_cli.progress import Progress
from egonorm_server.characters import load_character, performer_from_clip
from egonorm_server.errors import UserError

from egonorm_core.body_fit import BodyFitError, fit_from_motion
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.character import Character, proportions_of
from egonorm_core.fk import forward
from egonorm_core.methods import MethodSettings
from egonorm_core.metrics import (
    GROUP_NAMES,
    MetricSettings,
    PerformerFrames,
    PosedBody,
    RunMetrics,
    evaluate_run,
    pool,
    posed_body,
    prepare,
    summary,
)
from egonorm_core.retarget import Retargeter
from egonorm_core.skeleton import Motion

CONTACT_KINDS = ("contact", "near")
#: Avatars whose height-normalised proportions differ at least this much count as "different".
SHAPE_THRESHOLD = 0.2


@dataclass(frozen=True)
class ClipSpec:
    """A clip to evaluate: file, kind (contact | near | control | unknown), calibration
    frame (an index or "auto"), and a description."""

    path: Path
    kind: str = "unknown"
    calibration: int | str = "auto"
    description: str = ""

    @property
    def name(self) -> str:
        """The file stem."""
        return self.path.stem


@dataclass
class EvalOptions:
    """What to evaluate (see ``egonorm evaluate --help``).

    Attributes:
        clips: clip specs; targets: character specs; methods: method names.
        settings: MethodSettings overrides applied to every method; sweep: key -> values
            (every combination of the grid is evaluated on top of ``settings``).
        metric: metric thresholds.
        max_frames: subsample each clip to at most this many frames (None: all).
        stride: minimum frame stride. plots, snapshots: write figures (not in a sweep).
        command: the command line (stated in the report); clip_note: where the clips came from.
        performer_body: "motion" (default: each performer's body fitted from its clip, no
            holds; docs/calibration.md) or "typical" (the body from the skeleton alone).
    """

    clips: list[ClipSpec]
    targets: list[str]
    methods: list[str]
    settings: dict[str, Any] = field(default_factory=dict)
    sweep: dict[str, list[Any]] = field(default_factory=dict)
    metric: MetricSettings = field(default_factory=MetricSettings)
    max_frames: int | None = None
    stride: int = 1
    plots: bool = True
    snapshots: bool = True
    command: str = ""
    clip_note: str = ""
    performer_body: str = "motion"


@dataclass
class ClipData:
    """One clip in memory: the subsampled motion, the performer's frames, and the posed
    avatar bodies with their (F, 2, R) hand-region distances per (avatar, method)."""

    motion: Motion
    frames: PerformerFrames
    bodies: dict[tuple[str, str], tuple[PosedBody, np.ndarray]] = field(default_factory=dict)


@dataclass
class ClipRun:
    """One clip's description, the performer's own metrics and the runs' metrics per
    (avatar, method, settings combination)."""

    spec: ClipSpec
    info: dict[str, Any]
    performer: RunMetrics
    runs: dict[tuple[str, str, int], RunMetrics] = field(default_factory=dict)
    shape: dict[str, float] = field(default_factory=dict)


def _combos(opts: EvalOptions) -> list[dict[str, Any]]:
    keys = list(opts.sweep)
    grid = itertools.product(*(opts.sweep[k] for k in keys)) if keys else [()]
    return [{**opts.settings, **dict(zip(keys, vals, strict=True))} for vals in grid]


def evaluate(opts: EvalOptions, out_dir: Path, json_path: Path | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Run the evaluation; write ``out_dir/report.md``, ``report.json`` (and ``json_path``)
    and the PNG figures; return the document (the JSON's content)."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    combos = _combos(opts)
    try:
        settings = [MethodSettings.from_mapping(c) for c in combos]
    except (TypeError, ValueError) as e:
        raise UserError(f"--settings: {e}") from e
    avatars = {name: load_character(name) for name in opts.targets}
    total = len(opts.clips) * len(avatars) * len(opts.methods) * len(combos)
    prog = progress or Progress("evaluate", force=True)
    done = 0
    clips: list[ClipRun] = []
    draw = not opts.sweep and (opts.plots or opts.snapshots)
    for spec in opts.clips:
        cr, data, perf = _load_clip(spec, opts)
        for aname, avatar in avatars.items():
            cr.shape[aname] = shape_difference(proportions_of(perf), proportions_of(avatar))
            for ci, st in enumerate(settings):
                for method in opts.methods:
                    out = Retargeter(perf, avatar, method, st).run(data.motion)
                    G, P = forward(out)
                    body = posed_body(avatar, G, P, out.frame_time)
                    m, dist = evaluate_run(data.frames, body, opts.metric)
                    cr.runs[(aname, method, ci)] = m
                    if ci == 0 and draw:
                        data.bodies[(aname, method)] = (body, dist)
                    done += 1
                    prog(done, total)
        if draw:
            from . import report_plots  # matplotlib: imported only when drawing

            cr.info["figures"] = report_plots.clip_figures(
                spec.name, spec.kind, data, list(avatars), opts.methods, cr.shape,
                opts.metric, out_dir, SHAPE_THRESHOLD, opts.plots, opts.snapshots)
        clips.append(cr)
    doc = build_document(opts, clips, combos, list(avatars))
    if opts.plots and draw:
        from . import report_plots

        doc["figures"] = report_plots.summary_figures(doc, out_dir)
    else:
        doc["figures"] = []
    doc["runtime_s"] = round(time.perf_counter() - t0, 1)
    (out_dir / "report.md").write_text(render(doc), encoding="utf-8")
    text = json.dumps(_jsonable(doc), indent=1, allow_nan=False)
    for path in {out_dir / "report.json", *([json_path] if json_path else [])}:
        path.write_text(text + "\n", encoding="utf-8")
    return doc


def _load_clip(spec: ClipSpec, opts: EvalOptions) -> tuple[ClipRun, ClipData, Character]:
    clip = read_bvh(spec.path)
    motion, _scale, reason = clip_to_motion(clip, "auto")
    perf = performer_from_clip(clip, "auto", spec.calibration, name=spec.name)
    if opts.performer_body == "motion":
        # the performer's body fitted from the whole clip (docs/calibration.md), as
        # `egonorm retarget` does by default; an absurd fit keeps the typical body
        try:
            perf, _ = fit_from_motion(perf, motion)
        except BodyFitError:
            pass
    n = motion.num_frames
    stride = max(opts.stride, math.ceil(n / opts.max_frames) if opts.max_frames else 1)
    sub = Motion(motion.skeleton, np.ascontiguousarray(motion.rotations[::stride]),
                 np.ascontiguousarray(motion.translations[::stride]),
                 motion.frame_time * stride)
    if sub.num_frames < 4:
        raise UserError(f"{spec.path}: {sub.num_frames} frames after a stride of {stride}; "
                        "the metrics need at least 4")
    G, P = forward(sub)
    pbody = posed_body(perf, G, P, sub.frame_time)
    frames = prepare(pbody, opts.metric)
    own, _ = evaluate_run(frames, pbody, opts.metric)
    info = {"name": spec.name, "file": str(spec.path), "kind": spec.kind,
            "description": spec.description, "frames_total": n,
            "frames_used": sub.num_frames, "stride": stride,
            "fps": round(1.0 / motion.frame_time, 3), "units": reason,
            "calibration": spec.calibration, "performer_height_m": perf.body.height,
            "figures": []}
    return ClipRun(spec, info, own), ClipData(sub, frames), perf


def shape_difference(performer: dict[str, float], avatar: dict[str, float]) -> float:
    """Largest relative difference of height-normalised proportions [-].

    Compares ``upper_arm, lower_arm, upper_leg, lower_leg, shoulder_width, hip_width`` and
    ``chest_depth`` (which carries the body thickness), each divided by the height, from
    :func:`egonorm_core.character.proportions_of` dictionaries: ``max |(a/h')/(p/h) - 1|``.
    A uniformly scaled avatar has 0.
    """
    keys = ("upper_arm", "lower_arm", "upper_leg", "lower_leg", "shoulder_width",
            "hip_width", "chest_depth")
    hp, ha = performer["height"], avatar["height"]
    return max(abs((avatar[k] / ha) / (performer[k] / hp) - 1.0) for k in keys
               if performer[k] > 0)


# ------------------------------------------------------------------------------ document

GROUPS: dict[str, tuple[str, Callable[[ClipRun, str], bool]]] = {
    "all": ("all clips x all avatars", lambda c, a: True),
    "contact_shape20": (f"contact and near clips x avatars whose height-normalised "
                        f"proportions differ >= {SHAPE_THRESHOLD:.0%} from the performer's",
                        lambda c, a: c.spec.kind in CONTACT_KINDS
                        and c.shape[a] >= SHAPE_THRESHOLD),
    "contact": ("contact and near clips x all avatars",
                lambda c, a: c.spec.kind in CONTACT_KINDS),
    "controls": ("no-contact control clips x all avatars",
                 lambda c, a: c.spec.kind == "control"),
}


def _group(clips: Sequence[ClipRun], method: str, combo: int,
           keep: Callable[[ClipRun, str], bool]) -> dict[str, Any]:
    return pool([m for c in clips for (a, meth, ci), m in c.runs.items()
                 if meth == method and ci == combo and keep(c, a)])


def _avatar_filter(avatar: str, kinds: Sequence[str]) -> Callable[[ClipRun, str], bool]:
    return lambda c, a: a == avatar and c.spec.kind in kinds


def _code_version() -> str:
    """``git describe --always --dirty`` of the checkout, or "unknown"."""
    try:
        r = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).parent,
                           capture_output=True, text=True, timeout=10, check=False)
        return r.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def build_document(opts: EvalOptions, clips: Sequence[ClipRun],
                   combos: Sequence[dict[str, Any]], avatars: Sequence[str]) -> dict[str, Any]:
    """Every number of the report (the JSON's content), from the runs."""
    ms = opts.methods
    doc: dict[str, Any] = {
        "command": opts.command, "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "clip_note": opts.clip_note, "code": _code_version(), "methods": list(ms),
        "avatars": list(avatars),
        "settings": MethodSettings.from_mapping(combos[0]).as_dict(),
        "metric_settings": {f.name: getattr(opts.metric, f.name) for f in fields(opts.metric)},
        "max_frames": opts.max_frames, "stride": opts.stride, "shape_threshold": SHAPE_THRESHOLD,
        "group_descriptions": {k: v[0] for k, v in GROUPS.items()}}
    doc["clips"] = [{**c.info, "shape_difference": c.shape, "performer": summary(c.performer),
                     "runs": [{"avatar": a, "method": m, **summary(r)}
                              for (a, m, ci), r in c.runs.items() if ci == 0]} for c in clips]
    doc["totals"] = {m: _group(clips, m, 0, GROUPS["all"][1]) for m in ms}
    doc["groups"] = {g: {m: _group(clips, m, 0, keep) for m in ms}
                     for g, (_, keep) in GROUPS.items()}
    for name, kinds in (("per_avatar_contact", CONTACT_KINDS),
                        ("per_avatar_controls", ("control",))):
        doc["groups"][name] = {a: {m: _group(clips, m, 0, _avatar_filter(a, kinds))
                                   for m in ms} for a in avatars}
    doc["performer_totals"] = {g: pool([c.performer for c in clips if
                                        any(keep(c, a) for a in avatars)])
                               for g, (_, keep) in GROUPS.items()}
    doc["targets"] = targets(doc["groups"]["contact_shape20"], doc["groups"]["controls"])
    if opts.sweep:
        doc["sweep"] = [{"settings": c, "groups": {
            g: {m: _group(clips, m, ci, keep) for m in ms} for g, (_, keep) in GROUPS.items()}}
            for ci, c in enumerate(combos)]
    return doc


def targets(contact: Mapping[str, Mapping[str, Any]], controls: Mapping[str, Mapping[str, Any]]
            ) -> list[dict[str, Any]]:
    """The method's targets checked on group totals (a missing method skips a check):
    contact recall, false-contact rate, limb-direction fidelity, penetration and jerk
    against copy, hand-on-knee recall against copy, proximity against mkm, and the share
    of control frames with a false contact."""
    out: list[dict[str, Any]] = []

    def check(name: str, value: float, bound: float, ok: bool, text: str) -> None:
        fine = math.isfinite(value) and math.isfinite(bound)
        out.append({"target": name, "value": value, "bound": bound,
                    "pass": bool(ok) if fine else None, "measure": text})

    e = contact.get("egonorm")
    if e is None or not e.get("frames"):
        return out
    rec = float(e["contact_recall"])
    check("contact recall >= 0.85", rec, 0.85, rec >= 0.85, "egonorm contact recall")
    fr = float(e["false_contact_rate"])
    check("false-contact rate <= 0.05", fr, 0.05, fr <= 0.05, "egonorm false-contact rate")
    fid = float(e["fidelity_deg"])
    check("limb-direction fidelity <= 8 deg", fid, 8.0, fid <= 8.0,
          "egonorm mean limb angle to the performer (deg)")
    if "copy" in contact:
        c = contact["copy"]
        pen, pc = float(e["penetration_mean_m"]), float(c["penetration_mean_m"])
        check("mean penetration <= 50 % of copy", pen / pc if pc > 0 else math.nan, 0.5,
              pen <= 0.5 * pc, "egonorm / copy mean penetration")
        jr, jc = float(e["jerk_ratio"]), float(c["jerk_ratio"])
        check("jerk ratio <= 1.3 x copy", jr / jc if jc > 0 else math.nan, 1.3,
              jr <= 1.3 * jc, "egonorm / copy jerk ratio")
        re_, rc = e["regions"].get("lowerLeg", [0, 0]), c["regions"].get("lowerLeg", [0, 0])
        if re_[0] > 0:
            ke, kc = re_[1] / re_[0], rc[1] / max(rc[0], 1)
            check("hand-on-knee recall >= copy", ke - kc, 0.0, ke >= kc,
                  "egonorm - copy recall on the lower leg (knee) region")
    if "mkm" in contact:
        pe, pm = float(e["proximity_error"]), float(contact["mkm"]["proximity_error"])
        check("proximity error < mkm", pe - pm, 0.0, pe < pm, "egonorm - mkm proximity error")
    ce = controls.get("egonorm")
    if ce is not None and ce.get("frames"):
        share = float(ce["false_contact_frames"]) / float(ce["frames"])
        check("false-contact frames on controls <= 0.5 %", 100.0 * share, 0.5, share <= 0.005,
              "egonorm share of control frames with a false contact (%)")
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


# ------------------------------------------------------------------------------ markdown

#: Table columns: header, JSON key, scale, decimals (None: integer).
COLUMNS: tuple[tuple[str, str, float, int | None], ...] = (
    ("contacts", "contact_instances", 1.0, None),
    ("recall", "contact_recall", 1.0, 3),
    ("false-contact frames", "false_contact_frames", 1.0, None),
    ("false-contact rate", "false_contact_rate", 1.0, 3),
    ("pen. mean (cm)", "penetration_mean_m", 100.0, 2),
    ("pen. p95 (cm)", "penetration_p95_m", 100.0, 2),
    ("pen. excess (cm)", "penetration_excess_mean_m", 100.0, 2),
    ("pen. mean (% h)", "penetration_pct_height", 1.0, 2),
    ("frames > 1 cm", "penetration_share", 1.0, 3),
    ("proximity err.", "proximity_error", 1.0, 4),
    ("jerk ratio", "jerk_ratio", 1.0, 2),
    ("fidelity (deg)", "fidelity_deg", 1.0, 1),
)


def fmt(value: Any, scale: float = 1.0, digits: int | None = 3) -> str:
    """A table cell: ``n/a`` for None/NaN, an integer, or a fixed-point number."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    if digits is None:
        return str(int(value))
    return f"{float(value) * scale:.{digits}f}"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return out + ["| " + " | ".join(r) + " |" for r in rows] + [""]


def _cells(s: Mapping[str, Any]) -> list[str]:
    return [fmt(s.get(key), scale, d) for _, key, scale, d in COLUMNS]


def _method_table(doc: Mapping[str, Any], group: str) -> list[str]:
    rows = [[m, fmt(s.get("runs", 0), digits=None), fmt(s["frames"], digits=None), *_cells(s)]
            for m, s in doc["groups"][group].items()]
    perf = doc["performer_totals"].get(group)
    if perf and perf.get("frames"):
        rows.append(["performer (own body)", fmt(perf.get("runs", 0), digits=None),
                     fmt(perf["frames"], digits=None), *_cells(perf)])
    return _table(["method", "runs", "frames", *[c[0] for c in COLUMNS]], rows)


def render(doc: Mapping[str, Any]) -> str:
    """The markdown report of a document from :func:`build_document`."""
    ms, st, mt = doc["methods"], doc["settings"], doc["metric_settings"]
    L = ["# egonorm evaluation report", "", "Reproduce with:", "", "```",
         doc["command"] or "egonorm evaluate", "```", "",
         f"{doc['clip_note']}. Generated {doc['generated']} from code `{doc['code']}` in "
         f"{doc.get('runtime_s', 0)} s. "
         "Every number below is also in `report.json`.", "", "## Settings", "",
         "- method settings (every method that reads them): "
         + ", ".join(f"`{k}={v}`" for k, v in st.items()),
         f"- contact: hand surface within delta = {mt['contact_distance_m'] * 100:g} cm x "
         f"height / {mt['reference_height_m']:g} m of a region, on each body's own model; "
         f"proximity band {mt['proximity_band']:g} x height; penetration threshold "
         f"{mt['penetration_threshold_m'] * 100:g} cm; forearm/shin sampled at "
         f"{', '.join(f'{t:g}' for t in mt['limb_samples'])}; 'pen. excess' is the "
         "intrusion beyond the performer's own in the same frame (scaled by height), a "
         "diagnostic: the crude body models make the performer intrude too",
         f"- frames: max {doc['max_frames'] or 'all'} per clip (stride >= {doc['stride']}; "
         "the stride per clip is in the clip table); retargeting is per frame, so a stride "
         "changes no frame's pose; jerk ratios compare avatar and performer on the same "
         "frames (a wrong header frame time cancels exactly)", ""]
    if doc["targets"]:
        L += ["## Targets", "", f"On {doc['group_descriptions']['contact_shape20']} and on "
              "the controls.", ""]
        L += _table(["target", "measure", "value", "bound", "result"], [
            [t["target"], t["measure"], fmt(t["value"], digits=3), fmt(t["bound"], digits=2),
             {True: "met", False: "**missed**", None: "n/a"}[t["pass"]]]
            for t in doc["targets"]])
    for g in ("all", "contact_shape20", "contact", "controls"):
        title = "Totals per method" if g == "all" else "Group"
        L += [f"## {title}: {doc['group_descriptions'][g]}", ""] + _method_table(doc, g)
    grp = doc["groups"]["contact_shape20"]
    if ms and grp[ms[0]].get("frames"):
        L += ["## Recall per region (contact clips, avatars >= 20 % different)", "",
              "Performer contact instances (frame x hand) and the share each method keeps.", ""]
        rows = [[r, fmt(grp[ms[0]]["regions"][r][0], digits=None),
                 *[fmt(grp[m]["regions"][r][1] / grp[m]["regions"][r][0], digits=3)
                   if grp[m]["regions"][r][0] else "n/a" for m in ms]] for r in GROUP_NAMES]
        L += _table(["region", "performer contacts", *ms], rows)
    for name, what in (("per_avatar_contact", "contact clips"),
                       ("per_avatar_controls", "controls")):
        rows = [[a, m, fmt(s["frames"], digits=None), *_cells(s)]
                for a, per in doc["groups"][name].items() for m, s in per.items()
                if s["frames"]]
        if rows:
            L += [f"## Per avatar, {what}", ""]
            L += _table(["avatar", "method", "frames", *[c[0] for c in COLUMNS]], rows)
    L += [f"![{f}]({f})" for f in doc.get("figures", [])] + [""]
    L += _sweep(doc) + _clips(doc)
    return "\n".join(L)


def _sweep(doc: Mapping[str, Any]) -> list[str]:
    if not doc.get("sweep"):
        return []
    L = ["## Settings sweep", ""]
    keys = ("contact_recall", "penetration_mean_m", "proximity_error", "jerk_ratio",
            "false_contact_rate", "fidelity_deg")
    heads = [next(c[0] for c in COLUMNS if c[1] == k) for k in keys]
    for g in ("contact_shape20", "contact", "controls"):
        rows = [[", ".join(f"{k}={v}" for k, v in s["settings"].items()), m,
                 *[fmt(s["groups"][g][m].get(k), *next((c[2], c[3]) for c in COLUMNS
                                                      if c[1] == k)) for k in keys]]
                for s in doc["sweep"] for m in doc["methods"] if s["groups"][g][m]["frames"]]
        if rows:
            L += [f"### {doc['group_descriptions'][g]}", ""]
            L += _table(["settings", "method", *heads], rows)
    return L


def _clips(doc: Mapping[str, Any]) -> list[str]:
    L = ["## Clips", ""]
    L += _table(["clip", "kind", "frames used / total", "stride", "fps", "performer h (m)",
                 "calibration", "units"], [
        [c["name"], c["kind"], f"{c['frames_used']} / {c['frames_total']}", str(c["stride"]),
         f"{c['fps']:g}", f"{c['performer_height_m']:.3f}", str(c["calibration"]), c["units"]]
        for c in doc["clips"]])
    shape = [[a, *[fmt(c["shape_difference"][a], digits=2) for c in doc["clips"]]]
             for a in doc["avatars"]]
    L += ["Height-normalised proportion difference of each avatar from each clip's performer "
          "(max over limb segments, shoulder/hip width and chest depth):", ""]
    L += _table(["avatar", *[c["name"] for c in doc["clips"]]], shape)
    for c in doc["clips"]:
        L += [f"### {c['name']} ({c['kind']})", "", c["description"] or "", ""]
        L += [f"![{f}]({f})" for f in c.get("figures", [])] + [""]
        rows = [["performer", "(own body)", "-", *_cells(c["performer"])]]
        rows += [[r["avatar"], r["method"], fmt(c["shape_difference"][r["avatar"]], digits=2),
                  *_cells(r)] for r in c["runs"]]
        L += _table(["avatar", "method", "shape diff.", *[x[0] for x in COLUMNS]], rows)
    return L


__all__ = ["ClipSpec", "EvalOptions", "ClipData", "evaluate", "build_document", "targets",
           "render", "COLUMNS", "fmt", "CONTACT_KINDS", "SHAPE_THRESHOLD"]
