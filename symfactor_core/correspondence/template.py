"""The template of a command (§5.1): finding it, and checking meshes against it.

* :func:`resolve_template` is the one place a command turns ``--template`` / ``--pairs`` /
  ``--template-landmarks`` into a :class:`Template` (vertices, faces, symmetric topology,
  landmarks), with one default (:data:`DEFAULT_TEMPLATE`, or the shipped template with the
  meshes' vertex count) and pairs files always oriented (+x = the subject's left). Used by
  ``symfactor correspond`` and by the commands that read meshes already in correspondence.
* :func:`check_mesh_against_template` checks that a mesh read from a file is in the template's
  correspondence (and puts an STL back into template vertex order).

Making a symmetric template from a mesh is :mod:`symfactor_core.correspondence.symmetric_template`.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..datasets import DATASETS, load_dataset
from ..errors import MeshInputError
from ..geometry import check_faces
from ..io import Mesh, read_mesh, read_pairs
from ..landmarks import read_landmarks
from ..topology import SymmetricTopology

__all__ = [
    "DEFAULT_TEMPLATE",
    "Template",
    "resolve_template",
    "orient_topology",
    "check_mesh_against_template",
]

#: The template used when none is named and no vertex count picks one: the first shipped one.
DEFAULT_TEMPLATE = DATASETS[0]


# ====================================================================== resolving the template
@dataclass(frozen=True, eq=False)
class Template:
    """A template: the topology, triangles and vertices that meshes are put in correspondence with.

    Attributes
    ----------
    name : str
        The shipped dataset's name, the template file's stem, or ``"first input"`` (no template
        given: the first input mesh's triangles).
    topology : SymmetricTopology
        Oriented: each pair's left is the vertex on the template's +x side.
    faces : (F, 3) int64 or None
        None only for ``"first input"`` when that mesh has no faces.
    vertices : (N, 3) float64 or None, mm
        None for ``"first input"``.
    landmark_names : tuple of str or None
        Names of the template's landmarks (a shipped template's own, or ``landmarks=``).
    landmarks : (L,) int64 or None
        Template vertex index of each named landmark.
    source : str or None
        What was asked for: the dataset name or the file path as given (None: "first input").
    """

    name: str
    topology: SymmetricTopology
    faces: NDArray[np.int64] | None
    vertices: NDArray[np.float64] | None
    landmark_names: tuple[str, ...] | None = None
    landmarks: NDArray[np.int64] | None = field(default=None, repr=False)
    source: str | None = None

    @property
    def n_vertices(self) -> int:
        return self.topology.n_vertices


def orient_topology(topology: SymmetricTopology, reference: ArrayLike) -> SymmetricTopology:
    """The topology with each pair's left = the vertex on the +x side of ``reference``.

    A mirror array says which vertices are partners but not which one is the subject's left;
    the template (or, without one, the first mesh) is taken to be in the usual frame (+x =
    subject's left, +y up, +z forward). Pairs files that list (left, right) explicitly are
    consistent with this already, and are returned unchanged.

    Parameters
    ----------
    topology : SymmetricTopology
    reference : (N, 3) float, mm

    Returns
    -------
    SymmetricTopology
        ``topology`` itself when it is oriented already, else a new one.
    """
    x = np.asarray(reference, dtype=float)[:, 0]
    if np.sum(x[topology.left] - x[topology.right]) >= 0:
        return topology
    return SymmetricTopology.from_mirror(topology.mirror, vertices=reference)


def _shipped_name(n_vertices: int | None, first_mesh: Mesh | None) -> str:
    """The default: the first shipped template with ``n_vertices`` vertices (any when None)."""
    if n_vertices is None:
        return DEFAULT_TEMPLATE
    matches = [d for d in DATASETS if load_dataset(d).n_vertices == n_vertices]
    if not matches:
        raise MeshInputError(
            f"{getattr(first_mesh, 'path', None) or 'the first mesh'}: has {n_vertices} "
            "vertices, which matches no shipped template "
            f"({', '.join(f'{d}: {load_dataset(d).n_vertices}' for d in DATASETS)}); "
            "give --pairs FILE with the symmetric pairs of your template"
        )
    return matches[0]


def _snap_landmarks(path: str, vertices: NDArray[np.float64]) -> tuple[tuple[str, ...], NDArray[np.int64]]:
    """Names and nearest template vertex of each landmark in a landmark file."""
    lm = read_landmarks(path)
    return tuple(lm.names), cKDTree(vertices).query(lm.points)[1].astype(np.int64)


def resolve_template(
    template: str | None = None,
    pairs: str | None = None,
    *,
    landmarks: str | None = None,
    n_vertices: int | None = None,
    first_mesh: Mesh | None = None,
    exact_symmetry: bool = False,
) -> Template:
    """The template named on a command line (``--template``, ``--pairs``, ``--template-landmarks``).

    Parameters
    ----------
    template : str, optional
        A shipped dataset name (``ict_head``, ``makehuman_head``, ``meshmonk_faces``) or a
        mesh file (not STL) giving the template's vertices and triangles. None: the first
        shipped template with ``n_vertices`` vertices (:data:`DEFAULT_TEMPLATE` when
        ``n_vertices`` is None); with ``pairs`` and ``first_mesh``, that mesh's triangles.
    pairs : str, optional
        A pairs file (see :func:`symfactor_core.io.read_pairs`); required for a template file,
        optional for a shipped template (it replaces the shipped pairing). Always oriented
        (:func:`orient_topology`) on the template's (or the first mesh's) vertices.
    landmarks : str, optional
        A landmark file on the template; each point is snapped to its nearest template vertex.
        Default: a shipped template's own landmarks, none for a file.
    n_vertices : int, optional
        The vertex count of the meshes to be checked against the template (they are in its
        correspondence); a template with another count is refused.
    first_mesh : io.Mesh, optional
        The first input mesh: its faces are the template's when no template is given.
    exact_symmetry : bool
        Make a shipped template's vertices exactly symmetric (``topology.symmetric_part``;
        they are symmetric to 0.05 mm as shipped), as template morphing needs. A template file
        is used as given (make one with :func:`make_symmetric_template`).

    Returns
    -------
    Template

    Raises
    ------
    MeshInputError
        Naming what to give: no shipped template fits, a file template without ``pairs``, an
        STL template, or a vertex count that differs from ``n_vertices``.
    TopologyError, LandmarkError
        From reading the pairs or the landmark file.
    """
    if template in DATASETS or (template is None and pairs is None):
        name = template if template is not None else _shipped_name(n_vertices, first_mesh)
        head = load_dataset(name)
        if n_vertices is not None and head.n_vertices != n_vertices:
            raise MeshInputError(
                f"the meshes have {n_vertices} vertices but template {name} has "
                f"{head.n_vertices}; they are not in its correspondence"
            )
        topology = orient_topology(read_pairs(pairs, head.n_vertices), head.vertices) if pairs else head.topology
        verts = topology.symmetric_part(head.vertices) if exact_symmetry else head.vertices
        names, idx = head.landmark_names, head.landmarks
        if landmarks is not None:
            names, idx = _snap_landmarks(landmarks, verts)
        return Template(name, topology, head.faces, verts, names, idx, name)
    if pairs is None:
        raise MeshInputError(
            f"template {template} is not a shipped dataset ({', '.join(DATASETS)}), so --pairs FILE "
            "is needed to know which vertices are symmetric partners"
        )
    if template is None:
        if first_mesh is not None:
            topology = read_pairs(pairs, first_mesh.vertices.shape[0] if n_vertices is None else n_vertices)
            return Template("first input", orient_topology(topology, first_mesh.vertices), first_mesh.faces, None)
        if n_vertices is None:
            raise MeshInputError("--pairs needs --template FILE (the mesh whose vertices the pairs number)")
        return Template("first input", read_pairs(pairs, n_vertices), None, None)
    if Path(template).suffix.lower() == ".stl":
        raise MeshInputError(
            "an STL file cannot define a template: it does not store shared vertices, so "
            "its vertex order is lost; export the template as PLY or OBJ", template
        )
    if n_vertices is not None:
        topology = read_pairs(pairs, n_vertices)
    mesh = read_mesh(template)
    if n_vertices is not None and mesh.vertices.shape[0] != n_vertices:
        raise MeshInputError(
            f"the template has {mesh.vertices.shape[0]} vertices but the scans have {n_vertices}",
            template,
        )
    if n_vertices is None:
        topology = read_pairs(pairs, mesh.n_vertices)
    verts = np.array(mesh.vertices, dtype=np.float64)
    file_names: tuple[str, ...] | None = None
    file_idx: NDArray[np.int64] | None = None
    if landmarks is not None:
        file_names, file_idx = _snap_landmarks(landmarks, verts)
    return Template(Path(template).stem, orient_topology(topology, verts), np.array(mesh.faces, dtype=np.int64),
                    verts, file_names, file_idx, str(template))


# ====================================================================== checking meshes against it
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
    tf = None if faces is None else check_faces(faces, n, "the template faces", allow_empty=True)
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
