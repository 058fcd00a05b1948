"""Which clips an evaluation runs.

Clips default to the contact, near-contact and control clips of ``../shared/mocap`` listed
in its ``MANIFEST.tsv`` (``self_contact`` yes -> contact, near -> near, no -> control;
``tpose_frame0`` yes -> calibration frame 0, else the automatic choice); without that folder
the bundled CMU clips. A folder given with ``--clips`` uses its manifest when it has one
(else every ``.bvh`` in it, kind "unknown"); a file uses its folder's manifest row if any.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from egonorm_server.errors import UserError

from .evaluate import ClipSpec

REPO = Path(__file__).resolve().parents[2]
MOCAP_DIR = REPO.parent / "shared" / "mocap"
#: Bundled fallback clips (kind and T-pose facts copied from ../shared/mocap/MANIFEST.tsv).
BUNDLED: tuple[tuple[Path, str, int | str], ...] = (
    (REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh", "contact", 0),
    (REPO / "tests" / "data" / "cmu_74_12_thinker.bvh", "near", "auto"),
    (REPO / "tests" / "data" / "cmu_141_18_peekaboo.bvh", "near", "auto"))
KINDS = {"yes": "contact", "near": "near", "no": "control"}
QUICK_TARGETS = ("child", "ogre")
QUICK_FRAMES = 150


def read_manifest(folder: Path) -> dict[str, ClipSpec]:
    """File name -> spec for every ``.bvh`` row of ``folder/MANIFEST.tsv`` ({} if none)."""
    path = folder / "MANIFEST.tsv"
    if not path.is_file():
        return {}
    out = {}
    with path.open(encoding="utf-8", newline="") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            name = row.get("file") or ""
            if name.lower().endswith(".bvh"):
                calib: int | str = 0 if row.get("tpose_frame0") == "yes" else "auto"
                kind = KINDS.get(row.get("self_contact") or "", "unknown")
                out[name] = ClipSpec(folder / name, kind, calib, row.get("motion") or "")
    return out


def default_clips(mocap_dir: Path = MOCAP_DIR) -> tuple[list[ClipSpec], str]:
    """The manifest's contact/near/control clips of ``mocap_dir`` (``../shared/mocap``),
    else the bundled ones; and the sentence saying which."""
    specs = [s for s in read_manifest(mocap_dir).values() if s.kind != "unknown"]
    if specs:
        return specs, (f"Clips: the {len(specs)} contact, near-contact and control clips "
                       f"listed in {mocap_dir}/MANIFEST.tsv")
    return ([ClipSpec(p, k, c) for p, k, c in BUNDLED],
            f"Clips: {mocap_dir} not found, so the bundled CMU clips were used instead")


def resolve_clips(items: Sequence[str]) -> tuple[list[ClipSpec], str]:
    """Specs for folders (their manifest rows, else every .bvh) and files."""
    out: list[ClipSpec] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            man = read_manifest(p)
            out += list(man.values()) or [ClipSpec(f) for f in sorted(p.glob("*.bvh"))]
        elif p.is_file():
            out.append(read_manifest(p.parent).get(p.name, ClipSpec(p)))
        else:
            raise UserError(f"--clips: {item}: no such file or folder")
    if not out:
        raise UserError(f"--clips: no .bvh files in {', '.join(items)}")
    return out, f"Clips: {', '.join(items)}"



def quick_pick(clips: Sequence[ClipSpec]) -> list[ClipSpec]:
    """The ``--quick`` subset: up to 3 clips, two contact and one control when there are."""
    kinds = {"contact": 2, "near": 0, "control": 1}
    picked: list[ClipSpec] = []
    for c in clips:
        if kinds.get(c.kind, 0) > 0 or not picked:
            picked.append(c)
            kinds[c.kind] = kinds.get(c.kind, 1) - 1
    return picked[:3]
