"""Symmetry plane of a raw scan, with no correspondence: trimmed mirror ICP (issue 13, item 2).

A raw scan has no symmetric topology, so the plane cannot come from vertex pairs. As in
Combès et al. (and pyclarcs), the scan is reflected about a trial plane and each reflected
point is matched to its nearest scan point; the matches are the (approximate) symmetric
partners. The residual of a match is its distance along the scan normal (point-to-plane, so
the matches may slide along the surface) and the plane is moved by Gauss-Newton steps on its
three parameters. Only the ``trim`` share of matches with the smallest residuals is used
(trimmed least squares), so holes, a one-sided deformity and the edge of the scan, where
reflected points have no true partner, do not pull on the plane.

The trial planes start from the three principal axes of the points through their centroid and
the six normals half-way between two of them; each is refined on a small subsample and the one
with the smallest trimmed residual is then refined on a larger one, trimmed and then with
Tukey's biweight (smooth weights, which do not jump between matches as a trim does). Geometry
cannot tell left from right: the normal is signed towards the +x side of the input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from .alignment import SymmetryPlane
from .errors import MeshInputError
from .geometry import check_mesh, vertex_normals

__all__ = ["ScanPlaneFit", "fit_scan_symmetry_plane", "refine_scan_symmetry_plane"]

#: share of the mirror matches kept (the closest ones)
TRIM = 0.7
#: points used to choose between the starting planes, and to refine the chosen one
N_COARSE, N_FINE = 3000, 10000
#: stop when a step turns the normal by less than this (radians; 1e-6 rad = 0.00006 degrees)
TOL_RAD = 1e-6


@dataclass(frozen=True)
class ScanPlaneFit:
    """Result of :func:`fit_scan_symmetry_plane`.

    Attributes
    ----------
    plane : SymmetryPlane
        Normal towards the input's +x side.
    trimmed_rms_mm : float
        Root mean square distance of the kept mirror matches (the ``trim`` share), mm, at the
        returned plane.
    n_iter : int
        ICP iterations of the final refinement (trimmed and, with ``tukey_c``, Tukey-weighted).
    """

    plane: SymmetryPlane
    trimmed_rms_mm: float
    n_iter: int


def _basis(normal: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors perpendicular to ``normal`` and to each other."""
    e = np.eye(3)[int(np.argmin(np.abs(normal)))]
    e1 = np.cross(normal, e)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _weights(r: NDArray[np.float64], trim: float | None, tukey_c: float) -> NDArray[np.float64]:
    """Match weights: 1 for the ``trim`` share with the smallest |r| (0 for the rest), or without
    ``trim`` Tukey's biweight of r with scale 1.4826 MAD and constant ``tukey_c``."""
    if trim is not None:
        return (np.abs(r) <= np.quantile(np.abs(r), trim)).astype(float)
    scale = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-9
    u = r / (tukey_c * scale)
    return np.where(np.abs(u) < 1.0, (1.0 - u ** 2) ** 2, 0.0)


def _mirror_residuals(tree: cKDTree, cloud: NDArray[np.float64], normals: NDArray[np.float64],
                      query: NDArray[np.float64], normal: NDArray[np.float64], offset: float,
                      workers: int = 1) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Signed distances ``s`` (Q,) of the query points to the plane, the scan normals ``nb`` (Q, 3)
    at their reflections' nearest scan points b, and the residuals ``r = N_b . (Ref(a) - b)`` (Q,), mm."""
    s = query @ normal - offset
    ref = query - 2.0 * s[:, None] * normal
    _, idx = tree.query(ref, workers=workers)
    nb = normals[idx]
    return s, nb, np.einsum("ij,ij->i", nb, ref - cloud[idx])


