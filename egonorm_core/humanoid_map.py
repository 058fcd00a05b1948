"""The canonical humanoid (VRM 1.0 joint names, their hierarchy) and a map onto a skeleton.

:class:`HumanoidMap` holds canonical name -> skeleton joint index; the automatic search that
builds one is :func:`egonorm_core.humanoid.find_humanoid_map`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from .skeleton import Skeleton

CANONICAL: tuple[str, ...] = (
    "hips", "spine", "chest", "upperChest", "neck", "head",
    "leftShoulder", "leftUpperArm", "leftLowerArm", "leftHand",
    "rightShoulder", "rightUpperArm", "rightLowerArm", "rightHand",
    "leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes",
    "rightUpperLeg", "rightLowerLeg", "rightFoot", "rightToes",
)

REQUIRED: frozenset[str] = frozenset(
    ["hips", "spine", "head"]
    + [s + p for s in ("left", "right")
       for p in ("UpperArm", "LowerArm", "Hand", "UpperLeg", "LowerLeg", "Foot")])

VRM_PARENT: dict[str, str | None] = {
    "hips": None, "spine": "hips", "chest": "spine", "upperChest": "chest",
    "neck": "upperChest", "head": "neck"} | {
    s + part: (parent if parent in ("upperChest", "hips") else s + parent)
    for s in ("left", "right") for part, parent in (
        ("Shoulder", "upperChest"), ("UpperArm", "Shoulder"), ("LowerArm", "UpperArm"),
        ("Hand", "LowerArm"), ("UpperLeg", "hips"), ("LowerLeg", "UpperLeg"),
        ("Foot", "LowerLeg"), ("Toes", "Foot"))}


class HumanoidMapError(ValueError):
    """A canonical joint could not be mapped, or a map (or override) is inconsistent.

    Attributes:
        canonical: the first canonical joint at fault (``""`` if none in particular).
        missing: every required canonical joint that could not be mapped.
        joint_names: the skeleton's joint names (also listed in the message).
    """

    def __init__(self, message: str, canonical: str = "", missing: Iterable[str] = (),
                 joint_names: Iterable[str] = ()) -> None:
        self.canonical = canonical
        self.missing = tuple(missing)
        self.joint_names = tuple(joint_names)
        if self.joint_names:
            message += (f"\nskeleton joints ({len(self.joint_names)}): "
                        + ", ".join(self.joint_names))
        super().__init__(message)


@dataclass(frozen=True)
class HumanoidMap:
    """Canonical joint name -> skeleton joint index, for the mapped canonical joints only."""

    joints: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = [k for k in self.joints if k not in CANONICAL]
        if unknown:
            raise KeyError(f"unknown canonical joint(s) {unknown}; valid: {', '.join(CANONICAL)}")
        ordered = {c: int(self.joints[c]) for c in CANONICAL if c in self.joints}
        object.__setattr__(self, "joints", MappingProxyType(ordered))

    def __contains__(self, canonical: object) -> bool:
        return canonical in self.joints

    def index(self, canonical: str) -> int:
        """Skeleton index of ``canonical``; the KeyError lists what is mapped."""
        try:
            return self.joints[canonical]
        except KeyError:
            what = "not mapped" if canonical in CANONICAL else "not a canonical joint"
            raise KeyError(f"{canonical!r} is {what}; mapped: {', '.join(self.joints)}") from None

    def get(self, canonical: str, default: int = -1) -> int:
        """Skeleton index of ``canonical``, or ``default`` when it is not mapped."""
        return self.joints.get(canonical, default)

    def as_array(self) -> NDArray[np.int32]:
        """int32 ``(len(CANONICAL),)`` skeleton indices in :data:`CANONICAL` order, -1 unmapped."""
        return np.array([self.get(c) for c in CANONICAL], dtype=np.int32)

    def names(self, skeleton: Skeleton) -> dict[str, str]:
        """Canonical name -> joint name on ``skeleton``."""
        return {c: skeleton.names[j] for c, j in self.joints.items()}


def canonical_parent(name: str, humanoid: HumanoidMap) -> str | None:
    """Nearest mapped canonical ancestor of ``name`` in the VRM hierarchy (None for hips)."""
    if name not in VRM_PARENT:
        raise KeyError(f"{name!r} is not a canonical joint; valid: {', '.join(CANONICAL)}")
    p = VRM_PARENT[name]
    while p is not None and p not in humanoid.joints:
        p = VRM_PARENT[p]
    return p

