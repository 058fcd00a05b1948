"""Character files: find, list and load avatars and performers (the I/O half of characters).

A character spec is one of

- a name of a file in ``configs/characters`` (``"ogre"``),
- a path to a ``.toml`` character file,
- a path to any ``.bvh`` file: its skeleton is the character. The calibration pose is frame 0
  when that frame looks like an upright T-pose (arms within 25 degrees of horizontal), else
  the OFFSET pose when that is upright, else frame 0 (Bandai Namco rigs lie along X in their
  OFFSET pose). The character's name is the file's stem.
- a path to an avatar file, ``.vrm`` (VRM 1.0 or 0.x), ``.glb`` or ``.gltf`` with a skin: its
  skeleton, humanoid map, rest pose and mesh (the mesh is the body surface, see
  :mod:`egonorm_core.mesh_body`); the name is the file's stem.

Character file (TOML), three forms::

    name = "ogre"                     # optional, default: the file's stem
    description = "..."               # optional
    [proportions]                     # metres; see egonorm_core.character.PROPORTION_KEYS
    height = 1.7
    [body]                            # optional BodyParams overrides
    thickness = 2.0

or::

    skeleton = "../skeletons/x.bvh"   # relative to the character file
    units = "auto"                    # "m", "cm", "mm", "inch", "auto" or metres per unit
    calibration_frame = 0             # a frame index, "auto" (default, as for .bvh) or "rest"
    [humanoid]                        # optional canonical -> joint name overrides
    leftUpperArm = "LeftArm"
    [body]

or::

    model = "../avatars/me.vrm"       # .vrm, .glb or .gltf, relative to the character file
    [mesh]                            # optional MeshBodySettings
    triangle_budget = 2000            # triangles kept of the real mesh (all regions)
    include_accessories = false       # hair, skirts, props as body surface
    accessory_weight = 0.1            # skin weight on accessory bones that leaves a vertex out
    [humanoid]                        # plain glTF only (a VRM's map is its own)
    [body]                            # overrides win over the values fitted to the mesh

Every error is a :class:`CharacterFileError` naming the file, the key and what was expected.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egonorm_core.body import BodyParams
from egonorm_core.bvh import clip_to_motion, read_bvh
from egonorm_core.bvh_clip import BvhClip
from egonorm_core.character import (
    Character,
    character_from_motion,
    character_from_proportions,
    is_upright,
    looks_like_t_pose,
)
from egonorm_core.gltf import AVATAR_SUFFIXES, GltfError, read_avatar
from egonorm_core.humanoid import CANONICAL, find_humanoid_map
from egonorm_core.mesh_body import MeshBodySettings, build_avatar_character
from egonorm_core.quat import identity
from egonorm_core.skeleton import Motion

from .paths import project_root

_TOP_KEYS = ("name", "description", "proportions", "body", "skeleton", "units",
             "calibration_frame", "humanoid", "model", "mesh")
_SKELETON_ONLY = ("units", "calibration_frame", "humanoid")


class CharacterFileError(ValueError):
    """A character spec or file is invalid; the message names the file and the key."""


def characters_dir() -> Path:
    """The repository's ``configs/characters`` directory."""
    return project_root() / "configs" / "characters"


def list_characters() -> list[str]:
    """Names (file stems) of the shipped character files, sorted."""
    d = characters_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def load_character(spec: str | Path, *, units: str | float = "auto",
                   calibration_frame: int | str | None = None) -> Character:
    """Load a character from a name, a ``.toml`` path or a ``.bvh`` path.

    Args:
        spec: see the module docstring.
        units: BVH units for a ``.bvh`` spec (ignored for TOML files, which say their own).
        calibration_frame: for a ``.bvh`` spec: a frame index, ``"rest"`` (OFFSET pose), or
            None / ``"auto"`` (the rule in the module docstring).

    Raises:
        CharacterFileError: unknown name, missing file, or invalid content (names the file
            and the key).
    """
    path = Path(spec)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return _from_bvh(path, path.stem, units, calibration_frame, None, None, "", path)
    if suffix == ".toml":
        return _from_toml(path)
    if suffix in AVATAR_SUFFIXES:
        return _from_model(path, path.stem, None, None, None, "", path)
    candidate = characters_dir() / f"{spec}.toml"
    if not candidate.is_file():
        raise CharacterFileError(
            f"unknown character {str(spec)!r}: shipped characters are "
            f"{', '.join(list_characters()) or '(none)'}; or give a path to a .toml, .bvh, "
            f".vrm, .glb or .gltf file")
    return _from_toml(candidate)


# ------------------------------------------------------------------------------ TOML

