"""The body model of a character (METHOD.md §1): a crude closed head/torso mesh, limb capsules,
hand/foot radii and the floor, all derived from the skeleton's calibration pose.

Everything that decides the body's shape lives here; every number is overridable through
:class:`BodyParams`. The model is flat arrays so jitted kernels can use it.

Mesh layout (``RING_VERTICES`` = 8 vertices per elliptical ring, all rings centred on the torso
axis from the mid-point of the upperLeg joints ``B`` to the mid-point of the upperArm joints
``T``; heights ``h`` along that axis from ``B``, ``S = |T - B|``, ``H`` the estimated height):

=================  =======================  =============================  ==================
ring               height h                 width x depth (full, metres)   attached to
=================  =======================  =============================  ==================
crotch (apex)      -0.04 H                  -                              hips
pelvis             0 (hip joints)           pelvis_width x *               hips
waist              0.35 S                   waist_width x *                spine
chest              0.70 S                   chest_width x *                chest | spine
shoulders          S + 0.0135 H             shoulder_width x 0.75 *        upperChest|chest|spine
neck base          max(neck, shoulders+)    2 neck_radius x 2 neck_radius  as the shoulders
neck top (apex)    the head joint           -                              neck | as shoulders
=================  =======================  =============================  ==================

``*`` is ``width * depth_ratio * thickness``. Regions: the bottom cap and the pelvis-waist band
are ``pelvis``, the waist-chest band ``belly``, the chest-shoulder and shoulder-neck bands
``chest``, the neck cone ``head``. The head is a separate closed ellipsoid blob (two rings at
+-30 degrees latitude and two apexes) attached to the head joint: horizontal radius
``head_radius`` forward, 0.85 of it sideways, 1.15 of it vertically, its top at the head top
(the highest descendant of the head along the axis, else 0.1 H above the head joint).

Fallback attachments are always canonical *ancestors* of the preferred joint, so two
characters mapping different optional joints give the same attachments once lifted to the
joints both map.

Frame: ``up`` = B -> T; ``lateral`` = (left - right) of the upperArm and upperLeg joints,
orthogonal to ``up``; ``forward`` = lateral x up (right-handed, Y up: a character with its left
at +X and up +Y faces +Z, as the CMU T-pose does). Where toes (or any joint below a foot)
exist and point behind the ankles, the toes win: forward is flipped and lateral re-derived as
up x forward. With a degenerate lateral axis (left = right) the forward is +Z.

Floor (world Y in the calibration pose): ``min(lowest ankle Y - foot_radius, lowest foot/toe
joint or End Site Y) + floor_offset``. Height: head top Y minus the floor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields, replace

import numpy as np
from numpy.typing import NDArray

from ._jit import njit
from .body_params import BodyModel as BodyModel
from .body_params import BodyParams as BodyParams
from .body_params import BodyParamsError as BodyParamsError
from .humanoid import HumanoidMap
from .quat import conj, qrot_s, rotate
from .skeleton import Skeleton

HEAD, CHEST, BELLY, PELVIS = 0, 1, 2, 3
LEFT_UPPER_ARM, LEFT_LOWER_ARM, RIGHT_UPPER_ARM, RIGHT_LOWER_ARM = 4, 5, 6, 7
LEFT_UPPER_LEG, LEFT_LOWER_LEG, RIGHT_UPPER_LEG, RIGHT_LOWER_LEG = 8, 9, 10, 11
LEFT_HAND, RIGHT_HAND, LEFT_FOOT, RIGHT_FOOT = 12, 13, 14, 15

#: Region names, indexed by the region ids above.
REGION_NAMES: tuple[str, ...] = (
    "head", "chest", "belly", "pelvis",
    "leftUpperArm", "leftLowerArm", "rightUpperArm", "rightLowerArm",
    "leftUpperLeg", "leftLowerLeg", "rightUpperLeg", "rightLowerLeg",
    "leftHand", "rightHand", "leftFoot", "rightFoot")
NUM_REGIONS = len(REGION_NAMES)

#: Vertices per elliptical cross-section ring.
RING_VERTICES = 8

#: Capsules in model order: (region, axis start joint, axis end joint, radius parameter).
CAPSULES: tuple[tuple[int, str, str, str], ...] = (
    (LEFT_UPPER_ARM, "leftUpperArm", "leftLowerArm", "upper_arm_radius"),
    (LEFT_LOWER_ARM, "leftLowerArm", "leftHand", "lower_arm_radius"),
    (RIGHT_UPPER_ARM, "rightUpperArm", "rightLowerArm", "upper_arm_radius"),
    (RIGHT_LOWER_ARM, "rightLowerArm", "rightHand", "lower_arm_radius"),
    (LEFT_UPPER_LEG, "leftUpperLeg", "leftLowerLeg", "upper_leg_radius"),
    (LEFT_LOWER_LEG, "leftLowerLeg", "leftFoot", "lower_leg_radius"),
    (RIGHT_UPPER_LEG, "rightUpperLeg", "rightLowerLeg", "upper_leg_radius"),
    (RIGHT_LOWER_LEG, "rightLowerLeg", "rightFoot", "lower_leg_radius"),
)

# Default radii as fractions of the estimated standing height H (a 1.75 m adult: head 10 cm,
# neck 5.6, upper arm 4.7, forearm 3.9, thigh 7.0, shank 5.3, hand 3.9, foot 7.9 cm).
_RADIUS_OF_HEIGHT: dict[str, float] = {
    "head_radius": 0.057, "neck_radius": 0.032,
    "upper_arm_radius": 0.027, "lower_arm_radius": 0.022,
    "upper_leg_radius": 0.040, "lower_leg_radius": 0.030,
    "hand_radius": 0.022, "foot_radius": 0.045,
}
#: Radii that ``thickness`` multiplies (when derived; explicit values are used as given).
_THICK_RADII = ("neck_radius", "upper_arm_radius", "lower_arm_radius",
                "upper_leg_radius", "lower_leg_radius")
DEFAULT_DEPTH_RATIO = 0.6
#: parameters whose defaults need the pose, resolved in :func:`build_body_model`
_DERIVED_IN_BUILD = ("pelvis_front", "pelvis_back", "waist_front", "waist_back", "chest_front",
                     "chest_back", "shoulder_front", "shoulder_back", "hand_length",
                     "foot_length")


# ------------------------------------------------------------------------------ building

def _unit(v: NDArray[np.float64]) -> NDArray[np.float64] | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def _descendants(skeleton: Skeleton, j: int) -> list[int]:
    out: list[int] = []
    inside = {j}
    for k in range(j + 1, skeleton.num_joints):
        if int(skeleton.parents[k]) in inside:
            inside.add(k)
            out.append(k)
    return out


def _body_axes(skeleton: Skeleton, P: NDArray[np.float64], ids: Mapping[str, int]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(up, lateral, forward) unit vectors; see the module docstring."""
    bottom = 0.5 * (P[ids["leftUpperLeg"]] + P[ids["rightUpperLeg"]])
    top = 0.5 * (P[ids["leftUpperArm"]] + P[ids["rightUpperArm"]])
    up = _unit(top - bottom)
    if up is None:
        up = _unit(P[ids["head"]] - P[ids["hips"]])
    up = up if up is not None else np.array([0.0, 1.0, 0.0])
    lat_raw = (P[ids["leftUpperArm"]] - P[ids["rightUpperArm"]]
               + P[ids["leftUpperLeg"]] - P[ids["rightUpperLeg"]])
    lat = _unit(lat_raw - np.dot(lat_raw, up) * up)
    if lat is None:                     # left and right coincide: face +Z
        lat = _unit(np.cross(up, [0.0, 0.0, 1.0]))
        lat = lat if lat is not None else np.array([1.0, 0.0, 0.0])
    fwd = np.cross(lat, up)
    toe_dir = np.zeros(3)
    for side in ("left", "right"):
        foot, toes = ids[side + "Foot"], ids.get(side + "Toes", -1)
        for k in [toes] if toes >= 0 else _descendants(skeleton, foot):
            d = P[k] - P[foot]
            toe_dir += d - np.dot(d, up) * up
    if np.dot(toe_dir, fwd) < -1e-9:
        fwd = -fwd
        lat = np.cross(up, fwd)
    return up, lat, fwd


