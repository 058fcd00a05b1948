"""The MOTION section of a BVH text: its frame lines into a ``(F, C)`` value table.

Used by :func:`egonorm_core.bvh.parse_bvh` after the hierarchy and the ``Frames:`` /
``Frame Time:`` lines (whose counts it has already checked against the limits). Lines are
converted in blocks as they arrive, so memory follows the lines present, not the count
declared; lines beyond the count are the repair a killed recorder needs (see
:func:`motion_rows`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np

from .bvh_clip import BvhError
from .bvh_limits import BvhLimits, BvhWarning


def bad_number_line(toks: list[str]) -> str | None:
    """The first token of a motion line that is not a plain ASCII float, or None."""
    for t in toks:
        if not t.isascii() or "_" in t:
            return t
        try:
            float(t)
        except ValueError:
            return t
    return None


#: Rows per block of the motion table (it grows by blocks as lines arrive).
_BLOCK_ROWS = 4096


def motion_rows(lines: Iterator[tuple[int, str]], ends: list[bool], last: int, source: str,
                 nframes: int, frames_line: int, chans: list[tuple[str, ...]],
                 names: list[str], width: int, limits: BvhLimits) -> np.ndarray:
    """The ``(F, C)`` motion values; ``F`` is ``nframes`` plus complete frame lines beyond
    it (a warning). Beyond the count, a last line without its newline may be a cut write:
    it is dropped (a warning), whether or not it looks complete. Rows are converted in
    blocks of :data:`_BLOCK_ROWS` lines as they arrive (never sized by the declared count),
    so memory follows the lines actually present; an error names the first bad line."""
    ncol = sum(len(c) for c in chans)
    blocks: list[np.ndarray] = []
    rows: list[list[str]] = []        # tokens of the lines not converted yet
    row_lines: list[int] = []
    extra_first = 0
    suspect: tuple[int, str, int] | None = None  # (line, text, row index) of a bad line
    n = 0                     # rows read
    last_row = 0              # line number of the last row read

    def convert() -> None:
        if not rows:
            return
        try:
            arr = np.array([t for r in rows for t in r], dtype=np.float64).reshape(-1, ncol)
        except ValueError:
            for r, ln in zip(rows, row_lines, strict=True):
                bad = bad_number_line(r)
                if bad is not None:
                    raise BvhError(source, ln, f"expected a number, got {bad!r}") from None
            raise
        finite = np.isfinite(arr)
        if not finite.all():
            f, c = (int(x) for x in np.argwhere(~finite)[0])
            jc = int(np.searchsorted(np.cumsum([len(ch) for ch in chans]), c, side="right"))
            col = c - sum(len(ch) for ch in chans[:jc])
            raise BvhError(source, row_lines[f], f"expected a finite number, got "
                                                 f"{rows[f][c]!r} ({names[jc]} "
                                                 f"{chans[jc][col]})")
        blocks.append(arr)
        rows.clear()
        row_lines.clear()

    def beyond_error(ln: int, raw: str, index: int) -> BvhError:
        convert()  # an earlier bad line is reported first
        if index == nframes:
            return BvhError(source, ln, f"more frame lines than 'Frames: {nframes}' "
                                        f"(line {frames_line}) says")
        toks = raw.split()
        bad = bad_number_line(toks)
        return BvhError(source, ln, f"expected {ncol} values on motion line, got {len(toks)}"
                        if len(toks) != ncol else f"expected a number, got {bad!r}")

    for ln, raw in lines:
        last = ln
        toks = raw.split()
        if not toks:
            continue
        if suspect is not None:
            raise beyond_error(*suspect)
        beyond = n >= nframes
        if beyond and (len(toks) != ncol or bad_number_line(toks) is not None):
            suspect = (ln, raw, n)  # fine only as the last line, cut (no newline)
            continue
        if len(toks) != ncol:
            convert()
            raise BvhError(source, ln, f"expected {ncol} values on motion line, "
                                       f"got {len(toks)}")
        if not raw.isascii() or "_" in raw:
            bad = bad_number_line(toks)
            if bad is not None:
                convert()
                raise BvhError(source, ln, f"expected a number, got {bad!r}")
        if beyond:
            if n == nframes:
                extra_first = ln
            if n + 1 > limits.max_frames or (n + 1) * width > limits.max_values:
                convert()
                raise BvhError(source, ln, f"frame lines beyond 'Frames: {nframes}' exceed "
                                           "the limits max_frames / max_values")
        rows.append(toks)
        row_lines.append(ln)
        n += 1
        last_row = ln
        if len(rows) == _BLOCK_ROWS:
            convert()
    convert()
    if n < nframes:
        raise BvhError(source, last, f"unexpected end of file after {n} of "
                                     f"{nframes} frames ('Frames: {nframes}' on line "
                                     f"{frames_line}); file truncated?")
    cut: int | None = None
    cut_complete = not ends[0] and last == (suspect[0] if suspect else last_row)
    if suspect is not None:
        if not cut_complete:
            raise beyond_error(*suspect)
        cut = suspect[0]
    elif n > nframes and cut_complete:
        cut, n = last_row, n - 1   # no newline after the last line: it may be cut
    values = np.concatenate(blocks) if blocks else np.zeros((0, ncol))
    values = values[:n]
    if n > nframes:
        warnings.warn(f"{source}:{extra_first}: {n - nframes} complete frame line(s) beyond "
                      f"'Frames: {nframes}' (line {frames_line}) read as frames (a recording "
                      "cut before its count was updated?)", BvhWarning, stacklevel=3)
    if cut is not None:
        warnings.warn(f"{source}:{cut}: last frame line beyond 'Frames: {nframes}' has no "
                      "newline and was dropped (a recording cut mid-line?)", BvhWarning,
                      stacklevel=3)
    return values
