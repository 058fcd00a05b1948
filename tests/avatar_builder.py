"""Test avatars written with pygltflib: a known skeleton and a closed mesh of known shape.

The avatar (egonorm frame: Y up, facing +Z, left at +X, metres) is a set of closed parts,
each skinned rigidly to one bone (weight 1) except the torso, whose rings blend between the
spine bones: a UV sphere head (centre ``HEAD_CENTRE``, radius ``HEAD_R``), an elliptic
cylinder torso, cylinders for the neck and limbs (``LIMB_R``), sphere hands (``HAND_R``
centred ``HAND_OFFSET`` beyond the hand joint), box feet with their soles at y = 0, and a
hair box on a ``hair`` bone outside the humanoid (an accessory). Since every part is a
closed surface with known geometry, distances to it have known answers.

``write_avatar(path, kind)`` writes ``kind`` = ``"vrm1"`` (VRMC_vrm, GLB), ``"vrm0"``
(VRM 0.x, GLB, the model turned to face -Z as that spec has it) or ``"gltf"`` (plain glTF
JSON with an embedded buffer, an armature node scaled 0.01 holding centimetre positions and
non-identity node rotations). All three read back to the same egonorm-frame geometry.
"""

from __future__ import annotations

import base64
import math
from pathlib import Path

import numpy as np
import pygltflib as g

from egonorm_core import quat

#: joint name -> (parent, world position in metres); topological order
JOINTS: dict[str, tuple[str | None, tuple[float, float, float]]] = {
    "Hips": (None, (0.0, 0.95, 0.0)),
    "Spine": ("Hips", (0.0, 1.05, 0.0)),
    "Chest": ("Spine", (0.0, 1.20, 0.0)),
    "UpperChest": ("Chest", (0.0, 1.33, 0.0)),
    "Neck": ("UpperChest", (0.0, 1.46, 0.0)),
    "Head": ("Neck", (0.0, 1.54, 0.0)),
    "Hair": ("Head", (0.0, 1.66, -0.10)),
}
for _s, _x in (("Left", 1.0), ("Right", -1.0)):
    JOINTS |= {
        f"{_s}Shoulder": ("UpperChest", (_x * 0.04, 1.41, 0.0)),
        f"{_s}UpperArm": (f"{_s}Shoulder", (_x * 0.18, 1.41, 0.0)),
        f"{_s}LowerArm": (f"{_s}UpperArm", (_x * 0.46, 1.41, 0.0)),
        f"{_s}Hand": (f"{_s}LowerArm", (_x * 0.71, 1.41, 0.0)),
        f"{_s}IndexProximal": (f"{_s}Hand", (_x * 0.79, 1.41, 0.0)),
    }
for _s, _x in (("Left", 1.0), ("Right", -1.0)):
    JOINTS |= {
        f"{_s}UpperLeg": ("Hips", (_x * 0.09, 0.90, 0.0)),
        f"{_s}LowerLeg": (f"{_s}UpperLeg", (_x * 0.09, 0.50, 0.0)),
        f"{_s}Foot": (f"{_s}LowerLeg", (_x * 0.09, 0.09, 0.0)),
        f"{_s}Toes": (f"{_s}Foot", (_x * 0.09, 0.03, 0.13)),
    }
NAMES = tuple(JOINTS)

#: VRM bone name of each joint (every joint but the hair)
VRM_BONES = {n: n[0].lower() + n[1:] for n in NAMES if n != "Hair"}

HEAD_CENTRE = np.array([0.0, 1.63, 0.0])
HEAD_R = 0.10
TORSO_HALF = (0.15, 0.10)               # half width (x), half depth (z)
TORSO_Y = (0.84, 1.44)
NECK_R = 0.05
LIMB_R = {"UpperArm": 0.045, "LowerArm": 0.038, "UpperLeg": 0.070, "LowerLeg": 0.050}
HAND_R = 0.04
HAND_OFFSET = 0.0                       # the hand joint is the centre of its sphere
FOOT_BOX = (0.045, -0.05, 0.20, 0.0, 0.12)    # half width, z back, z front, y sole, y top
#: height of the mesh (head top above the soles)
HEIGHT = float(HEAD_CENTRE[1] + HEAD_R)


