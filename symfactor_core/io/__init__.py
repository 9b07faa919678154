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
VTK and VTP are not read with meshio either: meshio 5.3.5 reads no PolyData (neither legacy
POLYDATA nor ``.vtp``) and exits the process on a bad file; the measurements are in
docs/mesh-formats.md (``bench/bench_mesh_io.py``).

Modules
-------
One module per format family, each a pair of functions ``read_<fmt>(raw, path) -> (vertices,
faces)`` and ``bytes_<fmt>(vertices, faces) -> bytes`` used through the tables of this module:
``_text`` (OBJ, OFF), ``_ply``, ``_stl``, ``_vtk`` (legacy), ``_vtp`` (XML PolyData);
``_common`` holds what they share (declared-size checks, number syntax, text rows, polygon
fans and strips, the atomic write); ``_pairs`` the pairs files, whose ``.npy`` headers are
read by :func:`symfactor_core._npy.read_npy_header` (shared with model files). The array
checks of :class:`Mesh` and :func:`write_mesh` are :func:`symfactor_core.geometry.check_vertices`
and :func:`~symfactor_core.geometry.check_faces`; the checks only files need (coordinate
range, degenerate meshes, vertex and face limits) are here. Checking a mesh against the
template's correspondence is :func:`symfactor_core.correspondence.check_mesh_against_template`.

What is refused
---------------
Every file is read through :func:`symfactor_core.files.read_input_bytes`: named pipes,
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
the template's triangles to
:func:`symfactor_core.correspondence.check_mesh_against_template`: if the STL holds the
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

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..files import read_input_bytes
from ..geometry import check_faces, check_vertices
from ..limits import limit
from ._common import PathLike, triangulate_polygons, write_bytes_safely
from ._pairs import PairsFileError, read_pairs, write_pairs
from ._ply import bytes_ply, read_ply
from ._stl import bytes_stl, read_stl
from ._text import bytes_obj, bytes_off, read_obj, read_off
from ._vtk import bytes_vtk, read_vtk
from ._vtp import bytes_vtp, read_vtp

__all__ = [
    "Mesh",
    "PairsFileError",
    "MESH_EXTENSIONS",
    "read_mesh",
    "read_meshes",
    "mesh_files_in",
    "write_mesh",
    "triangulate_polygons",
    "read_pairs",
    "write_pairs",
]

#: File extensions :func:`read_mesh` and :func:`write_mesh` understand (lower case).
MESH_EXTENSIONS: tuple[str, ...] = (".obj", ".off", ".ply", ".stl", ".vtk", ".vtp")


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
    """Check and convert vertices (N, 3) and faces (F, 3); raise MeshInputError naming ``path``.

    The array checks (numbers, shapes, finite coordinates, whole-number face indices in range)
    are :func:`symfactor_core.geometry.check_vertices` / :func:`~symfactor_core.geometry.check_faces`;
    the checks added here are those for files: coordinate range, degenerate meshes and the
    vertex and face limits.
    """
    try:
        v = check_vertices(vertices)
    except MeshInputError as exc:
        raise MeshInputError(exc.problem, path) from exc
    _check_coordinate_range(v, path)
    _check_not_degenerate(v, path)
    if v.shape[0] > limit("MAX_VERTICES"):
        raise MeshInputError(
            f"has {v.shape[0]} vertices, more than the {int(limit('MAX_VERTICES'))} symfactor "
            "works with (raise SYMFACTOR_MAX_VERTICES if this is really intended)",
            path,
        )
    try:
        f = check_faces(faces, v.shape[0], allow_empty=True)
    except MeshInputError as exc:
        raise MeshInputError(exc.problem, path) from exc
    if f.shape[0] > limit("MAX_FACES"):
        raise MeshInputError(
            f"has {f.shape[0]} triangles, more than the {int(limit('MAX_FACES'))} symfactor "
            "works with (raise SYMFACTOR_MAX_FACES if this is really intended)",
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
    if ext not in MESH_EXTENSIONS and not p.exists():  # "nosuchdir": not a format problem
        raise MeshInputError("folder or mesh file not found", p)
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


_READERS: dict[str, Callable[[bytes, Path], tuple[NDArray, NDArray]]] = {
    ".obj": read_obj,
    ".off": read_off,
    ".ply": read_ply,
    ".stl": read_stl,
    ".vtk": read_vtk,
    ".vtp": read_vtp,
}


_WRITERS: dict[str, Callable[[NDArray, NDArray], bytes]] = {
    ".obj": bytes_obj,
    ".off": bytes_off,
    ".ply": bytes_ply,
    ".stl": bytes_stl,
    ".vtk": bytes_vtk,
    ".vtp": bytes_vtp,
}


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
    write_bytes_safely(p, _WRITERS[ext](v, f), overwrite)
    return p
