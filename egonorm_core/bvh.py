"""BVH (Biovision Hierarchy) text: parse, write, convert to and from :class:`Motion`.

This module is the public face; the pieces live in :mod:`.bvh_clip` (the clip type),
:mod:`.bvh_limits` (what a text may declare), :mod:`.bvh_rows` (the motion lines),
:mod:`.bvh_write` (writing, the portable layout) and :mod:`.bvh_motion` (metres/radians,
units). The parser works on text it is handed (a whole string or a stream of lines); only
:func:`read_bvh` opens a file.

Channel semantics (the ones Blender and most DCC tools use):

- a joint's rotation channels compose intrinsically in the listed order, in degrees;
- a joint's position channels (root or not) *are* its local translation and replace its
  OFFSET; an axis without a position channel keeps the OFFSET's value. three.js's
  BVHLoader instead *adds* position channels to the OFFSET, which puts the hips of the
  Bandai Namco files (whose 6 channels repeat the OFFSET on every joint) at twice their
  height. Where OFFSET is zero both readings agree; :func:`portable` writes that form.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Iterable, Iterator
from typing import TextIO

import numpy as np

from .bvh_clip import CHANNEL_NAMES, BvhClip, BvhError
from .bvh_limits import DEFAULT_LIMITS, MAX_CHANNELS_PER_JOINT, BvhLimits, BvhWarning
from .bvh_motion import (
    UnitsError,
    clip_height,
    clip_to_motion,
    motion_to_clip,
    resolve_units,
    rest_positions,
)
from .bvh_rows import motion_rows as _motion_rows
from .bvh_write import portable, write_bvh

__all__ = ["BvhError", "BvhClip", "BvhLimits", "BvhWarning", "DEFAULT_LIMITS", "UnitsError",
           "parse_bvh", "read_bvh", "write_bvh", "portable",
           "clip_to_motion", "motion_to_clip", "clip_height", "resolve_units",
           "rest_positions", "CHANNEL_NAMES"]

_CANON = {c.lower(): c for c in CHANNEL_NAMES}
_FRAMES_RE = re.compile(r"^\s*frames\s*:\s*(\S*)\s*$", re.IGNORECASE)
_FTIME_RE = re.compile(r"^\s*frame\s+time\s*:\s*(\S*)\s*$", re.IGNORECASE)


# ----------------------------------------------------------------------------- parsing

def _numbered_lines(text: str | Iterable[str], ends: list[bool], source: str,
                    max_chars: int) -> Iterator[tuple[int, str]]:
    """(1-based line number, line) pairs; a line stream's items are lines (newlines split).
    ``ends[0]`` tells, once a line is yielded, whether the text so far ends in a newline
    (the last line read is complete). A line longer than ``max_chars`` is a BvhError."""

    def too_long(n: int) -> BvhError:
        return BvhError(source, n, f"line longer than {max_chars} characters (the limit "
                                   "max_line_chars)")

    if isinstance(text, str):
        ends[0] = text.endswith("\n")
        body = text[:-1] if ends[0] else text
        start = 0
        for n in itertools.count(1):
            stop = body.find("\n", start)
            line = body[start:] if stop < 0 else body[start:stop]
            if len(line) > max_chars:
                raise too_long(n)
            yield n, line
            if stop < 0:
                return
            start = stop + 1
    n = 0
    for item in text:
        ends[0] = item.endswith("\n")
        body = item[:-1] if ends[0] else item
        for line in body.split("\n"):
            n += 1
            if len(line) > max_chars:
                raise too_long(n)
            yield n, line


def _capped_lines(fh: TextIO, max_chars: int) -> Iterator[str]:
    """The lines of an open text file, none read beyond ``max_chars`` + 1 characters (a
    longer line is then refused by :func:`_numbered_lines` before the rest is read)."""
    while True:
        line = fh.readline(max_chars + 2)
        if not line:
            return
        yield line


class _Joint:
    __slots__ = ("name", "parent", "line", "is_end", "offset", "channels")

    def __init__(self, name: str, parent: int, line: int, is_end: bool) -> None:
        self.name, self.parent, self.line, self.is_end = name, parent, line, is_end
        self.offset: tuple[float, float, float] | None = None
        self.channels: tuple[str, ...] | None = () if is_end else None


def _parse_hierarchy(lines: Iterator[tuple[int, str]], source: str,
                     limits: BvhLimits) -> tuple[list[_Joint], int]:
    """Read up to and including MOTION. Returns the joints and the MOTION line number."""
    joints: list[_Joint] = []
    stack: list[int] = []          # open joints
    pending: int | None = None     # joint whose '{' is expected next
    seen_hierarchy = False
    last = 0

    def err(line: int, msg: str) -> BvhError:
        return BvhError(source, line, msg)

    def label(j: _Joint) -> str:
        return f"End Site of {joints[j.parent].name!r}" if j.is_end else f"joint {j.name!r}"

    def what_open() -> str:
        j = joints[stack[-1]]
        return f"'}}' closing {label(j)} (opened on line {j.line})"

    def check_room(ln: int) -> None:
        if len(joints) >= limits.max_joints:
            raise err(ln, f"more than {limits.max_joints} joints (End Sites included; the "
                          "limit max_joints)")

    def check_complete(j: _Joint, ln: int, why: str) -> None:
        if j.offset is None:
            raise err(ln, f"{label(j)} (line {j.line}) has no OFFSET {why}")
        if j.channels is None:
            raise err(ln, f"{label(j)} (line {j.line}) has no CHANNELS {why}")

    for ln, raw in lines:
        last = ln
        toks = (raw.lstrip("\ufeff") if ln == 1 else raw).split()
        i = 0
        while i < len(toks):
            tok = toks[i]
            kw = tok.upper()
            if not seen_hierarchy:
                if kw != "HIERARCHY":
                    raise err(ln, f"expected HIERARCHY, got {tok!r}")
                seen_hierarchy = True
                i += 1
                continue
            if pending is not None and tok != "{":
                raise err(ln, f"expected '{{' after line {joints[pending].line}, got {tok!r}")
            if kw in ("ROOT", "JOINT"):
                rest = toks[i + 1:]
                opens = bool(rest) and rest[-1] == "{"
                name = " ".join(rest[:-1] if opens else rest)
                if not name:
                    raise err(ln, f"expected a joint name after {tok}")
                if kw == "ROOT" and joints:
                    raise err(ln, "second ROOT: only one skeleton per file is supported "
                                  f"(the first ROOT is on line {joints[0].line})")
                if kw == "JOINT" and not stack:
                    raise err(ln, "expected ROOT before any JOINT" if not joints
                              else "expected MOTION after the root's closing '}', got JOINT")
                if stack:
                    parent = joints[stack[-1]]
                    if parent.is_end:
                        raise err(ln, "an End Site cannot have children")
                    check_complete(parent, ln, "before its first child")
                check_room(ln)
                joints.append(_Joint(name, stack[-1] if stack else -1, ln, False))
                pending = len(joints) - 1
                i = len(toks) - (1 if opens else 0)
            elif kw == "END":
                if i + 1 >= len(toks) or toks[i + 1].upper() != "SITE":
                    raise err(ln, "expected 'End Site'")
                if not stack:
                    raise err(ln, "End Site outside a joint")
                parent = joints[stack[-1]]
                if parent.is_end:
                    raise err(ln, "an End Site cannot have children")
                check_complete(parent, ln, "before its End Site")
                check_room(ln)
                joints.append(_Joint("", stack[-1], ln, True))
                pending = len(joints) - 1
                i += 2
            elif tok == "{":
                if pending is None:
                    raise err(ln, "unexpected '{' (expected after ROOT, JOINT or End Site)")
                if len(stack) >= limits.max_depth:
                    raise err(ln, f"joints nested deeper than {limits.max_depth} levels "
                                  "(the limit max_depth)")
                stack.append(pending)
                pending = None
                i += 1
            elif tok == "}":
                if not stack:
                    raise err(ln, "unexpected '}': no joint is open")
                check_complete(joints[stack[-1]], ln, "at its closing '}'")
                stack.pop()
                i += 1
            elif kw == "OFFSET":
                if not stack:
                    raise err(ln, "OFFSET outside a joint")
                j = joints[stack[-1]]
                if j.offset is not None:
                    raise err(ln, f"second OFFSET in {label(j)}")
                nums = toks[i + 1:i + 4]
                try:
                    xyz = tuple(float(t) for t in nums)
                except ValueError:
                    xyz = ()
                if len(xyz) != 3 or not all(map(math.isfinite, xyz)):
                    raise err(ln, f"expected OFFSET followed by 3 finite numbers, got "
                                  f"{' '.join(toks[i:i + 4])!r}")
                j.offset = (xyz[0], xyz[1], xyz[2])
                i += 4
            elif kw == "CHANNELS":
                if not stack:
                    raise err(ln, "CHANNELS outside a joint")
                j = joints[stack[-1]]
                if j.is_end:
                    raise err(ln, "an End Site cannot have CHANNELS")
                if j.channels is not None:
                    raise err(ln, f"second CHANNELS in {label(j)}")
                count = toks[i + 1] if i + 1 < len(toks) else ""
                if not _is_count(count):
                    raise err(ln, f"expected CHANNELS followed by a count, got {count!r}")
                if len(count) > 2 or int(count) > MAX_CHANNELS_PER_JOINT:
                    raise err(ln, f"expected a CHANNELS count of 0..{MAX_CHANNELS_PER_JOINT}, "
                                  f"got {_show(count, 20)}")
                k = int(count)
                given = toks[i + 2:i + 2 + k]
                if len(given) != k:
                    raise err(ln, f"CHANNELS {k} lists {len(given)} channel names")
                chans = []
                for c in given:
                    canon = _CANON.get(c.lower())
                    if canon is None:
                        raise err(ln, f"unknown channel {c!r}: expected one of "
                                      f"{', '.join(CHANNEL_NAMES)}")
                    if canon in chans:
                        raise err(ln, f"channel {canon} listed twice")
                    chans.append(canon)
                j.channels = tuple(chans)
                i += 2 + k
            elif kw == "MOTION":
                if stack:
                    raise err(ln, f"expected {what_open()} before MOTION")
                if not joints:
                    raise err(ln, "expected ROOT before MOTION")
                if pending is not None or i + 1 != len(toks):
                    raise err(ln, "unexpected text after MOTION")
                return joints, ln
            else:
                if joints and not stack:
                    raise err(ln, f"expected MOTION after the root's closing '}}', got {tok!r}")
                raise err(ln, f"expected ROOT, JOINT, End Site, OFFSET, CHANNELS, '{{' or "
                              f"'}}', got {tok!r}")
    last = max(last, 1)
    if not seen_hierarchy:
        raise err(last, "unexpected end of file: expected HIERARCHY")
    if pending is not None:
        raise err(last, f"unexpected end of file: expected '{{' after line {joints[pending].line}")
    if stack:
        raise err(last, f"unexpected end of file in the hierarchy: expected {what_open()}")
    if not joints:
        raise err(last, "unexpected end of file: expected ROOT")
    raise err(last, "unexpected end of file: expected MOTION")


def _is_count(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _show(line: str, limit: int = 60) -> str:
    """A line for an error message, shortened."""
    text = line.strip()
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _next_nonblank(lines: Iterator[tuple[int, str]], last: int) -> tuple[int, str | None]:
    for ln, raw in lines:
        if raw.strip():
            return ln, raw
        last = ln
    return last, None


def _end_site_names(joints: list[_Joint]) -> list[str]:
    taken = {j.name for j in joints if not j.is_end}
    names = []
    for j in joints:
        if j.is_end:
            base = f"{joints[j.parent].name}_end"
            name, k = base, 1
            while name in taken:
                k += 1
                name = f"{base}{k}"
            taken.add(name)
            j.name = name
        names.append(j.name)
    return names


def parse_bvh(text: str | Iterable[str], source: str = "<string>",
              limits: BvhLimits = DEFAULT_LIMITS) -> BvhClip:
    """Parse BVH text into a :class:`BvhClip` (file units, degrees; nothing converted).

    Args:
        text: the whole file as one string, or an iterable of lines (e.g. an open text
            file; each item is one line, its trailing newline optional).
        source: name used in error messages and stored in the clip.
        limits: what the text may declare (:class:`~egonorm_core.bvh_limits.BvhLimits`);
            each count is checked before anything of its size is allocated.

    Accepted: any channel order per joint (root rotations before positions too), 0-6
    channels on any joint, position channels on non-root joints, CRLF, tabs, blank lines
    anywhere outside motion rows, ``Frames:<TAB>``, exponent notation, keywords in any case.
    Frame lines beyond the ``Frames:`` count (a recorder killed between writing a frame and
    updating its count) are read as frames, and an incomplete last line beyond the count is
    dropped, each with a :class:`~egonorm_core.bvh_limits.BvhWarning`.

    Rejected with :class:`BvhError` (message ``"source:line: what was expected"``): a second
    ROOT (only one skeleton per file; the error names the second ROOT's line), unbalanced
    braces, unknown or repeated channels, a joint without OFFSET or CHANNELS, duplicate
    joint names, a missing or bad ``Frames:``/``Frame Time:`` line, a zero, negative or
    non-finite frame time, a motion line with the wrong number of values, a non-numeric,
    NaN or infinite value, fewer frame lines than ``Frames:`` says (truncated file), other
    text after the frames, and anything beyond ``limits``.
    """
    ends = [True]
    lines = iter(_numbered_lines(text, ends, source, limits.max_line_chars))
    joints, last = _parse_hierarchy(lines, source, limits)
    names = _end_site_names(joints)
    seen: set[str] = set()
    for j in joints:
        if j.name in seen:
            raise BvhError(source, j.line, f"joint name {j.name!r} appears twice")
        seen.add(j.name)
    chans = [j.channels or () for j in joints]
    ncol = sum(len(c) for c in chans)

    ln, raw = _next_nonblank(lines, last)
    m = _FRAMES_RE.match(raw) if raw is not None else None
    if raw is None:
        raise BvhError(source, ln, "unexpected end of file: expected 'Frames: <count>'")
    if m is None or not _is_count(m.group(1)):
        raise BvhError(source, ln, f"expected 'Frames: <count>' (a non-negative integer), "
                                   f"got {_show(raw)}")
    count_text = m.group(1).lstrip("0") or "0"
    width = max(ncol, len(joints))
    if len(count_text) > 18 or int(count_text) > limits.max_frames:
        raise BvhError(source, ln, f"'Frames: {_show(count_text, 20)[1:-1]}' is more than "
                                   f"{limits.max_frames} frames (the limit max_frames)")
    nframes, frames_line = int(count_text), ln
    if nframes * width > limits.max_values:
        raise BvhError(source, ln, f"'Frames: {nframes}' x {width} values per frame is more "
                                   f"than {limits.max_values} values (the limit max_values)")
    ln, raw = _next_nonblank(lines, ln)
    if raw is None:
        raise BvhError(source, ln, "unexpected end of file: expected 'Frame Time: <seconds>'")
    m = _FTIME_RE.match(raw)
    if m is None:
        raise BvhError(source, ln, f"expected 'Frame Time: <seconds>', got {_show(raw)}")
    ft_text = m.group(1)
    try:
        frame_time = float(ft_text)
    except ValueError:
        frame_time = math.nan
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BvhError(source, ln, f"expected a positive number of seconds after 'Frame Time:', "
                                   f"got {ft_text!r}")
    if ncol == 0:
        values = np.zeros((nframes, 0))
    else:
        values = _motion_rows(lines, ends, ln, source, nframes, frames_line, chans, names,
                              width, limits)
    return BvhClip(
        names=tuple(names),
        parents=np.array([j.parent for j in joints], dtype=np.int32),
        offsets=np.array([j.offset for j in joints], dtype=np.float64).reshape(-1, 3),
        is_end=np.array([j.is_end for j in joints], dtype=np.bool_),
        channels=tuple(chans), values=values, frame_time=frame_time,
        frame_time_text=ft_text, source=source)


def read_bvh(path: str | os.PathLike[str], limits: BvhLimits = DEFAULT_LIMITS) -> BvhClip:
    """Parse the BVH file at ``path`` (UTF-8, undecodable bytes replaced).

    The clip's ``source`` (and every error message) uses the file's base name; ``limits``
    as for :func:`parse_bvh`.
    """
    with open(path, encoding="utf-8", errors="replace") as fh:
        return parse_bvh(_capped_lines(fh, limits.max_line_chars),
                         source=os.path.basename(os.fspath(path)), limits=limits)
