"""Pieces every mesh reader and writer shares: declared-size checks, plain number syntax,
text rows, polygon and strip triangulation, number formatting and the atomic file write.

Nothing here knows a file format; the format modules (``_text``, ``_ply``, ``_stl``, ``_vtk``,
``_vtp``) call these. See :mod:`symfactor_core.io` for the rules they implement.
"""

from __future__ import annotations

import os
import re
from itertools import chain
from pathlib import Path
from typing import Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..files import atomic_write
from ..limits import limit

#: A file path: ``str`` or any ``os.PathLike``.
PathLike = Union[str, "os.PathLike[str]"]


# ============================================================================ polygons
def triangulate_polygons(
    counts: ArrayLike, connectivity: ArrayLike, path: PathLike | None = None
) -> NDArray[np.int64]:
    """Split polygons into triangles as fans from their first corner.

    Parameters
    ----------
    counts : (P,) int
        Number of corners of each polygon (each >= 3).
    connectivity : (sum(counts),) int
        The corners of all polygons, one after another.
    path : path, optional
        File named in error messages.

    Returns
    -------
    (sum(counts) - 2P, 3) int64
        Polygon ``(v0, ..., vk-1)`` gives ``(v0, v1, v2), (v0, v2, v3), ...`` in order, so a
        quad ``(a, b, c, d)`` becomes ``(a, b, c), (a, c, d)``.

    Examples
    --------
    >>> triangulate_polygons([4, 3], [0, 1, 2, 3, 4, 5, 6]).tolist()
    [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    """
    k = np.asarray(counts, dtype=np.int64).ravel()
    c = np.asarray(connectivity, dtype=np.int64).ravel()
    if k.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if np.any(k < 3):
        bad = int(np.flatnonzero(k < 3)[0])
        raise MeshInputError(
            f"face {bad} has {int(k[bad])} corners; every face needs at least 3", path
        )
    if int(k.sum()) != c.size:
        raise MeshInputError(
            f"the face list is truncated: the faces need {int(k.sum())} corner indices but "
            f"{c.size} were found",
            path,
        )
    if np.all(k == 3):
        return c.reshape(-1, 3).copy()
    start = np.concatenate([[0], np.cumsum(k)[:-1]])
    n_tri = k - 2
    first = np.repeat(start, n_tri)
    # position of each triangle within its polygon: 0 .. k-3
    within = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    return np.stack([c[first], c[first + within + 1], c[first + within + 2]], axis=1)


def strips_to_triangles(
    counts: NDArray[np.int64], connectivity: NDArray[np.int64], path: PathLike | None
) -> NDArray[np.int64]:
    """Triangles of triangle strips, orientation made consistent (odd triangles flipped)."""
    if counts.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if np.any(counts < 3):
        raise MeshInputError("a triangle strip has fewer than 3 points", path)
    if int(counts.sum()) != connectivity.size:
        raise MeshInputError("the triangle-strip list is truncated", path)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_tri = counts - 2
    first = np.repeat(start, n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    a, b, c = connectivity[first + j], connectivity[first + j + 1], connectivity[first + j + 2]
    odd = (j % 2) == 1
    return np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)


# ---------------------------------------------------------------------------- declared sizes
def check_declared(
    n: int, what: str, limit_name: str, min_bytes: float, available: int, path: Path, where: str,
    unit: str = "bytes",
) -> int:
    """Check a count a file declares before anything is allocated for it.

    Parameters
    ----------
    n : int
        The declared count (vertices, faces, values...).
    what : str
        What is counted, plural ("vertices", "faces").
    limit_name : str
        The :mod:`symfactor_core.limits` name the count may not exceed (``MAX_VERTICES`` ...),
        or "" for none.
    min_bytes : float
        The fewest bytes one item can take in the file.
    available : int
        Bytes of the file left to hold the items.
    path : Path
    where : str
        Where the count is declared ("the PLY header", "POINTS"), for the message.
    unit : str
        What ``min_bytes`` and ``available`` count: "bytes", or "lines" for line-based
        text formats (OFF), for the message.

    Returns
    -------
    int
        ``n``, known to be sane.
    """
    if n < 0:
        raise MeshInputError(f"{where} declares a negative number of {what} ({n})", path)
    if limit_name:
        cap = int(limit(limit_name))
        if n > cap:
            raise MeshInputError(
                f"{where} declares {n} {what}, more than the {cap} symfactor reads (damaged "
                f"header? raise SYMFACTOR_{limit_name} if this is really intended)",
                path,
            )
    if n * min_bytes > available:
        raise MeshInputError(
            f"{where} declares {n} {what}, which need at least {int(n * min_bytes)} {unit}, but "
            f"only {available} {unit} follow (truncated file, or a wrong count)",
            path,
        )
    return n