def _effector_segments(skeleton: Skeleton, G: NDArray[np.float64], P: NDArray[np.float64],
                       ids: Mapping[str, int], up: NDArray[np.float64],
                       fwd: NDArray[np.float64], h_est: float, r: BodyParams
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hand and foot segments: (4, 3) unit directions in the effector joints' frames and
    (4,) lengths [m], in the order leftHand, rightHand, leftFoot, rightFoot.

    A hand points from the wrist to the mean of its descendant joints (fingers, End Sites),
    else along the forearm; its length is the farthest descendant along that direction, else
    0.45 of the forearm. A foot points from the ankle to its toes (or descendants) projected
    on the ground plane, else forward; its length the farthest toe along it, else 0.15 H.
    ``hand_length`` / ``foot_length`` override the lengths.
    """
    dirs = np.zeros((4, 3))
    lens = np.zeros(4)
    for e, (eff, parent) in enumerate((("leftHand", "leftLowerArm"),
                                       ("rightHand", "rightLowerArm"),
                                       ("leftFoot", "leftLowerLeg"),
                                       ("rightFoot", "rightLowerLeg"))):
        j = ids[eff]
        desc = _descendants(skeleton, j)
        if e >= 2 and ids.get(eff.replace("Foot", "Toes"), -1) >= 0:
            toes = ids[eff.replace("Foot", "Toes")]
            desc = [toes] + _descendants(skeleton, toes)
        pts = P[desc] - P[j] if desc else np.zeros((0, 3))
        if e < 2:
            fore = P[j] - P[ids[parent]]
            d = _unit(pts.mean(axis=0)) if len(pts) else None
            d = d if d is not None else _unit(fore)
            d = d if d is not None else -up
            length = float(np.max(pts @ d)) if len(pts) else 0.0
            if length < 0.02 * h_est:
                length = 0.45 * float(np.linalg.norm(fore))
            explicit = r.hand_length
        else:
            flat = pts - np.outer(pts @ up, up) if len(pts) else pts
            d = _unit(flat.mean(axis=0)) if len(pts) else None
            d = d if d is not None and float(np.dot(d, fwd)) > 0.0 else fwd
            length = float(np.max(pts @ d)) if len(pts) else 0.0
            if length < 0.03 * h_est:
                length = 0.15 * h_est
            explicit = r.foot_length
        if explicit is not None:
            length = float(explicit)
        dirs[e] = rotate(conj(G[j]), d)
        lens[e] = max(length, 1e-3)
    return dirs, lens


def _ring(centre: NDArray[np.float64], lat: NDArray[np.float64], fwd: NDArray[np.float64],
          half_w: float, front: float, back: float | None = None) -> NDArray[np.float64]:
    """RING_VERTICES points of an ellipse around ``centre``: half-width ``half_w`` along
    ``lat``, reaching ``front`` along ``fwd`` and ``back`` (default ``front``) against it."""
    th = 2.0 * np.pi * np.arange(RING_VERTICES) / RING_VERTICES
    s = np.sin(th)
    d = np.where(s >= 0.0, front, front if back is None else back)
    return (centre[None] + half_w * np.cos(th)[:, None] * lat[None]
            + (d * s)[:, None] * fwd[None])


def _closed_tube(first: int, nrings: int, bottom: int, top: int,
                 band_regions: list[int], bottom_region: int, top_region: int
                 ) -> tuple[list[tuple[int, int, int]], list[int]]:
    """Triangles (outward) of rings ``first + r*N + k`` capped by the bottom/top apexes."""
    n = RING_VERTICES
    last = first + (nrings - 1) * n
    tris = [(bottom, first + k, first + (k + 1) % n) for k in range(n)]
    regs = [bottom_region] * n
    for r in range(nrings - 1):
        lo, hi = first + r * n, first + (r + 1) * n
        for k in range(n):
            k1 = (k + 1) % n
            tris += [(lo + k, hi + k, hi + k1), (lo + k, hi + k1, lo + k1)]
            regs += [band_regions[r]] * 2
    tris += [(top, last + (k + 1) % n, last + k) for k in range(n)]
    return tris, regs + [top_region] * n


def _resolve(p: BodyParams, h_est: float, hip_sp: float, sh_sp: float) -> BodyParams:
    """Every parameter as a float: the override where given, else the documented default."""
    thick = p.thickness if p.thickness is not None else 1.0
    default: dict[str, float] = {
        "thickness": thick, "depth_ratio": DEFAULT_DEPTH_RATIO, "floor_offset": 0.0,
        "pelvis_width": hip_sp + 2.0 * 0.040 * h_est,
        "chest_width": max(0.8 * sh_sp, 0.16 * h_est), "shoulder_width": max(sh_sp, 0.19 * h_est)}
    for key, frac in _RADIUS_OF_HEIGHT.items():
        default[key] = frac * h_est * (thick if key in _THICK_RADII else 1.0)
    res = {k: v if (v := getattr(p, k)) is not None else default.get(k, 0.0)
           for k in BodyParams.keys() if k not in _DERIVED_IN_BUILD}
    res.update({k: getattr(p, k) for k in _DERIVED_IN_BUILD})  # None: derived in the build
    if p.waist_width is None:
        res["waist_width"] = 0.45 * (res["pelvis_width"] + res["chest_width"])
    return BodyParams(**res)


def build_body_model(skeleton: Skeleton, humanoid: HumanoidMap, rest_rot: NDArray[np.float64],
                     rest_pos: NDArray[np.float64], params: BodyParams | None = None
                     ) -> BodyModel:
    """Build the body model from the calibration pose (layout in the module docstring).

    Args:
        skeleton: the character's skeleton (metres).
        humanoid: its canonical map.
        rest_rot: (J, 4) *world* rotations of the calibration pose (``fk_into`` output).
        rest_pos: (J, 3) *world* positions of the calibration pose, metres.
        params: overrides; None derives everything.

    Returns:
        The model; vertex offsets are in the attachment joints' frames, so any pose places
        them with :func:`body_world_into`.

    Raises:
        ValueError: a required canonical joint is unmapped, or the pose is degenerate.
    """
    G = np.ascontiguousarray(rest_rot, dtype=np.float64)
    P = np.ascontiguousarray(rest_pos, dtype=np.float64)
    nj = skeleton.num_joints
    if G.shape != (nj, 4) or P.shape != (nj, 3):
        raise ValueError(f"rest pose must be ({nj},4) and ({nj},3), got {G.shape}, {P.shape}")
    names = ["hips", "spine", "chest", "upperChest", "neck", "head", "leftToes", "rightToes"]
    ids = {n: int(humanoid.get(n, -1))
           for n in names + [n for c in CAPSULES for n in c[1:3]]}
    optional = {"chest", "upperChest", "neck", "leftToes", "rightToes"}
    missing = sorted({n for n, j in ids.items() if j < 0 and n not in optional})
    if missing:
        raise ValueError(f"body model needs canonical joints {', '.join(missing)}")

    up, lat, fwd = _body_axes(skeleton, P, ids)
    feet = [ids["leftFoot"], ids["rightFoot"]]
    low = feet + _descendants(skeleton, feet[0]) + _descendants(skeleton, feet[1])
    y_low, y_ankle = float(P[low, 1].min()), float(P[feet, 1].min())
    head = ids["head"]
    head_len = max((float(np.dot(P[k] - P[head], up)) for k in _descendants(skeleton, head)),
                   default=0.0)
    head_above = max(float(P[head, 1]) - y_low, 0.0)
    if head_len < 0.03 * head_above:    # relative: a uniformly scaled rig gets a scaled body
        head_len = 0.1 * head_above / 0.9
    head_top = P[head] + head_len * up
    h_est = float(head_top[1]) - y_low
    if not h_est > 0.05:
        raise ValueError(f"calibration pose is degenerate: head top {head_top[1]:.3f} m is not "
                         f"above the feet ({y_low:.3f} m)")
    bottom = 0.5 * (P[ids["leftUpperLeg"]] + P[ids["rightUpperLeg"]])
    top = 0.5 * (P[ids["leftUpperArm"]] + P[ids["rightUpperArm"]])
    r = _resolve(params if params is not None else BodyParams(), h_est,
                 abs(float(np.dot(P[ids["leftUpperLeg"]] - P[ids["rightUpperLeg"]], lat))),
                 abs(float(np.dot(P[ids["leftUpperArm"]] - P[ids["rightUpperArm"]], lat))))
    f = {k.name: float(v) for k in fields(r) if (v := getattr(r, k.name)) is not None}

    # ---- torso: heights along up from the upperLeg mid-point, kept strictly increasing
    step = 0.005 * h_est
    span = max(float(np.dot(top - bottom, up)), 3 * step)
    neck = ids["neck"]
    torso_top = next(ids[n] for n in ("upperChest", "chest", "spine") if ids[n] >= 0)
    h_sh = span + 0.0135 * h_est
    h_neck = float(np.dot(P[neck] - bottom, up)) if neck >= 0 else -np.inf
    heights = [0.0, 0.35 * span, 0.70 * span, h_sh, max(h_neck, h_sh + 2 * step)]
    for i in range(1, 5):
        heights[i] = max(heights[i], heights[i - 1] + step)
    dr = f["depth_ratio"] * f["thickness"]
    widths = [f["pelvis_width"], f["waist_width"], f["chest_width"], f["shoulder_width"],
              2.0 * f["neck_radius"]]
    depths = [widths[0] * dr, widths[1] * dr, widths[2] * dr, 0.75 * widths[3] * dr, widths[4]]
    fronts, backs = [0.5 * d for d in depths], [0.5 * d for d in depths]
    for i, ring in enumerate(("pelvis", "waist", "chest", "shoulder")):
        if getattr(r, ring + "_front") is not None:
            fronts[i] = f[ring + "_front"]
        if getattr(r, ring + "_back") is not None:
            backs[i] = f[ring + "_back"]
        depths[i] = fronts[i] + backs[i]
    eff_dir, eff_len = _effector_segments(skeleton, G, P, ids, up, fwd, h_est, r)
    r = replace(r, **{ring + "_front": fronts[i] for i, ring in
                      enumerate(("pelvis", "waist", "chest", "shoulder"))},
                **{ring + "_back": backs[i] for i, ring in
                   enumerate(("pelvis", "waist", "chest", "shoulder"))},
                hand_length=float(eff_len[0]), foot_length=float(eff_len[2]))
    chest = ids["chest"] if ids["chest"] >= 0 else ids["spine"]
    ring_joint = [ids["hips"], ids["spine"], chest, torso_top, torso_top]
    anchor = P[neck] if neck >= 0 else P[head]
    perp_neck = (anchor - bottom) - np.dot(anchor - bottom, up) * up
    apex = P[head] + max(heights[-1] + step - float(np.dot(P[head] - bottom, up)), 0.0) * up
    world = [(bottom - 0.040 * h_est * up)[None], apex[None]]
    joint_of = [ids["hips"], neck if neck >= 0 else torso_top]
    for i in range(5):
        centre = bottom + heights[i] * up + (perp_neck if i == 4 else 0.0)
        world.append(_ring(centre, lat, fwd, 0.5 * widths[i], fronts[i], backs[i]))
        joint_of += [ring_joint[i]] * RING_VERTICES
    t_tris, t_regs = _closed_tube(2, 5, 0, 1, [PELVIS, BELLY, CHEST, CHEST], PELVIS, HEAD)

    # ---- head blob: an ellipsoid of two rings and two apexes, its top at the head top
    hr = f["head_radius"]
    vert = 1.15 * hr
    hc = head_top - vert * up
    h0 = 2 + 5 * RING_VERTICES
    world += [(hc - vert * up)[None], head_top[None]]
    for lat_deg in (-30.0, 30.0):
        c = math.cos(math.radians(lat_deg))
        world.append(_ring(hc + vert * math.sin(math.radians(lat_deg)) * up, lat, fwd,
                           0.85 * hr * c, hr * c))
    joint_of += [head] * (2 + 2 * RING_VERTICES)
    h_tris, h_regs = _closed_tube(h0 + 2, 2, h0, h0 + 1, [HEAD], HEAD, HEAD)

    vj = np.asarray(joint_of, dtype=np.int32)
    local = rotate(conj(G[vj]), np.concatenate(world, axis=0) - P[vj])
    tris = np.asarray(t_tris + h_tris, dtype=np.int32)
    floor = min(y_ankle - f["foot_radius"], y_low) + f["floor_offset"]
    return BodyModel(
        vert_joint=vj, vert_local=np.ascontiguousarray(local),
        tris=tris, tri_region=np.asarray(t_regs + h_regs, dtype=np.int32),
        tri_joint=np.ascontiguousarray(vj[tris[:, 0]]),
        cap_j0=np.array([ids[c[1]] for c in CAPSULES], dtype=np.int32),
        cap_j1=np.array([ids[c[2]] for c in CAPSULES], dtype=np.int32),
        cap_radius=np.array([f[c[3]] for c in CAPSULES], dtype=np.float64),
        cap_region=np.array([c[0] for c in CAPSULES], dtype=np.int32),
        hand_radius=f["hand_radius"], foot_radius=f["foot_radius"],
        floor_height=float(floor), height=float(head_top[1]) - float(floor),
        params=r, up=up, lateral=lat, forward=fwd, torso_widths=np.array(widths),
        torso_depths=np.array(depths), eff_dir_local=eff_dir, eff_length=eff_len,
        overrides=params if params is not None else BodyParams())


# ------------------------------------------------------------------------------ posing

@njit
def place_vertices_into(vert_joint: NDArray[np.int32], vert_local: NDArray[np.float64],
                        G: NDArray[np.float64], P: NDArray[np.float64],
                        out: NDArray[np.float64]) -> None:
    """Jitted kernel: out[i] = P[j] + G[j] * vert_local[i], j = vert_joint[i].

    Args:
        vert_joint: int32 (V,); vert_local: (V, 3) metres.
        G: (J, 4) world rotations; P: (J, 3) world positions, metres (``fk_into`` output).
        out: (V, 3) world vertices, metres (written).
    """
    for i in range(vert_joint.shape[0]):
        j = vert_joint[i]
        x, y, z = qrot_s(G[j, 0], G[j, 1], G[j, 2], G[j, 3],
                         vert_local[i, 0], vert_local[i, 1], vert_local[i, 2])
        out[i, 0] = P[j, 0] + x
        out[i, 1] = P[j, 1] + y
        out[i, 2] = P[j, 2] + z


def body_world_into(model: BodyModel, G: NDArray[np.float64], P: NDArray[np.float64],
                    out_verts: NDArray[np.float64]) -> None:
    """Place the mesh vertices for a posed skeleton into ``out_verts`` (V, 3), no allocation.

    Thin wrapper over :func:`place_vertices_into` (call that one from inside ``@njit`` code).
    ``G`` (J, 4), ``P`` (J, 3) are C-contiguous float64 world rotations / positions.
    """
    place_vertices_into(model.vert_joint, model.vert_local, G, P, out_verts)


def body_world(model: BodyModel, G: NDArray[np.float64], P: NDArray[np.float64]
               ) -> NDArray[np.float64]:
    """World mesh vertices (V, 3), metres, for world rotations G (J, 4) / positions P (J, 3)."""
    out = np.empty((model.num_vertices, 3))
    body_world_into(model, np.ascontiguousarray(G, dtype=np.float64),
                    np.ascontiguousarray(P, dtype=np.float64), out)
    return out