def _from_toml(path: Path) -> Character:
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise CharacterFileError(f"{path}: no such character file") from None
    except tomllib.TOMLDecodeError as e:
        raise CharacterFileError(f"{path}: invalid TOML: {e}") from e
    unknown = sorted(k for k in doc if k not in _TOP_KEYS)
    if unknown:
        raise CharacterFileError(f"{path}: unknown key(s) {', '.join(map(repr, unknown))}; "
                                 f"valid keys are: {', '.join(_TOP_KEYS)}")
    name = _string(path, doc, "name", path.stem)
    if not name:
        raise CharacterFileError(f"{path}: key 'name': expected a non-empty string")
    description = _string(path, doc, "description", "")
    body = _table(path, doc, "body")
    try:
        params = BodyParams.from_mapping(body)
    except ValueError as e:
        raise CharacterFileError(f"{path}: [body]: {e}") from e
    forms = [k for k in ("proportions", "skeleton", "model") if k in doc]
    if len(forms) != 1:
        what = ("both " if len(forms) == 2 else "") + " and ".join(forms) if forms else "neither"
        raise CharacterFileError(f"{path}: expected exactly one of 'proportions' (a table of "
                                 f"lengths in metres), 'skeleton' (a .bvh path) or 'model' (a "
                                 f".vrm/.glb/.gltf path), got {what}")
    if "mesh" in doc and "model" not in doc:
        raise CharacterFileError(f"{path}: key 'mesh' only applies to a 'model' character")
    if "model" in doc:
        not_here = [k for k in ("units", "calibration_frame") if k in doc]
        if not_here:
            raise CharacterFileError(f"{path}: key(s) {', '.join(map(repr, not_here))} do not "
                                     "apply to a 'model' character")
        model = doc["model"]
        if not isinstance(model, str) or not model.lower().endswith(AVATAR_SUFFIXES):
            raise CharacterFileError(f"{path}: key 'model': expected a path to a .vrm, .glb or "
                                     f".gltf file (relative to the character file), got "
                                     f"{model!r}")
        mesh = _table(path, doc, "mesh")
        try:
            settings = MeshBodySettings(**mesh)
        except TypeError:
            raise CharacterFileError(
                f"{path}: [mesh]: unknown key(s) "
                f"{', '.join(sorted(k for k in mesh if k not in _MESH_KEYS))}; valid keys are: "
                f"{', '.join(_MESH_KEYS)}") from None
        except ValueError as e:
            raise CharacterFileError(f"{path}: [mesh]: {e}") from None
        overrides = _humanoid_table(path, doc)
        return _from_model((path.parent / model).resolve(), name, overrides or None, params,
                           settings, description, path)
    has_p = "proportions" in doc
    if has_p:
        extra = [k for k in _SKELETON_ONLY if k in doc]
        if extra:
            raise CharacterFileError(f"{path}: key(s) {', '.join(map(repr, extra))} only apply "
                                     "to a 'skeleton' character, not to 'proportions'")
        props = _table(path, doc, "proportions")
        try:
            return character_from_proportions(name, props, params, description)
        except ValueError as e:
            raise CharacterFileError(f"{path}: [proportions]: {e}") from e
    skel = doc["skeleton"]
    if not isinstance(skel, str) or not skel.lower().endswith(".bvh"):
        raise CharacterFileError(f"{path}: key 'skeleton': expected a path to a .bvh file "
                                 f"(relative to the character file), got {skel!r}")
    bvh_path = (path.parent / skel).resolve()
    u = doc.get("units", "auto")
    if isinstance(u, bool) or not isinstance(u, str | int | float):
        raise CharacterFileError(f"{path}: key 'units': expected 'm', 'cm', 'mm', 'inch', "
                                 f"'auto' or metres per file unit, got {u!r}")
    cf = doc.get("calibration_frame", "auto")
    if isinstance(cf, bool) or not (isinstance(cf, int) or cf in ("auto", "rest")):
        raise CharacterFileError(f"{path}: key 'calibration_frame': expected a frame index, "
                                 f"'auto' or 'rest', got {cf!r}")
    overrides = _humanoid_table(path, doc)
    return _from_bvh(bvh_path, name, u, cf, overrides, params, description, path)


_MESH_KEYS = ("triangle_budget", "include_accessories", "accessory_weight")


def _humanoid_table(path: Path, doc: Mapping[str, Any]) -> dict[str, str]:
    overrides = _table(path, doc, "humanoid")
    for k, v in overrides.items():
        if k not in CANONICAL:
            raise CharacterFileError(f"{path}: [humanoid] key {k!r}: not a canonical joint; "
                                     f"valid: {', '.join(CANONICAL)}")
        if not isinstance(v, str):
            raise CharacterFileError(f"{path}: [humanoid] key {k!r}: expected a joint name "
                                     f"(string), got {v!r}")
    return overrides


