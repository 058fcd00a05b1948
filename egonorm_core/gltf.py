"""Avatars from glTF 2.0 / VRM files: skeleton, humanoid map, rest pose and skinned mesh.

Load-time only (the file is read once; see :mod:`egonorm_core.gltf_data`). Three kinds:

- **VRM 1.0** (``VRMC_vrm`` extension): ``humanoid.humanBones`` ``{bone: {"node": i}}``;
  the model faces +Z, +Y up, metres.
- **VRM 0.x** (``VRM`` extension): ``humanoid.humanBones`` ``[{"bone", "node"}, ...]``; the
  model faces -Z, so everything is turned 180 degrees about Y on the way in
  (``(x, y, z) -> (-x, y, -z)``, a proper rotation: handedness is kept).
- **plain glTF** with a skin: the automatic humanoid map on the node names
  (:func:`egonorm_core.humanoid.find_humanoid_map`) with the same overrides as BVH; faces +Z
  as the glTF spec says.

egonorm's world is right-handed Y-up metres like glTF, so apart from the VRM 0.x turn no axis
changes. The skeleton is every skin joint and humanoid node plus the nodes between them and
their lowest common ancestor, depth-first in the file's child order. Node transforms above
that root are baked into it; node scale is baked into the offsets (uniform scale only). Joint
names are node names (empty: ``node<i>``; repeated: ``_2``, ``_3`` appended). The rest pose
is the file's node pose (a T-pose for VRM, by its spec).

The mesh is every primitive of every skinned mesh node (triangles, strips and fans),
skinned in that rest pose as glTF defines it (``sum_k w_k * jointWorld_k * IBM_k * v``, the
mesh node's own transform ignored), morph targets ignored.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quat
from .gltf_data import GltfDocument, GltfError, node_local_matrix
from .humanoid import CANONICAL, REQUIRED, HumanoidMap, HumanoidMapError, find_humanoid_map
from .skeleton import Skeleton, SkeletonError

__all__ = ["GltfAvatar", "GltfError", "read_avatar", "AVATAR_SUFFIXES"]

#: File suffixes read as avatars.
AVATAR_SUFFIXES: tuple[str, ...] = (".vrm", ".glb", ".gltf")
#: egonorm-from-file axis turn per kind (a rotation matrix).
_TURN: dict[str, NDArray[np.float64]] = {
    "vrm1": np.eye(3), "gltf": np.eye(3), "vrm0": np.diag([-1.0, 1.0, -1.0])}
_EXT_PATH = {"vrm1": "extensions.VRMC_vrm.humanoid.humanBones",
             "vrm0": "extensions.VRM.humanoid.humanBones"}


@dataclass(frozen=True, eq=False)
class GltfAvatar:
    """What an avatar file holds, in egonorm conventions (metres, Y up, facing +Z).

    Attributes:
        source: the file name as given.
        kind: ``"vrm1"``, ``"vrm0"`` or ``"gltf"``.
        skeleton: joints (offsets in metres; no End Sites).
        rest_rotations: (J, 4) local rotations of the file's rest pose.
        humanoid: canonical map (from the VRM extension, else automatic).
        bone_names: the file's humanoid bone name -> joint index, every bone it lists
            (fingers, eyes, jaw too); for plain glTF the canonical map's names.
        joint_nodes: int (J,) glTF node index of each joint.
        turn: (3, 3) rotation applied to the file's coordinates (identity or the VRM 0.x
            half turn about Y).
        vertices: (V, 3) skinned rest-pose vertex positions, metres.
        tris: int32 (T, 3) triangles (the file's winding: counter-clockwise from outside).
        skin_joints: int32 (V, K) joint indices of each vertex's influences (K = 4 x sets).
        skin_weights: (V, K) their weights, summing to 1 per vertex.
    """

    source: str
    kind: str
    skeleton: Skeleton
    rest_rotations: NDArray[np.float64]
    humanoid: HumanoidMap
    bone_names: Mapping[str, int]
    joint_nodes: NDArray[np.int64]
    turn: NDArray[np.float64]
    vertices: NDArray[np.float64]
    tris: NDArray[np.int32]
    skin_joints: NDArray[np.int32]
    skin_weights: NDArray[np.float64]
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def rest_translations(self) -> NDArray[np.float64]:
        """(J, 3) local translations of the rest pose (= the skeleton offsets), metres."""
        return self.skeleton.offsets


def _kind(doc: GltfDocument) -> str:
    ext = doc.extensions()
    if "VRMC_vrm" in ext:
        return "vrm1"
    if "VRM" in ext:
        return "vrm0"
    return "gltf"


def _human_bones(doc: GltfDocument, kind: str) -> dict[str, int]:
    """The file's humanoid bone name -> node index."""
    where = _EXT_PATH[kind]
    ext = doc.extensions()["VRMC_vrm" if kind == "vrm1" else "VRM"]
    humanoid = ext.get("humanoid") if isinstance(ext, dict) else None
    bones = humanoid.get("humanBones") if isinstance(humanoid, dict) else None
    out: dict[str, int] = {}
    if kind == "vrm1" and isinstance(bones, dict):
        items = [(k, v.get("node") if isinstance(v, dict) else None) for k, v in bones.items()]
    elif kind == "vrm0" and isinstance(bones, list):
        items = [(b.get("bone"), b.get("node")) if isinstance(b, dict) else (None, None)
                 for b in bones]
    else:
        want = "an object" if kind == "vrm1" else "a list"
        raise doc.error(f"{where}: expected {want} of humanoid bones, got {bones!r:.60}")
    n_nodes = len(doc.gltf.nodes or [])
    for name, node in items:
        if not isinstance(name, str):
            raise doc.error(f"{where}: a bone without a name ({name!r})")
        if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < n_nodes:
            raise doc.error(f"{where}.{name}: node {node!r} is not a node index "
                            f"(0..{n_nodes - 1})")
        if node in out.values():
            other = next(k for k, v in out.items() if v == node)
            raise doc.error(f"{where}: bones {other!r} and {name!r} use the same node {node}")
        out[name] = node
    missing = [c for c in CANONICAL if c in REQUIRED and c not in out]
    if missing:
        raise doc.error(f"{where} lacks required humanoid bone(s) {', '.join(missing)}")
    return out


def _world_matrices(doc: GltfDocument) -> tuple[list[NDArray[np.float64]], list[int]]:
    """World matrix and parent (-1 for roots) of every node; the node graph must be a
    forest."""
    nodes = doc.gltf.nodes or []
    parent = [-1] * len(nodes)
    for i, n in enumerate(nodes):
        for c in n.children or []:
            if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < len(nodes):
                raise doc.error(f"nodes[{i}].children: {c!r} is not a node index")
            if parent[c] >= 0 or c == i:
                raise doc.error(f"node {c} has more than one parent (the node graph must be "
                                "a forest)")
            parent[c] = i
    world: list[NDArray[np.float64] | None] = [None] * len(nodes)

    def get(i: int, depth: int = 0) -> NDArray[np.float64]:
        w = world[i]
        if w is None:
            if depth > len(nodes):
                raise doc.error(f"node {i} is part of a cycle")
            local = node_local_matrix(nodes[i])
            w = local if parent[i] < 0 else get(parent[i], depth + 1) @ local
            world[i] = w
        return w

    return [get(i) for i in range(len(nodes))], parent


def _node_name(doc: GltfDocument, i: int) -> str:
    name = (doc.gltf.nodes[i].name or "").strip()
    return name or f"node{i}"


def _skeleton_nodes(doc: GltfDocument, wanted: set[int], parent: list[int]) -> list[int]:
    """``wanted`` plus the nodes up to their lowest common ancestor, depth-first."""
    def chain(i: int) -> list[int]:
        out = []
        while i >= 0:
            out.append(i)
            i = parent[i]
        return out[::-1]

    chains = [chain(i) for i in sorted(wanted)]
    common = chains[0]
    for c in chains[1:]:
        k = 0
        while k < min(len(common), len(c)) and common[k] == c[k]:
            k += 1
        common = common[:k]
    if not common:
        raise doc.error("the skin joints and humanoid bones are not under one common node")
    root = common[-1]
    keep = {n for c in chains for n in c[c.index(root):]}
    order: list[int] = []
    stack = [root]
    while stack:
        i = stack.pop()
        order.append(i)
        kids = [c for c in (doc.gltf.nodes[i].children or []) if c in keep]
        stack.extend(reversed(kids))
    return order


def _rotation_and_scale(doc: GltfDocument, m: NDArray[np.float64], name: str
                        ) -> NDArray[np.float64]:
    a = m[:3, :3]
    s = np.linalg.norm(a, axis=0)
    if np.any(s < 1e-9) or np.linalg.det(a) <= 0:
        raise doc.error(f"node {name!r} has a zero or mirroring scale")
    if np.max(np.abs(s / s.mean() - 1.0)) > 1e-3:
        raise doc.error(f"node {name!r} has a non-uniform scale {np.round(s, 4).tolist()} "
                        "(only uniform scale is supported on skeleton nodes)")
    r = a / s[None, :]
    if np.max(np.abs(r.T @ r - np.eye(3))) > 1e-3:
        raise doc.error(f"node {name!r} has a sheared transform")
    return r


def _primitive_triangles(doc: GltfDocument, prim: Any, n: int, where: str
                         ) -> NDArray[np.int64] | None:
    mode = 4 if prim.mode is None else int(prim.mode)
    if mode not in (4, 5, 6):
        return None                      # points and lines are not a surface
    idx = (np.arange(n) if prim.indices is None
           else doc.accessor(prim.indices, where + ".indices").reshape(-1).astype(np.int64))
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise doc.error(f"{where}.indices: index {int(idx.max())} is beyond the {n} vertices")
    if mode == 4:
        return idx[: idx.size // 3 * 3].reshape(-1, 3)
    k = np.arange(max(idx.size - 2, 0))
    if mode == 5:                        # strip: every other triangle flips
        a, b = np.where(k % 2 == 0, idx[k], idx[k + 1]), np.where(k % 2 == 0, idx[k + 1], idx[k])
        return np.stack([a, b, idx[k + 2]], axis=1)
    return np.stack([np.full(k.size, idx[0]), idx[k + 1], idx[k + 2]], axis=1)


def _mesh(doc: GltfDocument, world: list[NDArray[np.float64]], joint_of_node: dict[int, int]
          ) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.int32],
                     NDArray[np.float64]]:
    verts, tris, sj, sw = [], [], [], []
    base = 0
    width = max((4 * sum(1 for k in vars(p.attributes) if k.startswith("JOINTS_")
                         and getattr(p.attributes, k) is not None)
                 for n in doc.gltf.nodes or [] if n.mesh is not None and n.skin is not None
                 for p in doc.item("meshes", n.mesh, "node.mesh").primitives), default=4)
    for ni, node in enumerate(doc.gltf.nodes or []):
        if node.mesh is None or node.skin is None:
            continue
        skin = doc.item("skins", node.skin, f"nodes[{ni}].skin")
        joints = list(skin.joints or [])
        ibm = (doc.accessor(skin.inverseBindMatrices, f"skins[{node.skin}]"
                            ".inverseBindMatrices") if skin.inverseBindMatrices is not None
               else np.repeat(np.eye(4)[None], len(joints), axis=0))
        if ibm.shape[0] < len(joints):
            raise doc.error(f"skins[{node.skin}]: {ibm.shape[0]} inverse bind matrices for "
                            f"{len(joints)} joints")
        skin_m = np.stack([world[j] @ ibm[k] for k, j in enumerate(joints)]) if joints else None
        mesh = doc.item("meshes", node.mesh, f"nodes[{ni}].mesh")
        for pi, prim in enumerate(mesh.primitives or []):
            where = f"meshes[{node.mesh}].primitives[{pi}]"
            a = prim.attributes
            if a.POSITION is None:
                raise doc.error(f"{where}: no POSITION attribute")
            pos = doc.accessor(a.POSITION, where + ".POSITION")
            t = _primitive_triangles(doc, prim, pos.shape[0], where)
            if t is None:
                continue
            sets = [k for k in ("JOINTS_0", "JOINTS_1") if getattr(a, k, None) is not None]
            if not sets or skin_m is None:
                raise doc.error(f"{where}: a skinned mesh without JOINTS_0/WEIGHTS_0")
            js = np.concatenate([doc.accessor(getattr(a, k), f"{where}.{k}")
                                 for k in sets], axis=1).astype(np.int64)
            ws = np.concatenate([doc.accessor(getattr(a, "WEIGHTS_" + k[-1]), f"{where}.WEIGHTS")
                                 for k in sets], axis=1).astype(np.float64)
            if js.shape != (pos.shape[0], 4 * len(sets)) or ws.shape != js.shape:
                raise doc.error(f"{where}: JOINTS/WEIGHTS do not match the {pos.shape[0]} "
                                "vertices")
            if js.size and (js.min() < 0 or js.max() >= len(joints)):
                raise doc.error(f"{where}.JOINTS_0: joint {int(js.max())} is beyond the "
                                f"skin's {len(joints)} joints")
            total = ws.sum(axis=1, keepdims=True)
            if np.any(total <= 1e-9):
                raise doc.error(f"{where}: a vertex has zero skin weights")
            ws = ws / total
            hom = np.concatenate([pos, np.ones((pos.shape[0], 1))], axis=1)
            skinned = np.einsum("vk,vkab,vb->va", ws, skin_m[js], hom)[:, :3]
            pad = width - js.shape[1]
            verts.append(skinned)
            tris.append(t + base)
            node_ids = np.asarray(joints, dtype=np.int64)[js]
            sj.append(np.pad(np.vectorize(joint_of_node.__getitem__)(node_ids), ((0, 0), (0, pad))))
            sw.append(np.pad(ws, ((0, 0), (0, pad))))
            base += pos.shape[0]
    if not verts:
        raise doc.error("no skinned mesh: no node has both a 'mesh' with triangles and a "
                        "'skin'")
    return (np.concatenate(verts), np.concatenate(tris).astype(np.int32),
            np.concatenate(sj).astype(np.int32), np.concatenate(sw))


