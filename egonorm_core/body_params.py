"""The body model's parameters and its flat-array form (:mod:`egonorm_core.body` builds it).

:class:`BodyParams` are the overrides a character file, a calibration fit or an avatar's mesh
give (``None`` = derive from the skeleton); :class:`BodyModel` is the built model the kernels
use. Both are re-exported by :mod:`egonorm_core.body`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray


class BodyParamsError(ValueError):
    """An invalid body parameter; the message names the key."""


@dataclass(frozen=True)
class BodyParams:
    """Overrides of the body model's numbers; ``None`` means "derive from the skeleton".

    Lengths in metres. ``thickness`` (1.0 neutral, an ogre ~2) multiplies the torso's depth
    (depth = width x depth_ratio x thickness) and the *derived* neck and limb-capsule radii;
    radii given explicitly are used as given. Torso widths come from the joint spacing and
    do not change with thickness. ``floor_offset`` is added to the derived floor height.

    Attributes:
        depth_ratio: torso depth / width (default 0.6).
        thickness: body thickness multiplier (default 1.0).
        head_radius, neck_radius, upper_arm_radius, lower_arm_radius, upper_leg_radius,
            lower_leg_radius, hand_radius, foot_radius: radii (defaults: fractions of height).
        pelvis_width: torso width at the hip joints (default: hip-joint spacing + 0.08 H).
        waist_width: width at the waist ring (default 0.45 (pelvis + chest width)).
        chest_width: width at the chest ring (default 0.8 x the upperArm-joint spacing,
            at least 0.16 H: some rigs put the upper arms very close together).
        shoulder_width: torso width at shoulder level (default: the upperArm-joint spacing,
            at least 0.19 H).
        floor_offset: metres added to the derived floor height (default 0).
        pelvis_front, pelvis_back, waist_front, waist_back, chest_front, chest_back,
            shoulder_front, shoulder_back: how far the pelvis, waist, chest and shoulder
            rings reach forward / backward from the torso axis (default: half the ring's
            depth each way; a calibration fit sets them from touches on belly and back).
        hand_length: length of the hand segment from the wrist along the hand bone (default:
            from the rig's finger joints where it has them, else 0.45 x the forearm).
        foot_length: length of the foot segment from the ankle towards the toes (default:
            from the toe joints where the rig has them, else 0.15 H).
    """

    depth_ratio: float | None = None
    thickness: float | None = None
    head_radius: float | None = None
    neck_radius: float | None = None
    upper_arm_radius: float | None = None
    lower_arm_radius: float | None = None
    upper_leg_radius: float | None = None
    lower_leg_radius: float | None = None
    hand_radius: float | None = None
    foot_radius: float | None = None
    pelvis_width: float | None = None
    waist_width: float | None = None
    chest_width: float | None = None
    shoulder_width: float | None = None
    floor_offset: float | None = None
    pelvis_front: float | None = None
    pelvis_back: float | None = None
    waist_front: float | None = None
    waist_back: float | None = None
    chest_front: float | None = None
    chest_back: float | None = None
    shoulder_front: float | None = None
    shoulder_back: float | None = None
    hand_length: float | None = None
    foot_length: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise BodyParamsError(f"body parameter {f.name!r} must be a number, got {v!r}")
            x = float(v)
            if not math.isfinite(x):
                raise BodyParamsError(f"body parameter {f.name!r} must be finite, got {v!r}")
            if f.name != "floor_offset" and x <= 0.0:
                raise BodyParamsError(
                    f"body parameter {f.name!r} must be positive, got {v!r}")
            object.__setattr__(self, f.name, x)

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The valid parameter names."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any]) -> BodyParams:
        """Parameters from a mapping (e.g. a character file's ``[body]`` table).

        Raises:
            BodyParamsError: an unknown key (the message names it and the valid keys) or a
                value that is not a finite number (positive except ``floor_offset``).
        """
        valid = cls.keys()
        unknown = sorted(str(k) for k in d if k not in valid)
        if unknown:
            raise BodyParamsError(f"unknown body parameter(s) {', '.join(map(repr, unknown))}; "
                                  f"valid ones are: {', '.join(valid)}")
        return cls(**{str(k): v for k, v in d.items()})

    def merged(self, other: BodyParams) -> BodyParams:
        """These parameters with every non-None value of ``other`` taking precedence."""
        return replace(self, **{f.name: getattr(other, f.name) for f in fields(other)
                                if getattr(other, f.name) is not None})


@dataclass(frozen=True, eq=False)
class BodyModel:
    """A character's body model: flat arrays, metres.

    Attributes:
        vert_joint: int32 (V,) skeleton joint each mesh vertex is rigidly attached to.
        vert_local: float64 (V, 3) vertex in that joint's frame: world = P[j] + G[j] * local.
        tris: int32 (T, 3) closed head+torso mesh, counter-clockwise seen from outside.
        tri_region: int32 (T,) region id (HEAD, CHEST, BELLY, PELVIS).
        tri_joint: int32 (T,) joint of each triangle's first vertex (its kinematic anchor).
        cap_j0, cap_j1: int32 (K,) capsule axis joints (start, end); cap_radius (K,) metres;
            cap_region: int32 (K,) region ids (order of :data:`CAPSULES`).
        hand_radius, foot_radius: effector radii, metres.
        floor_height: world Y of the floor in the calibration pose, metres.
        height: standing height (head top minus floor) in the calibration pose, metres.
        params: the resolved parameters (every field a float).
        up, lateral, forward: (3,) unit body axes in the calibration pose (world).
        torso_widths, torso_depths: (5,) full width / depth of the pelvis, waist, chest,
            shoulder and neck rings, metres.
        eff_dir_local: (4, 3) unit direction of each effector's segment (left/right hand:
            along the hand bone; left/right foot: ankle towards the toes) in the effector
            joint's own frame; eff_length: (4,) segment lengths [m] (hand_length,
            foot_length). The segment starts at the effector joint.
        overrides: the parameters the model was built from (None = derived), so it can be
            rebuilt with changes (:meth:`BodyParams.merged`).
    """

    vert_joint: NDArray[np.int32]
    vert_local: NDArray[np.float64]
    tris: NDArray[np.int32]
    tri_region: NDArray[np.int32]
    tri_joint: NDArray[np.int32]
    cap_j0: NDArray[np.int32]
    cap_j1: NDArray[np.int32]
    cap_radius: NDArray[np.float64]
    cap_region: NDArray[np.int32]
    hand_radius: float
    foot_radius: float
    floor_height: float
    height: float
    params: BodyParams
    up: NDArray[np.float64]
    lateral: NDArray[np.float64]
    forward: NDArray[np.float64]
    torso_widths: NDArray[np.float64]
    torso_depths: NDArray[np.float64]
    eff_dir_local: NDArray[np.float64] = field(default_factory=lambda: np.zeros((4, 3)))
    eff_length: NDArray[np.float64] = field(default_factory=lambda: np.zeros(4))
    overrides: BodyParams = field(default_factory=BodyParams)

    @property
    def num_vertices(self) -> int:
        """Number of mesh vertices V."""
        return int(self.vert_joint.shape[0])

    @property
    def num_triangles(self) -> int:
        """Number of mesh triangles T."""
        return int(self.tris.shape[0])