def _from_model(model_path: Path, name: str, overrides: Mapping[str, str] | None,
                params: BodyParams | None, settings: MeshBodySettings | None,
                description: str, where: Path) -> Character:
    ctx = "" if where == model_path else f"{where}: model "
    try:
        avatar = read_avatar(model_path, overrides)
        return build_avatar_character(name, avatar, settings, params, description)
    except GltfError as e:
        raise CharacterFileError(f"{ctx}{e}") from None
    except ValueError as e:
        raise CharacterFileError(f"{ctx}{model_path}: {e}") from None


def _string(path: Path, doc: Mapping[str, Any], key: str, default: str) -> str:
    v = doc.get(key, default)
    if not isinstance(v, str):
        raise CharacterFileError(f"{path}: key {key!r}: expected a string, got {v!r}")
    return v


def _table(path: Path, doc: Mapping[str, Any], key: str) -> dict[str, Any]:
    v = doc.get(key, {})
    if not isinstance(v, dict):
        raise CharacterFileError(f"{path}: key {key!r}: expected a table ([{key}]), got {v!r}")
    return v


# ------------------------------------------------------------------------------ BVH

def _rotation_orders(clip: BvhClip) -> tuple[str, ...]:
    out = []
    for chans in clip.channels:
        axes = "".join(c[0] for c in chans if c.endswith("rotation"))
        out.append(axes + "".join(a for a in "XYZ" if a not in axes) if axes else "ZYX")
    return tuple(out)


def choose_calibration_frame(motion: Motion, humanoid_overrides: Mapping[str, str] | None = None
                             ) -> int | None:
    """The automatic calibration pose: 0 if frame 0 is a T-pose, else None (the OFFSET pose)
    if that is upright, else 0."""
    sk = motion.skeleton
    humanoid = find_humanoid_map(sk, humanoid_overrides)
    if motion.num_frames and looks_like_t_pose(sk, humanoid, motion.rotations[0],
                                               motion.translations[0]):
        return 0
    if is_upright(sk, humanoid, identity(sk.num_joints), sk.offsets) or not motion.num_frames:
        return None
    return 0


def performer_from_clip(clip: BvhClip, units: str | float = "auto",
                        calibration_frame: int | str | None = None, *, name: str | None = None,
                        humanoid_overrides: Mapping[str, str] | None = None) -> Character:
    """A character (usually the performer) from an already parsed clip.

    ``units`` and ``calibration_frame`` as in :func:`load_character`; ``name`` defaults to
    the clip's source. Errors are :class:`CharacterFileError` prefixed with the clip's source.
    """
    try:
        motion, scale, _reason = clip_to_motion(clip, units)
        frame = _calibration(motion, calibration_frame, humanoid_overrides)
        return character_from_motion(name or clip.source, motion, scale, frame,
                                     humanoid_overrides, None, _rotation_orders(clip))
    except ValueError as e:
        raise CharacterFileError(f"{clip.source}: {e}") from e


def calibration_pose(clip: BvhClip, units: str | float = "auto",
                     calibration_frame: int | str | None = None
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The raw calibration frame (local (J, 4) rotations, (J, 3) translations in metres, the
    root where it stands) that :func:`performer_from_clip` calibrates on."""
    motion, _scale, _reason = clip_to_motion(clip, units)
    frame = _calibration(motion, calibration_frame, None)
    if frame is None:
        return identity(motion.skeleton.num_joints), motion.skeleton.offsets.copy()
    return motion.rotations[frame].copy(), motion.translations[frame].copy()


def _calibration(motion: Motion, calibration: int | str | None,
                 overrides: Mapping[str, str] | None) -> int | None:
    if calibration is None or calibration == "auto":
        return choose_calibration_frame(motion, overrides)
    if calibration == "rest":
        return None
    if isinstance(calibration, int) and not isinstance(calibration, bool):
        return calibration
    raise ValueError(f"calibration_frame: expected a frame index, 'auto' or 'rest', "
                     f"got {calibration!r}")


def _from_bvh(bvh_path: Path, name: str, units: str | float, calibration: int | str | None,
              overrides: Mapping[str, str] | None, params: BodyParams | None,
              description: str, where: Path) -> Character:
    ctx = f"{where}" if where == bvh_path else f"{where}: skeleton {bvh_path}"
    if not bvh_path.is_file():
        raise CharacterFileError(f"{ctx}: no such BVH file")
    try:
        clip = read_bvh(bvh_path)
        motion, scale, _reason = clip_to_motion(clip, units)
        frame = _calibration(motion, calibration, overrides)
        return character_from_motion(name, motion, scale, frame, overrides, params,
                                     _rotation_orders(clip), description)
    except ValueError as e:
        raise CharacterFileError(f"{ctx}: {e}") from e
