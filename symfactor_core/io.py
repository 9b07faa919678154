"""Mesh files in and out, and symmetric-pairs files (no Qt, no VTK, no pyvista).

Formats
-------
=========  =============================  ===================================================
extension  read                           written by :func:`write_mesh`
=========  =============================  ===================================================
``.obj``   own parser (``v`` / ``f``)     ASCII, ``%.17g``: float64 exact
``.off``   own parser (ASCII OFF, COFF)   ASCII, ``%.17g``: float64 exact
``.ply``   trimesh (ASCII and binary)     binary little-endian, double x, y, z: float64 exact
``.stl``   trimesh (ASCII and binary)     binary, float32 (STL stores nothing else)
``.vtk``   own parser, legacy POLYDATA    legacy 4.2 BINARY, double points: float64 exact
           (ASCII/BINARY, versions 2-5.1)
``.vtp``   own parser, XML PolyData       inline base64, zlib-compressed, Float64 points:
           (ascii, binary, appended raw   float64 exact
           or base64; none/zlib/lzma)
=========  =============================  ===================================================

Vertex order is the order of the file: nothing is merged, dropped or reordered (trimesh is
called with ``process=False, maintain_order=True``). Coordinates are taken as millimetres.

Polygons are split into triangles as a fan from their first corner, in file order: a quad
``(a, b, c, d)`` becomes ``(a, b, c), (a, c, d)``; a k-gon ``(v0, ..., vk-1)`` becomes
``(v0, vi, vi+1)`` for i = 1 .. k-2. Triangle strips (VTK) become their triangles with the
strip's alternating orientation fixed. Faces with fewer than 3 corners are an error. OBJ and
OFF are parsed here rather than by trimesh because trimesh reorders the faces of files that
mix triangles and quads and splits quads as ``(a, b, c), (c, d, a)``.

STL and correspondence
----------------------
An STL file is a list of triangles, each with its own three corner positions; it has no
shared vertices and so no vertex order of its own. :func:`read_mesh` merges corners with
bit-identical coordinates, numbering the vertices in the order of their *first occurrence*
(triangle 0 corners 0, 1, 2, triangle 1 ...): that gives a usable surface for viewing, but
in general not the template's vertex order. To use an STL for template correspondence, give
the template's triangles to :func:`check_mesh_against_template`: if the STL holds the
template's triangles in the template's order (what every mesh writer does when it writes a
mesh that came from the template), the vertices are recovered exactly in template order
(to float32 precision). Without the template's triangles an STL is refused for
correspondence, with a message saying so.

Errors
------
Every bad input raises :class:`~symfactor_core.errors.MeshInputError` (pairs files:
:class:`PairsFileError`, which is both a ``MeshInputError`` and a ``TopologyError``) whose
message starts with the file's path and says what is wrong. Errors from numpy, trimesh or
the XML parser are kept as ``__cause__``.
"""

from __future__ import annotations

import base64
import io as _stdio
import lzma
import os
import re
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Union
from xml.etree import ElementTree

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._files import atomic_write
from .errors import MeshInputError, TopologyError
from .topology import SymmetricTopology

__all__ = [
    "Mesh",
    "PairsFileError",
    "MESH_EXTENSIONS",
    "read_mesh",
    "read_meshes",
    "write_mesh",
    "check_mesh_against_template",
    "triangulate_polygons",
    "read_pairs",
    "write_pairs",
]

PathLike = Union[str, os.PathLike]

#: File extensions :func:`read_mesh` and :func:`write_mesh` understand (lower case).
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".off", ".ply", ".stl", ".vtk", ".vtp")


class PairsFileError(MeshInputError, TopologyError):
    """A symmetric-pairs file is missing, unreadable or describes no valid symmetric topology.

    It is a :class:`~symfactor_core.errors.TopologyError` and a
    :class:`~symfactor_core.errors.MeshInputError`; the message starts with the file's path.
    """


# ============================================================================ the Mesh type
@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh read from (or destined for) a file.

    Attributes
    ----------
    vertices : (N, 3) float64
        Vertex positions in mm, in the file's order. Read-only.
    faces : (F, 3) int64
        Triangles as indices into ``vertices`` (F may be 0 for a point set). Read-only.
    path : Path or None
        The file the mesh came from.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    path: Path | None = None

    def __post_init__(self) -> None:
        v, f = _validated(self.vertices, self.faces, self.path)
        v, f = v.copy(), f.copy()  # never share memory with the caller's arrays
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    @property
    def n_vertices(self) -> int:
        """N, the number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """F, the number of triangles."""
        return int(self.faces.shape[0])

    def __repr__(self) -> str:
        return f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces}, path={self.path!r})"


def _validated(
    vertices: ArrayLike, faces: ArrayLike | None, path: PathLike | None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Check and convert vertices (N, 3) and faces (F, 3); raise MeshInputError naming ``path``."""
    try:
        v = np.asarray(vertices)
    except Exception as exc:  # ragged lists and the like
        raise MeshInputError(f"the vertex coordinates are not a regular array ({exc})", path) from exc
    if v.dtype.kind not in "fiu":
        raise MeshInputError(f"vertex coordinates must be numbers, got dtype {v.dtype}", path)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshInputError(
            f"vertices must be an (N, 3) array of x, y, z in mm, got shape {v.shape}", path
        )
    if v.shape[0] == 0:
        raise MeshInputError("the mesh has no vertices", path)
    v = v.astype(np.float64, copy=False)
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise MeshInputError(
            f"{bad.size} vertices have non-finite (NaN or infinite) coordinates, "
            f"the first is vertex {int(bad[0])}",
            path,
        )
    if faces is None:
        f = np.zeros((0, 3), dtype=np.int64)
    else:
        try:
            f = np.asarray(faces)
        except Exception as exc:
            raise MeshInputError(f"the faces are not a regular array ({exc})", path) from exc
        if f.size == 0:
            f = np.zeros((0, 3), dtype=np.int64)
        if f.dtype.kind not in "iu":
            if f.dtype.kind == "f" and np.all(np.isfinite(f)) and np.all(np.mod(f, 1) == 0):
                f = f.astype(np.int64)
            else:
                raise MeshInputError(f"face indices must be whole numbers, got dtype {f.dtype}", path)
        if f.ndim != 2 or f.shape[1] != 3:
            raise MeshInputError(
                f"faces must be an (F, 3) array of triangles, got shape {f.shape}", path
            )
        f = f.astype(np.int64, copy=False)
        if f.size:
            bad = np.flatnonzero((f < 0).any(axis=1) | (f >= v.shape[0]).any(axis=1))
            if bad.size:
                k = int(bad[0])
                raise MeshInputError(
                    f"{bad.size} faces refer to vertices that do not exist: face {k} is "
                    f"{f[k].tolist()} but the vertices are numbered 0..{v.shape[0] - 1}",
                    path,
                )
    return v, f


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


