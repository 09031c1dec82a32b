"""Pose text files (TUM, KITTI) parsed at C speed, with exact nanosecond stamps.

:func:`numeric_table` is the fast path of the trajectory readers: NumPy's C ``loadtxt`` parses
the numbers, and the stamps are converted from their decimal text exactly, digit by digit, over
the whole column at once (:func:`stamps_text_to_ns`; a float64 cannot hold a 10-digit second
with nanoseconds). It returns ``None`` for anything it does not take exactly as the
line-by-line readers do (a ``#`` after data on a line, a row of another length, a token that is
not a number); the readers then parse line by line, which names the bad line.
"""

from __future__ import annotations

import io
import re
import warnings
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["euroc_table", "numeric_table", "stamps_text_to_ns"]

_COMMENT_LINE = re.compile(r"^[ \t]*#", re.MULTILINE)
_STAMP_WIDTH = 40  # characters kept of a stamp token; longer ones take the exact slow path


def _comments_only_at_line_starts(text: str) -> bool:
    """Whether every ``#`` of ``text`` opens a comment line (only blanks before it on its line)."""
    pos = text.find("#")
    while pos >= 0:
        line_start = text.rfind("\n", 0, pos) + 1
        if text[line_start:pos].strip(" \t\r"):
            return False
        line_end = text.find("\n", pos)
        if line_end < 0:
            return True
        pos = text.find("#", line_end)
    return True


def numeric_table(
    text: str, n_fields: int, *, stamps: bool
) -> tuple[NDArray[np.int64] | None, NDArray[np.float64]] | None:
    """``(stamps_ns, values)`` of a whitespace- or comma-separated table of ``n_fields`` numbers
    per line (blank lines and whole-line ``#`` comments skipped), or ``None`` when the text needs
    the line-by-line parser.

    With ``stamps`` the first column is decimal seconds, returned as exact integer nanoseconds,
    and ``values`` holds the other ``n_fields - 1`` columns; else ``stamps_ns`` is ``None`` and
    ``values`` holds every column. One pass of NumPy's C ``loadtxt`` (the stamp column read as
    text, the others as float64).
    """
    if "," in text:
        text = text.replace(",", " ")
    first = [("t", f"S{_STAMP_WIDTH}")] if stamps else [("t", "f8")]
    dtype = np.dtype(first + [(f"v{i}", "f8") for i in range(1, n_fields)])
    table = _load(text, dtype)
    if table is None:
        return None
    names = list(dtype.names or ())
    values = _float_columns(table, names if not stamps else names[1:])
    if not stamps:
        return None, values
    stamp_ns = stamps_text_to_ns(table["t"])
    if stamp_ns is None:
        return None
    return stamp_ns, values


_POW10 = 10 ** np.arange(19, dtype=np.int64)
_MAX_SECONDS = (2**63 - 1) // 1_000_000_000  # whole seconds whose nanoseconds fit an int64