#: Plain number syntax: what a mesh file's numbers must look like. Python's ``int`` and
#: ``float`` (and numpy's) also take ``1_0``, which no mesh format allows.
INT_TEXT = re.compile(r"[+-]?[0-9]+")
FLOAT_TEXT = re.compile(
    rb"[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)", re.I
)


def int_word(words: list[str], i: int, what: str, path: Path) -> int:
    """Word ``i`` of a header line as an int, or a MeshInputError saying which value is bad.

    Only plain decimal digits (with an optional sign) are taken, no ``1_0``.
    """
    try:
        if not INT_TEXT.fullmatch(words[i]):
            raise ValueError(words[i])
        return int(words[i])
    except (ValueError, IndexError):
        got = words[i][:40] if i < len(words) else "nothing"
        raise MeshInputError(
            f"{' '.join(words)[:60]!r}: {what} should be a whole number, got {got!r}", path
        ) from None


def is_int(text: bytes) -> bool:
    """Whether ``text`` is a plain whole number that fits int64 (no ``1_0``)."""
    if not INT_TEXT.fullmatch(text.decode("ascii", errors="replace")):
        return False
    return abs(int(text)) < 2**63


def is_float(text: bytes) -> bool:
    """Whether ``text`` is a plain decimal or exponent number, or nan/inf (no ``1_0``)."""
    return FLOAT_TEXT.fullmatch(text) is not None


def refuse_underscores(body: bytes, first_lineno: int, path: Path, what: str = "a number") -> None:
    """Refuse a ``_`` in numeric text (``1_0``), which Python and numpy would read as 10.

    Parameters
    ----------
    body : bytes
        Text that holds only numbers (and white space); ``first_lineno`` is its first line.
    first_lineno : int
    path : Path
    what : str
        What the text holds, for the message.
    """
    at = body.find(b"_")
    if at < 0:
        return
    start = body.rfind(b"\n", 0, at) + 1
    end = body.find(b"\n", at)
    line = body[start : end if end >= 0 else None].decode(errors="replace").strip()
    lineno = first_lineno + body.count(b"\n", 0, at)
    raise MeshInputError(
        f"line {lineno}: {what} is not a plain decimal "
        f"number (an underscore): {line[:60]!r}",
        path,
    )


# ---------------------------------------------------------------------------- text rows
def text_rows(body: bytes, first_lineno: int) -> tuple[list[list[bytes]], list[int] | None]:
    """Split text into rows of words, blank lines dropped.

    Parameters
    ----------
    body : bytes
        The text.
    first_lineno : int
        The 1-based line number of the first line of ``body`` in the file.

    Returns
    -------
    rows : list of list of bytes
        The words of each non-blank line.
    linenos : list of int or None
        The file line number of each row; None when no line was dropped (row i is then line
        ``first_lineno + i``).
    """
    rows = [ln.split() for ln in body.split(b"\n")]
    if all(rows):
        return rows, None
    keep = [i for i, r in enumerate(rows) if r]
    return [rows[i] for i in keep], [first_lineno + i for i in keep]


def row_lineno(i: int, first_lineno: int, linenos: list[int] | None) -> int:
    """The file line number of text row ``i`` (rows start at ``first_lineno``; ``linenos`` when rows skipped lines)."""
    return linenos[i] if linenos is not None else first_lineno + i