def read_avatar(path: str | os.PathLike[str],
                humanoid_overrides: Mapping[str, str] | None = None) -> GltfAvatar:
    """Read an avatar file (see the module docstring).

    Args:
        path: a ``.vrm``, ``.glb`` or ``.gltf`` file.
        humanoid_overrides: canonical -> joint (node) name, for plain glTF only (a VRM's map
            comes from the file).

    Raises:
        GltfError: malformed file, no skin, a humanoid map missing required bones or
            inconsistent; one line naming the file and what is wrong.
    """
    doc = GltfDocument(path)
    kind = _kind(doc)
    if kind != "gltf" and humanoid_overrides:
        raise doc.error("humanoid overrides apply to plain glTF only: a VRM file's humanoid "
                        "map comes from its VRM extension")
    if not doc.gltf.skins:
        raise doc.error("no skin: an avatar needs a skinned mesh (glTF 'skins' is empty)")
    world, parent = _world_matrices(doc)
    bones = _human_bones(doc, kind) if kind != "gltf" else {}
    wanted = {j for s in doc.gltf.skins for j in (s.joints or [])} | set(bones.values())
    for j in wanted:
        doc.item("nodes", j, "skins[].joints")
    order = _skeleton_nodes(doc, wanted, parent)
    turn = _TURN[kind]
    names: list[str] = []
    for i in order:
        n = _node_name(doc, i)
        k = 2
        while n in names:
            n = f"{_node_name(doc, i)}_{k}"
            k += 1
        names.append(n)
    joint_of_node = {node: j for j, node in enumerate(order)}
    G = np.empty((len(order), 4))
    P = np.empty((len(order), 3))
    for j, i in enumerate(order):
        r = _rotation_and_scale(doc, world[i], names[j])
        G[j] = quat.from_matrix(turn @ r @ turn.T)
        P[j] = turn @ world[i][:3, 3]
    parents = np.array([joint_of_node.get(parent[i], -1) if j else -1
                        for j, i in enumerate(order)], dtype=np.int32)
    rest = G.copy()
    offsets = P.copy()
    for j in range(1, len(order)):
        p = parents[j]
        inv = quat.conj(G[p])
        rest[j] = quat.mul(inv, G[j])
        offsets[j] = quat.rotate(inv, P[j] - P[p])
    try:
        skel = Skeleton(tuple(names), parents, offsets)
    except SkeletonError as e:
        raise doc.error(f"skeleton: {e}") from None
    verts, tris, sj, sw = _mesh(doc, world, joint_of_node)
    verts = verts @ turn.T
    try:
        if kind == "gltf":
            humanoid = find_humanoid_map(skel, humanoid_overrides)
            bone_names = {c: j for c, j in humanoid.joints.items()}
        else:
            bone_names = {b: joint_of_node[n] for b, n in bones.items()}
            over = {c: (names[bone_names[c]] if c in bone_names else "") for c in CANONICAL}
            humanoid = find_humanoid_map(skel, over)
    except HumanoidMapError as e:
        raise doc.error(f"humanoid map: {str(e).splitlines()[0]}") from None
    return GltfAvatar(str(path), kind, skel, rest, humanoid, bone_names,
                      np.asarray(order, dtype=np.int64), turn, verts, tris, sj, sw)
