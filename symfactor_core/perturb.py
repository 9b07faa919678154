"""Known shape changes that no model of ours contains: smooth bumps and a planted flattening.

A clinician trusts an asymmetry number only if it is right on heads unlike the training data.
These generators make such heads with ground truth, for the correspondence benchmark
(``bench/bench_asymmetry.py``) and the bias tests:

:func:`normal_bump_field`
    A smooth field of Gaussian bumps and dents *along the surface normal*, centred at random
    points of the surface. It changes the shape, not only the parameterisation (a tangential
    field on a smooth surface would be invisible to any geometry), and it is built from
    neither the ICT identity modes nor the Laplacian eigenfields the generated populations and
    the long-tail residual use, so no model of generated heads can express it.
:func:`occipital_flattening`
    A one-sided inward push of the occiput, the deformity of positional plagiocephaly, with
    a known depth in mm.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .errors import MeshInputError
from .geometry import check_mesh, face_normals, vertex_areas, vertex_normals

__all__ = ["normal_bump_field", "occipital_flattening", "smoothed_normals", "area_weights", "FOLD_DAMP_MM",
           "FOLD_PASSES"]

#: SD (mm) of the Gaussian by which :func:`normal_bump_field` damps its height about a fold, and
#: how many dampings it tries before it refuses
FOLD_DAMP_MM = 10.0
FOLD_PASSES = 200


def area_weights(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """Lumped vertex areas (one third of each adjacent triangle), normalised to sum 1, (N,)."""
    w = vertex_areas(*check_mesh(vertices, faces, "the mesh"))
    return w / max(float(w.sum()), 1e-300)


def normal_bump_field(
    vertices: ArrayLike,
    faces: ArrayLike,
    rms_mm: float,
    rng: np.random.Generator | int = 0,
    n_bumps: int = 12,
    width_mm: tuple[float, float] = (30.0, 70.0),
) -> NDArray[np.float64]:
    """A smooth random bump field along the surface normal, with a given area-weighted RMS.

    ``d_i = m_i sum_j a_j exp(-|v_i - c_j|^2 / (2 s_j^2))``: bump centres ``c_j`` drawn by
    area over the surface (not by vertex, so a densely meshed face does not collect them all),
    ``m_i`` the normal of the lightly smoothed head (:func:`smoothed_normals`: the surface
    normal where the head is smooth, so the field is a change of shape that geometry can see,
    not a sliding along the surface), widths ``s_j`` uniform in ``width_mm``,
    amplitudes ``a_j ~ N(0, 1)``; then the field is scaled so that its area-weighted root mean
    square length is ``rms_mm``. Where that turns a triangle by more than 60 degrees (the lips and
    eyelids, two sides a few mm apart with opposite normals) the height is damped smoothly about
    there (by a Gaussian of :data:`FOLD_DAMP_MM`) and the field rescaled, until nothing is
    folded; the field creases hardly more triangles than the head has (the template 5.0 %, with
    a field 4.8-5.6 % up to 10 mm; before 2026-12-18 the folded vertices alone were damped,
    which left vertex-wide dents in 23-34 % of the triangles at 5 mm). A field that still folds
    after :data:`FOLD_PASSES` dampings is refused. Bumps are independent on the two sides, so a
    field is partly antisymmetric (2 to 28 % of its energy in the first four seeds).

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The head the field is added to (its normals are used).
    faces : (F, 3) int
    rms_mm : float
        Area-weighted RMS of the field's length, mm, >= 0.
    rng : Generator or int seed
    n_bumps : int
    width_mm : (float, float)
        Range of the bumps' Gaussian SD, mm.

    Returns
    -------
    (N, 3) float64, mm
        Add it to ``vertices``.

    Raises
    ------
    MeshInputError
        A bad mesh, a negative ``rms_mm``, or a field that folds the head whatever the damping
        (on the template: none up to 20 mm, 3 of 4 seeds at 30 mm).
    """
    v, f = check_mesh(vertices, faces, "the head")
    if not np.isfinite(rms_mm) or rms_mm < 0:
        raise MeshInputError(f"rms_mm must be a finite number >= 0, got {rms_mm!r}")
    if int(n_bumps) < 1 or not (0 < width_mm[0] <= width_mm[1] < np.inf):
        raise MeshInputError(f"need n_bumps >= 1 and 0 < width_mm[0] <= width_mm[1], got {n_bumps!r}, {width_mm!r}")
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    area = 0.5 * np.linalg.norm(face_normals(v, f, unit=False), axis=1)
    tri = g.choice(len(f), size=int(n_bumps), p=area / area.sum())
    bary = g.dirichlet(np.ones(3), size=int(n_bumps))
    centres = np.einsum("bk,bkd->bd", bary, v[f[tri]])
    widths = g.uniform(width_mm[0], width_mm[1], size=int(n_bumps))
    amps = g.normal(0.0, 1.0, size=int(n_bumps))
    d2 = np.sum((v[:, None, :] - centres[None]) ** 2, axis=-1)
    height = np.exp(-d2 / (2.0 * widths ** 2)) @ amps
    direction = smoothed_normals(v, f)
    w = area_weights(v, f)
    n0 = face_normals(v, f)
    field = np.zeros_like(v)
    damp = np.ones(len(v))
    folded = np.zeros(len(f), dtype=bool)
    for _ in range(FOLD_PASSES):
        field = direction * (height * damp)[:, None]
        rms = float(np.sqrt(np.sum(w * np.sum(field * field, axis=1))))
        if rms == 0:
            break
        field *= float(rms_mm) / rms
        n1 = face_normals(v + field, f)
        folded = np.sum(n0 * n1, axis=1) < 0.5  # turned by more than 60 degrees
        if not folded.any():
            break
        # where the surface is folded (lips, eyelids: two sides with opposite normals a few mm
        # apart) the bump is damped, smoothly (a Gaussian of FOLD_DAMP_MM about each folded
        # vertex), and the rest rescaled to the asked RMS. Damping the folded vertices alone
        # (before 2026-12-18) left dents a vertex wide: triangles turned by more than 26 degrees
        # from a corner's normal were 23-34 % of the template's at 5 mm and 43-73 % at 10 mm
        # (seeds 3-5; 5.0 % on the template itself), so the "smooth" field was not smooth
        near = cKDTree(v[np.unique(f[folded].ravel())]).query(v, k=1)[0]  # mm to the nearest folded vertex
        damp *= 1.0 - 0.4 * np.exp(-0.5 * (near / FOLD_DAMP_MM) ** 2)
    if folded.any():
        raise MeshInputError(f"a bump field of {rms_mm:g} mm RMS folds this head ({int(folded.sum())} triangles "
                             f"turned by more than 60 degrees after {FOLD_PASSES} smooth dampings); use a smaller "
                             "rms_mm or wider bumps")
    return field


def smoothed_normals(vertices: ArrayLike, faces: ArrayLike, n_iter: int = 10) -> NDArray[np.float64]:
    """Unit vertex normals of the mesh smoothed ``n_iter`` times (each vertex halfway to the
    mean of its edge neighbours), (N, 3).

    On the smooth parts of a head they stay within a few degrees of the true normals (median
    3.7 degrees on ``ict_head`` after 10 passes), so a displacement along them is a change of
    shape, not a sliding along the surface that no geometry could see.
    """
    v, f = check_mesh(vertices, faces, "the mesh")
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = len(v)
    adj = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    adj = ((adj + adj.T) > 0).astype(float)
    avg = sp.diags(1.0 / np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)) @ adj
    x = v
    for _ in range(int(n_iter)):
        x = 0.5 * x + 0.5 * (avg @ x)
    return vertex_normals(x, f)


def occipital_flattening(
    vertices: ArrayLike,
    faces: ArrayLike,
    depth_mm: float = 10.0,
    side: str = "right",
    radius_mm: float = 45.0,
) -> NDArray[np.float64]:
    """A one-sided flattening of the occiput: an inward push along the normals, peak ``depth_mm``.

    The head must be in the x = 0 symmetry frame of the shipped templates (x to the subject's
    left, y up, z forward, as ``ict_head``). The push is centred on the surface point of the
    back of the head 45 degrees towards ``side`` (the most posterior vertex in that direction)
    with a smooth profile ``depth (1 - (r / radius)^2)^2`` for ``r < radius`` (mm, Euclidean
    distance to the centre), so it is zero on the other side of the midline.

    Parameters
    ----------
    vertices : (N, 3) float, mm
    faces : (F, 3) int
    depth_mm : float
        Peak inward displacement, mm, >= 0.
    side : {"right", "left"}
        The subject's side (right is x < 0).
    radius_mm : float
        Extent of the flattened patch, mm.

    Returns
    -------
    (N, 3) float64, mm
        Add it to ``vertices``; ``-n_i * profile_i`` (inward).
    """
    v, f = check_mesh(vertices, faces, "the head")
    if side not in ("right", "left"):
        raise MeshInputError(f"side must be 'right' or 'left', got {side!r}")
    if not np.isfinite(depth_mm) or depth_mm < 0:
        raise MeshInputError(f"depth_mm must be a finite number >= 0, got {depth_mm!r}")
    if not (np.isfinite(radius_mm) and radius_mm > 0):
        raise MeshInputError(f"radius_mm must be a finite number > 0, got {radius_mm!r}")
    sx = -1.0 if side == "right" else 1.0
    c0 = v.mean(axis=0) * np.array([0.0, 1.0, 1.0])  # on the plane, so the two sides are mirror images
    # the vertex furthest back-and-to-the-side at the height of the widest part of the cranium
    direction = np.array([sx * np.sqrt(0.5), 0.0, -np.sqrt(0.5)])
    up = v[:, 1] > np.percentile(v[:, 1], 60)
    score = (v - c0) @ direction
    score[~up] = -np.inf
    centre = v[int(np.argmax(score))]
    r = np.linalg.norm(v - centre, axis=1)
    prof = np.where(r < radius_mm, (1.0 - (r / radius_mm) ** 2) ** 2, 0.0) * float(depth_mm)
    prof[v[:, 0] * sx <= 0] = 0.0  # never across the midline
    return -vertex_normals(v, f) * prof[:, None]
