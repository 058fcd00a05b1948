"""The method registry: names, the settings they read, and their kernel flags.

- ``egonorm``: egocentric normalization (METHOD.md §2-§4), the default.
- ``copy``: rest-aligned rotation copy + scaled root (Unity Humanoid / UE / VRM tools).
- ``mkm``: hand/foot position relative to the limb root scaled by the limb-length ratio,
  then the same IK (in the spirit of Kulpa, Multon, Arnaldi 2005).
- ``rd``: the same components and weights as ``egonorm`` with *unnormalized* vectors
  (``v' = v``), then the same IK (in the spirit of Al-Asqhar, Komura, Choi 2013).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

METHODS: tuple[str, ...] = ("egonorm", "copy", "mkm", "rd")
DEFAULT_METHOD = "egonorm"

#: kernel flags of the IK-based methods
FLAG_EGONORM = 0
FLAG_RD = 1
FLAG_MKM = 2
METHOD_FLAGS = {"egonorm": FLAG_EGONORM, "rd": FLAG_RD, "mkm": FLAG_MKM}


@dataclass(frozen=True)
class MethodSettings:
    """Settings of the IK-based methods (units in brackets).

    Attributes:
        importance_power: p in proximity = 1 / max(|v| - r_e, eps)^p [-].
        proximity_eps: eps above [m]; caps the weight of a component in contact.
        orientation_floor: weight factor of a component the effector is behind [-].
        tau_floor: tau >= tau_floor * sum |s_i| when v is orthogonal to the path [-].
        penetration_relax: push a target point out of the avatar's body.
        swivel_relax: rotate an elbow/knee out of the torso.
        sweep: one extra right-left-right pass for arm-arm contacts.
        swivel_steps: swivel angles tried on each side by the swivel relaxation.
        swivel_step_rad: angle between tried swivel angles [rad].
        surface_gap: normalize the gap between the effector's surface and the component
            (|v| - r_e) rather than the joint-to-surface vector, adding the avatar's own
            effector radius back (the paper treats effectors as points).
        clearance_keep: the penetration relaxation keeps up to this much of the performer
            effector's smallest gap to its body (scaled by the height ratio) [m]; 0 pushes
            targets only onto the surface.
        far_start, far_end: where the performer's hand or foot is farther than ``far_start``
            (a fraction of its height) from every component, its target blends smoothly
            into the rotation-copy position, reaching it at ``far_end``: far from the body
            the avatar keeps the performer's limb directions [-].
        effector_segments: hands and feet are segments (wrist along the hand bone, ankle
            towards the toes; ``BodyModel.eff_dir_local`` / ``eff_length``) whose point
            closest to each component relates to it; off: points at the wrist / ankle.
        push_soft: width of the penetration relaxation's onset [m]: a target ``delta``
            deeper than its allowed gap to a part is moved out by ``delta^2 / (2 w)`` while
            ``delta < w`` and by ``delta - w / 2`` beyond, so the push (and the target's
            velocity) starts smoothly instead of with a kink; at most ``w / 2`` of the
            intrusion is left. 0: the hard projection onto the allowed gap.
        segment_relax: the penetration relaxation keeps out of each capsule the hand/foot
            point the encoder related to it (the point along the segment), at the
            performer's gap of that point, instead of the wrist/ankle joint's sphere at the
            joint's gap (with ``effector_segments``; the decode preserves that point).
        signed_capsules: a hand or foot point's vector to a capsule runs along the
            capsule's outward radial with a signed length (negative inside), so that it
            changes continuously as the point passes through the capsule's surface;
            off: along +-v with its length (the paper's v = p - x).
        per_part_clearance: the penetration relaxation keeps the performer's clearance to
            each part (up to ``clearance_keep``) instead of capping every part's at the
            performer's smallest gap to anything, so a hand near one part is not let onto
            another it was clear of; blended in as that smallest gap grows from 0.5 % to
            2 % of the performer's height, so a hand touching one part is never pushed off
            it by another.
        hand_contact: each hand relates to the other hand's capsule (wrist to fingertips)
            as a component of its own, so that hands together stay together; off: the
            other hand is reached only through the other forearm's capsule.
        target_relax: where the elbow's swivel cannot keep the forearm out of the torso
            (a straight arm), move the hand's target until it does
            (:mod:`egonorm_core.limb_relax`); with ``swivel_relax``.
        filter_min_cutoff: One Euro filter on the decoded hand/foot targets: cutoff at
            rest [Hz]; 0 (default) switches it off. Stateful: trades jitter for lag.
        filter_beta: its speed coefficient [s/m]; filter_d_cutoff: its derivative cutoff [Hz].
    """

    importance_power: float = 2.0
    proximity_eps: float = 0.015
    orientation_floor: float = 0.05
    tau_floor: float = 0.05
    penetration_relax: bool = True
    swivel_relax: bool = True
    sweep: bool = True
    swivel_steps: int = 6
    swivel_step_rad: float = 0.25
    surface_gap: bool = True
    clearance_keep: float = 0.05
    far_start: float = 0.05
    far_end: float = 0.15
    effector_segments: bool = True
    push_soft: float = 0.0
    segment_relax: bool = False
    target_relax: bool = True
    hand_contact: bool = True
    signed_capsules: bool = True
    per_part_clearance: bool = True
    filter_min_cutoff: float = 0.0
    filter_beta: float = 0.5
    filter_d_cutoff: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.far_start <= self.far_end:
            raise ValueError(f"far_start ({self.far_start}) must be >= 0 and at most far_end "
                             f"({self.far_end})")

    @classmethod
    def from_mapping(cls, d: dict[str, Any]) -> MethodSettings:
        """Settings from a mapping; unknown keys raise ValueError naming the valid ones."""
        valid = {f.name for f in fields(cls)}
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"unknown method setting(s) {', '.join(bad)}; "
                             f"valid: {', '.join(sorted(valid))}")
        return cls(**d)

    def as_array(self, method: str) -> NDArray[np.float64]:
        """The kernel parameter vector (see ``pair.P_*`` indices)."""
        return np.array([self.importance_power, self.proximity_eps, self.orientation_floor,
                         self.tau_floor, float(METHOD_FLAGS[method]),
                         float(self.penetration_relax), float(self.swivel_relax),
                         float(self.sweep), float(self.swivel_steps), self.swivel_step_rad,
                         float(self.surface_gap), self.clearance_keep, self.far_start,
                         self.far_end, self.push_soft, float(self.segment_relax),
                         float(self.target_relax), float(self.signed_capsules),
                         float(self.per_part_clearance)])

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (for reports)."""
        return asdict(self)
