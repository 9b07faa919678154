"""PLY, ASCII and binary (little and big endian), reading and writing.

Any numeric property types; elements and properties other than vertex x, y, z and the face
list are skipped by their declared layout. Header, element and property counts are bounded
before anything is allocated. See :mod:`symfactor_core.io` for the rules.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from itertools import chain
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import MeshInputError
from ._common import (
    check_declared,
    int_word,
    refuse_underscores,
    row_lineno,
    rows_as_floats,
    rows_as_polygons,
    text_rows,
    triangulate_polygons,
)

# ---------------------------------------------------------------------------- PLY
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "int64": "i8", "uint64": "u8",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_STRUCT_CODES = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I",
                 "i8": "q", "u8": "Q", "f4": "f", "f8": "d"}
_PLY_END = re.compile(rb"end_header[ \t]*(\r?\n|$)")


@dataclass(frozen=True)
class _PlyProperty:
    """One property of a PLY element: a scalar (``count_code`` None) or a list."""

    name: str
    code: str  # numpy code of the value (list items)
    count_code: str | None = None  # numpy code of the list count


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    props: tuple[_PlyProperty, ...]


#: Bounds of a PLY header: generous for any real file (a scan's header is a few hundred
#: bytes, a dozen properties and two or three elements), small enough that a hostile header
#: is refused at once.
_PLY_MAX_HEADER_BYTES = 64 << 10
_PLY_MAX_ELEMENTS = 64
_PLY_MAX_PROPERTIES = 256


def _ply_header_text(raw: bytes, path: Path) -> tuple[list[str], int]:
    """The header lines of a PLY file (up to ``end_header``) and the offset after it.

    At most ``_PLY_MAX_HEADER_BYTES`` (64 KiB) are searched for ``end_header``.
    """
    if not re.match(rb"ply[ \t]*\r?\n", raw):
        raise MeshInputError("is not a PLY file (it does not start with 'ply')", path)
    m = _PLY_END.search(raw[:_PLY_MAX_HEADER_BYTES])
    if m is not None and m.end() == _PLY_MAX_HEADER_BYTES:
        m = _PLY_END.match(raw, m.start())  # the slice may have cut the line
    if m is None:
        if len(raw) > _PLY_MAX_HEADER_BYTES:
            raise MeshInputError(
                f"the PLY header has no end_header line in its first "
                f"{_PLY_MAX_HEADER_BYTES >> 10} KiB (a damaged file; symfactor reads headers of "
                "at most 64 KiB)",
                path,
            )
        raise MeshInputError("the PLY header has no end_header line (truncated file?)", path)
    return raw[: m.start()].decode("ascii", errors="replace").split("\n"), m.end()


def _ply_add_element(elements: list, words: list[str], where: str, path: Path) -> None:
    """Append the element of an ``element <name> <count>`` line, at most 64 of them."""
    if len(words) != 3:
        raise MeshInputError(f"{where}: should be 'element <name> <count>'", path)
    if len(elements) >= _PLY_MAX_ELEMENTS:
        raise MeshInputError(
            f"{where}: more than {_PLY_MAX_ELEMENTS} elements in the PLY header (a damaged "
            "file; symfactor reads at most 64)",
            path,
        )
    elements.append((words[1], int_word(words, 2, "the element count", path), []))


def _ply_property(words: list[str], line: str, where: str, path: Path) -> _PlyProperty:
    """The property of a ``property <type> <name>`` or ``property list ...`` line."""
    if len(words) == 5 and words[1] == "list":
        cc, vc = _PLY_TYPES.get(words[2]), _PLY_TYPES.get(words[3])
        if cc is None or vc is None or cc[0] == "f":
            raise MeshInputError(
                f"{where}: bad list types {words[2]!r} {words[3]!r} (the count must be "
                "an integer type)",
                path,
            )
        return _PlyProperty(words[4], vc, cc)
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return _PlyProperty(words[2], _PLY_TYPES[words[1]])
    raise MeshInputError(f"{where}: cannot read {line.strip()[:60]!r}", path)


def _ply_header(raw: bytes, path: Path) -> tuple[str, list[_PlyElement], int, int]:
    """Parse a PLY header: at most 64 KiB, 64 elements and 256 properties per element.

    Returns
    -------
    fmt : str
        "ascii", "<" (binary little-endian) or ">" (big-endian).
    elements : list of _PlyElement
        In file order, counts not yet checked against the file's size.
    body_start : int
        Byte offset of the first data byte.
    body_line : int
        1-based line number of the first data line (ASCII).
    """
    lines, body_start = _ply_header_text(raw, path)
    fmt = None
    elements: list[tuple[str, int, list[_PlyProperty]]] = []
    for lineno, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        where = f"line {lineno} of the PLY header"
        if words[0] == "format":
            kinds = {"ascii": "ascii", "binary_little_endian": "<", "binary_big_endian": ">"}
            if len(words) < 2 or words[1] not in kinds:
                raise MeshInputError(f"{where}: unknown PLY format {line.strip()[:60]!r}", path)
            fmt = kinds[words[1]]
        elif words[0] == "element":
            _ply_add_element(elements, words, where, path)
        elif words[0] == "property":
            if not elements:
                raise MeshInputError(f"{where}: a property before any element", path)
            if len(elements[-1][2]) >= _PLY_MAX_PROPERTIES:
                raise MeshInputError(
                    f"{where}: more than {_PLY_MAX_PROPERTIES} properties in the PLY element "
                    f"{elements[-1][0][:40]!r} (a damaged file; symfactor reads at most 256)",
                    path,
                )
            elements[-1][2].append(_ply_property(words, line, where, path))
        else:
            raise MeshInputError(f"{where}: unexpected {line.strip()[:60]!r}", path)
    if fmt is None:
        raise MeshInputError("the PLY header has no 'format' line", path)
    els = [_PlyElement(name, n, tuple(props)) for name, n, props in elements]
    return fmt, els, body_start, len(lines) + 1


def _ply_min_record_bytes(el: _PlyElement, fmt: str) -> int:
    """The fewest bytes one record of ``el`` can take (lists taken as empty)."""
    if fmt == "ascii":
        return 2 * len(el.props)  # a digit and a separator per value
    return sum(np.dtype(p.count_code or p.code).itemsize for p in el.props)


def _ply_face_property(el: _PlyElement, path: Path) -> int:
    """Index of the list of vertex indices in a face element."""
    names = [p.name for p in el.props]
    for key in ("vertex_indices", "vertex_index"):
        if key in names and el.props[names.index(key)].count_code is not None:
            j = names.index(key)
            break
    else:
        lists = [j for j, p in enumerate(el.props) if p.count_code is not None]
        if not lists:
            raise MeshInputError("the PLY face element has no list of vertex indices", path)
        j = lists[0]
    if el.props[j].code[0] == "f":
        raise MeshInputError("the PLY face vertex indices are floats; they must be integers", path)
    return j


def _ply_binary_element(
    buf: bytes, pos: int, el: _PlyElement, order: str, path: Path
) -> tuple[list, int]:
    """Read the records of one binary PLY element.

    Returns
    -------
    values : list
        Per property: a (count,) array for a scalar; for a list either a (count, k) array
        (every record has k items) or a tuple (counts (count,), items (sum counts,)).
    end : int
        Byte offset after the element.
    """
    n = el.count
    fields = []
    for j, p in enumerate(el.props):
        if p.count_code is not None:
            fields.append((f"n{j}", order + p.count_code))
        fields.append((f"p{j}", order + p.code))
    has_lists = any(p.count_code is not None for p in el.props)
    if not has_lists:
        dt = np.dtype(fields)
        if pos + n * dt.itemsize > len(buf):
            raise MeshInputError(
                f"the file ends inside the {el.name} element ({n} records of {dt.itemsize} "
                f"bytes declared, {len(buf) - pos} bytes left): truncated file or wrong count",
                path,
            )
        arr = np.frombuffer(buf, dt, n, pos)
        return [arr[f"p{j}"] for j in range(len(el.props))], pos + n * dt.itemsize
    if n == 0:
        return [np.zeros((0, 0)) if p.count_code else np.zeros(0) for p in el.props], pos
    # fixed-size fast path: every list as long as in the first record
    ks = _ply_walk(buf, pos, el, order, 1, path)[2]
    fixed = []
    for j, p in enumerate(el.props):
        if p.count_code is not None:
            fixed += [(f"n{j}", order + p.count_code), (f"p{j}", order + p.code, (ks[j],))]
        else:
            fixed.append((f"p{j}", order + p.code))
    dt = np.dtype(fixed)
    if pos + n * dt.itemsize <= len(buf):
        arr = np.frombuffer(buf, dt, n, pos)
        if all(np.all(arr[f"n{j}"] == ks[j]) for j in ks):
            return [arr[f"p{j}"] for j in range(len(el.props))], pos + n * dt.itemsize
    values, end, _ = _ply_walk(buf, pos, el, order, n, path)
    return values, end


def _ply_walk(
    buf: bytes, pos: int, el: _PlyElement, order: str, n: int, path: Path
) -> tuple[list, int, dict[int, int]]:
    """Record-by-record reading of the first ``n`` records of a binary element with lists.

    Returns (values as in :func:`_ply_binary_element`, end offset, list lengths of the
    last record by property index).
    """
    plan = []
    for p in el.props:
        item = struct.Struct(order + _STRUCT_CODES[p.code])
        count = None if p.count_code is None else struct.Struct(order + _STRUCT_CODES[p.count_code])
        plan.append((count, item, _STRUCT_CODES[p.code]))
    scalars: dict[int, list] = {j: [] for j, (c, _, _) in enumerate(plan) if c is None}
    counts: dict[int, list[int]] = {j: [] for j, (c, _, _) in enumerate(plan) if c is not None}
    items: dict[int, list] = {j: [] for j in counts}
    last: dict[int, int] = {}
    size = len(buf)
    try:
        for _ in range(n):
            for j, (count, item, code) in enumerate(plan):
                if count is None:
                    scalars[j].append(item.unpack_from(buf, pos)[0])
                    pos += item.size
                    continue
                (k,) = count.unpack_from(buf, pos)
                pos += count.size
                if k < 0 or pos + k * item.size > size:
                    raise struct.error("list runs past the end")
                items[j].extend(struct.unpack_from(f"{order}{k}{code}", buf, pos))
                pos += k * item.size
                counts[j].append(k)
                last[j] = k
    except struct.error:
        raise MeshInputError(
            f"the file ends inside the {el.name} element, before the {el.count} records the "
            "header declares (truncated file, a wrong count, or a damaged list length)",
            path,
        ) from None
    values: list = []
    for j, p in enumerate(el.props):
        if p.count_code is None:
            values.append(np.array(scalars[j], dtype=p.code))
        else:
            values.append((np.array(counts[j], np.int64), np.array(items[j], dtype=p.code)))
    return values, pos, last


def _ply_ascii_element(
    rows: list[list[bytes]], start: int, el: _PlyElement, first: int,
    linenos: list[int] | None, path: Path,
) -> list:
    """Read the rows ``start .. start + count`` of an ASCII element (one record per line).

    Returns values as in :func:`_ply_binary_element` (floats for scalars, int64 lists).
    """
    block = rows[start : start + el.count]
    props = el.props
    if all(p.count_code is None for p in props):
        vals = rows_as_floats(block, len(props), f"a {el.name} record", start, first, linenos, path)
        return [vals[:, j] for j in range(len(props))]
    if len(props) == 1:
        counts, conn = rows_as_polygons(block, start, first, linenos, path)
        lens = np.fromiter(map(len, block), np.int64, len(block))
        extra = np.flatnonzero(lens != counts + 1)
        if extra.size:
            i = int(extra[0])
            raise MeshInputError(
                f"line {row_lineno(start + i, first, linenos)}: a {el.name} record announces "
                f"{int(counts[i])} items but the line holds {int(lens[i]) - 1}",
                path,
            )
        return [(counts, conn)]
    # general layout: walk each line
    out: list[list] = [[] for _ in props]
    for i, row in enumerate(block):
        at = 0
        try:
            for j, p in enumerate(props):
                if p.count_code is None:
                    out[j].append(float(row[at]))
                    at += 1
                else:
                    k = int(row[at])
                    if k < 0 or at + 1 + k > len(row):
                        raise IndexError
                    out[j].append([int(t) if p.code[0] != "f" else float(t) for t in row[at + 1 : at + 1 + k]])
                    at += 1 + k
            if at != len(row):
                raise IndexError
        except (ValueError, IndexError, OverflowError):
            raise MeshInputError(
                f"line {row_lineno(start + i, first, linenos)}: does not match the {el.name} "
                f"element of the header ({b' '.join(row).decode(errors='replace')[:60]!r})",
                path,
            ) from None
    values: list = []
    for j, p in enumerate(props):
        if p.count_code is None:
            values.append(np.array(out[j], dtype=np.float64))
        else:
            cnt = np.array([len(a) for a in out[j]], dtype=np.int64)
            flat = list(chain.from_iterable(out[j]))
            values.append((cnt, np.array(flat, dtype=np.int64 if p.code[0] != "f" else np.float64)))
    return values


def read_ply(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """PLY (ASCII, binary little/big endian) -> vertices (N, 3) float64 mm, triangles (F, 3).

    Every element is read by its declared layout (elements other than ``vertex`` and
    ``face`` are skipped); the file must hold exactly the declared records, no more, no less.
    """
    fmt, elements, body_start, body_line = _ply_header(raw, path)
    available = len(raw) - body_start
    for el in elements:  # other elements: at most MAX_FACES records, like faces
        min_bytes = _ply_min_record_bytes(el, fmt)
        lim = {"vertex": "MAX_VERTICES"}.get(el.name, "MAX_FACES")
        what = {"vertex": "vertices", "face": "faces"}.get(el.name, f"{el.name[:40]} records")
        check_declared(el.count, what, lim, min_bytes, available, path,
                        f"the PLY header's 'element {el.name[:40]}'")
    vertex_el = next((e for e in elements if e.name == "vertex"), None)
    if vertex_el is None:
        raise MeshInputError("the PLY header declares no vertex element", path)
    names = [p.name for p in vertex_el.props]
    missing = [c for c in "xyz" if c not in names or vertex_el.props[names.index(c)].count_code]
    if missing:
        raise MeshInputError(f"the PLY vertex element has no {', '.join(missing)} property", path)
    if fmt == "ascii":
        refuse_underscores(raw[body_start:], body_line, path, "a PLY value")
        rows, linenos = text_rows(raw[body_start:], body_line)
    vertices = None
    faces = np.zeros((0, 3), dtype=np.int64)
    pos = body_start
    at = 0  # ASCII: row index
    for el in elements:
        if fmt == "ascii":
            if at + el.count > len(rows):
                end = row_lineno(len(rows) - 1, body_line, linenos) if rows else body_line
                raise MeshInputError(
                    f"line {end}: the file ends after {len(rows) - at} of the {el.count} "
                    f"'{el.name}' records the header declares (truncated file, or a wrong count)",
                    path,
                )
            values = _ply_ascii_element(rows, at, el, body_line, linenos, path)
            at += el.count
        else:
            values, pos = _ply_binary_element(raw, pos, el, fmt, path)
        if el is vertex_el:
            cols = [np.asarray(values[names.index(c)], dtype=np.float64) for c in "xyz"]
            vertices = np.stack(cols, axis=1)
        elif el.name == "face":
            faces = _ply_faces(values[_ply_face_property(el, path)], el.count, path)
    if fmt == "ascii" and at != len(rows):
        raise MeshInputError(
            f"line {row_lineno(at, body_line, linenos)}: data after the records the header "
            f"declares ({', '.join(f'{e.count} {e.name}' for e in elements)}): the counts are "
            "wrong or the file has extra content",
            path,
        )
    if fmt != "ascii" and raw[pos:].strip(b" \t\r\n"):
        raise MeshInputError(
            f"holds {len(raw) - pos} bytes after the records the header declares "
            f"({', '.join(f'{e.count} {e.name}' for e in elements)}): the counts are wrong or "
            "the file has extra content",
            path,
        )
    assert vertices is not None  # vertex_el is one of the elements read above
    return vertices, faces


def _ply_faces(value: NDArray | tuple[NDArray, NDArray], n: int, path: Path) -> NDArray[np.int64]:
    """The face element's list values -> triangles (F, 3) int64 (polygons as fans)."""
    if n == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if isinstance(value, tuple):
        counts, conn = value
    else:
        idx = np.asarray(value).reshape(n, -1)
        if idx.shape[1] == 3:
            return idx.astype(np.int64)
        counts, conn = np.full(n, idx.shape[1], dtype=np.int64), idx.ravel()
    return triangulate_polygons(counts, np.asarray(conn).astype(np.int64), path)


def bytes_ply(v: NDArray, f: NDArray) -> bytes:
    """Binary little-endian PLY of vertices (N, 3) float64 mm and triangles (F, 3) int64; float64 exact."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by symfactor; units mm\n"
        f"element vertex {v.shape[0]}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {f.shape[0]}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    rec = np.zeros(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    return header + v.astype("<f8").tobytes() + rec.tobytes()