def _strips_to_triangles(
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


# ============================================================================ reading
def _check_readable(path: Path, kind: str = "mesh file") -> None:
    if not path.exists():
        raise MeshInputError(f"{kind} not found", path)
    if path.is_dir():
        raise MeshInputError(f"is a folder; a {kind} is needed here", path)


def read_mesh(path: PathLike) -> Mesh:
    """Read a mesh file, keeping its vertex order.

    Parameters
    ----------
    path : str or Path
        An ``.obj``, ``.off``, ``.ply``, ``.stl``, ``.vtk`` (legacy POLYDATA) or ``.vtp`` file.
        Coordinates are taken as mm.

    Returns
    -------
    Mesh
        ``vertices (N, 3)`` float64 in file order, ``faces (F, 3)`` int64 (polygons split as
        fans, see the module docstring), ``path``. STL: see "STL and correspondence" above.

    Raises
    ------
    MeshInputError
        Missing file, a folder, unsupported extension, a file that cannot be parsed, no
        vertices, non-finite coordinates or faces that refer to missing vertices. The message
        starts with the path.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise MeshInputError(
            f"unsupported mesh format {p.suffix or '(no extension)'!r}; supported: "
            + ", ".join(MESH_EXTENSIONS),
            p,
        )
    _check_readable(p)
    reader = _READERS[ext]
    try:
        vertices, faces = reader(p)
    except MeshInputError:
        raise
    except MemoryError as exc:
        raise MeshInputError(
            f"could not be read as a {ext[1:].upper()} file: it asks for more memory than "
            "is available (damaged header?)",
            p,
        ) from exc
    except OSError as exc:
        raise MeshInputError(f"cannot be read ({exc.strerror or exc})", p) from exc
    except Exception as exc:  # parser errors of any kind: the file is damaged or not that format
        raise MeshInputError(
            f"could not be read as a {ext[1:].upper()} file ({type(exc).__name__}: {exc})", p
        ) from exc
    return Mesh(vertices, faces, p)


def read_meshes(
    paths_or_folder: PathLike | Iterable[PathLike],
    progress: Callable[[int, int], object] | None = None,
) -> list[Mesh]:
    """Read several meshes.

    Parameters
    ----------
    paths_or_folder : path or iterable of paths
        A folder (every file in it with a supported extension, not recursive, hidden files
        skipped, sorted by name), a single mesh file, or a list of mesh files (read in the
        order given).
    progress : callable, optional
        Called as ``progress(done, total)`` after each file.

    Returns
    -------
    list of Mesh

    Raises
    ------
    MeshInputError
        The folder does not exist or holds no mesh files, the list is empty, or a file is
        bad (see :func:`read_mesh`).
    """
    if isinstance(paths_or_folder, (str, os.PathLike)):
        root = Path(paths_or_folder)
        if root.is_dir():
            paths = sorted(
                (
                    q
                    for q in root.iterdir()
                    if q.is_file()
                    and q.suffix.lower() in MESH_EXTENSIONS
                    and not q.name.startswith(".")  # hidden files, macOS "._x.ply" forks
                ),
                key=lambda q: q.name,
            )
            if not paths:
                raise MeshInputError(
                    "the folder contains no mesh files (" + ", ".join(MESH_EXTENSIONS) + ")", root
                )
        elif root.exists():
            paths = [root]
        else:
            raise MeshInputError("folder or mesh file not found", root)
    else:
        paths = [Path(q) for q in paths_or_folder]
        if not paths:
            raise MeshInputError("no mesh files were given (the list is empty)")
    meshes = []
    for i, q in enumerate(paths):
        meshes.append(read_mesh(q))
        if progress is not None:
            progress(i + 1, len(paths))
    return meshes


# ---------------------------------------------------------------------------- OBJ
_OBJ_V = re.compile(rb"^[ \t]*v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.M)
_OBJ_ANY_V = re.compile(rb"^[ \t]*v[ \t]", re.M)
_OBJ_F = re.compile(rb"^[ \t]*f[ \t]+([^\r\n#]*)", re.M)


def _obj_lineno(raw: bytes, pos: int) -> int:
    return raw.count(b"\n", 0, pos) + 1


def _read_obj_fast(raw: bytes) -> tuple[NDArray, NDArray] | None:
    """Vectorised reading of the common case: 'v x y z' and 'f a b c' lines, positive indices.

    Returns None whenever the file is not that simple; the general parser then reads it.
    """
    split = raw.splitlines()
    if not split or max(map(len, split)) > 200:  # keep the fixed-width array small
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
        return None  # leading whitespace, tabs or unusual statements
    vtok = b" ".join(lines[is_v].tolist()).split()
    ftext = b" ".join(lines[is_f].tolist())
    nv, nf = int(is_v.sum()), int(is_f.sum())
    if len(vtok) != 4 * nv or b"-" in ftext or b"#" in ftext:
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
    except ValueError:
        return None
    if f.size and f.min() < 1:
        return None
    return v, f - 1


def _read_obj(path: Path) -> tuple[NDArray, NDArray]:
    raw = path.read_bytes()
    if b"\0" in raw[:4096]:
        raise MeshInputError("is a binary file, not a text OBJ file", path)
    fast = _read_obj_fast(raw)
    if fast is not None:
        return fast
    vm = list(_OBJ_V.finditer(raw))
    if len(vm) != len(_OBJ_ANY_V.findall(raw)):
        full = {m.start() for m in vm}
        bad = next(m for m in _OBJ_ANY_V.finditer(raw) if m.start() not in full)
        end = raw.find(b"\n", bad.start())
        text = raw[bad.start() : end if end >= 0 else None].decode(errors="replace").strip()
        raise MeshInputError(
            f"line {_obj_lineno(raw, bad.start())}: a vertex needs x, y and z, got {text!r}", path
        )
    try:
        vertices = np.array([m.groups() for m in vm], dtype="S").astype(np.float64).reshape(-1, 3)
    except ValueError as exc:
        raise MeshInputError(f"a vertex line holds something that is not a number ({exc})", path) from exc
    # faces: "f 1 2 3", "f 1/1 2/2 3/3", "f 1//1 ..."; only the vertex number counts
    fm = list(_OBJ_F.finditer(raw))
    ftok = [m.group(1).split() for m in fm]
    counts = np.array([len(t) for t in ftok], dtype=np.int64)
    if counts.size and counts.min() < 3:
        i = int(np.argmin(counts))
        raise MeshInputError(
            f"line {_obj_lineno(raw, fm[i].start())}: a face needs at least 3 corners, got "
            f"{fm[i].group(0).decode(errors='replace').strip()!r}",
            path,
        )
    corners = re.sub(rb"/\S*", b"", b" ".join(m.group(1) for m in fm)).split()
    try:
        conn = np.array(corners, dtype="S").astype(np.int64) if corners else np.zeros(0, np.int64)
    except ValueError as exc:
        bad = next(i for i, t in enumerate(ftok) if not all(_is_int(c.split(b"/", 1)[0]) for c in t))
        raise MeshInputError(
            f"line {_obj_lineno(raw, fm[bad].start())}: face corners must be vertex numbers, got "
            f"{fm[bad].group(0).decode(errors='replace').strip()!r}",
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


def _is_int(text: bytes) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


# ---------------------------------------------------------------------------- OFF
_OFF_HEADER = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF$")


def _read_off(path: Path) -> tuple[NDArray, NDArray]:
    raw = path.read_bytes()
    head = raw[:4096]
    text = raw.decode("utf-8", errors="replace")
    lines = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(line)
    if not lines:
        raise MeshInputError("the file is empty", path)
    first = lines[0].split()
    m = _OFF_HEADER.match(first[0])
    if m is None:
        raise MeshInputError(
            f"is not an OFF file: the first line should be 'OFF', got {first[0][:40]!r}", path
        )
    if m.group(4) or m.group(5):
        raise MeshInputError("4D and nD OFF files are not supported; use 3D OFF", path)
    if len(first) > 1 and first[1].upper() == "BINARY" or b"\0" in head:
        raise MeshInputError("binary OFF is not supported; save it as ASCII OFF, PLY or OBJ", path)
    rest = first[1:]
    pos = 1
    if not rest:
        if len(lines) < 2:
            raise MeshInputError("the OFF header has no vertex and face counts", path)
        rest = lines[1].split()
        pos = 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError) as exc:
        raise MeshInputError(
            f"the OFF counts line should be 'vertices faces edges', got {' '.join(rest)!r}", path
        ) from exc
    if nv < 0 or nf < 0:
        raise MeshInputError(f"negative counts in the OFF header ({nv} vertices, {nf} faces)", path)
    if len(lines) < pos + nv + nf:
        raise MeshInputError(
            f"the header announces {nv} vertices and {nf} faces but the file ends after "
            f"{len(lines) - pos} data lines",
            path,
        )
    try:
        vertices = np.array([ln.split()[:3] for ln in lines[pos : pos + nv]], dtype=np.float64)
    except ValueError as exc:
        raise MeshInputError(f"a vertex line holds something that is not x y z ({exc})", path) from exc
    if nv == 0:
        vertices = np.zeros((0, 3))
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshInputError("every OFF vertex line needs x, y and z", path)
    counts = np.empty(nf, dtype=np.int64)
    conn: list[int] = []
    for i, ln in enumerate(lines[pos + nv : pos + nv + nf]):
        parts = ln.split()
        try:
            k = int(parts[0])
            idx = [int(t) for t in parts[1 : 1 + k]]
        except ValueError as exc:
            raise MeshInputError(f"face {i}: {ln[:60]!r} is not 'k i1 .. ik'", path) from exc
        if len(idx) != k:
            raise MeshInputError(f"face {i} announces {k} corners but lists {len(idx)}", path)
        counts[i] = k
        conn.extend(idx)
    faces = triangulate_polygons(counts, np.array(conn, dtype=np.int64), path)
    return vertices, faces


# ---------------------------------------------------------------------------- PLY / STL (trimesh)
def _trimesh_load(path: Path, file_type: str):
    import trimesh  # imported here: it is slow to import and only needed for these formats

    return trimesh.load(
        str(path), file_type=file_type, process=False, maintain_order=True
    )


def _read_ply(path: Path) -> tuple[NDArray, NDArray]:
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic[:3] != b"ply":
        raise MeshInputError("is not a PLY file (it does not start with 'ply')", path)
    loaded = _trimesh_load(path, "ply")
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}) or {}
    face_el = raw.get("face")
    data = None if face_el is None else face_el.get("data")
    names = list(data) if isinstance(data, dict) else list(getattr(getattr(data, "dtype", None), "names", None) or [])
    if not names or int(face_el.get("length", 1)) == 0:
        faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
        return vertices, faces.reshape(-1, 3) if faces.size else np.zeros((0, 3), np.int64)
    key = next((k for k in ("vertex_indices", "vertex_index") if k in names), names[0])
    arr = np.asarray(data[key])
    if arr.dtype.names:  # binary fixed-size list: fields (count, indices)
        counts = np.asarray(arr[arr.dtype.names[0]]).astype(np.int64).ravel()
        idx = np.asarray(arr[arr.dtype.names[1]]).astype(np.int64).reshape(counts.size, -1)
        if np.any(counts != idx.shape[1]):
            raise MeshInputError("the PLY face list is inconsistent", path)
        conn = idx.ravel()
    elif arr.dtype == object:  # faces of different sizes
        lists = [np.asarray(a, dtype=np.int64).ravel() for a in arr]
        counts = np.array([a.size for a in lists], dtype=np.int64)
        conn = np.concatenate(lists) if lists else np.zeros(0, np.int64)
    else:  # ASCII with one face size: (F, k), counts already stripped
        idx = np.asarray(arr).astype(np.int64)
        idx = idx.reshape(idx.shape[0], -1)
        counts = np.full(idx.shape[0], idx.shape[1], dtype=np.int64)
        conn = idx.ravel()
    return vertices, triangulate_polygons(counts, conn, path)


def _read_stl(path: Path) -> tuple[NDArray, NDArray]:
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(84)
    is_ascii_like = head.lstrip().lower().startswith(b"solid")
    if not is_ascii_like:
        if size < 84:
            raise MeshInputError("is too short to be an STL file", path)
        (n_tri,) = struct.unpack("<I", head[80:84])
        if size != 84 + 50 * n_tri:
            raise MeshInputError(
                f"is not a valid binary STL: the header announces {n_tri} triangles "
                f"({84 + 50 * n_tri} bytes) but the file has {size} bytes",
                path,
            )
    loaded = _trimesh_load(path, "stl")
    corners = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    tri = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    corners = corners[tri.ravel()] if tri.size else corners[:0]
    return _merge_corners_stable(corners)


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
        """Next non-blank line, split into words."""
        self.pending = []
        while True:
            line = self.raw_line()
            if line is None:
                return None
            words = line.split()
            if words:
                return [w.decode("ascii", errors="replace") for w in words]

    def array(self, n: int, type_name: str) -> NDArray:
        code = _VTK_LEGACY_TYPES.get(type_name.lower())
        if code is None:
            raise MeshInputError(f"data type {type_name!r} is not supported in legacy VTK", self.path)
        if n < 0:
            raise MeshInputError(f"negative array size {n}", self.path)
        if self.binary:
            nbytes = n * np.dtype(code).itemsize
            if self.pos + nbytes > len(self.data):
                raise MeshInputError(
                    f"the file ends inside a block of {n} {type_name} values (truncated file?)",
                    self.path,
                )
            out = np.frombuffer(self.data, dtype=">" + code, count=n, offset=self.pos)
            self.pos += nbytes
            return out.astype("=" + code)
        tokens: list[bytes] = list(self.pending)
        self.pending = []
        while len(tokens) < n:
            line = self.raw_line()
            if line is None:
                raise MeshInputError(
                    f"the file ends after {len(tokens)} of {n} {type_name} values", self.path
                )
            tokens.extend(line.split())
        if len(tokens) > n:
            self.pending = tokens[n:]
            tokens = tokens[:n]
        try:
            if code[0] == "f":  # parse, then round to the declared type as VTK does
                return np.array(tokens, dtype=np.float64).astype(code)
            return np.array(tokens, dtype=np.int64)
        except ValueError as exc:
            raise MeshInputError(
                f"expected {n} {type_name} numbers, found text that is not a number", self.path
            ) from exc

    def skip_metadata(self) -> None:
        """METADATA blocks end at the first blank line."""
        self.pending = []
        while True:
            line = self.raw_line()
            if line is None or not line.strip():
                return


def _read_vtk(path: Path) -> tuple[NDArray, NDArray]:
    data = path.read_bytes()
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
    ds = cur.line()
    if not ds or ds[0].upper() != "DATASET" or len(ds) < 2:
        raise MeshInputError("no DATASET line found", path)
    if ds[1].upper() != "POLYDATA":
        raise MeshInputError(
            f"holds a {ds[1]} dataset; only POLYDATA (surface meshes) can be read. Extract "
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
            n = int(words[1])
            points = cur.array(3 * n, words[2]).astype(np.float64).reshape(n, 3)
        elif key in ("POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES"):
            n, size = int(words[1]), int(words[2])
            if version >= 5.0:
                w = cur.line()
                if not w or w[0].upper() != "OFFSETS":
                    raise MeshInputError(f"{key}: OFFSETS expected (VTK file version {version})", path)
                offsets = cur.array(n, w[1]).astype(np.int64)
                w = cur.line()
                if not w or w[0].upper() != "CONNECTIVITY":
                    raise MeshInputError(f"{key}: CONNECTIVITY expected", path)
                conn = cur.array(size, w[1]).astype(np.int64)
                counts = np.diff(offsets) if offsets.size else np.zeros(0, np.int64)
            else:
                flat = cur.array(size, "int").astype(np.int64)
                counts, conn = _split_counted_list(flat, n, path)
            if key == "POLYGONS":
                polys.append(triangulate_polygons(counts, conn, path))
            elif key == "TRIANGLE_STRIPS":
                polys.append(_strips_to_triangles(counts, conn, path))
        elif key == "METADATA":
            cur.skip_metadata()
        elif key == "FIELD":
            n_arrays = int(words[2])
            for _ in range(n_arrays):
                w = cur.line()
                if w is None or len(w) < 4:
                    raise MeshInputError("a FIELD array header is damaged", path)
                if w[3].lower() in ("string", "utf8_string", "variant"):
                    raise MeshInputError(
                        f"FIELD data of type {w[3]} is not supported; remove the field data", path
                    )
                cur.array(int(w[1]) * int(w[2]), w[3])
        else:
            raise MeshInputError(f"unexpected section {words[0][:40]!r} in the POLYDATA", path)
    if points is None:
        raise MeshInputError("has no POINTS section", path)
    faces = np.concatenate(polys) if polys else np.zeros((0, 3), np.int64)
    return points, faces


def _split_counted_list(flat: NDArray[np.int64], n: int, path: Path) -> tuple[NDArray, NDArray]:
    """Legacy cell list ``k i1 .. ik k i1 ..`` -> (counts (n,), connectivity)."""
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # fast path: all cells of one size
    k0 = int(flat[0])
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


# ---------------------------------------------------------------------------- VTK XML (.vtp)
_VTK_XML_TYPES = {
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
    "Float32": "f4",
    "Float64": "f8",
}


class _VtpDecoder:
    """Decodes the DataArrays of one .vtp file (ascii, binary inline, appended raw/base64)."""

    def __init__(self, root: ElementTree.Element, appended: bytes | None, encoding: str, path: Path):
        self.path = path
        self.order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
        header_type = root.get("header_type", "UInt32")
        if header_type not in ("UInt32", "UInt64"):
            raise MeshInputError(f"unsupported header_type {header_type!r}", path)
        self.header = np.dtype(self.order + ("u4" if header_type == "UInt32" else "u8"))
        comp = root.get("compressor")
        if comp in (None, ""):
            self.decompress = None
        elif comp == "vtkZLibDataCompressor":
            self.decompress = zlib.decompress
        elif comp == "vtkLZMADataCompressor":
            self.decompress = lzma.decompress
        else:
            raise MeshInputError(
                f"compressor {comp} is not supported (zlib and LZMA are); re-save the file "
                "with zlib compression or none",
                path,
            )
        self.appended = appended
        self.encoding = encoding
        self._next_offset: dict[int, int] = {}

    # .... block layer
    def _blocks_from_bytes(self, buf: bytes, start: int) -> tuple[bytes, int]:
        """Raw (appended) layout: header then payload; return (payload, end position)."""
        hs = self.header.itemsize
        if self.decompress is None:
            (nbytes,) = np.frombuffer(buf, self.header, 1, start)
            a = start + hs
            return buf[a : a + int(nbytes)], a + int(nbytes)
        nb, _, _ = (int(x) for x in np.frombuffer(buf, self.header, 3, start))
        sizes = np.frombuffer(buf, self.header, nb, start + 3 * hs).astype(np.int64)
        a = start + (3 + nb) * hs
        out = []
        for s in sizes:
            out.append(self.decompress(buf[a : a + int(s)]))
            a += int(s)
        return b"".join(out), a

    def _blocks_from_base64(self, text: str) -> bytes:
        """Base64 layout: header and payload, encoded together or one after the other."""
        t = "".join(text.split())
        hs = self.header.itemsize
        if self.decompress is None:
            first = 4 * ((hs + 2) // 3)
            if t[:first].endswith("="):  # header encoded on its own
                (nbytes,) = np.frombuffer(base64.b64decode(t[:first]), self.header, 1)
                return base64.b64decode(t[first:])[: int(nbytes)]
            raw = base64.b64decode(t)
            (nbytes,) = np.frombuffer(raw, self.header, 1)
            return raw[hs : hs + int(nbytes)]
        lead = base64.b64decode(t[: 4 * hs])  # 3 header words, always 4*hs characters
        nb = int(np.frombuffer(lead, self.header, 1)[0])
        hchars = 4 * (((3 + nb) * hs + 2) // 3)
        head = base64.b64decode(t[:hchars])
        sizes = np.frombuffer(head, self.header, nb, 3 * hs).astype(np.int64)
        payload = base64.b64decode(t[hchars:])
        out, a = [], 0
        for s in sizes:
            out.append(self.decompress(payload[a : a + int(s)]))
            a += int(s)
        return b"".join(out)

    def array(self, el: ElementTree.Element, what: str) -> NDArray:
        tname = el.get("type")
        if tname not in _VTK_XML_TYPES:
            raise MeshInputError(f"{what}: unsupported DataArray type {tname!r}", self.path)
        dt = np.dtype(self.order + _VTK_XML_TYPES[tname])
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            text = (el.text or "").split()
            if dt.kind == "f":  # parse, then round to the declared type as VTK does
                return np.array(text, dtype=np.float64).astype(dt.newbyteorder("="))
            return np.array(text, dtype=np.int64)
        if fmt == "binary":
            payload = self._blocks_from_base64(el.text or "")
        elif fmt == "appended":
            if self.appended is None:
                raise MeshInputError(f"{what} refers to appended data but there is none", self.path)
            offset = int(el.get("offset", "0"))
            if self.encoding == "raw":
                payload, _ = self._blocks_from_bytes(self.appended, offset)
            else:
                text = self.appended.decode("ascii", errors="replace")
                # one array's base64 runs from its offset to the next offset (or the end)
                end = self._next_offset.get(offset, len(text))
                payload = self._blocks_from_base64(text[offset:end])
        else:
            raise MeshInputError(f"{what}: unknown DataArray format {fmt!r}", self.path)
        usable = len(payload) - len(payload) % dt.itemsize
        return np.frombuffer(payload[:usable], dtype=dt).astype(dt.newbyteorder("="))


def _read_vtp(path: Path) -> tuple[NDArray, NDArray]:
    data = path.read_bytes()
    app_at = data.find(b"<AppendedData")
    appended = None
    encoding = "raw"
    if app_at >= 0:
        tag_end = data.find(b">", app_at)
        tag = data[app_at : tag_end + 1].decode("ascii", errors="replace")
        m = re.search(r'encoding\s*=\s*"(\w+)"', tag)
        encoding = m.group(1) if m else "raw"
        under = data.find(b"_", tag_end)
        close = data.rfind(b"</AppendedData>")
        if under < 0 or close < 0:
            raise MeshInputError("the appended data section is damaged", path)
        appended = data[under + 1 : close]
        if encoding != "raw":
            appended = appended.rstrip()
        xml = data[:app_at] + b"</VTKFile>"
    else:
        xml = data
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise MeshInputError(f"is not a valid VTK XML file ({exc})", path) from exc
    if root.tag != "VTKFile":
        raise MeshInputError(f"is not a VTK XML file (root element <{root.tag}>)", path)
    if root.get("type") != "PolyData":
        raise MeshInputError(
            f"holds a {root.get('type')} dataset; only PolyData (surface meshes) can be read. "
            "Extract its surface (e.g. ParaView's Extract Surface) and save it as .vtp",
            path,
        )
    dec = _VtpDecoder(root, appended, encoding, path)
    if appended is not None and encoding != "raw":
        offs = sorted({int(e.get("offset")) for e in root.iter("DataArray") if e.get("offset")})
        dec._next_offset = {a: b for a, b in zip(offs, offs[1:])}
    pieces = root.findall("./PolyData/Piece")
    if not pieces:
        raise MeshInputError("has no PolyData Piece", path)
    all_v, all_f, base = [], [], 0
    for pc in pieces:
        npts = int(pc.get("NumberOfPoints", "0"))
        pa = pc.find("./Points/DataArray")
        if pa is None:
            if npts:
                raise MeshInputError("has no Points array", path)
            continue
        pts = dec.array(pa, "Points").astype(np.float64)
        if pts.size != 3 * npts:
            raise MeshInputError(
                f"the Points array holds {pts.size} values, expected 3 x {npts}", path
            )
        pts = pts.reshape(npts, 3)
        faces = []
        for section, conv in (("Polys", triangulate_polygons), ("Strips", _strips_to_triangles)):
            sec = pc.find(section)
            ncells = int(pc.get("NumberOf" + section, "0"))
            if sec is None or ncells == 0:
                continue
            arrays = {e.get("Name"): e for e in sec.findall("DataArray")}
            if "connectivity" not in arrays or "offsets" not in arrays:
                raise MeshInputError(f"{section} lacks its connectivity or offsets array", path)
            conn = dec.array(arrays["connectivity"], section).astype(np.int64)
            ends = dec.array(arrays["offsets"], section).astype(np.int64)
            if ends.size != ncells:
                raise MeshInputError(
                    f"{section} has {ends.size} offsets for {ncells} cells", path
                )
            counts = np.diff(np.concatenate([[0], ends]))
            faces.append(conv(counts, conn, path))
        f = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        all_v.append(pts)
        all_f.append(f + base)
        base += npts
    if not all_v:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(all_v), np.concatenate(all_f)


_READERS: dict[str, Callable[[Path], tuple[NDArray, NDArray]]] = {
    ".obj": _read_obj,
    ".off": _read_off,
    ".ply": _read_ply,
    ".stl": _read_stl,
    ".vtk": _read_vtk,
    ".vtp": _read_vtp,
}


# ============================================================================ writing
def _fmt_rows(prefix: str, arr: NDArray, fmt: str) -> str:
    if arr.shape[0] == 0:
        return ""
    row = prefix + " ".join([fmt] * arr.shape[1]) + "\n"
    return (row * arr.shape[0]) % tuple(arr.ravel().tolist())


def _bytes_obj(v: NDArray, f: NDArray) -> bytes:
    return (
        "# written by symfactor; units mm\n"
        + _fmt_rows("v ", v, "%.17g")
        + _fmt_rows("f ", f + 1, "%d")
    ).encode("ascii")


def _bytes_off(v: NDArray, f: NDArray) -> bytes:
    tri = np.concatenate([np.full((f.shape[0], 1), 3, np.int64), f], axis=1)
    return (
        f"OFF\n# written by symfactor; units mm\n{v.shape[0]} {f.shape[0]} 0\n"
        + _fmt_rows("", v, "%.17g")
        + _fmt_rows("", tri, "%d")
    ).encode("ascii")


def _bytes_ply(v: NDArray, f: NDArray) -> bytes:
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by symfactor; units mm\n"
        f"element vertex {v.shape[0]}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {f.shape[0]}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    rec = np.zeros(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    return header + v.astype("<f8").tobytes() + rec.tobytes()


def _bytes_stl(v: NDArray, f: NDArray) -> bytes:
    tri = v[f]  # (F, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    rec = np.zeros(f.shape[0], dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"] = n
    rec["v"] = tri
    header = b"binary STL written by symfactor; units mm".ljust(80, b" ")
    return header + struct.pack("<I", f.shape[0]) + rec.tobytes()


def _bytes_vtk(v: NDArray, f: NDArray) -> bytes:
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


def _vtp_binary(arr: NDArray, block: int = 1 << 15) -> str:
    """Inline base64 of a zlib-compressed array with a UInt64 block header (VTK's layout)."""
    raw = np.ascontiguousarray(arr).tobytes()
    chunks = [raw[i : i + block] for i in range(0, len(raw), block)]
    comp = [zlib.compress(c, 6) for c in chunks]
    last = len(raw) % block  # size of the last, partial block; 0 when it is full
    head = np.array([len(chunks), block, last] + [len(c) for c in comp], dtype="<u8")
    return base64.b64encode(head.tobytes()).decode() + base64.b64encode(b"".join(comp)).decode()


def _bytes_vtp(v: NDArray, f: NDArray) -> bytes:
    pts = _vtp_binary(v.astype("<f8"))
    conn = _vtp_binary(f.astype("<i8").ravel())
    offs = _vtp_binary(np.arange(3, 3 * f.shape[0] + 1, 3, dtype="<i8"))
    return (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64" compressor="vtkZLibDataCompressor">\n'
        "  <!-- written by symfactor; units mm -->\n"
        "  <PolyData>\n"
        f'    <Piece NumberOfPoints="{v.shape[0]}" NumberOfVerts="0" NumberOfLines="0" '
        f'NumberOfStrips="0" NumberOfPolys="{f.shape[0]}">\n'
        "      <Points>\n"
        '        <DataArray type="Float64" Name="Points" NumberOfComponents="3" format="binary">\n'
        f"          {pts}\n"
        "        </DataArray>\n"
        "      </Points>\n"
        "      <Polys>\n"
        '        <DataArray type="Int64" Name="connectivity" format="binary">\n'
        f"          {conn}\n"
        "        </DataArray>\n"
        '        <DataArray type="Int64" Name="offsets" format="binary">\n'
        f"          {offs}\n"
        "        </DataArray>\n"
        "      </Polys>\n"
        "    </Piece>\n"
        "  </PolyData>\n"
        "</VTKFile>\n"
    ).encode("ascii")


_WRITERS: dict[str, Callable[[NDArray, NDArray], bytes]] = {
    ".obj": _bytes_obj,
    ".off": _bytes_off,
    ".ply": _bytes_ply,
    ".stl": _bytes_stl,
    ".vtk": _bytes_vtk,
    ".vtp": _bytes_vtp,
}


def _write_bytes_safely(path: Path, payload: bytes, overwrite: bool) -> None:
    """Write through a temporary file in the same folder; never clobber unless asked."""

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(payload)

    atomic_write(path, write, overwrite=overwrite, error=MeshInputError, what="mesh file")


def write_mesh(
    path: PathLike, vertices: ArrayLike, faces: ArrayLike | None, overwrite: bool = False
) -> Path:
    """Write a triangle mesh; the format is chosen by the extension.

    Parameters
    ----------
    path : str or Path
        ``.ply``, ``.obj``, ``.off``, ``.vtk`` and ``.vtp`` keep float64 coordinates exactly;
        ``.stl`` stores float32 triangle corners only (see the module docstring).
    vertices : (N, 3) float
        Vertex positions, mm.
    faces : (F, 3) int or None
        Triangles; None or empty for a point set (not allowed for STL).
    overwrite : bool
        An existing file is never replaced unless this is True (so an input mesh cannot be
        overwritten by accident). The file is written through a temporary file, so a failed
        write leaves no half-written mesh.

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    MeshInputError
        Unsupported extension, the file exists, the folder does not exist, or the arrays
        are not a valid mesh.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if p.is_dir():
        raise MeshInputError("is a folder; give a file name to write to", p)
    if ext not in _WRITERS:
        raise MeshInputError(
            f"cannot write format {p.suffix or '(no extension)'!r}; use one of "
            + ", ".join(MESH_EXTENSIONS),
            p,
        )
    v, f = _validated(vertices, faces, p)
    if ext == ".stl" and f.shape[0] == 0:
        raise MeshInputError("STL stores triangles only and the mesh has no faces; use PLY", p)
    _write_bytes_safely(p, _WRITERS[ext](v, f), overwrite)
    return p


# ============================================================================ correspondence
def _canonical_triangles(f: NDArray[np.int64]) -> NDArray[np.int64]:
    s = np.sort(f, axis=1)
    return s[np.lexsort(s.T[::-1])]


def check_mesh_against_template(
    mesh: Mesh,
    n_vertices: int,
    faces: ArrayLike | None = None,
    need_faces: bool = False,
) -> Mesh:
    """Check that a mesh is in correspondence with a template; return it in template order.

    Parameters
    ----------
    mesh : Mesh
        A mesh read with :func:`read_mesh`.
    n_vertices : int
        N, the template's number of vertices.
    faces : (F, 3) int, optional
        The template's triangles. If given and the mesh has faces, both must describe the
        same triangles (the order of the triangles and of the corners inside a triangle may
        differ; the connectivity may not).
    need_faces : bool
        Refuse a mesh without faces (a bare point set).

    Returns
    -------
    Mesh
        ``mesh`` itself, except for an STL file (which has no vertex order of its own): with
        ``faces`` given, its vertices are recovered in template order from the triangle
        corners, and the returned mesh has the template's faces.

    Raises
    ------
    MeshInputError
        Naming the file: wrong vertex count, no faces when they are needed, different
        connectivity, or an STL that cannot be put in template order.
    """
    n = int(n_vertices)
    path = mesh.path
    tf = None
    if faces is not None:
        tf = np.asarray(faces)
        if tf.ndim != 2 or tf.shape[1] != 3 or tf.dtype.kind not in "iu":
            raise MeshInputError(f"the template faces must be an (F, 3) int array, got {tf.shape}")
        tf = tf.astype(np.int64)
    if path is not None and path.suffix.lower() == ".stl":
        return _stl_to_template(mesh, n, tf)
    if mesh.n_vertices != n:
        raise MeshInputError(
            f"has {mesh.n_vertices} vertices but the template has {n}; every mesh must be in "
            "correspondence with the template (same vertices, same order). Register the scan "
            "to the template first.",
            path,
        )
    if need_faces and mesh.n_faces == 0:
        raise MeshInputError("has no faces (it is a point set); a surface mesh is needed", path)
    if tf is not None and mesh.n_faces:
        if mesh.n_faces != tf.shape[0]:
            raise MeshInputError(
                f"has {mesh.n_faces} triangles but the template has {tf.shape[0]}: its "
                "connectivity differs from the template's, so it is not in correspondence",
                path,
            )
        a, b = _canonical_triangles(mesh.faces), _canonical_triangles(tf)
        diff = np.flatnonzero((a != b).any(axis=1))
        if diff.size:
            raise MeshInputError(
                f"its triangles differ from the template's ({diff.size} of {tf.shape[0]} "
                f"differ, e.g. the template has {b[diff[0]].tolist()} where the mesh has "
                f"{a[diff[0]].tolist()}); it is not in correspondence with the template",
                path,
            )
    return mesh


def _stl_to_template(mesh: Mesh, n: int, tf: NDArray[np.int64] | None) -> Mesh:
    path = mesh.path
    if tf is None:
        raise MeshInputError(
            "is an STL file: STL stores separate triangles without shared vertices, so its "
            "vertex order cannot be matched to the template without the template's triangles. "
            "Pass the template faces, or export the mesh as PLY or OBJ.",
            path,
        )
    if tf.size and (tf.min() < 0 or tf.max() >= n):
        raise MeshInputError(f"the template faces refer to vertices outside 0..{n - 1}")
    if mesh.n_faces != tf.shape[0]:
        raise MeshInputError(
            f"is an STL with {mesh.n_faces} triangles but the template has {tf.shape[0]}; "
            "it is not in correspondence with the template",
            path,
        )
    used = np.zeros(n, dtype=bool)
    used[tf.ravel()] = True
    if not used.all():
        raise MeshInputError(
            f"is an STL file, and {int((~used).sum())} template vertices are in no triangle, "
            "so their positions cannot be recovered from an STL; export the mesh as PLY or OBJ",
            path,
        )
    corners = mesh.vertices[mesh.faces]  # (F, 3, 3) in the file's triangle and corner order
    v = np.empty((n, 3))
    v[tf.ravel()] = corners.reshape(-1, 3)
    bad = np.flatnonzero((v[tf] != corners).any(axis=(1, 2)))
    if bad.size:
        raise MeshInputError(
            f"is an STL whose triangles are not the template's triangles in the template's "
            f"order ({bad.size} of {tf.shape[0]} disagree, the first is triangle {int(bad[0])}); "
            "its vertices cannot be put in template order. Export the mesh as PLY or OBJ.",
            path,
        )
    return Mesh(v, tf, path)


# ============================================================================ pairs files
def read_pairs(path: PathLike, n_vertices: int) -> SymmetricTopology:
    """Read the symmetric pairs of a template.

    Parameters
    ----------
    path : str or Path
        Either a text/CSV file with one ``left,right`` pair of 0-based vertex indices per line
        (comma, semicolon, tab or space separated; left = the subject's left, +x), an optional
        header line, ``#`` comments, and a line with a single index (or ``i,i``) for each
        midline vertex
        (if there are no such lines, every vertex in no pair is midline; if there are, pairs
        and midline must cover every vertex); or a ``.npy`` holding a mirror array (N,) or
        pairs (M, 2); or a ``.npz`` with ``mirror``, or ``pairs`` (+ optional ``midline``).
    n_vertices : int
        N, the template's number of vertices.

    Returns
    -------
    SymmetricTopology

    Raises
    ------
    PairsFileError
        (a TopologyError and a MeshInputError) naming the file: missing or unreadable file,
        a line that is not one or two indices, an index out of range, a vertex in two pairs.
    """
    p = Path(path)
    if not p.exists():
        raise PairsFileError("pairs file not found", p)
    if p.is_dir():
        raise PairsFileError("is a folder; a pairs file is needed here", p)
    n = int(n_vertices)
    try:
        if p.suffix.lower() in (".npy", ".npz"):
            return _pairs_from_numpy(p, n)
        return _pairs_from_text(p, n)
    except PairsFileError:
        raise
    except (TopologyError, MeshInputError) as exc:
        raise PairsFileError(str(exc), p) from exc
    except OSError as exc:
        raise PairsFileError(f"cannot be read ({exc.strerror or exc})", p) from exc
    except Exception as exc:
        raise PairsFileError(f"could not be read ({type(exc).__name__}: {exc})", p) from exc


def _pairs_from_numpy(p: Path, n: int) -> SymmetricTopology:
    try:
        loaded = np.load(p, allow_pickle=False)
    except ValueError as exc:
        raise PairsFileError(f"is not a numpy file without pickles ({exc})", p) from exc
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            arrays = {k: loaded[k] for k in loaded.files}
        if "n_vertices" in arrays and int(arrays["n_vertices"]) != n:
            raise PairsFileError(
                f"is for a mesh of {int(arrays['n_vertices'])} vertices, the template has {n}", p
            )
        if "mirror" in arrays:
            return _topology_from_mirror(arrays["mirror"], n, p)
        if "pairs" in arrays:
            return SymmetricTopology.from_pairs(arrays["pairs"], n, arrays.get("midline"))
        raise PairsFileError(
            f"holds no 'mirror' or 'pairs' array (it has {', '.join(arrays) or 'nothing'})", p
        )
    arr = np.asarray(loaded)
    if arr.ndim == 1:
        return _topology_from_mirror(arr, n, p)
    if arr.ndim == 2 and arr.shape[1] == 2:
        return SymmetricTopology.from_pairs(arr, n)
    raise PairsFileError(
        f"holds an array of shape {arr.shape}; expected a mirror array ({n},) or pairs (M, 2)", p
    )


def _topology_from_mirror(mirror: NDArray, n: int, p: Path) -> SymmetricTopology:
    m = np.asarray(mirror).ravel()
    if m.size != n:
        raise PairsFileError(f"the mirror array has {m.size} entries, the template has {n} vertices", p)
    return SymmetricTopology.from_mirror(m)


_SPLIT = re.compile(r"[,\s;]+")


def _pairs_from_text(p: Path, n: int) -> SymmetricTopology:
    raw = p.read_bytes()
    if b"\0" in raw[:4096]:
        raise PairsFileError("is a binary file, not a text file of index pairs", p)
    pairs: list[tuple[int, int]] = []
    midline: list[int] = []
    seen_data = False
    for lineno, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [t for t in _SPLIT.split(line) if t]
        try:
            idx = [int(t) for t in fields]
        except ValueError:
            if not seen_data:  # a header line such as "left,right"
                seen_data = True
                continue
            raise PairsFileError(
                f"line {lineno}: {line[:60]!r} is not one or two whole vertex indices", p
            ) from None
        seen_data = True
        if len(idx) == 2:
            if idx[0] == idx[1]:
                midline.append(idx[0])
            else:
                pairs.append((idx[0], idx[1]))
        elif len(idx) == 1:
            midline.append(idx[0])
        else:
            raise PairsFileError(
                f"line {lineno}: {len(idx)} numbers; a line holds a 'left,right' pair or one "
                "midline index",
                p,
            )
        bad = [i for i in idx if not 0 <= i < n]
        if bad:
            hint = ""
            if bad[0] == n:
                hint = " (indices are 0-based: is the file numbered from 1?)"
            raise PairsFileError(
                f"line {lineno}: vertex index {bad[0]} is outside 0..{n - 1}{hint}", p
            )
    if not pairs and not midline:
        raise PairsFileError("holds no vertex pairs", p)
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return SymmetricTopology.from_pairs(pa, n, np.array(midline, dtype=np.int64) if midline else None)


def write_pairs(path: PathLike, topology: SymmetricTopology, overwrite: bool = False) -> Path:
    """Write a topology as a pairs file that :func:`read_pairs` reads back.

    Parameters
    ----------
    path : str or Path
        ``.npz`` writes ``pairs``, ``midline`` and ``n_vertices`` arrays; any other extension
        (``.csv`` recommended) writes text: a ``left,right`` header, one pair per line, then
        one midline index per line.
    topology : SymmetricTopology
    overwrite : bool
        Replace an existing file only if True.

    Returns
    -------
    Path
    """
    p = Path(path)
    if p.suffix.lower() == ".npz":
        buf = _stdio.BytesIO()
        np.savez(buf, **topology.to_arrays())
        payload = buf.getvalue()
    else:
        lines = [
            f"# symmetric pairs: {topology.n_vertices} vertices, {topology.n_pairs} pairs "
            f"(left = +x, 0-based), {topology.n_midline} midline vertices (single index)",
            "left,right",
        ]
        lines += [f"{a},{b}" for a, b in topology.pairs.tolist()]
        lines += [str(i) for i in topology.midline.tolist()]
        payload = ("\n".join(lines) + "\n").encode("ascii")
    try:
        _write_bytes_safely(p, payload, overwrite)
    except MeshInputError as exc:
        raise PairsFileError(exc.problem, p) from exc
    return p
