"""OBJ and OFF: the line-based text formats (reading and writing).

OBJ: ``v`` and ``f`` lines (negative, relative indices and ``v/vt/vn`` corners allowed; every
other line is ignored). OFF: ASCII OFF, COFF, NOFF with their declared counts checked. See
:mod:`symfactor_core.io` for the rules.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import MeshInputError
from ._common import (
    check_declared,
    fmt_rows,
    int_word,
    is_float,
    is_int,
    refuse_underscores,
    row_lineno,
    rows_as_floats,
    rows_as_polygons,
    text_rows,
    triangulate_polygons,
)

# ---------------------------------------------------------------------------- OBJ
_OBJ_V = re.compile(rb"^[ \t]*v[ \t]+([^\r\n#]*)", re.M)  # every "v " line, up to a comment
_OBJ_F = re.compile(rb"^[ \t]*f[ \t]+([^\r\n#]*)", re.M)
_OBJ_BARE_F = re.compile(rb"^[ \t]*f[ \t]*(?:#[^\n]*)?\r?$", re.M)  # "f" and no corners


def _obj_lineno(raw: bytes, pos: int) -> int:
    return raw.count(b"\n", 0, pos) + 1


def _read_obj_fast(raw: bytes) -> tuple[NDArray, NDArray] | None:
    """Vectorised reading of the common case: 'v x y z' and 'f a b c' lines, positive indices.

    Returns None whenever the file is not that simple; the general parser then reads it.
    """
    split = raw.splitlines()
    if not split:
        return None
    width = max(map(len, split))
    if width > 200 or width * len(split) > 8 * len(raw) + (1 << 20):  # keep the array small
        return None
    lines = np.array(split)
    if lines.dtype.itemsize < 2:
        return None
    head = lines.view(np.uint8).reshape(lines.size, -1)[:, :2]
    first, second = head[:, 0], head[:, 1]
    is_v = (first == ord("v")) & (second == ord(" "))
    is_f = (first == ord("f")) & (second == ord(" "))
    other = np.isin(first, list(b"#ogslumpc\0")) | (
        (first == ord("v")) & np.isin(second, list(b"tnp"))  # vt, vn, vp
    )
    if not np.all(is_v | is_f | other):
        return None  # leading whitespace, tabs, bare 'f' lines or unusual statements
    vtext = b" ".join(lines[is_v].tolist())
    if b"_" in vtext:  # "1_0": the general parser names the line
        return None
    vtok = vtext.split()
    ftext = b" ".join(lines[is_f].tolist())
    nv, nf = int(is_v.sum()), int(is_f.sum())
    if len(vtok) != 4 * nv or b"-" in ftext or b"#" in ftext or b"_" in ftext:
        return None
    ftok = ftext.split()
    if len(ftok) != 4 * nf:
        return None
    try:
        v = np.array(vtok, dtype="S").reshape(nv, 4)[:, 1:].astype(np.float64)
        corners = np.array(ftok, dtype="S").reshape(nf, 4)[:, 1:]
        if b"/" in ftext:
            corners = np.char.partition(corners, b"/")[..., 0]
        f = corners.astype(np.int64)
    except (ValueError, OverflowError):
        return None
    if f.size and f.min() < 1:
        return None
    return v, f - 1


def read_obj(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """OBJ text -> vertices (N, 3) float64 mm, triangles (F, 3) int64 (0-based)."""
    if b"\0" in raw[:4096]:
        raise MeshInputError("is a binary file, not a text OBJ file", path)
    fast = _read_obj_fast(raw)
    if fast is not None:
        return fast
    bare = _OBJ_BARE_F.search(raw)
    if bare is not None:
        raise MeshInputError(
            f"line {_obj_lineno(raw, bare.start())}: a face line 'f' lists no corners; a face "
            "needs at least 3",
            path,
        )
    vm = list(_OBJ_V.finditer(raw))
    vertices = _obj_vertices(raw, vm, path)
    # faces: "f 1 2 3", "f 1/1 2/2 3/3", "f 1//1 ..."; only the vertex number counts
    fm = list(_OBJ_F.finditer(raw))
    check_declared(len(fm), "faces", "MAX_FACES", 0, 0, path, "the file")
    ftok = [m.group(1).split() for m in fm]
    counts = np.array([len(t) for t in ftok], dtype=np.int64)
    if counts.size and counts.min() < 3:
        i = int(np.argmin(counts))
        raise MeshInputError(
            f"line {_obj_lineno(raw, fm[i].start())}: a face needs at least 3 corners, got "
            f"{fm[i].group(0).decode(errors='replace').strip()[:60]!r}",
            path,
        )
    ctext = re.sub(rb"/\S*", b"", b" ".join(m.group(1) for m in fm))
    corners = ctext.split()
    try:
        if b"_" in ctext:  # "1_0", which numpy would read as 10
            raise ValueError("an underscore in a vertex number")
        conn = np.array(corners, dtype="S").astype(np.int64) if corners else np.zeros(0, np.int64)
    except (ValueError, OverflowError) as exc:
        bad = next(i for i, t in enumerate(ftok) if not all(is_int(c.split(b"/", 1)[0]) for c in t))
        raise MeshInputError(
            f"line {_obj_lineno(raw, fm[bad].start())}: face corners must be vertex numbers, got "
            f"{fm[bad].group(0).decode(errors='replace').strip()[:60]!r}",
            path,
        ) from exc
    if conn.size and np.any(conn == 0):
        i = int(np.repeat(np.arange(counts.size), counts)[np.flatnonzero(conn == 0)[0]])
        raise MeshInputError(
            f"line {_obj_lineno(raw, fm[i].start())}: OBJ vertex numbers start at 1, found 0", path
        )
    if conn.size and conn.min() < 0:  # negative = relative to the last vertex defined so far
        vpos = np.array([m.start() for m in vm], dtype=np.int64)
        nv_before = np.searchsorted(vpos, np.array([m.start() for m in fm], dtype=np.int64))
        rel = np.repeat(nv_before, counts)
        conn = np.where(conn > 0, conn - 1, rel + conn)
    else:
        conn = conn - 1
    return vertices, triangulate_polygons(counts, conn, path)


def _obj_vertices(raw: bytes, vm: list[re.Match], path: Path) -> NDArray[np.float64]:
    """The positions of the ``v`` lines ``vm`` -> (N, 3) float64.

    A ``v`` line holds 3 numbers (x y z), 4 (x y z w) or 6 (x y z r g b, the common colour
    extension); every field must be a plain number. Anything else is an error naming the line.
    """
    toks = [m.group(1).split() for m in vm]
    bad = next((i for i, t in enumerate(toks) if len(t) not in (3, 4, 6)), None)
    if bad is None:
        bad = next((i for i, t in enumerate(toks) if any(b"_" in w for w in t)), None)
    if bad is None:
        check_declared(len(vm), "vertices", "MAX_VERTICES", 0, 0, path, "the file")
        rows = toks if all(len(t) == 3 for t in toks) else [t[:3] for t in toks]
        extra = [w for t in toks for w in t[3:]]
        try:
            if extra:
                np.array(extra, dtype="S").astype(np.float64)
            return np.array(rows, dtype="S").astype(np.float64).reshape(-1, 3)
        except (ValueError, OverflowError):
            bad = next(i for i, t in enumerate(toks) if not all(is_float(w) for w in t))
    text = vm[bad].group(0).decode(errors="replace").strip()
    raise MeshInputError(
        f"line {_obj_lineno(raw, vm[bad].start())}: a vertex line needs x, y and z as plain "
        f"numbers, optionally with w or r g b (3, 4 or 6 numbers), got {text[:60]!r}",
        path,
    )


# ---------------------------------------------------------------------------- OFF
_OFF_HEADER = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF$")


def read_off(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """ASCII OFF -> vertices (N, 3) float64 mm, triangles (F, 3) int64.

    Exactly the declared numbers of vertex and face lines must follow the counts line.
    """
    if b"\0" in raw[:4096]:
        raise MeshInputError("binary OFF is not supported; save it as ASCII OFF, PLY or OBJ", path)
    body = re.sub(rb"#[^\n]*", b"", raw)  # comments (line numbers are kept)
    refuse_underscores(body, 1, path, "an OFF value")
    rows, linenos = text_rows(body, 1)
    if not rows:
        raise MeshInputError("holds only comments and blank lines, no OFF data", path)
    first = [w.decode("ascii", errors="replace") for w in rows[0]]
    m = _OFF_HEADER.match(first[0])
    if m is None:
        raise MeshInputError(
            f"is not an OFF file: the first line should be 'OFF', got {first[0][:40]!r}", path
        )
    if m.group(4) or m.group(5):
        raise MeshInputError("4D and nD OFF files are not supported; use 3D OFF", path)
    if len(first) > 1 and first[1].upper() == "BINARY":
        raise MeshInputError("binary OFF is not supported; save it as ASCII OFF, PLY or OBJ", path)
    rest, pos = first[1:], 1
    if not rest:
        if len(rows) < 2:
            raise MeshInputError("the OFF header has no vertex and face counts", path)
        rest, pos = [w.decode("ascii", errors="replace") for w in rows[1]], 2
    if len(rest) < 2:
        raise MeshInputError(
            f"the OFF counts line should be 'vertices faces edges', got {' '.join(rest)[:60]!r}",
            path,
        )
    nv = int_word(rest, 0, "the vertex count", path)
    nf = int_word(rest, 1, "the face count", path)
    left = len(rows) - pos
    check_declared(nv, "vertices", "MAX_VERTICES", 1, left, path, "the OFF header", "lines")
    check_declared(nf, "faces", "MAX_FACES", 1, left - nv, path, "the OFF header", "lines")
    if left != nv + nf:
        raise MeshInputError(
            f"line {row_lineno(pos + nv + nf, 1, linenos)}: the header declares {nv} vertices "
            f"and {nf} faces, but {left} data lines follow (the counts are wrong, or the file "
            "has extra content)",
            path,
        )
    vrows = rows[pos : pos + nv]
    width = min(map(len, vrows)) if vrows else 3
    if width < 3:
        bad = next(i for i, r in enumerate(vrows) if len(r) < 3)
        raise MeshInputError(
            f"line {row_lineno(pos + bad, 1, linenos)}: a vertex line needs x, y and z", path
        )
    if any(len(r) != 3 for r in vrows):  # COFF/NOFF: colours or normals after x y z
        vrows = [r[:3] for r in vrows]
    vertices = rows_as_floats(vrows, 3, "a vertex", pos, 1, linenos, path)
    counts, conn = rows_as_polygons(rows[pos + nv :], pos + nv, 1, linenos, path)
    return vertices, triangulate_polygons(counts, conn, path)


def bytes_obj(v: NDArray, f: NDArray) -> bytes:
    """OBJ text of vertices (N, 3) mm (``%.17g``, float64 exact) and triangles (F, 3), 1-based."""
    return (
        "# written by symfactor; units mm\n"
        + fmt_rows("v ", v, "%.17g")
        + fmt_rows("f ", f + 1, "%d")
    ).encode("ascii")


def bytes_off(v: NDArray, f: NDArray) -> bytes:
    """ASCII OFF of vertices (N, 3) mm (``%.17g``, float64 exact) and triangles (F, 3)."""
    tri = np.concatenate([np.full((f.shape[0], 1), 3, np.int64), f], axis=1)
    return (
        f"OFF\n# written by symfactor; units mm\n{v.shape[0]} {f.shape[0]} 0\n"
        + fmt_rows("", v, "%.17g")
        + fmt_rows("", tri, "%d")
    ).encode("ascii")