def _icp(tree: cKDTree, cloud: NDArray[np.float64], normals: NDArray[np.float64], query: NDArray[np.float64],
         normal: NDArray[np.float64], offset: float, trim: float | None, max_iter: int, tol: float,
         tukey_c: float = 4.685, workers: int = 1) -> tuple[NDArray[np.float64], float, float, int]:
    """Point-to-plane mirror ICP from a starting plane ``normal . x = offset``, trimmed or Tukey-weighted.

    Each iteration: reflect the query points, match each to its nearest scan point b, residual
    ``r = N_b . (Ref(a) - b)`` (N_b the scan normal there), weight the matches (:func:`_weights`:
    the ``trim`` share with the smallest |r|, or Tukey's biweight without ``trim``), one weighted
    Gauss-Newton step on (two tilts of the normal, offset). Returns the normal, offset, weighted
    rms residual (mm) and the iterations done.
    """
    rms = float("inf")
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (returned)
        s, nb, r = _mirror_residuals(tree, cloud, normals, query, normal, offset, workers)
        w = _weights(r, trim, tukey_c)
        e1, e2 = _basis(normal)
        nn = nb @ normal
        jac = np.stack([-2.0 * (s * (nb @ e1) + (query @ e1) * nn),
                        -2.0 * (s * (nb @ e2) + (query @ e2) * nn),
                        2.0 * nn], axis=1)
        sw = np.sqrt(w)
        step = np.linalg.lstsq(jac * sw[:, None], -r * sw, rcond=None)[0]
        rms = float(np.sqrt(np.sum(w * r ** 2) / max(float(w.sum()), 1e-12)))
        new = normal + step[0] * e1 + step[1] * e2
        size = float(np.linalg.norm(new))
        normal, offset = new / size, (offset + float(step[2])) / size
        if float(np.hypot(step[0], step[1])) < tol and abs(float(step[2])) < 1e3 * tol:
            break
    return normal, offset, rms, it


