"""The canonical humanoid (VRM 1.0 joint names) and the automatic map onto a skeleton.

The map is found by structure first and names second, because names are ambiguous
(``LeftShoulder`` is the clavicle in CMU/Mixamo but the upper arm in 3ds Max/MocapBank):

1. Seeds by name: head, hands (``hand``/``wrist``) and feet (``foot``/``ankle``), sided by
   ``Left``/``L``/``l`` prefix or suffix (``LeftHand``, ``hand.L``, ``Bip01 L Hand``,
   ``CC_Base_L_Hand``, ``lwrist``). Finger, twist/roll/share/dummy/nub/end/IK helpers and
   End Sites never count; among nested candidates the one nearest the root wins
   (``LeftWrist`` over its child ``lhand``).
2. ``hips`` = lowest common ancestor of the feet and head, moved up to the nearest unsided
   ``hips``/``hip``/``pelvis`` ancestor when the LCA itself has no such name (3ds Max
   Biped hangs the thighs from ``Bip01 Spine``).
3. Limbs: walk up from each hand/foot to the hips-head path, skipping helper bones and
   MakeHuman-style continuation bones (``upperarm02`` below ``upperarm01``) and merging
   joints at the same rest position. The first joint above the hand is the lower arm, the
   next the upper arm; the shoulder is the best clavicle/collar/shoulder-named joint further
   up (else the next one). Legs likewise (lower leg, upper leg). Toes: the topmost
   toe-named joint below the foot (the middle one if several, e.g. MakeHuman's five toes).
4. Torso: on the path hips..head, ``neck`` is the first neck-named joint (else the first
   joint above where the arms attach). The joints between hips and neck, up to the arm
   attachment and without helpers or joints sitting on the hips, are ``T[0..n-1]``:
   ``spine = T[0]``, ``chest = T[n // 2]`` (n >= 2), ``upperChest = T[-1]`` (n >= 3).
   So 4 spine joints give spine/-/chest/upperChest and 5 give spine/-/chest/-/upperChest.
   Torso joints all named exactly spine/chest/upperChest (any case) are taken as named.
5. Overrides (canonical -> joint name, ``""`` = leave unmapped) replace the result; the
   seeds among them are used by steps 2-4.
6. Validation: every mapped joint's canonical parent is its skeleton ancestor, no joint is
   used twice, and left is left: when the rest pose is upright (feet below hips) and the
   feet show which way is forward, ``up x forward`` is the left axis and each left/right
   pair must agree with it; otherwise the names' sides are trusted.
"""


from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

import numpy as np
from numpy.typing import NDArray

from .humanoid_map import CANONICAL, REQUIRED, HumanoidMap, HumanoidMapError, canonical_parent
from .humanoid_names import _NOT_PREFIX, _ROLE_NAMES, _TORSO_NAMES, _analyse, _score, _tokens
from .skeleton import Skeleton

_SEEDS = ("head", "leftHand", "rightHand", "leftFoot", "rightFoot", "hips")
_LIMB_PARTS = ("Shoulder", "UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot", "Toes")


