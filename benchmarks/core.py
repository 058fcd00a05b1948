"""Per-frame cost of each method (median and p99 per avatar-frame: onto 8 avatars, the
time of one RetargeterGroup step, which encodes the performer once, divided by 8), the
ratio of the jitted egocentric core against the plain-numpy reference, and the warm-up
time with a cold and a warm numba cache.

The 31-joint CMU skeleton is the bundled demo clip; the 100-joint Reallusion CC skeleton
comes from ../shared/mocap (skipped with a note when absent).

Mesh-surface avatar (``kind = "mesh_avatar"``): the test VRM of ``tests/avatar_builder.py``
(written to a temporary file; skipped with a note outside a checkout) with its body fitted to
its mesh at the default triangle budget, against the same skeleton with the plain template
body (the capsule body model), one avatar, egonorm, in the same run; and the cost of posing
its kept (decimated) real mesh per frame (``place_vertices_into``), which the core does not
need per frame.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.stats import summary_us, table
from egonorm_core.body import body_world
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.egocentric_ref import decode_ref, encode_ref
from egonorm_core.methods import METHODS, MethodSettings
from egonorm_core.retarget import Retargeter, RetargeterGroup

REPO = Path(__file__).resolve().parents[1]
CMU = REPO / "egonorm_core" / "data" / "cmu_143_35_macarena.bvh"
CC = REPO.parent / "shared" / "mocap" / "cmucc_02_10_wash_self.bvh"
AVATARS_8 = ["adult", "child", "giant", "longarms", "shortarms", "ogre", "slim"]


def _load(path: Path):
    from egonorm_server.characters import performer_from_clip

    clip = read_bvh(path)
    motion, _, _ = clip_to_motion(clip)
    return motion, performer_from_clip(clip, "auto", None, name=path.stem)


def _time_steps(rts: list[Retargeter], motion, frames: int, start: int = 0) -> np.ndarray:
    """Time of each step [ns] over ``frames`` consecutive frames of the clip from ``start``."""
    rot = np.ascontiguousarray(motion.rotations)
    trans = np.ascontiguousarray(motion.translations)
    out = np.empty(frames * len(rts), dtype=np.int64)
    i = 0
    clock = time.perf_counter_ns
    for f in range(frames):
        k = (start + f) % motion.num_frames
        for rt in rts:
            t0 = clock()
            rt.step(rot[k], trans[k])
            out[i] = clock() - t0
            i += 1
    return out


def _time_group(group: RetargeterGroup, motion, frames: int) -> np.ndarray:
    """Per avatar-frame time of a group step (the step's time divided by the avatars)."""
    rot = np.ascontiguousarray(motion.rotations)
    trans = np.ascontiguousarray(motion.translations)
    out = np.empty(frames, dtype=np.int64)
    n = len(group.retargeters)
    clock = time.perf_counter_ns
    for f in range(frames):
        k = f % motion.num_frames
        t0 = clock()
        group.step(rot[k], trans[k])
        out[f] = (clock() - t0) // n
    return out


def _time_reference(rt: Retargeter, motion, frames: int) -> np.ndarray:
    """Plain-numpy encode + decode of the four effectors (no IK), per frame."""
    a = rt.tables.arrays  # type: ignore[union-attr]
    perf, tgt = rt.source, rt.target
    caps_s, caps_t = a["src_capj"], a["tgt_capj"]
    inv = {int(j): n for n, j in perf.humanoid.joints.items()}
    s = rt.settings
    out = []
    for f in range(frames):
        k = (f * 37) % motion.num_frames
        rt.step(motion.rotations[k], motion.translations[k])
        G, P = rt.source_world
        Gt, Pt = rt.pose.world_rotations, rt.pose.world_positions
        t0 = time.perf_counter_ns()
        vs = body_world(perf.body, G, P)
        vt = body_world(tgt.body, Gt, Pt)
        for e in range(4):
            n = a["ncomp"][e]
            comps = np.stack([a["ctype"][e, :n], a["cidx"][e, :n]], 1)
            paths = []
            for c in range(n):
                segs = a["seg_s"][a["pseg"][e, c, : a["plen"][e, c] - 1]]
                paths.append([int(segs[0, 0])] + [int(x[1]) for x in segs])
            enc = encode_ref(e, G, P, vs, perf.body.tris, caps_s, a["cap_r_s"],
                             perf.body.floor_height, int(a["limbs_s"][e, 2]), a["eff_r_s"][e],
                             comps, paths, s.importance_power, s.proximity_eps,
                             s.orientation_floor, s.tau_floor, s.surface_gap,
                             segment=a["effseg_s"][e], cap_off=a["capoff_s"])
            paths_t = [[tgt.humanoid.index(inv[j]) for j in p] for p in paths]
            decode_ref(enc, Gt, Pt, a["fcorr"], vt, tgt.body.tris, caps_t, a["cap_r_t"],
                       tgt.body.floor_height, int(a["limbs_t"][e, 2]), comps, paths_t, True,
                       s.tau_floor, a["eff_r_t"][e], segment=a["effseg_t"][e],
                       src_length=float(a["effseg_s"][e, 3]), cap_off=a["capoff_t"])
        out.append(time.perf_counter_ns() - t0)
    return np.array(out)


_WARMUP_SNIPPET = """
import time, json
t0 = time.perf_counter()
from egonorm_core.bvh import read_bvh, clip_to_motion
from egonorm_core.retarget import Retargeter, RetargeterGroup
from egonorm_server.characters import load_character, performer_from_clip
clip = read_bvh({path!r})
perf = performer_from_clip(clip, "auto", None, name="p")
t1 = time.perf_counter()
for m in ("egonorm", "copy"):
    Retargeter(perf, load_character("child"), m).warmup()
t2 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "warmup_s": t2 - t1, "total_s": t2 - t0}}))
"""


def _warmup_times() -> list[dict[str, Any]]:
    """Warm-up in fresh processes: an empty numba cache (cold), then the filled one (warm)."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            res = subprocess.run([sys.executable, "-c", _WARMUP_SNIPPET.format(path=str(CMU))],
                                 env=env, capture_output=True, text=True, check=True)
            rec = json.loads(res.stdout.strip().splitlines()[-1])
            out.append({"kind": "warmup", "cache": label, **rec})
    return out


def _mesh_avatar(frames: int, stream: Any) -> list[dict[str, Any]]:
    """The ``mesh_avatar`` records (see the module docstring)."""
    import importlib.util

    from egonorm_server.characters import load_character

    from egonorm_core.body import build_body_model, place_vertices_into
    from egonorm_core.character import Character

    builder = REPO / "tests" / "avatar_builder.py"
    if not builder.is_file():
        print(f"note: {builder} not found (not a checkout): mesh avatar row skipped",
              file=stream)
        return []
    spec = importlib.util.spec_from_file_location("avatar_builder", builder)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    motion, perf = _load(CMU)
    with tempfile.TemporaryDirectory() as d:
        mesh_char = load_character(mod.write_avatar(Path(d) / "bench.vrm", "vrm1"))
    G0, P0 = mesh_char.rest_world()
    plain = Character(mesh_char.name + "-capsules", mesh_char.skeleton, mesh_char.humanoid,
                      build_body_model(mesh_char.skeleton, mesh_char.humanoid, G0, P0),
                      mesh_char.rest_rotations, mesh_char.rest_translations)
    out: list[dict[str, Any]] = []
    for label, ch in (("capsule body", plain), ("mesh-fitted body", mesh_char)):
        rt = Retargeter(perf, ch, "egonorm")
        rt.warmup()
        _time_steps([rt], motion, 20)
        out.append({"kind": "mesh_avatar", "body": label, "method": "egonorm",
                    "skeleton": "cmu31", "avatar_joints": ch.skeleton.num_joints,
                    **summary_us(_time_steps([rt], motion, frames))})
    mesh = getattr(mesh_char, "mesh", None)
    assert mesh is not None
    rt = Retargeter(perf, mesh_char, "egonorm")
    buf = np.empty((mesh.vert_joint.shape[0], 3))
    samples = np.empty(frames, dtype=np.int64)
    for f in range(frames):
        pose = rt.step(motion.rotations[f % motion.num_frames],
                       motion.translations[f % motion.num_frames])
        t0 = time.perf_counter_ns()
        place_vertices_into(mesh.vert_joint, mesh.vert_local, pose.world_rotations,
                            pose.world_positions, buf)
        samples[f] = time.perf_counter_ns() - t0
    out.append({"kind": "mesh_avatar", "body": "pose kept real mesh", "method": "-",
                "skeleton": "cmu31", "vertices": int(mesh.vert_joint.shape[0]),
                "triangles": int(mesh.tris.shape[0]), **summary_us(samples)})
    print(table(out, [("body", "mesh avatar", ""), ("method", "method", ""),
                      ("median_us", "median us", ".1f"), ("p99_us", "p99 us", ".1f")]),
          file=stream)
    return out


#: egonorm with parts switched off (CMU skeleton onto ``child``): what each part costs
VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("full (defaults)", {}),
    ("point effectors (effector_segments = false)", {"effector_segments": False}),
    ("no penetration/reach or swivel relaxation", {"penetration_relax": False,
                                                    "swivel_relax": False}),
    ("no extra right-hand sweep (sweep = false)", {"sweep": False}),
)


def _variants(frames: int, stream: Any) -> list[dict[str, Any]]:
    """Median step of each :data:`VARIANTS` entry, timed in turns (the same machine state
    for all) that go through the clip (the frames the step table times), CMU skeleton onto
    one ``child``."""
    from egonorm_server.characters import load_character

    motion, perf = _load(CMU)
    child = load_character("child")
    rts = {name: Retargeter(perf, child, "egonorm", MethodSettings(**kw))
           for name, kw in VARIANTS}
    for rt in rts.values():
        rt.warmup()
        _time_steps([rt], motion, 20)
    samples: dict[str, list[np.ndarray]] = {name: [] for name in rts}
    turn = max(frames // 5, 10)
    for i in range(5):
        # each turn continues through the clip: the variants see the frames the table sees
        for name, rt in rts.items():
            samples[name].append(_time_steps([rt], motion, turn, start=i * turn))
    out = [{"kind": "variant", "variant": name, **summary_us(np.concatenate(v))}
           for name, v in samples.items()]
    print(table(out, [("variant", "egonorm, cmu31 -> child", ""),
                      ("median_us", "median us", ".1f"), ("p99_us", "p99 us", ".1f")]),
          file=stream)
    return out


def run(quick: bool = False, json_path: str | None = None, pin_cpu: int | None = 0,
        stream: Any = None) -> list[dict[str, Any]]:
    """Run the benchmark; returns (and optionally writes) the records."""
    stream = stream or sys.stdout
    if pin_cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {pin_cpu})
        except OSError:
            pass
    frames = 150 if quick else 1000
    ref_frames = 3 if quick else 20
    from egonorm_server.characters import load_character

    skeletons = [("cmu31", CMU)]
    if CC.exists():
        skeletons.append(("cc100", CC))
    else:
        print(f"note: {CC.name} not found (../shared/mocap absent): 100-joint CC skeleton "
              "skipped", file=stream)
    avatars = {name: load_character(name) for name in AVATARS_8}
    records: list[dict[str, Any]] = []
    for label, path in skeletons:
        motion, perf = _load(path)
        for method in METHODS:
            for n_av in (1, 8):
                chars = [avatars["child"]] if n_av == 1 else [*avatars.values(), perf]
                if n_av == 1:
                    rts = [Retargeter(perf, chars[0], method)]
                    rts[0].warmup()
                    _time_steps(rts, motion, 20)  # settle caches
                    samples = _time_steps(rts, motion, frames)
                else:
                    # one performer onto 8 avatars: the encoding is shared (RetargeterGroup)
                    group = RetargeterGroup(perf, [(c, method) for c in chars])
                    group.warmup()
                    rts = group.retargeters
                    _time_group(group, motion, 20)
                    samples = _time_group(group, motion, frames)
                rec: dict[str, Any] = {"kind": "step", "method": method, "skeleton": label,
                                       "joints": perf.skeleton.num_joints, "avatars": n_av,
                                       **summary_us(samples)}
                if method == "egonorm" and n_av == 1:
                    ref = summary_us(_time_reference(rts[0], motion, ref_frames))
                    rec["numpy_reference_median_us"] = ref["median_us"]
                    rec["speedup_vs_numpy_reference"] = ref["median_us"] / rec["median_us"]
                records.append(rec)
    records.extend(_variants(frames, stream))
    records.extend(_mesh_avatar(frames, stream))
    records.extend(_warmup_times())
    steps = [r for r in records if r["kind"] == "step"]
    print(table(steps, [("method", "method", ""), ("skeleton", "skeleton", ""),
                        ("avatars", "avatars", "d"), ("median_us", "median us", ".1f"),
                        ("p99_us", "p99 us", ".1f"),
                        ("speedup_vs_numpy_reference", "x numpy ref", ".0f")]), file=stream)
    for r in records:
        if r["kind"] == "warmup":
            print(f"warm-up ({r['cache']} numba cache): {r['warmup_s']:.2f} s kernels, "
                  f"{r['total_s']:.2f} s with imports", file=stream)
    if json_path:
        Path(json_path).write_text(json.dumps(records, indent=1))
        print(f"wrote {json_path}", file=stream)
    return records
