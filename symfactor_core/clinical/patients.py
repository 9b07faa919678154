"""Patients with planted, known deformities on top of population heads (ground truth for issue 11).

Each function takes a head in the ``ict_head`` template's frame (x = the subject's left, y up, z
forward, symmetry plane x = 0, as ``generate_ict_population(..., pose=False)`` gives) and returns
a displacement (N, 3) mm to add to it, zero on the other side of the midline. The profiles are
smooth bumps ``depth (1 - (r / radius)^2)^2`` (r the distance to the bump's centre) along the
lightly smoothed normals (:func:`symfactor_core.perturb.smoothed_normals`), so the deformity is
off any model of ours by construction.

- :func:`deformational_plagiocephaly`: unilateral occipital flattening (inward, 4-12 mm), with the
  compensating ipsilateral frontal bossing (outward, 40 % of the depth) and the ipsilateral ear
  moved forward (30 % of the depth, mm), as the parallelogram head shape of positional plagiocephaly.
- :func:`hemifacial_microsomia`: one-sided mandibular hypoplasia: the mandible and chin of one
  side pushed inward (toward the bone) by up to ``depth_mm``.
- :func:`facial_palsy`: one-sided lower-face droop: the cheek, mouth corner and lips of one side
  moved down by up to ``depth_mm`` and flattened inward by 40 % of it (the nasolabial fold).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..geometry import check_mesh
from ..perturb import occipital_flattening, smoothed_normals
from .regions import Regions

__all__ = ["deformational_plagiocephaly", "hemifacial_microsomia", "facial_palsy", "DEFORMITIES", "values_on_surface",
           "recovered_fraction"]


def _sx(side: str) -> float:
    if side not in ("right", "left"):
        raise MeshInputError(f"side must be 'right' or 'left', got {side!r}")
    return -1.0 if side == "right" else 1.0


def _bump(v: NDArray, centre: NDArray, radius: float, depth: float, sx: float) -> NDArray:
    r = np.linalg.norm(v - centre, axis=1)
    prof = np.where(r < radius, (1.0 - (r / radius) ** 2) ** 2, 0.0) * depth
    prof[v[:, 0] * sx <= 0] = 0.0
    return prof


def _check_depth(depth_mm: float) -> float:
    if not (np.isfinite(depth_mm) and depth_mm >= 0):
        raise MeshInputError(f"depth_mm must be a finite number >= 0, got {depth_mm!r}")
    return float(depth_mm)


def deformational_plagiocephaly(vertices: ArrayLike, faces: ArrayLike, regions: Regions, depth_mm: float = 8.0,
                                side: str = "right") -> NDArray[np.float64]:
    """Unilateral occipital flattening with ipsilateral frontal bossing and a forward ear shift.

    Parameters
    ----------
    vertices : (N, 3) float, mm, template frame
    faces : (F, 3) int
    regions : Regions
        The template's regions (the ear region moves with the ear shift).
    depth_mm : float
        Peak inward depth of the occipital flattening, mm.
    side : {"right", "left"}
        The flattened side.

    Returns
    -------
    (N, 3) float, mm
    """
    v, f = check_mesh(vertices, faces, "the head")
    d = _check_depth(depth_mm)
    sx = _sx(side)
    disp = occipital_flattening(v, f, d, side=side, radius_mm=50.0)
    n = smoothed_normals(v, f)
    # frontal bossing: the forehead of the same side, 40 % of the depth, outward
    fore = regions.mask("forehead") & (v[:, 0] * sx > 0)
    c = v[fore][np.argmax(v[fore] @ np.array([sx * 0.5, 0.0, 1.0]))]
    disp += n * _bump(v, c, 45.0, 0.4 * d, sx)[:, None]
    # the ear of the same side moves forward (with a smooth fall-off into the skin around it)
    ear = regions.mask("ear") & (v[:, 0] * sx > 0)
    ce = v[ear].mean(axis=0)
    w = _bump(v, ce, 45.0, 1.0, sx)
    w[ear] = 1.0
    disp[:, 2] += 0.3 * d * w
    return disp


def hemifacial_microsomia(vertices: ArrayLike, faces: ArrayLike, regions: Regions, depth_mm: float = 6.0,
                          side: str = "right") -> NDArray[np.float64]:
    """One-sided mandibular hypoplasia: the mandible of ``side`` pushed inward by up to ``depth_mm``."""
    v, f = check_mesh(vertices, faces, "the head")
    d = _check_depth(depth_mm)
    sx = _sx(side)
    m = regions.mask("mandible") & (v[:, 0] * sx > 0)
    c = v[m].mean(axis=0)
    n = smoothed_normals(v, f)
    return -n * _bump(v, c, 40.0, d, sx)[:, None]


def facial_palsy(vertices: ArrayLike, faces: ArrayLike, regions: Regions, depth_mm: float = 5.0,
                 side: str = "right") -> NDArray[np.float64]:
    """One-sided lower-face droop: cheek, mouth corner and lips of ``side`` down by up to ``depth_mm``, flattened."""
    v, f = check_mesh(vertices, faces, "the head")
    d = _check_depth(depth_mm)
    sx = _sx(side)
    lips = (regions.mask("upper lip") | regions.mask("lower lip")) & (v[:, 0] * sx > 0)
    corner = v[lips][np.argmax(v[lips, 0] * sx)]
    c = corner + np.array([sx * 8.0, 10.0, -5.0])  # the centre of the droop: just out and up from the corner
    prof = _bump(v, c, 35.0, d, sx)
    disp = -0.4 * smoothed_normals(v, f) * prof[:, None]  # the nasolabial fold flattens
    disp[:, 1] -= prof
    return disp


#: name -> (function, the region it deforms most)
DEFORMITIES = {
    "plagiocephaly": (deformational_plagiocephaly, "occiput"),
    "hemifacial_microsomia": (hemifacial_microsomia, "mandible"),
    "facial_palsy": (facial_palsy, "cheek"),
}


def values_on_surface(values: ArrayLike, vertices: ArrayLike, faces: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Per-vertex ``values`` (N,) of a mesh (N, 3) mm, interpolated (barycentric) at the surface points
    closest to ``points`` (P, 3) mm; returns (P,)."""
    from ..correspondence import SurfaceQuery

    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    values = np.asarray(values, dtype=float)
    c, _, fi = SurfaceQuery(vertices, faces).closest(np.asarray(points, dtype=float), k=8)
    tri = vertices[faces[fi]]
    v0, v1, v2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], c - tri[:, 0]
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = d00 * d11 - d01 ** 2
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    vals = values[faces[fi]]
    return (1 - b1 - b2) * vals[:, 0] + b1 * vals[:, 1] + b2 * vals[:, 2]


def recovered_fraction(measured: ArrayLike, planted: ArrayLike, weights: ArrayLike, base: ArrayLike) -> float:
    """Share of a planted signed map that a measured one recovers: the weighted regression slope of
    ``measured - base`` on ``planted`` where ``|planted|`` exceeds half its peak (1 = all of it,
    0 = pulled back to the undeformed head). All (P,) at the same surface points, mm; ``weights``
    are areas."""
    measured, planted, w, base = (np.asarray(x, dtype=float) for x in (measured, planted, weights, base))
    m = np.abs(planted) > 0.5 * np.abs(planted).max()
    return float(np.sum(w[m] * (measured[m] - base[m]) * planted[m]) / np.sum(w[m] * planted[m] ** 2))