def world_positions() -> np.ndarray:
    """(J, 3) joint positions, egonorm frame, metres (``NAMES`` order)."""
    return np.array([JOINTS[n][1] for n in NAMES], dtype=np.float64)


# ------------------------------------------------------------------------------ mesh parts

def _sphere(c: np.ndarray, r: float, nu: int = 24, nv: int = 14) -> tuple[np.ndarray, list]:
    verts = [c + [0, -r, 0]]
    for i in range(1, nv):
        th = -math.pi / 2 + math.pi * i / nv
        for k in range(nu):
            ph = 2 * math.pi * k / nu
            verts.append(c + r * np.array([math.cos(th) * math.sin(ph), math.sin(th),
                                           math.cos(th) * math.cos(ph)]))
    verts.append(c + [0, r, 0])
    return np.array(verts), _tube_tris(nv - 1, nu, 1, 0, len(verts) - 1)


def _tube_tris(nrings: int, n: int, first: int, bottom: int, top: int) -> list:
    """Outward triangles of rings (ordered counter-clockwise seen from above) and two apexes."""
    tris = [(bottom, first + (k + 1) % n, first + k) for k in range(n)]
    for r in range(nrings - 1):
        lo, hi = first + r * n, first + (r + 1) * n
        for k in range(n):
            k1 = (k + 1) % n
            tris += [(lo + k, lo + k1, hi + k1), (lo + k, hi + k1, hi + k)]
    last = first + (nrings - 1) * n
    tris += [(top, last + k, last + (k + 1) % n) for k in range(n)]
    return tris


def _cylinder(a: np.ndarray, b: np.ndarray, r: float, n: int = 16, rings: int = 4,
              half: tuple[float, float] | None = None) -> tuple[np.ndarray, list]:
    """Closed (elliptic) cylinder along a -> b; ``half`` = (half x, half z) for a vertical one."""
    axis = (b - a) / np.linalg.norm(b - a)
    u = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    if half is not None:                 # vertical: u = x, v = z; rings CCW from above
        u, v = np.array([1.0, 0, 0]), np.array([0, 0, -1.0])
    verts = [a]
    for i in range(rings):
        c = a + (b - a) * i / (rings - 1)
        for k in range(n):
            ph = 2 * math.pi * k / n
            ru, rv = (half if half is not None else (r, r))
            verts.append(c + ru * math.cos(ph) * u + rv * math.sin(ph) * v)
    verts.append(b)
    return np.array(verts), _tube_tris(rings, n, 1, 0, len(verts) - 1)


def _box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, list]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    q = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (3, 7, 6, 2), (0, 4, 7, 3), (1, 2, 6, 5)]
    return v, [t for a, b, c, d in q for t in ((a, b, c), (a, c, d))]


