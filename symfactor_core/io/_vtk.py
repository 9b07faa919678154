"""Legacy VTK POLYDATA (ASCII and BINARY, file versions 2 to 5.1), reading and writing.

Read here rather than with meshio: see docs/mesh-formats.md for the measured reasons.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import MeshInputError
from ._common import (
    FLOAT_TEXT,
    check_declared,
    int_word,
    strips_to_triangles,
    triangulate_polygons,
)

# ---------------------------------------------------------------------------- VTK legacy
_VTK_LEGACY_TYPES = {
    "bit": None,
    "unsigned_char": "u1",
    "char": "i1",
    "unsigned_short": "u2",
    "short": "i2",
    "unsigned_int": "u4",
    "int": "i4",
    "unsigned_long": "u8",
    "long": "i8",
    "float": "f4",
    "double": "f8",
    "vtkidtype": "i4",
    "vtktypeint8": "i1",
    "vtktypeuint8": "u1",
    "vtktypeint16": "i2",
    "vtktypeuint16": "u2",
    "vtktypeint32": "i4",
    "vtktypeuint32": "u4",
    "vtktypeint64": "i8",
    "vtktypeuint64": "u8",
    "vtktypefloat32": "f4",
    "vtktypefloat64": "f8",
}


class _LegacyCursor:
    """Walks a legacy VTK file: text lines, then ASCII numbers or big-endian binary blocks."""

    def __init__(self, data: bytes, binary: bool, path: Path) -> None:
        self.data = data
        self.pos = 0
        self.binary = binary
        self.path = path
        self.pending: list[bytes] = []  # ASCII tokens left over on the current line
        self.last = ""  # what the last array held, for the message about left-over numbers

    def _no_leftovers(self) -> None:
        """Refuse ASCII numbers after the count the last section declared."""
        if self.pending:
            raise MeshInputError(
                f"{len(self.pending)} numbers follow the {self.last} the header declares "
                f"(first {self.pending[0].decode(errors='replace')[:20]!r}): the count is wrong "
                "or the file has extra content",
                self.path,
            )

    def raw_line(self) -> bytes | None:
        if self.pos >= len(self.data):
            return None
        end = self.data.find(b"\n", self.pos)
        if end < 0:
            end = len(self.data)
        line = self.data[self.pos : end]
        self.pos = end + 1
        return line.rstrip(b"\r")

    def line(self) -> list[str] | None:
        """Next non-blank line, split into words; numbers left over from an array are an error."""
        self._no_leftovers()
        while True:
            line = self.raw_line()
            if line is None:
                return None
            words = line.split()
            if not words:
                continue
            if self.last and not self.binary and FLOAT_TEXT.fullmatch(words[0]):
                self.pending = words
                self._no_leftovers()
            return [w.decode("ascii", errors="replace") for w in words]

    def min_bytes(self, type_name: str) -> int:
        """The fewest bytes one value of ``type_name`` takes here (2 in ASCII: digit, space)."""
        code = _VTK_LEGACY_TYPES.get(type_name.lower())
        if code is None:
            raise MeshInputError(f"data type {type_name!r} is not supported in legacy VTK", self.path)
        return np.dtype(code).itemsize if self.binary else 2

    @property
    def left(self) -> int:
        """Bytes not read yet."""
        return max(0, len(self.data) - self.pos) + sum(len(t) + 1 for t in self.pending)

    def array(self, n: int, type_name: str, what: str = "values") -> NDArray:
        """The next ``n`` values of ``type_name``, checked against the bytes left first."""
        check_declared(n, what, "", self.min_bytes(type_name), self.left, self.path,
                        f"the {what} header")
        code = _VTK_LEGACY_TYPES[type_name.lower()]
        assert code is not None  # min_bytes (above) refused the unsupported types
        self.last = what
        if self.binary:
            nbytes = n * np.dtype(code).itemsize
            out = np.frombuffer(self.data, dtype=">" + code, count=n, offset=self.pos)
            self.pos += nbytes
            return out.astype("=" + code)
        tokens: list[bytes] = list(self.pending)
        self.pending = []
        while len(tokens) < n:
            line = self.raw_line()
            if line is None:
                raise MeshInputError(
                    f"the file ends after {len(tokens)} of {n} {type_name} {what}", self.path
                )
            if b"_" in line:
                raise MeshInputError(
                    f"a {type_name} value of the {what} is not a plain decimal number (an "
                    f"underscore): {line.decode(errors='replace').strip()[:60]!r}",
                    self.path,
                )
            tokens.extend(line.split())
        if len(tokens) > n:
            self.pending = tokens[n:]
            tokens = tokens[:n]
        try:
            if code[0] == "f":  # parse, then round to the declared type as VTK does
                return np.fromiter(map(float, tokens), np.float64, n).astype(code)
            return np.fromiter(map(int, tokens), np.int64, n)
        except (ValueError, OverflowError) as exc:
            raise MeshInputError(
                f"expected {n} {type_name} {what}, found text that is not such a number", self.path
            ) from exc

    def skip_metadata(self) -> None:
        """METADATA blocks end at the first blank line."""
        self._no_leftovers()
        while True:
            line = self.raw_line()
            if line is None or not line.strip():
                return


def read_vtk(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """Legacy VTK POLYDATA (ASCII/BINARY) -> vertices (N, 3) float64 mm, triangles (F, 3)."""
    data = raw
    if not data.startswith(b"# vtk DataFile Version"):
        if data.lstrip().startswith(b"<?xml") or data.lstrip().startswith(b"<VTKFile"):
            raise MeshInputError(
                "is an XML VTK file; XML PolyData files need the .vtp extension", path
            )
        raise MeshInputError(
            "is not a legacy VTK file (it does not start with '# vtk DataFile Version')", path
        )
    cur = _LegacyCursor(data, binary=False, path=path)
    version_line = cur.raw_line() or b""
    try:
        version = float(version_line.split()[-1])
    except (ValueError, IndexError):
        version = 4.2
    cur.raw_line()  # title
    fmt = cur.line()
    if not fmt or fmt[0].upper() not in ("ASCII", "BINARY"):
        raise MeshInputError("the third line of a legacy VTK file must be ASCII or BINARY", path)
    cur.binary = fmt[0].upper() == "BINARY"
    if not cur.binary and not data.rstrip(b" \t\r").endswith(b"\n"):
        # VTK (and every writer we know) ends each line with a line break. Without one the file
        # may have been cut inside its last number, which then reads as a different value (e.g.
        # "1.28e-113" cut to "1.28e-1"), and a cut that drops the whole POLYGONS section leaves
        # a valid-looking point set: neither can be told from a complete file.
        raise MeshInputError(
            "does not end with a line break, so it may have been cut short (its last number may be "
            "incomplete and sections may be missing); if the file is complete, add a line break at its end",
            path,
        )
    ds = cur.line()
    if not ds or ds[0].upper() != "DATASET" or len(ds) < 2:
        raise MeshInputError("no DATASET line found", path)
    if ds[1].upper() != "POLYDATA":
        raise MeshInputError(
            f"holds a {ds[1][:40]} dataset; only POLYDATA (surface meshes) can be read. Extract "
            "its surface (e.g. ParaView's Extract Surface) and save that",
            path,
        )
    points = None
    polys: list[NDArray] = []
    while True:
        words = cur.line()
        if words is None:
            break
        key = words[0].upper()
        if key in ("POINT_DATA", "CELL_DATA"):
            break  # attributes follow the geometry; we need none of them
        if key == "POINTS":
            if points is not None:
                raise MeshInputError("has two POINTS sections", path)
            n = int_word(words, 1, "the number of points", path)
            if len(words) < 3:
                raise MeshInputError("the POINTS line does not name a data type", path)
            check_declared(n, "points", "MAX_VERTICES", 3 * cur.min_bytes(words[2]), cur.left,
                            path, "POINTS")
            points = cur.array(3 * n, words[2], "POINTS coordinates").astype(np.float64).reshape(n, 3)
        elif key in ("POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES"):
            n = int_word(words, 1, "the number of cells", path)
            size = int_word(words, 2, "the cell list size", path)
            check_declared(n, f"{key} cells", "MAX_FACES", 0, 0, path, key)
            if version >= 5.0:
                counts, conn = _legacy_offsets_cells(cur, key, n, size, path)
            else:
                flat = cur.array(size, "int", f"{key} cell entries").astype(np.int64)
                counts, conn = _split_counted_list(flat, n, path)
            if key == "POLYGONS":
                polys.append(triangulate_polygons(counts, conn, path))
            elif key == "TRIANGLE_STRIPS":
                polys.append(strips_to_triangles(counts, conn, path))
        elif key == "METADATA":
            cur.skip_metadata()
        elif key == "FIELD":
            n_arrays = int_word(words, 2, "the number of field arrays", path)
            check_declared(n_arrays, "field arrays", "", 4, cur.left, path, "FIELD")
            for _ in range(n_arrays):
                w = cur.line()
                if w is None or len(w) < 4:
                    raise MeshInputError("a FIELD array header is damaged", path)
                if w[3].lower() in ("string", "utf8_string", "variant"):
                    raise MeshInputError(
                        f"FIELD data of type {w[3][:40]} is not supported; remove the field data",
                        path,
                    )
                comps = int_word(w, 1, "the number of components", path)
                tuples = int_word(w, 2, "the number of tuples", path)
                cur.array(comps * tuples if comps >= 0 and tuples >= 0 else -1, w[3], "field values")
        else:
            raise MeshInputError(f"unexpected section {words[0][:40]!r} in the POLYDATA", path)
    if points is None:
        raise MeshInputError("has no POINTS section", path)
    faces = np.concatenate(polys) if polys else np.zeros((0, 3), np.int64)
    return points, faces


def _legacy_offsets_cells(
    cur: _LegacyCursor, key: str, n: int, size: int, path: Path
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """VTK 5 cells: ``OFFSETS`` (n,) then ``CONNECTIVITY`` (size,) -> counts, connectivity."""
    w = cur.line()
    if not w or w[0].upper() != "OFFSETS" or len(w) < 2:
        raise MeshInputError(f"{key}: OFFSETS expected (VTK file version 5)", path)
    offsets = cur.array(n, w[1], f"{key} offsets").astype(np.int64)
    w = cur.line()
    if not w or w[0].upper() != "CONNECTIVITY" or len(w) < 2:
        raise MeshInputError(f"{key}: CONNECTIVITY expected", path)
    conn = cur.array(size, w[1], f"{key} connectivity entries").astype(np.int64)
    if offsets.size == 0:
        counts = np.zeros(0, np.int64)
    else:
        counts = np.diff(offsets)
        if offsets[0] != 0 or offsets[-1] != size or np.any(counts < 0):
            raise MeshInputError(
                f"{key}: the offsets must rise from 0 to the connectivity size {size}, got "
                f"{int(offsets[0])} .. {int(offsets[-1])}",
                path,
            )
    return counts, conn


def _split_counted_list(flat: NDArray[np.int64], n: int, path: Path) -> tuple[NDArray, NDArray]:
    """Legacy cell list ``k i1 .. ik k i1 ..`` -> (counts (n,), connectivity)."""
    if n == 0:
        if flat.size:
            raise MeshInputError("the cell list does not match its header's size", path)
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # fast path: all cells of one size
    k0 = int(flat[0]) if flat.size else -1
    if k0 >= 1 and flat.size == n * (k0 + 1):
        block = flat.reshape(n, k0 + 1)
        if np.all(block[:, 0] == k0):
            return block[:, 0].copy(), block[:, 1:].ravel()
    counts = np.empty(n, dtype=np.int64)
    keep = np.ones(flat.size, dtype=bool)
    pos = 0
    for i in range(n):
        if pos >= flat.size:
            raise MeshInputError("the cell list is shorter than its header says", path)
        k = int(flat[pos])
        if k < 0:
            raise MeshInputError(f"cell {i} has a negative corner count", path)
        counts[i] = k
        keep[pos] = False
        pos += k + 1
    if pos != flat.size:
        raise MeshInputError("the cell list does not match its header's size", path)
    return counts, flat[keep]


def bytes_vtk(v: NDArray, f: NDArray) -> bytes:
    """Legacy VTK 4.2 BINARY POLYDATA of vertices (N, 3) mm (big-endian double, exact) and triangles (F, 3)."""
    cells = np.concatenate([np.full((f.shape[0], 1), 3, np.int64), f], axis=1)
    out = [
        b"# vtk DataFile Version 4.2\nsymfactor mesh, units mm\nBINARY\nDATASET POLYDATA\n",
        f"POINTS {v.shape[0]} double\n".encode("ascii"),
        v.astype(">f8").tobytes(),
        b"\n",
    ]
    if f.shape[0]:
        out += [
            f"POLYGONS {f.shape[0]} {cells.size}\n".encode("ascii"),
            cells.astype(">i4").tobytes(),
            b"\n",
        ]
    return b"".join(out)
