"""An avatar's own skinned mesh as its body surface: regions, decimation, the template fit.

The per-frame kernels encode the performer on its template mesh and decode on the avatar's
with the same triangles and barycentric coordinates (:mod:`egonorm_core.body`), so an avatar
keeps the template's topology; what changes is where its vertices lie:

1. **Regions.** Each vertex of the real mesh goes with its most-weighted joint, lifted to the
   nearest mapped canonical ancestor, into the method's regions (hips -> pelvis, spine ->
   belly, chest/upperChest/shoulders -> chest, neck/head -> head, each arm and leg segment,
   hands and feet; fingers and toes with their hand or foot). A joint is an *accessory* when
   it is neither mapped nor listed as a humanoid bone by the VRM file (fingers, eyes, jaw),
   nor below an arm, leg, hand or foot joint (twist and adjustment bones, fingers, toes),
   nor a twist/roll/share helper elsewhere: hair and skirts (below the head and hips),
   capes, props. Vertices
   with at least ``accessory_weight`` of their skin weight on accessories are left out of
   the body unless ``include_accessories`` (then they go with the region of the accessory's
   nearest mapped ancestor).
2. **Kept mesh** (:class:`AvatarMesh`): each region decimated by vertex clustering to its
   share of ``triangle_budget`` (shares proportional to the regions' triangle counts; each
   share at least :data:`MIN_REGION_TRIANGLES`, so a region of few triangles is kept whole
   and the total may exceed the budget by that much per region), every
   vertex rigidly attached to its canonical joint (``world = P[j] + G[j] * local``), posed
   with :func:`egonorm_core.body.place_vertices_into`. Used to measure contact on the real
   surface (tests, evaluation) and available per frame.
3. **Template fit.** The template body (:func:`egonorm_core.body.build_body_model` on the
   rest pose) gets every vertex moved onto the real surface: along the template's vertex
   normal, to the nearest crossing of the real head/torso triangles (regions head, chest,
   belly, pelvis together: the template's and the file's region boundaries need not agree)
   in either direction (the closest point of those triangles when the line misses them);
   the head blob's vertices instead along their direction from the blob's centre, from the
   centre of the real head (the mesh attached to the head joint) to its outermost crossing;
   then each vertex moves along its normal until its triangles straddle the real surface
   (mean signed gap of their sample points zero; at most :data:`MAX_FACET_SHIFT`, samples
   deeper inside than that ignored): a coarse template with its corners on a
   curved surface would otherwise lie up to centimetres inside it. Capsule
   radii are the median distance of their region's vertices to the capsule axis (middle 70%
   of its length); ``hand_radius`` the median distance of the hand region's vertices to the
   hand joint; ``foot_radius`` the ankle's height above the lowest foot vertex; the floor
   the lowest body vertex; the height the highest body vertex above that floor.

:class:`MeshFit` reports how far the fitted template is from the real mesh: the unsigned
distance from points sampled on the template (its vertices and 6 points on each triangle)
to the full-resolution real head/torso mesh, in metres.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import body as B
from . import quat
from .body import BodyModel, BodyParams, build_body_model
from .character import Character
from .fk import fk_into
from .gltf import GltfAvatar
from .humanoid import HumanoidMap
from .mesh_query import closest_points, cluster_decimate, ray_hits
from .skeleton import Skeleton

#: canonical joint -> region id
_REGION_OF: dict[str, int] = {
    "hips": B.PELVIS, "spine": B.BELLY, "chest": B.CHEST, "upperChest": B.CHEST,
    "neck": B.HEAD, "head": B.HEAD, "leftShoulder": B.CHEST, "rightShoulder": B.CHEST,
    "leftUpperArm": B.LEFT_UPPER_ARM, "leftLowerArm": B.LEFT_LOWER_ARM,
    "rightUpperArm": B.RIGHT_UPPER_ARM, "rightLowerArm": B.RIGHT_LOWER_ARM,
    "leftUpperLeg": B.LEFT_UPPER_LEG, "leftLowerLeg": B.LEFT_LOWER_LEG,
    "rightUpperLeg": B.RIGHT_UPPER_LEG, "rightLowerLeg": B.RIGHT_LOWER_LEG,
    "leftHand": B.LEFT_HAND, "rightHand": B.RIGHT_HAND, "leftFoot": B.LEFT_FOOT,
    "rightFoot": B.RIGHT_FOOT, "leftToes": B.LEFT_FOOT, "rightToes": B.RIGHT_FOOT}
#: rounds of the facet fit (see :func:`_fit_vertices`)
FACET_ITERATIONS = 8
#: the facet fit moves a vertex at most this far [m] and ignores samples deeper inside
MAX_FACET_SHIFT = 0.03
#: a region keeps at least this many triangles (or all it has)
MIN_REGION_TRIANGLES = 48
#: regions of the template's closed head/torso mesh
TRUNK_REGIONS: tuple[int, ...] = (B.HEAD, B.CHEST, B.BELLY, B.PELVIS)
#: unmapped joints below these regions' joints are body (twist/adjust bones, fingers, toes)
_LIMB_REGIONS = frozenset({B.LEFT_UPPER_ARM, B.LEFT_LOWER_ARM, B.RIGHT_UPPER_ARM,
                           B.RIGHT_LOWER_ARM, B.LEFT_UPPER_LEG, B.LEFT_LOWER_LEG,
                           B.RIGHT_UPPER_LEG, B.RIGHT_LOWER_LEG, B.LEFT_HAND, B.RIGHT_HAND,
                           B.LEFT_FOOT, B.RIGHT_FOOT})
_HELPER_RE = re.compile(r"twist|roll|share", re.IGNORECASE)
#: interior barycentric samples per template triangle for :class:`MeshFit`
_SAMPLES = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6],
                     [1 / 6, 1 / 6, 2 / 3], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5]])


@dataclass(frozen=True)
class MeshBodySettings:
    """How an avatar's mesh becomes its body.

    Attributes:
        triangle_budget: triangles of the kept (decimated) real mesh, all regions together.
        include_accessories: keep hair/skirt/accessory vertices as body surface.
        accessory_weight: skin weight on accessory joints from which a vertex is left out.
    """

    triangle_budget: int = 2000
    include_accessories: bool = False
    accessory_weight: float = 0.1

    def __post_init__(self) -> None:
        if isinstance(self.triangle_budget, bool) or not isinstance(self.triangle_budget, int) \
                or self.triangle_budget < 16:
            raise ValueError(f"triangle_budget must be an integer >= 16, got "
                             f"{self.triangle_budget!r}")
        if not isinstance(self.include_accessories, bool):
            raise ValueError(f"include_accessories must be true or false, got "
                             f"{self.include_accessories!r}")
        if not 0.0 < float(self.accessory_weight) <= 1.0:
            raise ValueError(f"accessory_weight must be in (0, 1], got {self.accessory_weight!r}")


@dataclass(frozen=True, eq=False)
class AvatarMesh:
    """The avatar's real mesh, per region, decimated, each vertex rigid on one joint.

    Attributes:
        vert_joint: int32 (V,) attachment joint (a mapped canonical joint).
        vert_local: (V, 3) vertex in that joint's rest frame, metres.
        vert_region: int32 (V,) region id.
        tris: int32 (T, 3) triangles, region by region; tri_region: int32 (T,).
        rest_vertices: (V, 3) rest-pose positions, metres.
        source_triangles: triangles of the body part of the file's mesh before decimation.
        excluded_vertices: file vertices left out as accessories.
    """

    vert_joint: NDArray[np.int32]
    vert_local: NDArray[np.float64]
    vert_region: NDArray[np.int32]
    tris: NDArray[np.int32]
    tri_region: NDArray[np.int32]
    rest_vertices: NDArray[np.float64]
    source_triangles: int
    excluded_vertices: int

    def world(self, G: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:
        """(V, 3) posed vertices for world rotations G (J, 4) and positions P (J, 3)."""
        out = np.empty((self.vert_joint.shape[0], 3))
        B.place_vertices_into(self.vert_joint, self.vert_local,
                              np.ascontiguousarray(G, dtype=np.float64),
                              np.ascontiguousarray(P, dtype=np.float64), out)
        return out

    def region_tris(self, regions: tuple[int, ...] | list[int]) -> NDArray[np.int32]:
        """Triangles (T', 3) of the given regions."""
        return self.tris[np.isin(self.tri_region, np.asarray(regions))]


@dataclass(frozen=True)
class MeshFit:
    """Distance of the fitted template surface to the real body mesh, metres."""

    max_distance: float
    mean_distance: float
    samples: int


@dataclass(frozen=True, eq=False)
class AvatarCharacter(Character):
    """A character read from an avatar file, with its real mesh.

    Attributes (besides :class:`~egonorm_core.character.Character`'s):
        mesh: the kept real mesh.
        fit: how far the fitted template is from the real mesh.
        model_kind: ``"vrm1"``, ``"vrm0"`` or ``"gltf"``; model_path: the file.
        bone_names: the file's humanoid bone name -> joint index.
        joint_nodes: the glTF node index of each joint.
    """

    mesh: AvatarMesh | None = None
    fit: MeshFit | None = None
    model_kind: str = ""
    model_path: str = ""
    bone_names: Mapping[str, int] | None = None
    joint_nodes: tuple[int, ...] = ()


def _joint_regions(avatar: GltfAvatar, include_accessories: bool) -> NDArray[np.int32]:
    """Region of each joint (-1: accessory, or above the hips), see the module docstring."""
    sk, h = avatar.skeleton, avatar.humanoid
    canon = {j: c for c, j in h.joints.items()}
    listed = set(avatar.bone_names.values())
    out = np.full(sk.num_joints, -1, dtype=np.int32)
    kind = np.zeros(sk.num_joints, dtype=np.int8)        # 0 body, 1 accessory
    for j in range(sk.num_joints):
        p = int(sk.parents[j])
        if j in canon:
            out[j] = _REGION_OF[canon[j]]
            continue
        if p < 0:
            continue
        parent_region = out[p]
        on_limb = parent_region in _LIMB_REGIONS
        body = kind[p] == 0 and (j in listed or on_limb
                                 or bool(_HELPER_RE.search(sk.names[j])))
        kind[j] = 0 if body else 1
        out[j] = parent_region if (body or include_accessories) else -1
    return out


def _attach_joints(skeleton: Skeleton, humanoid: HumanoidMap) -> NDArray[np.int32]:
    """For each joint, its nearest mapped canonical ancestor-or-self (-1 above the hips)."""
    mapped = set(humanoid.joints.values())
    out = np.full(skeleton.num_joints, -1, dtype=np.int32)
    for j in range(skeleton.num_joints):
        p = int(skeleton.parents[j])
        out[j] = j if j in mapped else (out[p] if p >= 0 else -1)
    return out


def _vertex_normals(verts: NDArray[np.float64], tris: NDArray[np.int32]) -> NDArray[np.float64]:
    n = np.zeros_like(verts)
    face = np.cross(verts[tris[:, 1]] - verts[tris[:, 0]], verts[tris[:, 2]] - verts[tris[:, 0]])
    for k in range(3):
        np.add.at(n, tris[:, k], face)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _signed_gaps(points: NDArray[np.float64], verts: NDArray[np.float64],
                 tris: NDArray[np.int32]) -> NDArray[np.float64]:
    """Signed distance of points (N, 3) to the mesh, the sign from the closest triangle's
    normal (negative behind it: inside)."""
    d, q, t = closest_points(verts, tris, points)
    a = verts[tris[t, 0]]
    n = np.cross(verts[tris[t, 1]] - a, verts[tris[t, 2]] - a)
    side = np.einsum("ij,ij->i", points - q, n)
    return np.where(side < 0.0, -d, d)


def _fit_vertices(template: BodyModel, Gw: NDArray[np.float64], Pw: NDArray[np.float64],
                  verts: NDArray[np.float64], tris: NDArray[np.int32],
                  head_tris: NDArray[np.int32], head: int) -> NDArray[np.float64]:
    """Template vertex world positions fitted to the real head/torso surface ``tris``:
    first onto it along the vertex normals, then :data:`FACET_ITERATIONS` rounds moving
    each vertex along its normal by minus the mean signed gap of its triangles' sample
    points, so the template's facets straddle the real surface instead of cutting inside
    it (a coarse polygon with its corners on a curved surface lies inside it)."""
    tv = B.body_world(template, Gw, Pw)
    normals = _vertex_normals(tv, template.tris)
    out = tv.copy()
    if tris.shape[0] == 0:
        return out
    on_head = template.vert_joint == head
    c_t = tv[on_head].mean(axis=0)
    hv = verts[np.unique(head_tris)] if head_tris.shape[0] else np.zeros((0, 3))
    c_r = 0.5 * (hv.min(axis=0) + hv.max(axis=0)) if hv.shape[0] else c_t
    for i in range(tv.shape[0]):
        if on_head[i] and hv.shape[0]:
            # the head blob re-aimed from the real head's centre (its top is not the
            # skeleton's head top, which hair bones can push up)
            d = tv[i] - c_t
            d = d / max(float(np.linalg.norm(d)), 1e-12)
            t = ray_hits(verts, head_tris, c_r, d)
            if t.size and t.max() > 0:
                out[i] = c_r + float(t.max()) * d
                continue
        t = ray_hits(verts, tris, tv[i], normals[i])
        if t.size:
            out[i] = tv[i] + t[np.argmin(np.abs(t))] * normals[i]
        else:
            _, q, _ = closest_points(verts, tris, tv[i])
            out[i] = q[0]
    ttris = template.tris
    start = out.copy()
    nv = out.shape[0]
    for _ in range(FACET_ITERATIONS):
        pts = np.einsum("sk,tkd->tsd", _SAMPLES, out[ttris])          # (T, S, 3)
        gap = _signed_gaps(pts.reshape(-1, 3), verts, tris).reshape(pts.shape[:2])
        inner = gap < -MAX_FACET_SHIFT           # inside another part (the neck in the head)
        w = np.where(inner, 0.0, 1.0)
        gap = np.where(inner, 0.0, gap)
        # weight each sample for a vertex by its barycentric coordinate of that vertex
        num = np.zeros(nv)
        den = np.zeros(nv)
        for k in range(3):
            np.add.at(num, ttris[:, k], (gap * _SAMPLES[None, :, k]).sum(axis=1))
            np.add.at(den, ttris[:, k], (w * _SAMPLES[None, :, k]).sum(axis=1))
        normals = _vertex_normals(out, ttris)
        out = out - (num / np.maximum(den, 1e-12))[:, None] * normals
        shift = out - start
        n = np.linalg.norm(shift, axis=1, keepdims=True)
        out = start + shift * np.minimum(1.0, MAX_FACET_SHIFT / np.maximum(n, 1e-12))
    return out


def _median_or(values: NDArray[np.float64], default: float) -> float:
    return float(np.median(values)) if values.size else default


def build_avatar_character(name: str, avatar: GltfAvatar,
                           settings: MeshBodySettings | None = None,
                           body_overrides: BodyParams | None = None,
                           description: str = "") -> AvatarCharacter:
    """The character of an avatar file: template fitted to its mesh, and the kept mesh.

    Args:
        name: display name.
        avatar: :func:`egonorm_core.gltf.read_avatar` output.
        settings: regions/decimation settings (defaults: :class:`MeshBodySettings`).
        body_overrides: body parameters that win over the fitted ones.
        description: free text.

    Raises:
        ValueError: no body vertices left, or the rest pose is degenerate.
    """
    s = settings or MeshBodySettings()
    sk, h = avatar.skeleton, avatar.humanoid
    rot, trans = avatar.rest_rotations, avatar.rest_translations
    Gw = np.empty((sk.num_joints, 4))
    Pw = np.empty((sk.num_joints, 3))
    fk_into(sk.parents, np.ascontiguousarray(rot, dtype=np.float64),
            np.ascontiguousarray(trans, dtype=np.float64), Gw, Pw)
    joint_region = _joint_regions(avatar, s.include_accessories)
    accessory = joint_region[avatar.skin_joints] < 0
    acc_weight = np.where(accessory, avatar.skin_weights, 0.0).sum(axis=1)
    keep_v = acc_weight < s.accessory_weight if not s.include_accessories else \
        np.ones(acc_weight.shape, dtype=bool)
    dominant = avatar.skin_joints[np.arange(acc_weight.size),
                                  np.argmax(np.where(accessory & (not s.include_accessories), -1.0,
                                                     avatar.skin_weights), axis=1)]
    v_region = joint_region[dominant]
    keep_v &= v_region >= 0
    attach = _attach_joints(sk, h)[dominant]
    verts = avatar.vertices
    tris = avatar.tris[np.all(keep_v[avatar.tris], axis=1)]
    if tris.shape[0] == 0:
        raise ValueError("no body triangles left after leaving out accessories")
    tri_region = v_region[tris[:, 0]].astype(np.int32)

    # ---- measured sizes
    def region_verts(r: int) -> NDArray[np.float64]:
        return verts[np.unique(tris[tri_region == r])]

    body_v = verts[np.unique(tris)]
    floor, top = float(body_v[:, 1].min()), float(body_v[:, 1].max())
    fitted: dict[str, float] = {}
    for side, hand_r in (("left", B.LEFT_HAND), ("right", B.RIGHT_HAND)):
        hv = region_verts(hand_r)
        fitted.setdefault("hand", 0.0)
        fitted["hand"] += 0.5 * _median_or(np.linalg.norm(hv - Pw[h.index(side + "Hand")],
                                                          axis=1), 0.0)
    ankles = [h.index("leftFoot"), h.index("rightFoot")]
    foot_v = np.concatenate([region_verts(B.LEFT_FOOT), region_verts(B.RIGHT_FOOT)])
    params: dict[str, Any] = {}
    if fitted["hand"] > 0:
        params["hand_radius"] = fitted["hand"]
    if foot_v.size:
        params["foot_radius"] = max(float(Pw[ankles, 1].min()) - float(foot_v[:, 1].min()), 1e-3)
    head_v = region_verts(B.HEAD)
    if head_v.size:
        params["head_radius"] = 0.5 * float(np.ptp(head_v[:, 2]))
    base = BodyParams(**params)
    if body_overrides is not None:
        base = base.merged(body_overrides)
    template = build_body_model(sk, h, Gw, Pw, base)
    # floor at the lowest body vertex: shift with floor_offset so the params stay consistent
    if body_overrides is None or body_overrides.floor_offset is None:
        derived = template.floor_height - float(template.params.floor_offset or 0.0)
        base = replace(base, floor_offset=floor - derived)
        template = build_body_model(sk, h, Gw, Pw, base)

    # ---- template vertices onto the real surface
    trunk = tris[np.isin(tri_region, TRUNK_REGIONS)]
    head_j = h.index("head")
    head_tris = tris[np.all(attach[tris] == head_j, axis=1)]
    world = _fit_vertices(template, Gw, Pw, verts, trunk, head_tris, head_j)
    vj = template.vert_joint
    local = quat.rotate(quat.conj(Gw[vj]), world - Pw[vj])
    radii = template.cap_radius.copy()
    for c in range(radii.shape[0]):
        if body_overrides is not None and getattr(body_overrides, B.CAPSULES[c][3]) is not None:
            continue
        rv = region_verts(int(template.cap_region[c]))
        a, b = Pw[template.cap_j0[c]], Pw[template.cap_j1[c]]
        d = b - a
        u = (rv - a) @ d / max(float(d @ d), 1e-12)
        mid = rv[(u > 0.15) & (u < 0.85)]
        radii[c] = _median_or(np.linalg.norm(np.cross(mid - a, d), axis=1)
                              / max(float(np.linalg.norm(d)), 1e-12), float(radii[c]))
    body = replace(template, vert_local=np.ascontiguousarray(local), cap_radius=radii,
                   height=top - template.floor_height)

    mesh = _kept_mesh(verts, tris, tri_region, attach, Gw, Pw, s.triangle_budget,
                      int((~keep_v).sum()))
    fit = measure_fit(body, Gw, Pw, verts, trunk)
    return AvatarCharacter(name, sk, h, body, rot, trans, 1.0, ("ZYX",) * sk.num_joints,
                           description, mesh=mesh, fit=fit, model_kind=avatar.kind,
                           model_path=avatar.source, bone_names=dict(avatar.bone_names),
                           joint_nodes=tuple(int(n) for n in avatar.joint_nodes))


def _kept_mesh(verts: NDArray[np.float64], tris: NDArray[np.int32],
               tri_region: NDArray[np.int32], attach: NDArray[np.int32],
               Gw: NDArray[np.float64], Pw: NDArray[np.float64], budget: int,
               excluded: int) -> AvatarMesh:
    total = tris.shape[0]
    vs, ts, vr, vj, tr = [], [], [], [], []
    base = 0
    for r in range(B.NUM_REGIONS):
        sel = tris[tri_region == r]
        if sel.shape[0] == 0:
            continue
        share = max(MIN_REGION_TRIANGLES, int(budget * sel.shape[0] / total))
        v, t, src = cluster_decimate(verts, sel, attach.astype(np.int64), share)
        # the joint of each new vertex: the joint of the source vertices merged into it
        # (clusters never mix joints)
        joint = np.empty(v.shape[0], dtype=np.int32)
        used = src >= 0
        joint[src[used]] = attach[used]
        vs.append(v)
        ts.append(t + base)
        vr.append(np.full(v.shape[0], r, dtype=np.int32))
        vj.append(joint)
        tr.append(np.full(t.shape[0], r, dtype=np.int32))
        base += v.shape[0]
    rest = np.concatenate(vs)
    joints = np.concatenate(vj)
    local = quat.rotate(quat.conj(Gw[joints]), rest - Pw[joints])
    return AvatarMesh(joints, np.ascontiguousarray(local), np.concatenate(vr),
                      np.concatenate(ts).astype(np.int32), np.concatenate(tr), rest, total,
                      excluded)


def measure_fit(body: BodyModel, G: NDArray[np.float64], P: NDArray[np.float64],
                verts: NDArray[np.float64], trunk_tris: NDArray[np.int32]) -> MeshFit:
    """Distances from the template surface (posed with G, P) to the real head/torso mesh
    ``verts``, ``trunk_tris`` (see the module docstring)."""
    tv = B.body_world(body, G, P)
    if trunk_tris.shape[0] == 0:
        return MeshFit(float("nan"), float("nan"), 0)
    pts = np.concatenate([tv, np.einsum("sk,tkd->tsd", _SAMPLES, tv[body.tris]).reshape(-1, 3)])
    d, _, _ = closest_points(verts, trunk_tris, pts)
    return MeshFit(float(d.max()), float(d.mean()), int(d.size))
