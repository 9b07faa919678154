"""STL, binary and ASCII, reading (corners merged in first-occurrence order) and writing
(binary, float32). See :mod:`symfactor_core.io`, "STL and correspondence".
"""

from __future__ import annotations

import re
import struct
from itertools import chain
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import MeshInputError
from ._common import (
    check_declared,
)

# ---------------------------------------------------------------------------- STL
_STL_RECORD = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
_STL_VERTEX = re.compile(rb"^[ \t]*vertex[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)[ \t]*\r?$", re.M)


def read_stl(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """Binary or ASCII STL -> merged vertices (N, 3) float64, triangles (F, 3) int64."""
    size = len(raw)
    binary_size = 84 + 50 * struct.unpack("<I", raw[80:84])[0] if size >= 84 else -1
    if size == binary_size:  # binary, even when the header starts with "solid"
        n_tri = (size - 84) // 50
        check_declared(n_tri, "triangles", "MAX_FACES", 50, size - 84, path, "the STL header")
        rec = np.frombuffer(raw, _STL_RECORD, n_tri, 84)
        corners = rec["v"].reshape(-1, 3).astype(np.float64)
    elif raw.lstrip()[:5].lower() == b"solid":
        corners = _stl_ascii_corners(raw, path)
    elif size < 84:
        raise MeshInputError("is too short to be an STL file", path)
    else:
        raise MeshInputError(
            f"is not a valid binary STL: the header announces {(binary_size - 84) // 50} "
            f"triangles ({binary_size} bytes) but the file has {size} bytes",
            path,
        )
    return _merge_corners_stable(corners)


def _stl_ascii_corners(raw: bytes, path: Path) -> NDArray[np.float64]:
    """The triangle corners (3F, 3) of an ASCII STL, its structure checked."""
    if b"\0" in raw[:4096]:
        raise MeshInputError("is neither a binary STL (wrong size) nor a text STL", path)
    text = raw.lower()
    n_facet = len(re.findall(rb"^[ \t]*facet\b", text, re.M))
    n_loop = len(re.findall(rb"^[ \t]*outer[ \t]+loop\b", text, re.M))
    n_end = [len(re.findall(rb"^[ \t]*" + k + rb"\b", text, re.M)) for k in (b"endloop", b"endfacet")]
    vm = _STL_VERTEX.findall(raw)
    n_vertex_lines = len(re.findall(rb"^[ \t]*vertex\b", text, re.M))
    if not re.search(rb"^[ \t]*endsolid\b", text, re.M):
        raise MeshInputError("the ASCII STL has no 'endsolid' line (truncated file?)", path)
    if not (n_facet == n_loop == n_end[0] == n_end[1]) or n_vertex_lines != 3 * n_facet:
        raise MeshInputError(
            f"the ASCII STL is damaged: {n_facet} facets, {n_loop} loops, {n_end[0]} endloops, "
            f"{n_end[1]} endfacets and {n_vertex_lines} vertex lines (3 per facet expected)",
            path,
        )
    if len(vm) != n_vertex_lines:
        raise MeshInputError("an ASCII STL vertex line does not hold exactly x y z", path)
    check_declared(n_facet, "triangles", "MAX_FACES", 0, 0, path, "the ASCII STL")
    try:
        corners = np.fromiter(map(float, chain.from_iterable(vm)), np.float64, 3 * len(vm))
    except ValueError:
        raise MeshInputError("an ASCII STL vertex coordinate is not a number", path) from None
    return corners.reshape(-1, 3)


def _merge_corners_stable(corners: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Merge bit-identical corner positions (3F, 3); vertices numbered by first occurrence."""
    if corners.shape[0] == 0:
        return corners.reshape(0, 3), np.zeros((0, 3), dtype=np.int64)
    c = np.ascontiguousarray(corners, dtype=np.float64) + 0.0  # -0.0 -> 0.0
    keys = c.view(np.dtype((np.void, 24))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    # np.unique numbers by sorted key; renumber by first occurrence
    rank = np.empty(first.size, dtype=np.int64)
    order = np.argsort(first, kind="stable")
    rank[order] = np.arange(first.size)
    vertices = c[first[order]]
    faces = rank[inverse.ravel()].reshape(-1, 3)
    return vertices, faces


def bytes_stl(v: NDArray, f: NDArray) -> bytes:
    """Binary STL of vertices (N, 3) mm and triangles (F, 3): float32 corners, unit face normals."""
    tri = v[f]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    rec = np.zeros(f.shape[0], dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"] = n
    rec["v"] = tri
    header = b"binary STL written by symfactor; units mm".ljust(80, b" ")
    return header + struct.pack("<I", f.shape[0]) + rec.tobytes()