def rows_as_floats(
    rows: list[list[bytes]], width: int, what: str, start: int, first: int,
    linenos: list[int] | None, path: Path,
) -> NDArray[np.float64]:
    """Rows of exactly ``width`` numbers -> (len(rows), width) float64; errors name the line."""
    bad = next((i for i, r in enumerate(rows) if len(r) != width), None)
    if bad is not None:
        raise MeshInputError(
            f"line {row_lineno(start + bad, first, linenos)}: {what} should hold {width} "
            f"numbers but the line holds {len(rows[bad])} (the header's counts disagree with "
            "the content)",
            path,
        )
    try:
        flat = np.fromiter(map(float, chain.from_iterable(rows)), np.float64, width * len(rows))
    except ValueError:
        bad = next(i for i, r in enumerate(rows) if not all(is_float(t) for t in r))
        raise MeshInputError(
            f"line {row_lineno(start + bad, first, linenos)}: {what} holds something that is "
            f"not a number ({b' '.join(rows[bad]).decode(errors='replace')[:60]!r})",
            path,
        ) from None
    return flat.reshape(len(rows), width)


def rows_as_polygons(
    rows: list[list[bytes]], start: int, first: int, linenos: list[int] | None, path: Path
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows ``k i1 .. ik [anything]`` -> counts (P,), connectivity (sum counts,) int64."""
    try:
        lead = np.fromiter((int(r[0]) for r in rows), np.int64, len(rows))
    except (ValueError, OverflowError):
        bad = next(i for i, r in enumerate(rows) if not is_int(r[0]))
        raise MeshInputError(
            f"line {row_lineno(start + bad, first, linenos)}: a face should start with its "
            f"number of corners, got {rows[bad][0].decode(errors='replace')[:40]!r}",
            path,
        ) from None
    lens = np.fromiter(map(len, rows), np.int64, len(rows))
    short = np.flatnonzero((lead < 0) | (lead > lens - 1))
    if short.size:
        i = int(short[0])
        raise MeshInputError(
            f"line {row_lineno(start + i, first, linenos)}: a face announces {int(lead[i])} "
            f"corners but the line lists {int(lens[i]) - 1} numbers after the count",
            path,
        )
    if np.all(lead == lens - 1) and lead.size and np.all(lead == lead[0]):
        words = list(chain.from_iterable(rows))
        keep = np.ones(len(words), dtype=bool)
        keep[:: int(lead[0]) + 1] = False
        words = [w for w, k in zip(words, keep.tolist()) if k]
    else:
        words = list(chain.from_iterable(r[1 : 1 + k] for r, k in zip(rows, lead.tolist())))
    try:
        conn = np.fromiter(map(int, words), np.int64, len(words))
    except (ValueError, OverflowError):
        bad = next(
            i for i, (r, k) in enumerate(zip(rows, lead.tolist()))
            if not all(is_int(t) for t in r[1 : 1 + k])
        )
        raise MeshInputError(
            f"line {row_lineno(start + bad, first, linenos)}: face corners must be whole vertex "
            f"numbers, got {b' '.join(rows[bad]).decode(errors='replace')[:60]!r}",
            path,
        ) from None
    return lead, conn


#: zlib cannot compress better than about 1032:1; a block header claiming more is damaged
MAX_COMPRESSION_RATIO = 1032


def fmt_rows(prefix: str, arr: NDArray, fmt: str) -> str:
    """Every row of ``arr`` (R, C) as one text line: ``prefix`` then the C values formatted with ``fmt``."""
    if arr.shape[0] == 0:
        return ""
    row = prefix + " ".join([fmt] * arr.shape[1]) + "\n"
    return (row * arr.shape[0]) % tuple(arr.ravel().tolist())


def write_bytes_safely(path: Path, payload: bytes, overwrite: bool) -> None:
    """Write through a temporary file in the same folder; never clobber unless asked."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(payload)

    atomic_write(path, write, overwrite=overwrite, error=MeshInputError, what="mesh file")
