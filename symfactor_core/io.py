"""Mesh files in and out, and symmetric-pairs files (no Qt, no VTK, no pyvista).

Formats
-------
=========  =============================  ===================================================
extension  read (all parsed here)         written by :func:`write_mesh`
=========  =============================  ===================================================
``.obj``   ``v`` / ``f`` lines            ASCII, ``%.17g``: float64 exact
``.off``   ASCII OFF, COFF, NOFF          ASCII, ``%.17g``: float64 exact
``.ply``   ASCII, binary little and big   binary little-endian, double x, y, z: float64 exact
           endian; any numeric types,
           other properties and elements
           skipped by their layout
``.stl``   binary and ASCII               binary, float32 (STL stores nothing else)
``.vtk``   legacy POLYDATA                legacy 4.2 BINARY, double points: float64 exact
           (ASCII/BINARY, versions 2-5.1)
``.vtp``   XML PolyData                   inline base64, zlib-compressed, Float64 points:
           (ascii, binary, appended raw   float64 exact
           or base64; none/zlib/lzma)
=========  =============================  ===================================================

Vertex order is the order of the file: nothing is merged, dropped or reordered (except STL,
below). Coordinates are taken as millimetres.

Polygons are split into triangles as a fan from their first corner, in file order: a quad
``(a, b, c, d)`` becomes ``(a, b, c), (a, c, d)``; a k-gon ``(v0, ..., vk-1)`` becomes
``(v0, vi, vi+1)`` for i = 1 .. k-2. Files may mix polygon sizes (a binary PLY of quads and
triangles reads like any other). Triangle strips (VTK) become their triangles with the
strip's alternating orientation fixed. Faces with fewer than 3 corners are an error. No
format is read by trimesh: it reorders the faces of files that mix triangles and quads,
splits quads as ``(a, b, c), (c, d, a)``, refuses binary PLY with mixed face sizes, and
cannot be bounded by the checks below.

What is refused
---------------
Every file is read through :func:`symfactor_core._files.read_input_bytes`: named pipes,
devices (``/dev/zero``), sockets, folders and empty files are refused at once, and at most
the file's size is read. Then, before anything is allocated, every count a file declares
(PLY element counts, OFF counts, VTK ``POINTS`` and cell sizes, VTP ``NumberOfPoints`` /
``NumberOfPolys`` / ``NumberOfStrips`` and every data block header, the binary STL triangle
count) is checked against the bytes the file has left and against the limits of
:mod:`symfactor_core.limits` (``MAX_VERTICES``, ``MAX_FACES``; ``SYMFACTOR_<NAME>`` raises
them). Compressed VTP blocks are inflated only up to the size their array needs, and a block
that claims more than zlib's 1032:1 could give is refused. Files must hold exactly what their
header declares: an ASCII PLY or OFF with more or fewer records than its counts, a binary
PLY with bytes after its last record, an OBJ ``f`` line without corners are errors, with the
line number where the content disagrees. Coordinates must be finite and at most
``MAX_COORDINATE_MM`` (1e6 mm) in magnitude. Pairs files (text, ``.npy``, ``.npz``) are read
the same way, and a numpy array whose declared shape is larger than the template can need
is refused before it is read.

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
message, one line, starts with the file's path and says what is wrong. Errors from numpy or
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
from itertools import chain
from pathlib import Path
from typing import Union
from xml.etree import ElementTree

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._files import atomic_write, read_input_bytes
from .errors import MeshInputError, TopologyError
from .limits import limit
from .topology import SymmetricTopology

__all__ = [
    "Mesh",
    "PairsFileError",
    "MESH_EXTENSIONS",
    "read_mesh",
    "read_meshes",
    "mesh_files_in",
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
    _check_coordinate_range(v, path)
    _check_not_degenerate(v, path)
    if v.shape[0] > limit("MAX_VERTICES"):
        raise MeshInputError(
            f"has {v.shape[0]} vertices, more than the {int(limit('MAX_VERTICES'))} symfactor "
            "works with (raise SYMFACTOR_MAX_VERTICES if this is really intended)",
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
        if f.shape[0] > limit("MAX_FACES"):
            raise MeshInputError(
                f"has {f.shape[0]} triangles, more than the {int(limit('MAX_FACES'))} symfactor "
                "works with (raise SYMFACTOR_MAX_FACES if this is really intended)",
                path,
            )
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


def _check_coordinate_range(v: NDArray[np.float64], path: PathLike | None) -> None:
    """Refuse coordinates larger in magnitude than ``MAX_COORDINATE_MM``.

    Parameters
    ----------
    v : (N, 3) float64
        Finite vertex positions, mm.
    path : path or None
        File named in the message.
    """
    cap = float(limit("MAX_COORDINATE_MM"))
    if v.size and (v.max() > cap or v.min() < -cap):  # two reductions, no temporaries
        big = np.abs(v) > cap
        rows = np.flatnonzero(big.any(axis=1))
        k = int(rows[0])
        raise MeshInputError(
            f"{rows.size} vertices have coordinates larger in magnitude than {cap:g} mm, the "
            f"first is vertex {k} at ({', '.join(f'{x:.6g}' for x in v[k])}); coordinates are "
            "taken as mm, and nothing that large is a head (wrong units or a damaged file? "
            "SYMFACTOR_MAX_COORDINATE_MM raises the limit)",
            path,
        )


#: A mesh whose vertices all lie within this many mm of each other (on every axis) is
#: refused as degenerate: no head is that small, and the solvers would divide by ~0.
_DEGENERATE_MM = 1e-6


def _check_not_degenerate(v: NDArray[np.float64], path: PathLike | None) -> None:
    """Refuse a mesh of 2 or more vertices whose bounding box is under ``_DEGENERATE_MM``.

    Parameters
    ----------
    v : (N, 3) float64
        Finite vertex positions, mm.
    path : path or None
        File named in the message.
    """
    if v.shape[0] < 2:
        return
    probe = v[[0, v.shape[0] // 2, -1]]  # a real mesh is told apart by 3 vertices, in µs
    if float(np.abs(probe - probe[0]).max()) >= _DEGENERATE_MM:
        return
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    if extent < _DEGENERATE_MM:
        raise MeshInputError(
            f"degenerate: every vertex is at the same point (all {v.shape[0]} vertices lie "
            f"within {extent:.3g} mm of each other; coordinates are taken as mm)",
            path,
        )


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
    raw = read_input_bytes(p, "mesh file")
    try:
        vertices, faces = _READERS[ext](raw, p)
    except MeshInputError as exc:
        if "\n" in exc.problem or exc.path != p:  # one line, starting with this path
            raise MeshInputError(" ".join(exc.problem.split()), p) from exc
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
        text = " ".join(str(exc).split())[:200]
        raise MeshInputError(
            f"could not be read as a {ext[1:].upper()} file ({type(exc).__name__}: {text})", p
        ) from exc
    return Mesh(vertices, faces, p)


def mesh_files_in(folder: PathLike) -> list[Path]:
    """The mesh files of ``folder``: every file with a mesh extension, not recursive, hidden
    files skipped (also macOS ``._x.ply`` forks), sorted by name.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    list of Path
        Possibly empty.
    """
    return sorted(
        (q for q in Path(folder).iterdir()
         if q.is_file() and q.suffix.lower() in MESH_EXTENSIONS and not q.name.startswith(".")),
        key=lambda q: q.name,
    )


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
            paths = mesh_files_in(root)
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


# ---------------------------------------------------------------------------- declared sizes
def _check_declared(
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
_INT_TEXT = re.compile(r"[+-]?[0-9]+")
_FLOAT_TEXT = re.compile(
    rb"[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)", re.I
)


def _int_word(words: list[str], i: int, what: str, path: Path) -> int:
    """Word ``i`` of a header line as an int, or a MeshInputError saying which value is bad.

    Only plain decimal digits (with an optional sign) are taken, no ``1_0``.
    """
    try:
        if not _INT_TEXT.fullmatch(words[i]):
            raise ValueError(words[i])
        return int(words[i])
    except (ValueError, IndexError):
        got = words[i][:40] if i < len(words) else "nothing"
        raise MeshInputError(
            f"{' '.join(words)[:60]!r}: {what} should be a whole number, got {got!r}", path
        ) from None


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


def _read_obj(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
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
    _check_declared(len(fm), "faces", "MAX_FACES", 0, 0, path, "the file")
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
        bad = next(i for i, t in enumerate(ftok) if not all(_is_int(c.split(b"/", 1)[0]) for c in t))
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
        _check_declared(len(vm), "vertices", "MAX_VERTICES", 0, 0, path, "the file")
        rows = toks if all(len(t) == 3 for t in toks) else [t[:3] for t in toks]
        extra = [w for t in toks for w in t[3:]]
        try:
            if extra:
                np.array(extra, dtype="S").astype(np.float64)
            return np.array(rows, dtype="S").astype(np.float64).reshape(-1, 3)
        except (ValueError, OverflowError):
            bad = next(i for i, t in enumerate(toks) if not all(_is_float(w) for w in t))
    text = vm[bad].group(0).decode(errors="replace").strip()
    raise MeshInputError(
        f"line {_obj_lineno(raw, vm[bad].start())}: a vertex line needs x, y and z as plain "
        f"numbers, optionally with w or r g b (3, 4 or 6 numbers), got {text[:60]!r}",
        path,
    )


def _is_int(text: bytes) -> bool:
    """Whether ``text`` is a plain whole number that fits int64 (no ``1_0``)."""
    if not _INT_TEXT.fullmatch(text.decode("ascii", errors="replace")):
        return False
    return abs(int(text)) < 2**63


def _is_float(text: bytes) -> bool:
    """Whether ``text`` is a plain decimal or exponent number, or nan/inf (no ``1_0``)."""
    return _FLOAT_TEXT.fullmatch(text) is not None


def _refuse_underscores(body: bytes, first_lineno: int, path: Path, what: str = "a number") -> None:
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
def _text_rows(body: bytes, first_lineno: int) -> tuple[list[list[bytes]], list[int] | None]:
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


def _row_lineno(i: int, first_lineno: int, linenos: list[int] | None) -> int:
    return linenos[i] if linenos is not None else first_lineno + i


def _rows_as_floats(
    rows: list[list[bytes]], width: int, what: str, start: int, first: int,
    linenos: list[int] | None, path: Path,
) -> NDArray[np.float64]:
    """Rows of exactly ``width`` numbers -> (len(rows), width) float64; errors name the line."""
    bad = next((i for i, r in enumerate(rows) if len(r) != width), None)
    if bad is not None:
        raise MeshInputError(
            f"line {_row_lineno(start + bad, first, linenos)}: {what} should hold {width} "
            f"numbers but the line holds {len(rows[bad])} (the header's counts disagree with "
            "the content)",
            path,
        )
    try:
        flat = np.fromiter(map(float, chain.from_iterable(rows)), np.float64, width * len(rows))
    except ValueError:
        bad = next(i for i, r in enumerate(rows) if not all(_is_float(t) for t in r))
        raise MeshInputError(
            f"line {_row_lineno(start + bad, first, linenos)}: {what} holds something that is "
            f"not a number ({b' '.join(rows[bad]).decode(errors='replace')[:60]!r})",
            path,
        ) from None
    return flat.reshape(len(rows), width)


def _rows_as_polygons(
    rows: list[list[bytes]], start: int, first: int, linenos: list[int] | None, path: Path
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows ``k i1 .. ik [anything]`` -> counts (P,), connectivity (sum counts,) int64."""
    try:
        lead = np.fromiter((int(r[0]) for r in rows), np.int64, len(rows))
    except (ValueError, OverflowError):
        bad = next(i for i, r in enumerate(rows) if not _is_int(r[0]))
        raise MeshInputError(
            f"line {_row_lineno(start + bad, first, linenos)}: a face should start with its "
            f"number of corners, got {rows[bad][0].decode(errors='replace')[:40]!r}",
            path,
        ) from None
    lens = np.fromiter(map(len, rows), np.int64, len(rows))
    short = np.flatnonzero((lead < 0) | (lead > lens - 1))
    if short.size:
        i = int(short[0])
        raise MeshInputError(
            f"line {_row_lineno(start + i, first, linenos)}: a face announces {int(lead[i])} "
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
            if not all(_is_int(t) for t in r[1 : 1 + k])
        )
        raise MeshInputError(
            f"line {_row_lineno(start + bad, first, linenos)}: face corners must be whole vertex "
            f"numbers, got {b' '.join(rows[bad]).decode(errors='replace')[:60]!r}",
            path,
        ) from None
    return lead, conn