def stamps_text_to_ns(column: NDArray[np.bytes_]) -> NDArray[np.int64] | None:
    """Exact integer nanoseconds of decimal seconds given as ASCII bytes (``b"1305031102.175304"``).

    Vectorized over the column: each digit is weighted by its power of ten, those before the
    point summed as seconds, up to nine after it as nanoseconds. Tokens of another form (a sign,
    an exponent, more than nine decimals, more than ten digits of seconds) are converted one by
    one with :func:`~vico.datasets.types.seconds_text_to_ns`, so every result is what the line
    parser gives. ``None`` when a token is not a stamp at all, or fills the column's width (it
    may have been cut).
    """
    from .errors import DataError
    from .types import seconds_text_to_ns

    n = column.shape[0]
    width = column.dtype.itemsize
    chars = np.frombuffer(np.ascontiguousarray(column).tobytes(), dtype=np.uint8).reshape(n, width)
    is_end = chars == 0
    length = np.where(is_end.any(axis=1), is_end.argmax(axis=1), width)
    if (length >= width).any():
        return None
    used = int(length.max()) if n else 0
    chars = chars[:, :used]
    is_digit = (chars >= ord("0")) & (chars <= ord("9"))
    is_dot = chars == ord(".")
    has_dot = is_dot.any(axis=1)
    dot = np.where(has_dot, is_dot.argmax(axis=1), length)
    decimals = np.where(has_dot, length - dot - 1, 0)
    position = np.arange(used)[None, :]
    inside = position < length[:, None]
    simple = (((is_digit | is_dot) & inside).sum(axis=1) == length) & (is_dot.sum(axis=1) <= 1)
    simple &= (is_digit & inside).any(axis=1) & (decimals <= 9) & (dot <= 10)
    digits = np.where(is_digit & inside, chars - ord("0"), 0).astype(np.int64)
    if simple.all() and (length == length[0]).all() and (dot == dot[0]).all():
        # every stamp written the same way (the usual file): one weight vector for all rows
        d, size = int(dot[0]), int(length[0])
        j = np.arange(used)
        sec_w = np.where(j < d, _POW10[np.clip(d - 1 - j, 0, 18)], 0)
        ns_w = np.where((j > d) & (j <= d + 9) & (j < size), _POW10[np.clip(9 - (j - d), 0, 18)], 0)
        uniform_seconds = digits @ sec_w
        if (uniform_seconds < _MAX_SECONDS).all():
            return uniform_seconds * 1_000_000_000 + digits @ ns_w
    # seconds: digit j weighs 10^(dot - 1 - j) for j < dot; nanoseconds: 10^(9 - (j - dot))
    # for dot < j <= dot + 9
    offset = dot[:, None] - position  # > 0 before the point
    sec_weight = np.where(offset > 0, _POW10[np.clip(offset - 1, 0, 18)], 0)
    ns_weight = np.where((offset < 0) & (offset >= -9), _POW10[np.clip(9 + offset, 0, 18)], 0)
    seconds = (digits * sec_weight).sum(axis=1)
    simple &= seconds < _MAX_SECONDS
    seconds = np.where(simple, seconds, 0)
    out = seconds * 1_000_000_000 + np.where(simple, (digits * ns_weight).sum(axis=1), 0)
    for i in np.flatnonzero(~simple):
        try:
            out[i] = seconds_text_to_ns(column[i].decode("ascii", "replace"))
        except (DataError, OverflowError):
            return None
    return out


def euroc_table(text: str) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
    """``(stamps_ns, values)`` of an EuRoC CSV: integer nanosecond stamps and the seven pose
    columns after them (``x y z qw qx qy qz``; any further columns are skipped), or ``None``
    when the line parser must read it (a row with fewer than 8 fields, a token that is not a
    number, a ``#`` after data)."""
    dtype = np.dtype([("t", "i8")] + [(f"v{i}", "f8") for i in range(1, 8)])
    table = _load(text, dtype, delimiter=",", usecols=range(8))
    if table is None:
        return None
    values = _float_columns(table, [f"v{k}" for k in range(1, 8)])
    return np.ascontiguousarray(table["t"]), values


def _load(text: str, dtype: np.dtype[Any], **options: Any) -> NDArray[Any] | None:
    """One pass of NumPy's C ``loadtxt`` into the structured ``dtype`` (whole-line ``#``
    comments and blank lines skipped), or ``None`` when the line parser must read the text:
    a ``#`` after data, a row of another length, a token that is not a number, no rows."""
    if "#" in text and not _comments_only_at_line_starts(text):
        return None  # a '#' after data: the line parser decides what it is
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            table = np.loadtxt(io.StringIO(text), comments="#", ndmin=1, dtype=dtype, **options)
    except ValueError:
        return None
    return table if table.shape[0] else None


def _float_columns(table: NDArray[Any], names: list[str]) -> NDArray[np.float64]:
    """The fields ``names`` of a structured table as one ``(rows, len(names))`` float array."""
    values = np.empty((table.shape[0], len(names)))
    for k, name in enumerate(names):
        values[:, k] = table[name]
    return values
