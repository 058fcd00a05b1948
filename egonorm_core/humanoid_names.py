"""Joint-name analysis for the automatic humanoid map: side, core word, number, helper flags.

``"CC_Base_L_Upperarm"`` -> side ``"left"``, core ``"upperarm"``; :func:`_score` rates a core
for a role (``"upperArm"`` -> 3 for ``upperarm``, 2 for ``arm``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# Name vocabulary (cores are lower-case, side/noise/digits removed: "CC_Base_L_Upperarm" ->
# side left, core "upperarm").
_ROLE_NAMES: dict[str, dict[str, int]] = {
    "hips": {"hips": 3, "hip": 3, "pelvis": 3},
    "head": {"head": 3, "face": 1},
    "hand": {"hand": 3, "wrist": 3},
    "foot": {"foot": 3, "ankle": 3},
    "toes": {"toe": 3, "toes": 3, "toebase": 3, "ball": 2},
    "shoulder": {"clavicle": 3, "collar": 3, "shoulder": 2, "scapula": 2},
    "upperArm": {"upperarm": 3, "uparm": 3, "arm": 2, "humerus": 3, "shldr": 3, "shoulder": 1},
    "lowerArm": {"forearm": 3, "lowerarm": 3, "lowarm": 3, "elbow": 2, "radius": 3, "ulna": 2},
    "upperLeg": {"upperleg": 3, "upleg": 3, "thigh": 3, "femur": 3, "hip": 1},
    "lowerLeg": {"lowerleg": 3, "lowleg": 3, "leg": 2, "shin": 3, "calf": 3, "tibia": 3,
                 "knee": 2},
}
_NOISE = frozenset({"cc", "base", "bip", "mixamorig", "def", "org", "jnt", "joint", "bone",
                    "bn", "b", "j", "rl", "rig", "sk", "skel", "m", "c"})
_HELPERS = frozenset({"twist", "roll", "share", "dummy", "nub", "end", "helper", "ik", "pole",
                      "target", "adjust", "adj", "corrective", "ctrl", "control", "mch", "null",
                      "sec", "socket", "prop", "weapon", "attach", "ref", "jiggle"})
_FINGERS = frozenset({"thumb", "index", "middle", "mid", "ring", "pinky", "pinkie", "little",
                      "finger", "fingers", "metacarpal", "carpal", "proximal", "intermediate",
                      "distal", "knuckle"})
_GLUED_STEMS = frozenset(
    {w for names in _ROLE_NAMES.values() for w in names}
    | _FINGERS | {"hipjoint", "toes", "buttock", "eye", "ear", "breast", "pectoral", "heel"})
_NOT_PREFIX = _GLUED_STEMS | _NOISE | {"left", "right", "spine", "chest", "neck", "head",
                                       "upper", "lower", "up", "low", "fore"}
_TORSO_NAMES = frozenset({"spine", "chest", "upperchest"})
_TOKEN_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


@dataclass(frozen=True)
class _Name:
    side: str  # "left", "right" or ""
    core: str
    number: int | None
    helper: bool
    finger: bool


def _tokens(name: str) -> list[str]:
    return [t.lower() for t in _TOKEN_RE.findall(re.split(r"[:|]", name)[-1])]


def _analyse(name: str, prefix: str = "") -> _Name:
    """Split a joint name into side, core word, trailing number and helper/finger flags.

    ``prefix`` is a rig-wide leading word to ignore (MotionBuilder's ``Character1_``).
    """
    toks = _tokens(name)
    if toks and toks[0] == prefix:
        del toks[0]
    side = ""
    for i, t in enumerate(toks):
        if t in ("left", "l", "right", "r"):
            side = "left" if t[0] == "l" else "right"
            del toks[i]
            break
    words = [t for t in toks if not t.isdigit() and t not in _NOISE]
    if not side and words:
        w = words[0]
        for pre, s in (("left", "left"), ("right", "right"), ("l", "left"), ("r", "right")):
            rest = w[len(pre):]
            if w.startswith(pre) and (rest in _GLUED_STEMS or (len(pre) > 1 and rest)):
                side, words[0] = s, rest
                break
    digits = [t for t in toks if t.isdigit()]
    helper = any(t in _HELPERS or "twist" in t or t.endswith(("roll", "nub")) for t in words)
    return _Name(side, "".join(words), int(digits[-1]) if digits else None, helper,
                 any(t in _FINGERS for t in words))


def _score(info: _Name, role: str) -> int:
    return _ROLE_NAMES[role].get(info.core, 0)

