"""The evaluation report as markdown (``report.md``): the document of
:func:`egonorm_eval.evaluate.build_document` rendered as tables, with each figure captioned
by what the reader should see in it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from egonorm_core.metrics import GROUP_NAMES

#: what the reader should see in each kind of figure (by file-name suffix)
CAPTIONS: tuple[tuple[str, str], ...] = (
    ("metrics_contact.png", "Each metric per avatar and method on the contact clips: egonorm's "
     "recall bars should stand far above copy's and mkm's, its penetration and false-contact "
     "bars at or below copy's; where they do not, the avatar is named on the axis."),
    ("metrics_controls.png", "The same on the no-contact controls: every method should show "
     "almost no false contacts and jerk near the performer's (1.0)."),
    ("_distance.png", "Surface distance over time (divided by height) of the hand-region pairs "
     "the performer touches most: where the performer's curve (black) is under the dashed "
     "contact line, egonorm's should be too; copy's often floats above it or sinks below 0 "
     "(penetration)."),
    ("_contact.png", "One performer contact frame on every avatar (touched region and hand in "
     "red): egonorm's hand should rest on the same region of each body, copy's floats off or "
     "sinks into thicker and thinner bodies."),
    ("_contact2.png", "A second contact, on another region group, drawn the same way."),
    ("_miss.png", "egonorm's worst missed contact in this clip: what the method gets wrong."),
    ("_penetration.png", "egonorm's deepest penetration in this clip (the intruding limb in "
     "red): compare how deep copy and the performer go at the same frame."),
    ("_false_contact.png", "egonorm's worst false contact in this clip: a hand brought onto a "
     "region the performer did not touch."),
)


def caption(figure: str) -> str:
    """The caption of a report figure (by its file name)."""
    for suffix, text in CAPTIONS:
        if figure.endswith(suffix):
            return text
    return figure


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
    for f in doc.get("figures", []):
        L += [f"![{f}]({f})", "", f"*{caption(f)}*", ""]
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
        for f in c.get("figures", []):
            L += [f"![{f}]({f})", "", f"*{caption(f)}*", ""]
        rows = [["performer", "(own body)", "-", *_cells(c["performer"])]]
        rows += [[r["avatar"], r["method"], fmt(c["shape_difference"][r["avatar"]], digits=2),
                  *_cells(r)] for r in c["runs"]]
        L += _table(["avatar", "method", "shape diff.", *[x[0] for x in COLUMNS]], rows)
    return L


__all__ = ["CAPTIONS", "COLUMNS", "caption", "fmt", "render"]
