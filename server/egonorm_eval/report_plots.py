"""The evaluation's figures (matplotlib, Agg backend, PNG).

- ``metrics_<group>.png``: each metric per method per avatar (grouped bars).
- ``<clip>_distance.png``: for a contact clip, the surface distance (/ height) over time of
  the hand-region pairs the performer touches most (two, of distinct region groups; or the
  closest approach), for the performer and each method, one panel per avatar and pair;
  the dashed line is the contact threshold
  delta / h (the same for every body, delta being proportional to the height).
- ``<clip>_contact.png`` (and ``_contact2``): body snapshots at a performer contact frame of
  the two most frequent pairs (distinct region groups), one row per avatar,
  performer and methods side by side: mesh faces by region, capsules as thick lines,
  hand/foot spheres as dots; the touched region and hand are red.
- ``<clip>_miss.png`` / ``_penetration.png`` / ``_false_contact.png``: the same picture at
  egonorm's worst frame of that kind (on avatars differing by at least the threshold).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from egonorm_core.body import REGION_NAMES  # noqa: E402
from egonorm_core.metrics import (  # noqa: E402
    HAND_REGIONS,
    REGION_GROUP,
    MetricSettings,
    PerformerFrames,
    PosedBody,
    penetration_depths,
)


class ClipData(Protocol):
    """What the figures read of one evaluated clip (``evaluate.ClipData`` has it): the
    performer's frames and, per (avatar, method), the posed body with its (F, 2, R)
    hand-region distances."""

    @property
    def frames(self) -> PerformerFrames: ...

    @property
    def bodies(self) -> dict[tuple[str, str], tuple[PosedBody, np.ndarray]]: ...


COLORS = {"performer": "black", "egonorm": "tab:green", "copy": "tab:red", "mkm": "tab:blue",
          "rd": "tab:orange"}
REGION_COLORS = ("#d9b99b", "#7fa7c9", "#a9c9e0", "#8a8fb0")   # head chest belly pelvis
HAND_NAMES = ("left hand", "right hand")
EFFECTOR_NAMES = HAND_NAMES + ("left foot", "right foot")
PANEL_IN = 2.3          # inches per snapshot panel


def _color(method: str) -> str:
    return COLORS.get(method, "tab:gray")


def _save(fig: Any, out_dir: Path, name: str) -> str:
    fig.savefig(out_dir / name, dpi=80)
    plt.close(fig)
    return name


def _view(p: np.ndarray) -> np.ndarray:
    """World (..., 3), Y up -> plot coordinates (x, -z, y), Z up (a rotation, not a mirror)."""
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def draw_body(ax: Any, body: PosedBody, f: int, highlight: int = -1, hand: int = -1,
              panel_pts: float = PANEL_IN * 72) -> None:
    """Draw frame ``f`` of ``body`` on a 3D axes, region ``highlight`` and ``hand`` red."""
    pts = _view(np.concatenate([body.verts[f], body.limbs[f].reshape(-1, 3)]))
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    half = 0.5 * float(np.max(pts.max(axis=0) - pts.min(axis=0))) + 0.05 * body.height
    pts_per_m = panel_pts / (2.0 * half) * 0.8
    tri = _view(body.verts[f][body.tris])
    faces = [("red" if r == highlight else REGION_COLORS[r % 4]) for r in body.tri_region]
    ax.add_collection3d(Poly3DCollection(tri, facecolors=faces, edgecolors="#55555522",
                                         linewidths=0.2, alpha=0.45))
    for k in range(body.cap_region.shape[0]):
        seg = _view(np.stack([body.cap_a[f, k], body.cap_b[f, k]]))
        red = int(body.cap_region[k]) == highlight
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="red" if red else "#6b8e9e",
                linewidth=max(1.0, 2 * body.cap_radius[k] * pts_per_m), alpha=0.6,
                solid_capstyle="round")
    eff = _view(body.effectors[f])
    radius = body.effector_radius
    cols = ["red" if e == hand or (e < 2 and HAND_REGIONS[e] == highlight) else "#444444"
            for e in range(4)]
    ax.scatter(eff[:, 0], eff[:, 1], eff[:, 2], s=(2 * radius * pts_per_m) ** 2, c=cols,
               depthshade=False)
    for i, (lo, hi) in enumerate(zip(centre - half, centre + half, strict=True)):
        (ax.set_xlim, ax.set_ylim, ax.set_zlim)[i](lo, hi)
    lat = body.limbs[f, 0, 0] - body.limbs[f, 1, 0]
    fwd = np.cross(lat, [0.0, 1.0, 0.0])
    fv = _view(fwd)
    ax.view_init(elev=10, azim=math.degrees(math.atan2(fv[1], fv[0])) + 25)
    ax.set_box_aspect((1, 1, 1), zoom=1.5)
    ax.set_axis_off()


def snapshot(rows: Sequence[tuple[str, Sequence[tuple[str, PosedBody]]]], f: int,
             highlight: int, hand: int, title: str, out_dir: Path, name: str) -> str:
    """A grid of body snapshots at frame ``f``: one row per (label, [(panel title, body)])."""
    ncol = max(len(panels) for _, panels in rows)
    fig = plt.figure(figsize=(PANEL_IN * ncol, PANEL_IN * len(rows) + 0.7))
    for r, (label, panels) in enumerate(rows):
        for c, (ptitle, body) in enumerate(panels):
            ax = fig.add_subplot(len(rows), ncol, r * ncol + c + 1, projection="3d")
            draw_body(ax, body, f, highlight, hand)
            ax.set_title(f"{label}: {ptitle}" if c == 0 else ptitle, fontsize=8)
    fig.suptitle(title, fontsize=9, y=1 - 0.1 / fig.get_figheight(), va="top")
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1 - 0.7 / fig.get_figheight(),
                        wspace=0, hspace=0.12)
    return _save(fig, out_dir, name)


def pairs(d: np.ndarray, delta: float, count: int = 2) -> list[tuple[int, int, int]]:
    """Up to ``count`` (hand, region, frame): the hand-region pairs the performer touches in
    most frames (at most one per region group), each at its middle contact frame; without
    any contact, the closest approach."""
    contact = d <= delta
    counts = contact.sum(axis=0)
    out: list[tuple[int, int, int]] = []
    groups: set[str] = set()
    for flat in np.argsort(-counts, axis=None, kind="stable"):
        e, r = (int(x) for x in np.unravel_index(int(flat), counts.shape))
        if counts[e, r] == 0 or len(out) == count:
            break
        if REGION_GROUP[r] not in groups:
            groups.add(REGION_GROUP[r])
            frames = np.nonzero(contact[:, e, r])[0]
            out.append((e, r, int(frames[len(frames) // 2])))
    if not out:
        idx = np.unravel_index(int(np.argmin(np.where(np.isfinite(d), d, np.inf))), d.shape)
        out.append((int(idx[1]), int(idx[2]), int(idx[0])))
    return out


def one_frame(body: PosedBody, f: int) -> PosedBody:
    """Frame ``f`` of ``body`` as a one-frame body."""
    return replace(body, verts=body.verts[f:f + 1], cap_a=body.cap_a[f:f + 1],
                   cap_b=body.cap_b[f:f + 1], limbs=body.limbs[f:f + 1])


def _label(kind: str, body: PosedBody, dist: np.ndarray, f: int, e: int, r: int) -> str:
    if kind == "penetration":
        depth, _ = penetration_depths(one_frame(body, f))
        return f"penetration {depth[0, e] * 100:.1f} cm"
    return f"d={dist[f, e, r] * 100:.1f} cm"


def _row(data: ClipData, avatar: str, methods: Sequence[str], f: int, e: int, r: int,
         kind: str = "distance") -> list[tuple[str, PosedBody]]:
    perf = data.frames
    out = [(f"performer {_label(kind, perf.body, perf.distances, f, e, r)}", perf.body)]
    for m in methods:
        body, dist = data.bodies[(avatar, m)]
        out.append((f"{m} {_label(kind, body, dist, f, e, r)}", body))
    return out


def clip_figures(name: str, kind: str, data: ClipData, avatars: Sequence[str],
                 methods: Sequence[str], shape: Mapping[str, float], metric: MetricSettings,
                 out_dir: Path, threshold: float, plots: bool, snapshots: bool) -> list[str]:
    """The per-clip figures (see the module docstring); returns their file names."""
    perf = data.frames
    h = perf.body.height
    d = perf.distances
    out: list[str] = []
    chosen = pairs(d, metric.delta(h))
    if kind != "control" and plots:
        out.append(_distance_plot(name, data, avatars, methods, chosen, metric, out_dir))
    for i, (e, r, f) in enumerate(chosen if kind != "control" and snapshots else []):
        rows = [(a, _row(data, a, methods, f, e, r)) for a in avatars]
        out.append(snapshot(rows, f, r, e, f"{name}: frame {f}, {HAND_NAMES[e]} - "
                            f"{REGION_NAMES[r]} (contact threshold delta = "
                            f"{metric.delta(h) * 100:.1f} cm for the performer)", out_dir,
                            f"{name}_contact{'' if i == 0 else i + 1}.png"))
    if not snapshots or "egonorm" not in methods:
        return out
    far = [a for a in avatars if shape[a] >= threshold] or list(avatars)
    worst = _worst(data, far, metric)
    for label, (score, a, f2, e2, r2) in worst.items():
        if score <= 0:
            continue
        rows = [(a, _row(data, a, methods, f2, e2, r2, label))]
        title = (f"{name}: egonorm's worst {label.replace('_', ' ')} on '{a}', frame {f2}, "
                 f"{EFFECTOR_NAMES[e2]} - "
                 f"{REGION_NAMES[r2] if r2 >= 0 else '?'}")
        out.append(snapshot(rows, f2, r2, e2, title, out_dir, f"{name}_{label}.png"))
    return out


def _worst(data: ClipData, avatars: Sequence[str], metric: MetricSettings
           ) -> dict[str, tuple[float, str, int, int, int]]:
    """egonorm's worst miss / penetration / false contact over ``avatars``:
    label -> (score, avatar, frame, hand or effector, region)."""
    perf = data.frames
    ds = perf.distances
    cs = ds <= metric.delta(perf.body.height)
    best: dict[str, tuple[float, str, int, int, int]] = {}

    def offer(label: str, score: float, a: str, idx: tuple[Any, ...], region: int) -> None:
        if score > best.get(label, (0.0,))[0]:
            best[label] = (score, a, int(idx[0]), int(idx[1]), region)

    for a in avatars:
        body, da = data.bodies[(a, "egonorm")]
        ca = da <= metric.delta(body.height)
        fd = np.where(ca & ~cs, metric.delta(body.height) - da, -np.inf)
        i = np.unravel_index(int(np.argmax(fd)), fd.shape)
        if np.isfinite(fd[i]):
            offer("false_contact", 1e-9 + float(fd[i]) / body.height, a, i[:2], int(i[2]))
        miss = np.where(cs & ~ca, da / body.height, -np.inf)
        i = np.unravel_index(int(np.argmax(miss)), miss.shape)
        offer("miss", float(miss[i]), a, i[:2], int(i[2]))
        pen, reg = penetration_depths(body, metric)
        j = np.unravel_index(int(np.argmax(pen)), pen.shape)
        if pen[j] > metric.penetration_threshold_m:
            offer("penetration", float(pen[j]) / body.height, a, (int(j[0]), int(j[1])),
                  int(reg[j]))
    return best


def _distance_plot(name: str, data: ClipData, avatars: Sequence[str], methods: Sequence[str],
                   chosen: Sequence[tuple[int, int, int]], metric: MetricSettings,
                   out_dir: Path) -> str:
    perf = data.frames
    n, k = len(avatars), len(chosen)
    fig, axes = plt.subplots(n, k, figsize=(6.5 * k, 1.6 * n + 0.6), sharex=True,
                             squeeze=False)
    t = np.arange(perf.body.num_frames) * perf.body.frame_time
    ref = metric.contact_distance_m / metric.reference_height_m
    for col, (e, r, _f) in enumerate(chosen):
        for ax, a in zip(axes[:, col], avatars, strict=True):
            ax.plot(t, perf.distances[:, e, r] / perf.body.height, color="black", lw=2,
                    label="performer")
            for m in methods:
                body, dist = data.bodies[(a, m)]
                ax.plot(t, dist[:, e, r] / body.height, color=_color(m), lw=1, label=m)
            ax.axhline(ref, color="gray", ls="--", lw=0.8)
            ax.set_ylabel(f"{a}\nd / h", fontsize=8)
            lo, hi = ax.get_ylim()
            ax.set_ylim(min(-0.02, lo), min(0.3, hi))
        axes[0, col].set_title(f"{HAND_NAMES[e]} - {REGION_NAMES[r]}", fontsize=9)
        axes[-1, col].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, ncol=len(methods) + 1, loc="upper right")
    fig.suptitle(f"{name}: hand-region surface distance / height (dashed: contact "
                 "threshold)", fontsize=9)
    fig.tight_layout()
    return _save(fig, out_dir, f"{name}_distance.png")


BARS: dict[str, tuple[tuple[str, str, float], ...]] = {
    "per_avatar_contact": (("contact_recall", "contact recall", 1.0),
                           ("penetration_mean_m", "mean penetration (cm)", 100.0),
                           ("proximity_error", "proximity error |d'/h'-d/h|", 1.0),
                           ("jerk_ratio", "jerk ratio", 1.0),
                           ("false_contact_rate", "false-contact rate", 1.0),
                           ("fidelity_deg", "fidelity (deg)", 1.0)),
    "per_avatar_controls": (("false_contact_rate", "false-contact rate", 1.0),
                            ("penetration_mean_m", "mean penetration (cm)", 100.0),
                            ("jerk_ratio", "jerk ratio", 1.0),
                            ("fidelity_deg", "fidelity (deg)", 1.0)),
}


def summary_figures(doc: Mapping[str, Any], out_dir: Path) -> list[str]:
    """Grouped bar charts of each metric per method per avatar; returns the file names."""
    out = []
    for group, metrics in BARS.items():
        per = doc["groups"].get(group, {})
        avatars = [a for a in per if any(s.get("frames") for s in per[a].values())]
        if not avatars:
            continue
        methods = list(doc["methods"])
        fig, axes = plt.subplots(len(metrics), 1, figsize=(9, 2.0 * len(metrics)),
                                 squeeze=False)
        x = np.arange(len(avatars))
        w = 0.8 / max(len(methods), 1)
        for ax, (key, label, scale) in zip(axes[:, 0], metrics, strict=True):
            _bars(ax, per, avatars, methods, key, scale, x, w)
            ax.set_ylabel(label, fontsize=8)
        axes[0, 0].legend(fontsize=7, ncol=len(methods))
        axes[0, 0].set_title(doc["group_descriptions"].get(
            "contact" if group.endswith("contact") else "controls", group), fontsize=9)
        fig.tight_layout()
        out.append(_save(fig, out_dir, f"metrics_{group.removeprefix('per_avatar_')}.png"))
    return out


def _bars(ax: Axes, per: Mapping[str, Any], avatars: Sequence[str], methods: Sequence[str],
          key: str, scale: float, x: np.ndarray, w: float) -> None:
    for i, m in enumerate(methods):
        vals = [per[a][m].get(key) for a in avatars]
        ys = [v * scale if v is not None and math.isfinite(v) else 0.0 for v in vals]
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, ys, w, color=_color(m), label=m)
    ax.set_xticks(x, avatars, fontsize=8)
    ax.tick_params(axis="y", labelsize=7)