class _Mapper:
    """One run of the automatic map (internal; see :func:`find_humanoid_map`)."""

    def __init__(self, skel: Skeleton, seeds: Mapping[str, int]) -> None:
        self.sk = skel
        self.par = [int(p) for p in skel.parents]
        firsts = [t[0] for t in map(_tokens, skel.names) if t and not t[0].isdigit()]
        top = max(set(firsts), key=firsts.count, default="")
        common = (len(firsts) >= 4 and firsts.count(top) >= 0.5 * len(firsts) and len(top) > 1
                  and top not in _NOT_PREFIX)
        self.info = [_analyse(n, top if common else "") for n in skel.names]
        pos = np.array(skel.offsets, dtype=np.float64)
        for j in range(1, len(self.par)):
            pos[j] += pos[self.par[j]]
        self.pos = pos
        diag = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
        self.tol = 1e-3 * diag
        self.depth = [len(skel.chain(j)) for j in range(len(self.par))]
        self.m: dict[str, int] = dict(seeds)
        self.tried: dict[str, str] = {}

    # -- helpers ---------------------------------------------------------------------------
    def _q(self, js: Iterable[int]) -> str:
        return ", ".join(repr(self.sk.names[j]) for j in js) or "none"

    def _coincident(self, a: int, b: int) -> bool:
        return float(np.linalg.norm(self.pos[a] - self.pos[b])) <= self.tol

    def _is_ancestor(self, a: int, b: int) -> bool:
        b = self.par[b]
        while b >= 0:
            if b == a:
                return True
            b = self.par[b]
        return False

    def _candidates(self, role: str, side: str) -> list[int]:
        return [j for j, inf in enumerate(self.info)
                if not self.sk.is_end[j] and not inf.helper and not inf.finger
                and inf.side == side and _score(inf, role) > 0]

    def _topmost(self, cands: list[int], role: str) -> int | None:
        top = [j for j in cands if not any(self._is_ancestor(a, j) for a in cands)]
        if not top:
            return None
        return min(top, key=lambda j: (-_score(self.info[j], role), self.depth[j], j))

    # -- steps -----------------------------------------------------------------------------
    def seeds(self) -> None:
        examples = {"head": "Head, head, CC_Base_Head, Bip01 Head",
                    "hand": "LeftHand, hand_l, wrist.L, Bip01 L Hand, CC_Base_L_Hand, lwrist",
                    "foot": "LeftFoot, foot_l, foot.L, LeftAnkle, Bip01 L Foot, lfoot"}
        for canon, role, side in (("head", "head", ""), ("leftHand", "hand", "left"),
                                  ("rightHand", "hand", "right"), ("leftFoot", "foot", "left"),
                                  ("rightFoot", "foot", "right")):
            if canon in self.m:
                continue
            j = self._topmost(self._candidates(role, side), role)
            if j is None:
                where = f"the {side} side" if side else "unsided joints"
                seen = [k for k, inf in enumerate(self.info)
                        if inf.side == side and not self.sk.is_end[k]]
                self.tried[canon] = (
                    f"tried {where} whose core word is {'/'.join(_ROLE_NAMES[role])} "
                    f"(like {examples[role]}; side from Left/Right/L/R/l/r prefix or suffix), "
                    f"skipping fingers, twist/roll/helper/IK bones and End Sites; {where} "
                    f"considered: {self._q(seen)}")
            else:
                self.m[canon] = j

    def hips(self) -> None:
        if "hips" in self.m:
            return
        ends = [self.m[c] for c in ("leftFoot", "rightFoot", "head") if c in self.m]
        if "leftFoot" in self.m and "rightFoot" in self.m:
            chains = [self.sk.chain(j) for j in ends]
            lca = -1
            for level in zip(*chains, strict=False):
                if len(set(level)) != 1:
                    break
                lca = level[0]
            if lca >= 0 and _score(self.info[lca], "hips") == 0:
                up = [a for a in self.sk.chain(lca)[:-1]
                      if not self.info[a].side and _score(self.info[a], "hips") > 0]
                lca = up[-1] if up else lca
            if lca >= 0 and lca not in ends:
                self.m["hips"] = lca
                return
        named = self._candidates("hips", "")
        if named:
            self.m["hips"] = min(named, key=lambda j: (self.depth[j], j))
            return
        self.tried["hips"] = (
            "tried the lowest common ancestor of leftFoot, rightFoot and head "
            f"(found: {self._q(ends)}), then unsided joints named hips/hip/pelvis")

    def _walk(self, start: int, stop: set[int]) -> tuple[list[list[int]], int]:
        """Groups of coincident non-helper joints from ``start`` up to the stop set."""
        groups = [[start]]
        j = self.par[start]
        while j >= 0 and j not in stop:
            inf, p = self.info[j], self.par[j]
            pn = self.info[p].number if p >= 0 else None  # MakeHuman upperarm02 under ..01
            cont = (inf.number is not None and pn is not None and inf.number > pn
                    and inf.core == self.info[p].core)
            if not inf.helper and not cont:
                if self._coincident(j, groups[-1][-1]):
                    groups[-1].append(j)
                else:
                    groups.append([j])
            j = p
        return groups, j

    def _pick(self, group: list[int], role: str) -> int:
        return max(group, key=lambda j: (_score(self.info[j], role), -group.index(j)))

    def limbs(self, path: list[int]) -> dict[str, int]:
        stop = set(path) | set(self.sk.chain(path[0]))
        attach: dict[str, int] = {}
        for side in ("left", "right"):
            for eff, parts in (("Hand", ("lowerArm", "upperArm")),
                               ("Foot", ("lowerLeg", "upperLeg"))):
                e = self.m.get(side + eff)
                names = [side + p[0].upper() + p[1:] for p in parts]
                if e is None:
                    for c in names + ([side + "Shoulder"] if eff == "Hand" else []):
                        self.tried.setdefault(c, f"needs {side + eff}, which is missing")
                    continue
                groups, top = self._walk(e, stop)
                if top < 0:
                    for c in names:
                        self.tried[c] = (f"{side + eff} {self.sk.names[e]!r} does not hang from "
                                         f"the hips..head path ({self._q(path)})")
                    continue
                if eff == "Hand":
                    attach[side] = top
                for k, (c, role) in enumerate(zip(names, parts, strict=True), start=1):
                    if k < len(groups):
                        self.m.setdefault(c, self._pick(groups[k], role))
                    else:
                        chain = self._q(g[0] for g in groups)
                        self.tried[c] = (f"needs joint #{k} above {side + eff} on its chain to "
                                         f"{self.sk.names[top]!r} (helper bones skipped); "
                                         f"the chain has only {chain}")
                rest = [j for g in groups[3:] for j in g]
                if eff == "Hand" and rest and side + "Shoulder" not in self.m:
                    self.m[side + "Shoulder"] = max(
                        rest, key=lambda j: (_score(self.info[j], "shoulder"), -rest.index(j)))
                if eff == "Foot" and side + "Toes" not in self.m:
                    self._toes(side, e)
        return attach

    def _toes(self, side: str, foot: int) -> None:
        cands = [j for j, inf in enumerate(self.info)
                 if not self.sk.is_end[j] and not inf.helper and inf.side in ("", side)
                 and _score(inf, "toes") > 0 and self._is_ancestor(foot, j)]
        top = [j for j in cands if not any(self._is_ancestor(a, j) for a in cands)]
        if top:
            centre = self.pos[top].mean(axis=0)
            self.m[side + "Toes"] = min(
                top, key=lambda j: (float(np.linalg.norm(self.pos[j] - centre)), j))

    def torso(self, path: list[int], attach: dict[str, int]) -> None:
        inner = path[1:-1]
        necks = [k for k, j in enumerate(inner) if "neck" in self.info[j].core]
        att = [inner.index(a) for a in attach.values() if a in inner]
        if necks:
            neck_k: int | None = necks[0]
        elif att and max(att) + 1 < len(inner):
            neck_k = max(att) + 1
        else:
            neck_k = None
        below = inner[:neck_k] if neck_k is not None else inner
        if neck_k is not None:
            self.m.setdefault("neck", inner[neck_k])
        if att and min(att) < len(below):
            below = below[:min(att) + 1] or below
        torso: list[int] = []
        for j in below:
            prev = torso[-1] if torso else path[0]
            if not self.info[j].helper and not self._coincident(j, prev):
                torso.append(j)
        torso = torso or below
        if not torso:
            self.tried["spine"] = (f"needs a joint between hips {self.sk.names[path[0]]!r} and "
                                   f"the neck/head on the path {self._q(path)}")
            return
        exact = {re.split(r"[:|]", self.sk.names[j])[-1].lower(): j for j in torso}
        if len(exact) == len(torso) and "spine" in exact and set(exact) <= _TORSO_NAMES:
            for c in ("spine", "chest", "upperChest"):  # VRM/Unity names: take them as named
                if c.lower() in exact:
                    self.m.setdefault(c, exact[c.lower()])
            return
        n = len(torso)
        self.m.setdefault("spine", torso[0])
        if n >= 2:
            self.m.setdefault("chest", torso[n // 2])
        if n >= 3:
            self.m.setdefault("upperChest", torso[-1])

    def run(self) -> None:
        self.seeds()
        self.hips()
        hips, head = self.m.get("hips"), self.m.get("head")
        if hips is None or head is None or not self._is_ancestor(hips, head):
            why = ("needs hips and head" if hips is None or head is None else
                   f"head {self.sk.names[head]!r} is not below hips {self.sk.names[hips]!r}")
            for c in CANONICAL:
                if c not in self.m:
                    self.tried.setdefault(c, why)
            return
        path = self.sk.chain(head)
        path = path[path.index(hips):]
        attach = self.limbs(path)
        self.torso(path, attach)

    # -- validation ------------------------------------------------------------------------
    def left_axis(self, m: Mapping[str, int]) -> NDArray[np.float64] | None:
        """The rest pose's left direction, or None when it cannot be told."""
        if not all(c in m for c in ("hips", "head", "leftFoot", "rightFoot")):
            return None
        p = self.pos
        up = p[m["head"]] - p[m["hips"]]
        if np.linalg.norm(up) <= self.tol:
            return None
        up = up / np.linalg.norm(up)
        feet = 0.5 * (p[m["leftFoot"]] + p[m["rightFoot"]]) - p[m["hips"]]
        if float(feet @ up) > -0.5 * float(np.linalg.norm(feet)):
            return None  # not an upright rest pose (bone-local rest frames, lying down...)
        fwd = np.zeros(3)
        for s in ("left", "right"):
            f = m[s + "Foot"]
            toes = [m[s + "Toes"]] if s + "Toes" in m else self.sk.children(f)
            for t in toes:
                fwd += p[t] - p[f]
        horiz = fwd - (fwd @ up) * up
        if float(np.linalg.norm(horiz)) <= max(0.3 * float(np.linalg.norm(fwd)), self.tol):
            return None
        left = np.cross(up, horiz)
        return np.asarray(left / np.linalg.norm(left), dtype=np.float64)

    def validate(self, m: Mapping[str, int], overridden: set[str]) -> None:
        nm = self.sk.names

        def fail(c: str, msg: str) -> None:
            how = "override" if c in overridden else "automatic map"
            raise HumanoidMapError(f"{c} -> {nm[m[c]]!r} ({how}): {msg}", c, (), nm)

        used: dict[int, str] = {}
        for c, j in m.items():
            if j in used:
                fail(c, f"the joint is already mapped to {used[j]}")
            used[j] = c
        hm = HumanoidMap(dict(m))
        for c, j in hm.joints.items():
            p = canonical_parent(c, hm)
            if p is not None and not self._is_ancestor(m[p], j):
                fail(c, f"its canonical parent {p} -> {nm[m[p]]!r} is not a skeleton ancestor "
                        f"of it (its ancestors: {self._q(self.sk.chain(j)[:-1])})")
        left = self.left_axis(m)
        for part in _LIMB_PARTS:
            lc, rc = "left" + part, "right" + part
            if lc not in m or rc not in m:
                continue
            sep = self.pos[m[lc]] - self.pos[m[rc]]
            lateral = 0.0
            if left is not None and np.linalg.norm(sep) > self.tol:
                lateral = float(sep @ left) / float(np.linalg.norm(sep))
            if lateral < -0.5:
                fail(lc, f"it lies on the right of {rc} -> {nm[m[rc]]!r} in the rest pose "
                         "(left = up x forward from hips->head and foot->toes)")
            if lateral <= 0.5:
                for c, want, other in ((lc, "left", "right"), (rc, "right", "left")):
                    if self.info[m[c]].side == other:
                        fail(c, f"the joint's name says {other} side, not {want}")


def find_humanoid_map(skeleton: Skeleton,
                      overrides: Mapping[str, str] | None = None) -> HumanoidMap:
    """Map the canonical humanoid onto ``skeleton`` (see the module docstring for the rules).

    Args:
        skeleton: the character's skeleton.
        overrides: canonical name -> joint name from the character file; ``""`` leaves an
            optional canonical joint unmapped. Overridden hips/head/hands/feet also steer
            the automatic search for the rest.

    Returns:
        The validated map (required joints always present, End Sites never mapped).

    Raises:
        HumanoidMapError: a required joint cannot be found (the message names every missing
            one and what was tried), an override is invalid, or the map is inconsistent.
    """
    names = skeleton.names
    fixed: dict[str, int | None] = {}
    for canon, joint in (overrides or {}).items():
        problem = ""
        if canon not in CANONICAL:
            problem = f"unknown canonical joint; valid canonical names: {', '.join(CANONICAL)}"
        elif joint == "" and canon in REQUIRED:
            problem = "a required joint cannot be left unmapped"
        elif joint != "" and joint not in names:
            problem = "no such joint"
        elif joint != "" and skeleton.is_end[names.index(joint)]:
            problem = "End Sites cannot be mapped"
        elif joint != "" and names.index(joint) in fixed.values():
            problem = "another override already maps that joint"
        if problem:
            raise HumanoidMapError(f"override {canon} -> {joint!r}: {problem}", canon, (), names)
        fixed[canon] = names.index(joint) if joint else None

    seeds = {c: j for c, j in fixed.items() if c in _SEEDS and j is not None}
    mapper = _Mapper(skeleton, seeds)
    mapper.run()
    taken = {j: c for c, j in fixed.items() if j is not None}
    result: dict[str, int] = {}
    for c, j in mapper.m.items():
        if taken.get(j, c) == c:
            result[c] = j
        else:
            mapper.tried[c] = f"its automatic choice {names[j]!r} is taken by override {taken[j]}"
    for c, jf in fixed.items():
        if jf is None:
            result.pop(c, None)
        else:
            result[c] = jf

    missing = list(dict.fromkeys(c for c in _SEEDS + CANONICAL
                                 if c in REQUIRED and c not in result))
    if missing:
        first = missing[0]
        also = f" (also missing: {', '.join(missing[1:])})" if missing[1:] else ""
        lines = [f"  {c}: {mapper.tried.get(c, 'not found')}" for c in missing]
        raise HumanoidMapError(
            f"cannot map canonical joint {first!r}{also}: not a full humanoid, or give "
            "overrides in the character file\n" + "\n".join(lines), first, missing, names)
    mapper.validate(result, {c for c, j in fixed.items() if j is not None})
    return HumanoidMap(result)


__all__ = ["CANONICAL", "REQUIRED", "HumanoidMap", "HumanoidMapError", "canonical_parent",
           "find_humanoid_map"]
