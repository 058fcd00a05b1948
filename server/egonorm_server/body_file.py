"""Performer body files (``BODY.toml``, written by ``egonorm calibrate-body``): read, write,
and apply to a performer whose skeleton must be the one the body was fitted on.

Format (TOML; lengths in metres)::

    [skeleton]
    joints = ["Hips", "LHipJoint", ...]   # every joint of the fitted skeleton (End Sites
                                          # as "<parent>_end"), in file order
    source = "calibration_take.bvh"       # informational: the take's file name

    [body]                                # BodyParams keys (egonorm_core.body.BodyParams)
    pelvis_width = 0.3312
    waist_front = 0.1178
    ...

    [[holds]]                             # informational: what the fit used
    hand = "right"
    place = "chest"
    seconds = 1.0
    residual_mm = 0.1

A performer is refused when its skeleton lacks a joint the file lists, or has one the file
does not (the error names the joint); joint order does not matter.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from egonorm_core.body import BodyParams
from egonorm_core.character import Character, with_body

from .errors import UserError


class BodyFileError(UserError):
    """An invalid or mismatching body file; the message names the file and the key/joint."""


@dataclass(frozen=True, slots=True)
class BodyFile:
    """A read body file: the parameters and the joint names they were fitted on."""

    params: BodyParams
    joints: tuple[str, ...]
    source: str = ""


def _toml_string(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string


def _toml_number(x: float) -> str:
    if not math.isfinite(x):
        raise ValueError(f"cannot write the non-finite number {x!r}")
    return repr(round(float(x), 6))  # a Python float repr is a valid TOML float


def format_body_file(params: BodyParams, joints: Sequence[str], source: str = "",
                     holds: Iterable[Mapping[str, Any]] = (), header: str = "") -> str:
    """The TOML text of a body file (module docstring); ``header`` lines become comments."""
    out = [f"# {line}" for line in header.splitlines()]
    out += ["[skeleton]", "joints = [" + ", ".join(_toml_string(j) for j in joints) + "]"]
    if source:
        out.append(f"source = {_toml_string(source)}")
    out += ["", "[body]"]
    for k in BodyParams.keys():
        v = getattr(params, k)
        if v is not None:
            out.append(f"{k} = {_toml_number(float(v))}")
    for h in holds:
        out += ["", "[[holds]]"]
        for k, v in h.items():
            if isinstance(v, str):
                out.append(f"{k} = {_toml_string(v)}")
            else:
                out.append(f"{k} = {_toml_number(float(v))}")
    return "\n".join(out) + "\n"


def write_body_file(path: Path, params: BodyParams, joints: Sequence[str], source: str = "",
                    holds: Iterable[Mapping[str, Any]] = (), header: str = "") -> None:
    """Write a body file (module docstring)."""
    if path.parent and not path.parent.exists():
        raise BodyFileError(f"{path}: the folder {path.parent} does not exist")
    path.write_text(format_body_file(params, joints, source, holds, header), encoding="utf-8")


def read_body_file(path: Path) -> BodyFile:
    """Read and validate a body file.

    Raises:
        BodyFileError: missing file, invalid TOML, a missing ``[skeleton] joints`` array of
            strings, or an invalid ``[body]`` key or value (the message names it).
    """
    try:
        with Path(path).open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise BodyFileError(f"{path}: no such body file") from None
    except IsADirectoryError:
        raise BodyFileError(f"{path}: is a directory, expected a body file (TOML)") from None
    except tomllib.TOMLDecodeError as e:
        raise BodyFileError(f"{path}: invalid TOML: {e}") from None
    unknown = sorted(k for k in doc if k not in ("skeleton", "body", "holds"))
    if unknown:
        raise BodyFileError(f"{path}: unknown key {unknown[0]!r}; valid keys are: skeleton, "
                            "body, holds")
    sk = doc.get("skeleton")
    joints = sk.get("joints") if isinstance(sk, dict) else None
    if not (isinstance(joints, list) and joints and all(isinstance(j, str) for j in joints)):
        raise BodyFileError(f"{path}: skeleton.joints: expected the array of joint names the "
                            "body was fitted on")
    body = doc.get("body", {})
    if not isinstance(body, dict):
        raise BodyFileError(f"{path}: body: expected a table ([body]) of body parameters")
    try:
        params = BodyParams.from_mapping(body)
    except ValueError as e:
        raise BodyFileError(f"{path}: [body]: {e}") from None
    source = sk.get("source", "") if isinstance(sk, dict) else ""
    return BodyFile(params, tuple(joints), str(source))


def check_skeleton(body: BodyFile, names: Sequence[str], where: str) -> None:
    """Refuse a skeleton (joint ``names``) other than the one the body was fitted on.

    Raises:
        BodyFileError: names the first joint one side has and the other lacks.
    """
    have = set(names)
    for j in body.joints:
        if j not in have:
            raise BodyFileError(f"{where}: the body was fitted on a skeleton with joint {j!r}, "
                                f"which the performer's skeleton ({len(names)} joints) lacks")
    listed = set(body.joints)
    for j in names:
        if j not in listed:
            raise BodyFileError(f"{where}: the performer's skeleton has joint {j!r}, which "
                                f"the skeleton the body was fitted on lacks")


def apply_body_file(character: Character, path: Path) -> Character:
    """``character`` with the body file's parameters (its skeleton checked first).

    Raises:
        BodyFileError: see :func:`read_body_file` and :func:`check_skeleton`.
    """
    body = read_body_file(path)
    check_skeleton(body, character.skeleton.names, str(path))
    try:
        return with_body(character, body.params)
    except ValueError as e:
        raise BodyFileError(f"{path}: [body]: {e}") from None
