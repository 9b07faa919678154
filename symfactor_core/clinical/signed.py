"""The subject's symmetry frame and the signed asymmetry map (clinical assessment, issue 11).

Symmetry frame
    :func:`symmetry_frame` moves a mesh in the template's correspondence so that its symmetry
    plane (§5.2) is x = 0 with the subject's left on +x, then turns it about x and moves it in y
    and z onto a reference (the template), so that +y is up and +z forward as on the template.
    The last step is the 1-D Procrustes problem of the symmetry-aware GPA (§5.4), solved in closed
    form; it fixes only the pose in the plane, never the shape.

Signed asymmetry
    :func:`signed_asymmetry` is ``s_i = m_i . (x_i - x*_i)``, where ``x*_i`` is the mirror image
    (x -> -x) of the partner vertex ``x_sym(i)`` and ``m_i`` the outward normal of the mirrored
    surface there (the partner's normal, mirrored): the distance from ``x_i`` to the mirror image of
    the surface along its normal (to the tangent plane at ``x*_i``), in mm. It is positive where
    this side stands out beyond its mirrored partner and negative where it lies inside it: a right
    occiput flattened by d mm reads about -d on the right and +d on the left. Sliding of the
    correspondence along the surface moves ``x_i`` within that tangent plane and so does not change
    it (to first order); it is zero on a symmetric head, antisymmetric (``s_sym(i) ~ -s_i``) and
    does not depend on the pose. ``method="closest"`` measures to the closest point of the whole
    mirrored surface instead (exact for large sliding, about 50 times slower); ``method="vertices"``
    is ``n_i . (x_i - x*_i)`` along the vertex's own normal. The unsigned map of
    :func:`symfactor_core.asymmetry.asymmetry_map` is ``|x_i - x*_i| / 2`` (the distance to the
    symmetrised self, every direction, half the pair's distance), so ``|s_i|`` is about twice the
    unsigned value where the asymmetry is along the normal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..alignment import RigidTransform, align_to_symmetry_plane, fit_symmetry_plane, plane_to_x0_transform
from ..errors import MeshInputError
from ..geometry import check_faces, outward_normals, points_outward, vertex_normals
from ..scan_plane import refine_scan_symmetry_plane
from ..topology import SymmetricTopology

__all__ = ["SymmetryFrame", "symmetry_frame", "PLANE_METHODS", "outward_normals", "outward_faces", "signed_asymmetry"]


@dataclass(frozen=True, eq=False)
class SymmetryFrame:
    """A mesh in its symmetry frame.

    Attributes
    ----------
    vertices : (N, 3) float, mm
        The mesh with its symmetry plane at x = 0, the subject's left on +x, +y up, +z forward.
    transform : RigidTransform
        Input frame -> symmetry frame (rigid, no scale).
    plane_method : str
        The plane fit used (see :func:`symfactor_core.alignment.fit_symmetry_plane`).
    """

    vertices: NDArray[np.float64]
    transform: RigidTransform
    plane_method: str = "midpoints"


#: Plane fits :func:`symmetry_frame` offers (:func:`symfactor_core.alignment.fit_symmetry_plane`).
PLANE_METHODS = ("surface", "robust", "midpoints", "eq3")


def _rotation_about_x(theta: float) -> NDArray[np.float64]:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def symmetry_frame(vertices: ArrayLike, topology: SymmetricTopology, reference: ArrayLike | None = None,
                   plane_method: str = "surface", faces: ArrayLike | None = None) -> SymmetryFrame:
    """Move a mesh into its symmetry frame (x = 0 plane, then the pose in the plane from ``reference``).

    Parameters
    ----------
    vertices : (N, 3) float, mm
        A mesh in the topology's correspondence, any pose. Not modified.
    topology : SymmetricTopology
    reference : (N, 3) float, mm, optional
        A symmetric shape in the wanted frame (the template). Without it only the plane is fitted.
    plane_method : {"surface", "robust", "midpoints", "eq3"}
        "surface" (default, needs ``faces``): the "robust" pair plane refined on the surface alone
        (:func:`symfactor_core.scan_plane.refine_scan_symmetry_plane`, Tukey-weighted mirror ICP),
        so that neither a one-sided deformity nor vertices sliding along the surface in the
        morph move it. The others are :func:`symfactor_core.alignment.fit_symmetry_plane`'s
        ("robust" reweights the pairs).
    faces : (F, 3) int, optional
        The mesh's triangles (needed by "surface").

    Returns
    -------
    SymmetryFrame
    """
    v = np.asarray(topology.check_vertices(vertices, "mesh"), dtype=float)
    if v.ndim != 2:
        raise MeshInputError(f"symmetry_frame takes one (N, 3) mesh, got shape {v.shape}")
    if plane_method not in PLANE_METHODS:
        raise MeshInputError(f"plane_method must be one of {', '.join(PLANE_METHODS)}, got {plane_method!r}")
    if plane_method == "surface":
        if faces is None:
            raise MeshInputError("the surface symmetry plane needs the mesh's faces")
        plane = refine_scan_symmetry_plane(v, faces, fit_symmetry_plane(v, topology, method="robust")).plane
        t1 = plane_to_x0_transform(plane)
        aligned = t1.apply(v)
    else:
        aligned, _, t1 = align_to_symmetry_plane(v, topology, method=plane_method)
    if reference is None:
        return SymmetryFrame(aligned, t1, plane_method)
    ref = np.asarray(topology.check_vertices(reference, "reference"), dtype=float)
    if ref.shape != v.shape:
        raise MeshInputError(f"the reference has shape {ref.shape}, the mesh {v.shape}")
    a = aligned[:, 1:] - aligned[:, 1:].mean(axis=0)
    r = ref[:, 1:] - ref[:, 1:].mean(axis=0)
    # rotation about x that best maps a onto r (2-D Kabsch in the y-z plane)
    theta = float(np.arctan2(np.sum(a[:, 0] * r[:, 1] - a[:, 1] * r[:, 0]), np.sum(a * r)))
    rx = _rotation_about_x(theta)
    turned = aligned @ rx.T
    shift = np.zeros(3)
    shift[1:] = ref[:, 1:].mean(axis=0) - turned[:, 1:].mean(axis=0)
    t2 = RigidTransform(rx, shift)
    return SymmetryFrame(turned + shift, t2.compose(t1), plane_method)


def outward_faces(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.int64]:
    """(F, 3) ``faces``, reversed if their normals point into the head (the rule of
    :func:`outward_normals`), so that back-face culling removes the inside, not the outside."""
    v = np.asarray(vertices, dtype=float)
    f = check_faces(faces, len(v))
    return f if points_outward(v, vertex_normals(v, f)) else f[:, ::-1].copy()


def signed_asymmetry(vertices: ArrayLike, faces: ArrayLike, topology: SymmetricTopology,
                     aligned: bool = True, method: str = "plane") -> NDArray[np.float64]:
    """Signed asymmetry per vertex, mm: the surface against its mirror image along the normal.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The mesh in its symmetry frame (``aligned=True``), or any pose (then the plane is fitted).
    faces : (F, 3) int
    topology : SymmetricTopology
    aligned : bool
    method : {"plane", "closest", "vertices"}
        "plane" (default): to the mirrored surface's tangent plane at the mirrored partner;
        "closest": to the closest point of the mirrored surface; "vertices": along the vertex's
        own normal to the mirrored partner (see the module docstring).

    Returns
    -------
    (N,) float, mm
        Positive where the side stands out beyond its mirrored partner, negative where it is
        flatter.
    """
    v = np.asarray(topology.check_vertices(vertices, "mesh"), dtype=float)
    if v.ndim != 2:
        raise MeshInputError(f"signed_asymmetry takes one (N, 3) mesh, got shape {v.shape}")
    if method not in ("plane", "closest", "vertices"):
        raise MeshInputError(f"method must be 'plane', 'closest' or 'vertices', got {method!r}")
    f = check_faces(faces, len(v))
    if not aligned:
        v = symmetry_frame(v, topology, faces=f).vertices
    n = outward_normals(v, f)
    if method == "vertices":
        return np.einsum("ij,ij->i", n, v - topology.reflect(v))
    if method == "plane":
        m = topology.reflect(n)  # the mirrored surface's outward normal at each mirrored partner
        return np.einsum("ij,ij->i", m, v - topology.reflect(v))
    from ..correspondence.surface import SurfaceQuery

    mirrored = v * np.array([-1.0, 1.0, 1.0])
    closest, _, _ = SurfaceQuery(mirrored, f[:, ::-1].copy()).closest(v, k=6)
    return np.einsum("ij,ij->i", n, v - closest)
