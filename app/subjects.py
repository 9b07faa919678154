"""Loaded meshes and their symmetry analysis (§5.2 plane, symmetrisation), headless.

:class:`Subject` (a loaded mesh), :class:`SymmetryAnalysis` and :func:`analyse_subject` (plane
fit, alignment to x = 0, symmetrisation: seconds for the Laplacian methods, so the viewer runs
it in a worker), :func:`fit_plane` and the one formatting of the plane and the distance summary
for the panels (:func:`plane_text`, :func:`tilt_degrees`, :func:`distance_summary`).

No Qt, no VTK; imports nothing of the app (layers: :mod:`symfactor_app`). Units: mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symfactor_core.alignment import align_to_symmetry_plane, fit_symmetry_plane
from symfactor_core.errors import MeshInputError
from symfactor_core.topology import SymmetricTopology

__all__ = [
    "Subject", "SymmetryAnalysis", "Plane", "analyse_subject", "aligned_vertices", "fit_plane", "tilt_degrees",
    "plane_text",
    "distance_summary", "no_topology_error", "NO_TOPOLOGY_TEXT",
]

#: Plane fit as plain arrays: (unit normal (3,), offset d mm of ``n . p = d``, a point (3,) mm).
Plane = tuple[NDArray[np.float64], float, NDArray[np.float64]]

#: What the panels say for a mesh that has no symmetric partners.
NO_TOPOLOGY_TEXT = "no symmetric topology: not in correspondence with a template"


@dataclass(eq=False)
class Subject:
    """A loaded mesh. ``topology`` is set when it is in correspondence with the template."""

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    path: Path | None = None
    topology: SymmetricTopology | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])


@dataclass(frozen=True, eq=False)
class SymmetryAnalysis:
    """Plane fit + symmetrisation of one subject (all in the plane-aligned frame, mm).

    Attributes
    ----------
    plane_normal : (3,) unit normal of the fitted plane in the subject's own frame
    plane_offset : float, d of ``n . p = d`` (mm)
    plane_point : (3,) a point of the plane (mm)
    rotation, translation : (3, 3), (3,) mapping the subject onto x = 0: ``y = x @ R.T + t``
    aligned : (N, 3) the subject with its plane at x = 0
    symmetrised : (N, 3) exactly symmetric version of ``aligned``
    distance : (N,) per-vertex distance ``|aligned - symmetrised|``, mm
    method : str
        The symmetrisation method.
    plane_method : str
        How the plane was fitted (``symfactor_core.alignment.PLANE_METHODS``).
    """

    plane_normal: NDArray[np.float64]
    plane_offset: float
    plane_point: NDArray[np.float64]
    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]
    aligned: NDArray[np.float64]
    symmetrised: NDArray[np.float64]
    distance: NDArray[np.float64]
    method: str
    plane_method: str = "midpoints"

    @property
    def mean_distance(self) -> float:
        return float(self.distance.mean())

    @property
    def max_distance(self) -> float:
        return float(self.distance.max())


def fit_plane(vertices: ArrayLike, topology: SymmetricTopology, plane_method: str = "midpoints") -> Plane:
    """Symmetry plane of §5.2 as (normal (3,), offset d mm, point (3,)).

    ``symfactor_core.alignment.fit_symmetry_plane`` (``method=plane_method``: ``"midpoints"``,
    the paper's recipe; ``"eq3"``; ``"robust"``, Welsch-reweighted pairs) as plain arrays for the
    scene layer.
    """
    p = fit_symmetry_plane(np.asarray(vertices, dtype=np.float64), topology, method=plane_method)
    return np.asarray(p.normal, float), float(p.offset), np.asarray(p.point, float)


def no_topology_error(subject: Subject) -> MeshInputError:
    """The error for a compare / symmetrise request on a mesh without symmetric partners."""
    return MeshInputError(
        "this mesh is not in correspondence with the template (it has "
        f"{subject.n_vertices} vertices), so it has no symmetric partners to compare",
        subject.path or subject.name,
    )


def analyse_subject(subject: Subject, method: str = "euclidean", plane_method: str = "midpoints") -> SymmetryAnalysis:
    """Fit the plane, align to x = 0 and symmetrise one subject (the compare view's data).

    Raises
    ------
    MeshInputError
        If the subject has no symmetric topology (not in correspondence with the template).
    """
    if subject.topology is None:
        raise no_topology_error(subject)
    topo = subject.topology
    aligned, plane, tr = align_to_symmetry_plane(subject.vertices, topo, method=plane_method)
    from symfactor_core.symmetrise import symmetrise  # here: the viewer's first frame needs no sparse solver

    sym = symmetrise(aligned, topo, method=method, faces=subject.faces)
    dist = np.linalg.norm(aligned - sym, axis=1)
    return SymmetryAnalysis(plane.normal, plane.offset, plane.point, tr.rotation, tr.translation,
                            aligned, sym, dist, method, plane_method)


def aligned_vertices(subject: Subject, plane_method: str = "midpoints") -> NDArray[np.float64]:
    """The subject moved so its fitted symmetry plane is x = 0, (N, 3) mm: what
    :func:`analyse_subject` calls ``aligned``, without the symmetrisation (a plane fit, about
    10 ms for 11k vertices).

    Raises
    ------
    MeshInputError
        If the subject has no symmetric topology.
    """
    if subject.topology is None:
        raise no_topology_error(subject)
    aligned, _, _ = align_to_symmetry_plane(subject.vertices, subject.topology, method=plane_method)
    return np.asarray(aligned, dtype=np.float64)


def tilt_degrees(normal: ArrayLike) -> float:
    """Angle between the plane normal (3,) and the x axis, degrees (0 for a plane at x = const)."""
    n = np.asarray(normal, dtype=np.float64)
    return float(np.degrees(np.arccos(np.clip(abs(n[0]), 0, 1))))


def plane_text(normal: ArrayLike, offset: float) -> str:
    """The Symmetry panel's two lines for a fitted plane (normal (3,), offset d mm)."""
    n = np.asarray(normal, dtype=np.float64)
    return (f"plane normal ({n[0]:+.4f}, {n[1]:+.4f}, {n[2]:+.4f})\n"
            f"offset d = {float(offset):+.2f} mm, tilt from x axis {tilt_degrees(n):.2f}°")


def distance_summary(analysis: SymmetryAnalysis) -> str:
    """The Symmetrisation panel's line: mean and max distance original <-> symmetrised, mm."""
    return (f"{analysis.method}: distance original ↔ symmetrised mean {analysis.mean_distance:.3f} mm, "
            f"max {analysis.max_distance:.3f} mm")