# ---------------------------------------------------------------------------- OFF
_OFF_HEADER = re.compile(r"^(ST)?(C)?(N)?(4)?(n)?OFF$")


def _read_off(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """ASCII OFF -> vertices (N, 3) float64 mm, triangles (F, 3) int64.

    Exactly the declared numbers of vertex and face lines must follow the counts line.
    """
    if b"\0" in raw[:4096]:
        raise MeshInputError("binary OFF is not supported; save it as ASCII OFF, PLY or OBJ", path)
    body = re.sub(rb"#[^\n]*", b"", raw)  # comments (line numbers are kept)
    _refuse_underscores(body, 1, path, "an OFF value")
    rows, linenos = _text_rows(body, 1)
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
    nv = _int_word(rest, 0, "the vertex count", path)
    nf = _int_word(rest, 1, "the face count", path)
    left = len(rows) - pos
    _check_declared(nv, "vertices", "MAX_VERTICES", 1, left, path, "the OFF header", "lines")
    _check_declared(nf, "faces", "MAX_FACES", 1, left - nv, path, "the OFF header", "lines")
    if left != nv + nf:
        raise MeshInputError(
            f"line {_row_lineno(pos + nv + nf, 1, linenos)}: the header declares {nv} vertices "
            f"and {nf} faces, but {left} data lines follow (the counts are wrong, or the file "
            "has extra content)",
            path,
        )
    vrows = rows[pos : pos + nv]
    width = min(map(len, vrows)) if vrows else 3
    if width < 3:
        bad = next(i for i, r in enumerate(vrows) if len(r) < 3)
        raise MeshInputError(
            f"line {_row_lineno(pos + bad, 1, linenos)}: a vertex line needs x, y and z", path
        )
    if any(len(r) != 3 for r in vrows):  # COFF/NOFF: colours or normals after x y z
        vrows = [r[:3] for r in vrows]
    vertices = _rows_as_floats(vrows, 3, "a vertex", pos, 1, linenos, path)
    counts, conn = _rows_as_polygons(rows[pos + nv :], pos + nv, 1, linenos, path)
    return vertices, triangulate_polygons(counts, conn, path)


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
    elements.append((words[1], _int_word(words, 2, "the element count", path), []))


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
        vals = _rows_as_floats(block, len(props), f"a {el.name} record", start, first, linenos, path)
        return [vals[:, j] for j in range(len(props))]
    if len(props) == 1:
        counts, conn = _rows_as_polygons(block, start, first, linenos, path)
        lens = np.fromiter(map(len, block), np.int64, len(block))
        extra = np.flatnonzero(lens != counts + 1)
        if extra.size:
            i = int(extra[0])
            raise MeshInputError(
                f"line {_row_lineno(start + i, first, linenos)}: a {el.name} record announces "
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
                f"line {_row_lineno(start + i, first, linenos)}: does not match the {el.name} "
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


def _read_ply(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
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
        _check_declared(el.count, what, lim, min_bytes, available, path,
                        f"the PLY header's 'element {el.name[:40]}'")
    vertex_el = next((e for e in elements if e.name == "vertex"), None)
    if vertex_el is None:
        raise MeshInputError("the PLY header declares no vertex element", path)
    names = [p.name for p in vertex_el.props]
    missing = [c for c in "xyz" if c not in names or vertex_el.props[names.index(c)].count_code]
    if missing:
        raise MeshInputError(f"the PLY vertex element has no {', '.join(missing)} property", path)
    if fmt == "ascii":
        _refuse_underscores(raw[body_start:], body_line, path, "a PLY value")
        rows, linenos = _text_rows(raw[body_start:], body_line)
    vertices = None
    faces = np.zeros((0, 3), dtype=np.int64)
    pos = body_start
    at = 0  # ASCII: row index
    for el in elements:
        if fmt == "ascii":
            if at + el.count > len(rows):
                end = _row_lineno(len(rows) - 1, body_line, linenos) if rows else body_line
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
            f"line {_row_lineno(at, body_line, linenos)}: data after the records the header "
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
    return vertices, faces


def _ply_faces(value, n: int, path: Path) -> NDArray[np.int64]:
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


# ---------------------------------------------------------------------------- STL
_STL_RECORD = np.dtype([("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
_STL_VERTEX = re.compile(rb"^[ \t]*vertex[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)[ \t]*\r?$", re.M)


def _read_stl(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """Binary or ASCII STL -> merged vertices (N, 3) float64, triangles (F, 3) int64."""
    size = len(raw)
    binary_size = 84 + 50 * struct.unpack("<I", raw[80:84])[0] if size >= 84 else -1
    if size == binary_size:  # binary, even when the header starts with "solid"
        n_tri = (size - 84) // 50
        _check_declared(n_tri, "triangles", "MAX_FACES", 50, size - 84, path, "the STL header")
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
    _check_declared(n_facet, "triangles", "MAX_FACES", 0, 0, path, "the ASCII STL")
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
            if self.last and not self.binary and _FLOAT_TEXT.fullmatch(words[0]):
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
        _check_declared(n, what, "", self.min_bytes(type_name), self.left, self.path,
                        f"the {what} header")
        code = _VTK_LEGACY_TYPES[type_name.lower()]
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


def _read_vtk(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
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
            n = _int_word(words, 1, "the number of points", path)
            if len(words) < 3:
                raise MeshInputError("the POINTS line does not name a data type", path)
            _check_declared(n, "points", "MAX_VERTICES", 3 * cur.min_bytes(words[2]), cur.left,
                            path, "POINTS")
            points = cur.array(3 * n, words[2], "POINTS coordinates").astype(np.float64).reshape(n, 3)
        elif key in ("POLYGONS", "TRIANGLE_STRIPS", "VERTICES", "LINES"):
            n = _int_word(words, 1, "the number of cells", path)
            size = _int_word(words, 2, "the cell list size", path)
            _check_declared(n, f"{key} cells", "MAX_FACES", 0, 0, path, key)
            if version >= 5.0:
                counts, conn = _legacy_offsets_cells(cur, key, n, size, path)
            else:
                flat = cur.array(size, "int", f"{key} cell entries").astype(np.int64)
                counts, conn = _split_counted_list(flat, n, path)
            if key == "POLYGONS":
                polys.append(triangulate_polygons(counts, conn, path))
            elif key == "TRIANGLE_STRIPS":
                polys.append(_strips_to_triangles(counts, conn, path))
        elif key == "METADATA":
            cur.skip_metadata()
        elif key == "FIELD":
            n_arrays = _int_word(words, 2, "the number of field arrays", path)
            _check_declared(n_arrays, "field arrays", "", 4, cur.left, path, "FIELD")
            for _ in range(n_arrays):
                w = cur.line()
                if w is None or len(w) < 4:
                    raise MeshInputError("a FIELD array header is damaged", path)
                if w[3].lower() in ("string", "utf8_string", "variant"):
                    raise MeshInputError(
                        f"FIELD data of type {w[3][:40]} is not supported; remove the field data",
                        path,
                    )
                comps = _int_word(w, 1, "the number of components", path)
                tuples = _int_word(w, 2, "the number of tuples", path)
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
#: zlib cannot compress better than about 1032:1; a block header claiming more is damaged
_MAX_COMPRESSION_RATIO = 1032


class _VtpDecoder:
    """Decodes the DataArrays of one .vtp file (ascii, binary inline, appended raw/base64).

    Every array is read with the number of values the file's counts imply; block headers
    are checked against it before anything is decoded, and decompression stops there.
    """

    def __init__(
        self, root: ElementTree.Element, appended: bytes | None, encoding: str, path: Path
    ) -> None:
        self.path = path
        self.order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
        header_type = root.get("header_type", "UInt32")
        if header_type not in ("UInt32", "UInt64"):
            raise MeshInputError(f"unsupported header_type {header_type[:40]!r}", path)
        self.header = np.dtype(self.order + ("u4" if header_type == "UInt32" else "u8"))
        comp = root.get("compressor")
        if comp in (None, ""):
            self.compressor = None
        elif comp in ("vtkZLibDataCompressor", "vtkLZMADataCompressor"):
            self.compressor = comp
        else:
            raise MeshInputError(
                f"compressor {comp[:40]} is not supported (zlib and LZMA are); re-save the file "
                "with zlib compression or none",
                path,
            )
        self.appended = appended
        self.encoding = encoding
        self._next_offset: dict[int, int] = {}
        if appended is not None and encoding != "raw":
            offs = sorted({self._offset(e) for e in root.iter("DataArray") if e.get("offset")})
            self._next_offset = {a: b for a, b in zip(offs, offs[1:])}

    def _offset(self, el: ElementTree.Element) -> int:
        try:
            off = int(el.get("offset", "0"))
        except ValueError:
            raise MeshInputError(f"a DataArray offset is not a number: {el.get('offset')[:40]!r}",
                                 self.path) from None
        if off < 0:
            raise MeshInputError(f"a DataArray has a negative offset ({off})", self.path)
        return off

    def min_bytes(self, el: ElementTree.Element) -> float:
        """The fewest file bytes one value of this array can take."""
        if el.get("format", "ascii") == "ascii":
            return 2
        size = np.dtype(_VTK_XML_TYPES.get(el.get("type"), "u1")).itemsize
        return size / _MAX_COMPRESSION_RATIO if self.compressor else size

    # .... block layer
    def _words(self, buf: bytes, start: int, count: int, what: str) -> list[int]:
        hs = self.header.itemsize
        if start < 0 or count < 0 or start + count * hs > len(buf):
            raise MeshInputError(
                f"{what}: the data block header runs past the end of the data (truncated or "
                "damaged file)",
                self.path,
            )
        return [int(x) for x in np.frombuffer(buf, self.header, count, start)]

    def _inflate(self, block: bytes, expect: int, what: str) -> bytes:
        """Decompress one block into exactly ``expect`` bytes, never more."""
        try:
            if self.compressor == "vtkZLibDataCompressor":
                d = zlib.decompressobj()
                out = d.decompress(block, expect)
                if not d.eof and d.decompress(d.unconsumed_tail, 1):
                    raise MeshInputError(
                        f"{what}: a compressed block holds more than the {expect} bytes its "
                        "header declares",
                        self.path,
                    )
                done = d.eof
            else:
                d = lzma.LZMADecompressor()
                out = d.decompress(block, max_length=expect)
                if not d.eof and d.decompress(b"", max_length=1):
                    raise MeshInputError(
                        f"{what}: a compressed block holds more than the {expect} bytes its "
                        "header declares",
                        self.path,
                    )
                done = d.eof
        except (zlib.error, lzma.LZMAError, EOFError) as exc:
            raise MeshInputError(f"{what}: a compressed block is damaged ({exc})", self.path) from exc
        if len(out) != expect or not done:
            raise MeshInputError(
                f"{what}: a compressed block gives {len(out)} bytes{'' if done else ' and is incomplete'}"
                f", its header declares {expect}",
                self.path,
            )
        return out

    def _compressed(self, head: list[int], sizes: list[int], payload: bytes, start: int,
                    nbytes: int, what: str) -> tuple[bytes, int]:
        """Inflate the blocks described by ``head`` = (nb, block size, last size) and sizes."""
        nb, bs, last = head
        total = 0 if nb == 0 else (nb - 1) * bs + (last if last else bs)
        if total != nbytes:
            raise MeshInputError(
                f"{what}: the data blocks hold {total} bytes, but the array's declared size "
                f"needs {nbytes}",
                self.path,
            )
        if any(s < 0 for s in sizes) or start + sum(sizes) > len(payload):
            raise MeshInputError(f"{what}: the compressed data is truncated", self.path)
        if nbytes > _MAX_COMPRESSION_RATIO * max(1, sum(sizes)):
            raise MeshInputError(
                f"{what}: {sum(sizes)} compressed bytes cannot hold the {nbytes} bytes the "
                "header declares (damaged file)",
                self.path,
            )
        out, a = [], start
        for i, s in enumerate(sizes):
            expect = last if (i == nb - 1 and last) else bs
            out.append(self._inflate(payload[a : a + s], expect, what))
            a += s
        return b"".join(out), a

    def _from_bytes(self, buf: bytes, start: int, nbytes: int, what: str) -> bytes:
        """Raw (appended) layout: header then payload."""
        hs = self.header.itemsize
        if self.compressor is None:
            (size,) = self._words(buf, start, 1, what)
            if size != nbytes:
                raise MeshInputError(
                    f"{what}: the data block holds {size} bytes, but the array's declared size "
                    f"needs {nbytes}",
                    self.path,
                )
            if start + hs + size > len(buf):
                raise MeshInputError(f"{what}: the data is truncated", self.path)
            return buf[start + hs : start + hs + size]
        head = self._words(buf, start, 3, what)
        sizes = self._words(buf, start + 3 * hs, head[0], what)
        return self._compressed(head, sizes, buf, start + (3 + head[0]) * hs, nbytes, what)[0]

    def _b64(self, text: str, what: str) -> bytes:
        try:
            return base64.b64decode(text)
        except ValueError as exc:
            raise MeshInputError(f"{what}: the base64 data is damaged ({exc})", self.path) from exc

    def _from_base64(self, text: str, nbytes: int, what: str) -> bytes:
        """Base64 layout: header and payload, encoded together or one after the other."""
        t = "".join(text.split())
        hs = self.header.itemsize
        if self.compressor is None:
            first = 4 * ((hs + 2) // 3)
            if t[:first].endswith("="):  # header encoded on its own
                (size,) = self._words(self._b64(t[:first], what), 0, 1, what)
                data, at = self._b64(t[first:], what), 0
            else:
                data = self._b64(t, what)
                (size,), at = self._words(data, 0, 1, what), hs
            if size != nbytes:
                raise MeshInputError(
                    f"{what}: the data block holds {size} bytes, but the array's declared size "
                    f"needs {nbytes}",
                    self.path,
                )
            if at + size > len(data):
                raise MeshInputError(f"{what}: the data is truncated", self.path)
            return data[at : at + size]
        lead = self._b64(t[: 4 * hs], what)  # 3 header words, always 4*hs characters
        nb = self._words(lead, 0, 1, what)[0]
        if nb < 0 or 4 * ((3 + nb) * hs) > 3 * len(t) + 12:
            raise MeshInputError(f"{what}: the data block header is damaged", self.path)
        hchars = 4 * (((3 + nb) * hs + 2) // 3)
        head = self._b64(t[:hchars], what)
        words = self._words(head, 0, 3 + nb, what)
        payload = self._b64(t[hchars:], what)
        return self._compressed(words[:3], words[3:], payload, 0, nbytes, what)[0]

    def array(self, el: ElementTree.Element, what: str, count: int) -> NDArray:
        """The ``count`` values of DataArray ``el``, native byte order, declared type."""
        tname = el.get("type")
        if tname not in _VTK_XML_TYPES:
            raise MeshInputError(f"{what}: unsupported DataArray type {str(tname)[:40]!r}", self.path)
        dt = np.dtype(self.order + _VTK_XML_TYPES[tname])
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            text = (el.text or "").split()
            if len(text) != count:
                raise MeshInputError(
                    f"{what}: the array holds {len(text)} values, but {count} are declared",
                    self.path,
                )
            try:
                if dt.kind == "f":  # parse, then round to the declared type as VTK does
                    return np.fromiter(map(float, text), np.float64, count).astype(dt.newbyteorder("="))
                return np.fromiter(map(int, text), np.int64, count)
            except (ValueError, OverflowError):
                raise MeshInputError(f"{what}: a value is not a {tname} number", self.path) from None
        nbytes = count * dt.itemsize
        if fmt == "binary":
            payload = self._from_base64(el.text or "", nbytes, what)
        elif fmt == "appended":
            if self.appended is None:
                raise MeshInputError(f"{what} refers to appended data but there is none", self.path)
            offset = self._offset(el)
            if self.encoding == "raw":
                payload = self._from_bytes(self.appended, offset, nbytes, what)
            else:
                text = self.appended.decode("ascii", errors="replace")
                # one array's base64 runs from its offset to the next offset (or the end)
                end = self._next_offset.get(offset, len(text))
                payload = self._from_base64(text[offset:end], nbytes, what)
        else:
            raise MeshInputError(f"{what}: unknown DataArray format {fmt[:40]!r}", self.path)
        return np.frombuffer(payload, dtype=dt, count=count).astype(dt.newbyteorder("="))


def _xml_int(el: ElementTree.Element, name: str, path: Path) -> int:
    """An integer attribute (0 when absent)."""
    text = el.get(name, "0")
    try:
        return int(text)
    except ValueError:
        raise MeshInputError(f"{name}={text[:40]!r} is not a whole number", path) from None


def _read_vtp(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """VTK XML PolyData -> vertices (N, 3) float64 mm, triangles (F, 3) int64."""
    data = raw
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
        if tag_end < 0 or under < 0 or close < under:
            raise MeshInputError("the appended data section is damaged", path)
        appended = data[under + 1 : close]
        if encoding != "raw":
            appended = appended.rstrip()
        xml = data[:app_at] + b"</VTKFile>"
    else:
        xml = data
    if b"<!ENTITY" in xml or b"<!DOCTYPE" in xml:
        raise MeshInputError("holds XML entity or DOCTYPE declarations, which VTK files never do", path)
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise MeshInputError(f"is not a valid VTK XML file ({exc})", path) from exc
    if root.tag != "VTKFile":
        raise MeshInputError(f"is not a VTK XML file (root element <{root.tag[:40]}>)", path)
    if root.get("type") != "PolyData":
        raise MeshInputError(
            f"holds a {str(root.get('type'))[:40]} dataset; only PolyData (surface meshes) can be "
            "read. Extract its surface (e.g. ParaView's Extract Surface) and save it as .vtp",
            path,
        )
    dec = _VtpDecoder(root, appended, encoding, path)
    pieces = root.findall("./PolyData/Piece")
    if not pieces:
        raise MeshInputError("has no PolyData Piece", path)
    all_v, all_f, base = [], [], 0
    for pc in pieces:
        npts = _xml_int(pc, "NumberOfPoints", path)
        pa = pc.find("./Points/DataArray")
        if pa is None:
            if npts:
                raise MeshInputError("has no Points array", path)
            continue
        if _xml_int(pa, "NumberOfComponents", path) not in (0, 3) and npts:
            raise MeshInputError("the Points array does not have 3 components", path)
        _check_declared(base + npts, "points", "MAX_VERTICES", 3 * dec.min_bytes(pa), len(data),
                        path, "NumberOfPoints")
        pts = dec.array(pa, "Points", 3 * npts).astype(np.float64).reshape(npts, 3)
        faces = []
        for section, conv in (("Polys", triangulate_polygons), ("Strips", _strips_to_triangles)):
            sec = pc.find(section)
            ncells = _xml_int(pc, "NumberOf" + section, path)
            if sec is None:
                if ncells:
                    raise MeshInputError(
                        f"NumberOf{section}={ncells} but the piece has no {section} section", path
                    )
                continue
            arrays = {e.get("Name"): e for e in sec.findall("DataArray")}
            if "connectivity" not in arrays or "offsets" not in arrays:
                raise MeshInputError(f"{section} lacks its connectivity or offsets array", path)
            _check_declared(ncells, f"{section} cells", "MAX_FACES",
                            dec.min_bytes(arrays["offsets"]), len(data), path,
                            f"NumberOf{section}")
            ends = dec.array(arrays["offsets"], f"{section} offsets", ncells).astype(np.int64)
            counts = np.diff(np.concatenate([[0], ends]))
            if np.any(counts < 0):
                raise MeshInputError(f"{section}: the offsets decrease", path)
            n_conn = int(ends[-1]) if ends.size else 0
            _check_declared(n_conn, f"{section} connectivity entries", "", 0, 0, path, section)
            if n_conn - 2 * ncells > limit("MAX_FACES"):
                _check_declared(n_conn - 2 * ncells, "triangles", "MAX_FACES", 0, 0, path, section)
            conn = dec.array(arrays["connectivity"], f"{section} connectivity", n_conn)
            faces.append(conv(counts, conn.astype(np.int64), path))
        f = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        all_v.append(pts)
        all_f.append(f + base)
        base += npts
    if not all_v:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(all_v), np.concatenate(all_f)


_READERS: dict[str, Callable[[bytes, Path], tuple[NDArray, NDArray]]] = {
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
    n = int(n_vertices)
    raw = read_input_bytes(p, "pairs file", PairsFileError)
    try:
        if p.suffix.lower() in (".npy", ".npz"):
            return _pairs_from_numpy(raw, p, n)
        return _pairs_from_text(raw, p, n)
    except PairsFileError:
        raise
    except (TopologyError, MeshInputError) as exc:
        raise PairsFileError(" ".join(str(exc).split()), p) from exc
    except OSError as exc:
        raise PairsFileError(f"cannot be read ({exc.strerror or exc})", p) from exc
    except Exception as exc:
        text = " ".join(str(exc).split())[:200]
        raise PairsFileError(f"could not be read ({type(exc).__name__}: {text})", p) from exc


def _npy_from_stream(fh, size: int, cap: int, name: str, p: Path) -> NDArray:
    """One ``.npy`` array from a stream, its declared shape checked before reading.

    Parameters
    ----------
    fh : binary file-like
        Positioned at the start of the ``.npy`` data.
    size : int
        Bytes the stream can give (the file's size, or the archive member's size).
    cap : int
        The most values a pairs array can sensibly hold (2 N + 16 for a template of N).
    name : str
        The array's name, for messages.
    p : Path

    Returns
    -------
    ndarray
        Of the declared shape and dtype (no pickles).
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh)
        else:
            shape, fortran, dtype = fmt.read_array_header_2_0(fh)
    except (ValueError, EOFError, SyntaxError) as exc:
        text = " ".join(str(exc).split())[:120]
        raise PairsFileError(f"{name} is not a valid numpy array ({text})", p) from exc
    if dtype.hasobject:
        raise PairsFileError(
            f"{name} holds Python objects; pairs files are numpy files without pickles", p
        )
    count = int(np.prod(shape, dtype=object))
    if count > cap:
        raise PairsFileError(
            f"{name} declares an array of shape {tuple(shape)}, far more values than a "
            f"template of {(cap - 16) // 2} vertices needs",
            p,
        )
    nbytes = count * dtype.itemsize
    if nbytes > size:
        raise PairsFileError(
            f"{name} declares {nbytes} bytes of data but the file holds only {size} (truncated)", p
        )
    data = fh.read(nbytes)
    if len(data) != nbytes:
        raise PairsFileError(f"{name} is truncated ({len(data)} of {nbytes} bytes)", p)
    arr = np.frombuffer(data, dtype=dtype, count=count)
    return arr.reshape(shape, order="F" if fortran else "C")


def _npz_arrays(raw: bytes, p: Path, cap: int) -> dict[str, NDArray]:
    """The arrays of an ``.npz`` archive, each member's size checked before it is inflated."""
    import zipfile

    try:
        zf = zipfile.ZipFile(_stdio.BytesIO(raw))
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as exc:
        raise PairsFileError(f"is not a valid .npz archive ({exc})", p) from exc
    arrays: dict[str, NDArray] = {}
    with zf:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if info.file_size > _MAX_COMPRESSION_RATIO * max(1, info.compress_size) + 4096:
                raise PairsFileError(f"member {name[:40]!r} of the archive is damaged", p)
            try:
                with zf.open(info) as fh:
                    arrays[name] = _npy_from_stream(fh, info.file_size, cap, f"array {name[:40]!r}", p)
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
                    OSError) as exc:
                raise PairsFileError(f"member {name[:40]!r} of the archive is damaged ({exc})", p) from exc
    return arrays


def _pairs_from_numpy(raw: bytes, p: Path, n: int) -> SymmetricTopology:
    """A ``.npy`` (mirror (N,) or pairs (M, 2)) or ``.npz`` pairs file from its bytes."""
    cap = 2 * n + 16
    if raw[:2] == b"PK" or p.suffix.lower() == ".npz":
        arrays = _npz_arrays(raw, p, cap)
        if "n_vertices" in arrays:
            nv = np.asarray(arrays["n_vertices"])
            if nv.size != 1 or nv.dtype.kind not in "iu" or int(nv.ravel()[0]) != n:
                raise PairsFileError(
                    f"is for a mesh of {nv.ravel()[:1].tolist()} vertices, the template has {n}", p
                )
        if "mirror" in arrays:
            return _topology_from_mirror(arrays["mirror"], n, p)
        if "pairs" in arrays:
            return SymmetricTopology.from_pairs(arrays["pairs"], n, arrays.get("midline"))
        raise PairsFileError(
            f"holds no 'mirror' or 'pairs' array (it has {', '.join(arrays)[:100] or 'nothing'})", p
        )
    arr = _npy_from_stream(_stdio.BytesIO(raw), len(raw), cap, "the array", p)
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


def _pairs_from_text(raw: bytes, p: Path, n: int) -> SymmetricTopology:
    """A text pairs file (see :func:`read_pairs`) from its bytes."""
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
        if not all(_INT_TEXT.fullmatch(t) for t in fields):
            if not seen_data:  # a header line such as "left,right"
                seen_data = True
                continue
            raise PairsFileError(
                f"line {lineno}: {line[:60]!r} is not one or two whole vertex indices", p
            )
        long = next((t for t in fields if len(t.lstrip("+-")) > 18), None)
        if long is not None:  # int() of 4,300+ digits raises; no vertex number is that long
            raise PairsFileError(
                f"line {lineno}: {long[:20]!r}... ({len(long)} digits) is not a valid vertex "
                "number",
                p,
            )
        idx = [int(t) for t in fields]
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