def _starts(axes: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Trial plane normals: the three principal axes (columns of ``axes``) and the six normals
    half-way between two of them. The axes alone are not enough when two of the spread's
    eigenvalues are close (a head as wide as it is tall): the left-right axis is then any mix of
    the two, and a start 30-50 degrees off the plane can end in another one (one of 30 generated
    heads: 90 degrees off, the coronal plane, trimmed RMS 3.8 mm against 0.64 mm at the true plane)."""
    out = [axes[:, j] for j in range(3)]
    for i, j in ((0, 1), (0, 2), (1, 2)):
        out += [(axes[:, i] + axes[:, j]) / np.sqrt(2.0), (axes[:, i] - axes[:, j]) / np.sqrt(2.0)]
    return out


def fit_scan_symmetry_plane(points: ArrayLike, faces: ArrayLike, trim: float = TRIM, n_coarse: int = N_COARSE,
                            n_fine: int = N_FINE, max_iter: int = 60, seed: int = 0, workers: int = -1,
                            tukey_c: float | None = 4.685) -> ScanPlaneFit:
    """Symmetry plane of a point cloud or raw scan (no correspondence), trimmed mirror ICP.

    Parameters
    ----------
    points : (V, 3) float, mm
        Scan vertices in any pose. Not modified.
    faces : (F, 3) int
        Its triangles (for the vertex normals of the point-to-plane residuals).
    trim : float in (0, 1]
        Share of the mirror matches kept, the closest ones.
    n_coarse, n_fine : int
        Subsample sizes (random, seeded) for choosing the start and for the final refinement;
        every scan point is a candidate partner (the KD-tree holds them all).
    max_iter : int
        ICP iterations of the final refinement. 60: the trimmed fit converges slowly (the kept
        matches change), and on 10 generated heads 20 iterations stopped short in 4 (trimmed RMS
        0.61-0.85 mm where 60 reached 0.57-0.66 mm; they stop at 18-60).
    seed : int
        Seed of the subsamples.
    workers : int
        Threads of the nearest-neighbour queries (scipy's ``workers``: -1 every core). A
        100k-vertex scan took 1.0-1.4 s on both of this machine's cores, 1.6-2.0 s on one; pass 1
        inside a pool of processes.
    tukey_c : float or None
        After the trimmed fit, a refinement with every match weighted by Tukey's biweight of its
        residual (scale 1.4826 MAD, this constant), as :func:`refine_scan_symmetry_plane`; None
        keeps the trimmed fit. On 30 generated heads with directional and fluctuating asymmetry
        (each with and without a 10 mm flattening) it brought the median error against x = 0 from
        0.50-0.97 to 0.49-0.83 degrees and the largest from 1.26-2.70 to 1.01-1.18
        (BENCHMARKS.md); symmetric scans with a 10 mm flattening stay within 0.012 degrees.

    Returns
    -------
    ScanPlaneFit

    Raises
    ------
    MeshInputError
        Fewer than 10 points, non-finite coordinates, a bad ``trim``, or points on a line.
    """
    p, f = check_mesh(points, faces, "the scan")
    if len(p) < 10:
        raise MeshInputError(f"the scan has {len(p)} points; a symmetry plane needs at least 10")
    if not 0.0 < trim <= 1.0:
        raise MeshInputError(f"trim must be in (0, 1], got {trim}")
    p = np.asarray(p, dtype=np.float64)
    centroid = p.mean(axis=0)
    evals, axes = np.linalg.eigh(np.cov((p - centroid).T))
    if evals[1] <= 1e-12 * max(evals[2], 1e-300):
        raise MeshInputError("the scan's points lie on a line; its symmetry plane is undefined")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(p))
    coarse, fine = p[order[: min(n_coarse, len(p))]], p[order[: min(n_fine, len(p))]]
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)  # 4x faster to build, as fast to query
    normals = vertex_normals(p, f)
    best: tuple[NDArray[np.float64], float, float] | None = None
    for start in _starts(axes):
        n, off, rms, _ = _icp(tree, p, normals, coarse, start, float(start @ centroid), trim, 10, 1e-4,
                              workers=workers)
        if best is None or rms < best[2]:
            best = (n, off, rms)
    assert best is not None
    normal, offset, rms, it = _icp(tree, p, normals, fine, best[0], best[1], trim, int(max_iter), TOL_RAD,
                                   workers=workers)
    if tukey_c is not None:  # then every match weighted smoothly by its residual (Tukey's biweight)
        normal, offset, _, it2 = _icp(tree, p, normals, fine, normal, offset, None, int(max_iter), TOL_RAD,
                                      float(tukey_c), workers=workers)
        it += it2
        r = _mirror_residuals(tree, p, normals, fine, normal, offset, workers)[2]  # the trimmed rms at this plane
        w = _weights(r, trim, 0.0)
        rms = float(np.sqrt(np.sum(w * r ** 2) / max(float(w.sum()), 1e-12)))
    if normal[0] < 0:
        normal, offset = -normal, -offset
    return ScanPlaneFit(SymmetryPlane(normal=normal, offset=offset, point=normal * offset), rms, it)


def refine_scan_symmetry_plane(points: ArrayLike, faces: ArrayLike, start: SymmetryPlane, trim: float | None = None,
                               max_iter: int = 30, tukey_c: float = 4.685) -> ScanPlaneFit:
    """Refine a symmetry plane on the surface alone: trimmed point-to-plane mirror ICP from ``start``.

    Every point is reflected and matched to its nearest point of the mesh, so the result does not
    depend on any correspondence (on a mesh in a template's correspondence, it does not move when
    the vertices slide along the surface). Used by the clinical assessment after the pair-based
    robust plane (:func:`symfactor_core.alignment.fit_symmetry_plane`).

    Parameters
    ----------
    points : (V, 3) float, mm
    faces : (F, 3) int
    start : SymmetryPlane
        The starting plane (its normal's side is kept).
    trim : float in (0, 1], optional
        Keep this share of the mirror matches (the closest ones) instead of weighting them.
    max_iter : int
    tukey_c : float
        Without ``trim``: every match is weighted by Tukey's biweight of its residual (scale 1.4826
        MAD, this constant), so a one-sided deformity gets weight 0 and the weights change smoothly
        from one mesh to a slightly different one (a hard trim jumps).

    Returns
    -------
    ScanPlaneFit
    """
    p, f = check_mesh(points, faces, "the mesh")
    if trim is not None and not 0.0 < trim <= 1.0:
        raise MeshInputError(f"trim must be in (0, 1], got {trim}")
    p = np.asarray(p, dtype=np.float64)
    tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
    normals = vertex_normals(p, f)
    n0 = np.asarray(start.normal, dtype=float)
    normal, offset, rms, it = _icp(tree, p, normals, p, n0, float(start.offset), trim, int(max_iter), TOL_RAD, tukey_c)
    if normal @ n0 < 0:
        normal, offset = -normal, -offset
    return ScanPlaneFit(SymmetryPlane(normal=normal, offset=offset, point=normal * offset), rms, it)