def build_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices (V, 3), tris (T, 3), joints (V, 4), weights (V, 4))`` in the egonorm frame;
    joints index ``NAMES``."""
    P = {n: np.array(JOINTS[n][1]) for n in NAMES}
    idx = {n: i for i, n in enumerate(NAMES)}
    parts: list[tuple[np.ndarray, list, list]] = []   # verts, tris, per-vertex (j, w) lists

    def rigid(vt: tuple[np.ndarray, list], bone: str) -> None:
        parts.append((vt[0], vt[1], [[(idx[bone], 1.0)]] * len(vt[0])))

    rigid(_sphere(HEAD_CENTRE, HEAD_R), "Head")
    rigid(_box(np.array([-0.08, 1.60, -0.16]), np.array([0.08, 1.70, -0.10])), "Hair")
    tv, tt = _cylinder(np.array([0, TORSO_Y[0], 0.0]), np.array([0, TORSO_Y[1], 0.0]), 0.0,
                       n=20, rings=7, half=TORSO_HALF)
    spine = [("Hips", 0.95), ("Spine", 1.05), ("Chest", 1.20), ("UpperChest", 1.33)]
    sw = []
    for p in tv:
        y = p[1]
        k = max(i for i, (_, y0) in enumerate(spine) if y >= y0 - 1e-9) if y >= 0.95 else 0
        if k + 1 < len(spine) and y > spine[k][1]:
            t = (y - spine[k][1]) / (spine[k + 1][1] - spine[k][1])
            sw.append([(idx[spine[k][0]], 1.0 - t), (idx[spine[k + 1][0]], t)])
        else:
            sw.append([(idx[spine[k][0]], 1.0)])
    parts.append((tv, tt, sw))
    rigid(_cylinder(np.array([0, 1.40, 0.0]), np.array([0, 1.56, 0.0]), NECK_R), "Neck")
    for s in ("Left", "Right"):
        for seg, nxt in (("UpperArm", "LowerArm"), ("LowerArm", "Hand"),
                         ("UpperLeg", "LowerLeg"), ("LowerLeg", "Foot")):
            rigid(_cylinder(P[s + seg], P[s + nxt], LIMB_R[seg]), s + seg)
        d = (P[s + "Hand"] - P[s + "LowerArm"]) / np.linalg.norm(P[s + "Hand"] - P[s + "LowerArm"])
        rigid(_sphere(P[s + "Hand"] + HAND_OFFSET * d, HAND_R, 16, 10), s + "Hand")
        hw, zb, zf, y0, y1 = FOOT_BOX
        x = P[s + "Foot"][0]
        rigid(_box(np.array([x - hw, y0, zb]), np.array([x + hw, y1, zf])), s + "Foot")
    verts, tris, joints, weights = [], [], [], []
    base = 0
    for v, t, w in parts:
        verts.append(v)
        tris.append(np.asarray(t) + base)
        for infl in w:
            joints.append([j for j, _ in infl] + [0] * (4 - len(infl)))
            weights.append([x for _, x in infl] + [0.0] * (4 - len(infl)))
        base += len(v)
    return (np.concatenate(verts), np.concatenate(tris).astype(np.int32),
            np.array(joints, dtype=np.uint16), np.array(weights, dtype=np.float32))


# ------------------------------------------------------------------------------ writing

def _world_rotations(kind: str) -> np.ndarray:
    """World rotation of each joint node: identity for VRM (normalized T-pose), varied for
    plain glTF (so local axes are exercised)."""
    rots = quat.identity(len(NAMES))
    if kind == "gltf":
        rng = np.random.default_rng(7)
        for j in range(len(NAMES)):
            rots[j] = quat.from_axis_angle(rng.normal(size=3), rng.uniform(-1.2, 1.2))
    return rots


def write_avatar(path: Path, kind: str, *, drop_bone: str | None = None,
                 skin: bool = True) -> Path:
    """Write the test avatar to ``path`` (see the module docstring); ``drop_bone`` leaves a
    VRM bone out of the humanoid list, ``skin=False`` writes the mesh without a skin."""
    turn = np.diag([-1.0, 1.0, -1.0]) if kind == "vrm0" else np.eye(3)
    unit = 100.0 if kind == "gltf" else 1.0          # centimetres under a 0.01 armature
    Pw = world_positions() @ turn.T * unit
    Gw = _world_rotations(kind)
    if kind == "vrm0":
        Gw = quat.mul(np.array([0.0, 0.0, 1.0, 0.0]), Gw)
    verts, tris, joints, weights = build_mesh()
    verts = verts @ turn.T * unit
    nodes: list[g.Node] = []
    for j, n in enumerate(NAMES):
        par = JOINTS[n][0]
        if par is None:
            t, r = Pw[j], Gw[j]
        else:
            pj = NAMES.index(par)
            inv = quat.conj(Gw[pj])
            t, r = quat.rotate(inv, Pw[j] - Pw[pj]), quat.mul(inv, Gw[j])
        nodes.append(g.Node(name=n, translation=[float(x) for x in t],
                            rotation=[float(r[1]), float(r[2]), float(r[3]), float(r[0])],
                            children=[k for k, m in enumerate(NAMES) if JOINTS[m][0] == n]))
    joint_base = 0
    if kind == "gltf":
        nodes.insert(0, g.Node(name="Armature", scale=[0.01, 0.01, 0.01], children=[1]))
        for nd in nodes[1:]:
            nd.children = [c + 1 for c in nd.children]
        joint_base = 1
    mesh_node = len(nodes)
    nodes.append(g.Node(name="Body", mesh=0, skin=0 if skin else None))
    # inverse bind matrices: mesh space (file units) -> joint space
    ibm = []
    s = 0.01 if kind == "gltf" else 1.0
    for j in range(len(NAMES)):
        m = np.eye(4)
        m[:3, :3] = quat.to_matrix(Gw[j]) * s
        m[:3, 3] = Pw[j] * s
        mesh_scale = np.diag([s, s, s, 1.0])        # the mesh is in the armature's units
        ibm.append((np.linalg.inv(m) @ mesh_scale).T.reshape(-1))   # column-major
    blobs = [verts.astype(np.float32).tobytes(), tris.astype(np.uint32).tobytes(),
             joints.tobytes(), weights.tobytes(), np.array(ibm, np.float32).tobytes()]
    views, accs, off = [], [], 0
    specs = [(g.FLOAT, g.VEC3, len(verts)), (g.UNSIGNED_INT, g.SCALAR, tris.size),
             (g.UNSIGNED_SHORT, g.VEC4, len(verts)), (g.FLOAT, g.VEC4, len(verts)),
             (g.FLOAT, g.MAT4, len(NAMES))]
    for i, (blob, (ct, tp, count)) in enumerate(zip(blobs, specs, strict=True)):
        views.append(g.BufferView(buffer=0, byteOffset=off, byteLength=len(blob)))
        acc = g.Accessor(bufferView=i, componentType=ct, count=count, type=tp)
        if i == 0:
            acc.min = [float(x) for x in verts.min(axis=0)]
            acc.max = [float(x) for x in verts.max(axis=0)]
        accs.append(acc)
        off += len(blob)
    data = b"".join(blobs)
    # mesh node transform moves the mesh in space: skinned meshes must ignore it
    nodes[mesh_node].translation = [5.0, 0.0, 0.0]
    prim = g.Primitive(attributes=g.Attributes(POSITION=0, JOINTS_0=2, WEIGHTS_0=3),
                       indices=1, mode=g.TRIANGLES)
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="egonorm tests"),
        scene=0, scenes=[g.Scene(nodes=[0, mesh_node])], nodes=nodes,
        meshes=[g.Mesh(name="Body", primitives=[prim])],
        skins=[g.Skin(joints=[j + joint_base for j in range(len(NAMES))],
                      inverseBindMatrices=4, skeleton=joint_base)] if skin else [],
        accessors=accs, bufferViews=views, buffers=[g.Buffer(byteLength=len(data))])
    bones = {VRM_BONES[n]: NAMES.index(n) + joint_base for n in VRM_BONES
             if VRM_BONES[n] != drop_bone}
    if kind == "vrm1":
        gltf.extensionsUsed = ["VRMC_vrm"]
        gltf.extensions = {"VRMC_vrm": {
            "specVersion": "1.0", "meta": {"name": "egonorm test",
                                           "licenseUrl": "https://vrm.dev/licenses/1.0/",
                                           "avatarPermission": "everyone", "authors": ["t"]},
            "humanoid": {"humanBones": {b: {"node": i} for b, i in bones.items()}}}}
    elif kind == "vrm0":
        gltf.extensionsUsed = ["VRM"]
        gltf.extensions = {"VRM": {
            "specVersion": "0.0", "meta": {"title": "egonorm test"},
            "humanoid": {"humanBones": [{"bone": b, "node": i, "useDefaultValues": True}
                                        for b, i in bones.items()]}}}
    if path.suffix.lower() == ".gltf":
        gltf.buffers[0].uri = ("data:application/octet-stream;base64,"
                               + base64.b64encode(data).decode())
        path.write_text(gltf.gltf_to_json(), encoding="utf-8")
    else:
        gltf.set_binary_blob(data)
        path.write_bytes(b"".join(gltf.save_to_bytes()))
    return path
