"""Generalised Procrustes analysis and symmetry-aware GPA (paper §5.4).

Both functions align a stack of meshes in correspondence, ``shapes (K, N, 3)`` in mm, to
their common mean and return a :class:`ProcrustesResult` whose transforms reproduce the
aligned meshes exactly::

    aligned[k] == scales[k] * shapes[k] @ rotations[k].T + translations[k]

* :func:`generalized_procrustes` (GPA): full rotation (proper, ``det R = +1``, Kabsch / SVD by
  :func:`symfactor_core.geometry.rotations_from_covariances`), translation, optional isotropic scale.
* :func:`symmetric_procrustes` (SGPA): for meshes whose symmetry plane is already x = 0
  (§5.2): translation in y and z only (eqs. 7-8), rotation about the x axis by the closed
  form ``theta = atan2(F1, F2)`` (eq. 6 and below), optional scale (closed-form least
  squares). The x = 0 plane is kept, so symmetric meshes stay exactly symmetric.

Every iteration is vectorised over the K meshes and reads the data twice, contiguously, as
a (K, 3N) matrix with no copy: the cross-covariances of all meshes with the mean are one
matrix product with a (3N, 9) spread of the mean, and the new mean one product with the
(K, 9) stacked transforms; the centring is applied to the 3 x 3 results. At paper scale
(1212 x 11,248) an SGPA or GPA iteration takes about 0.1-0.2 s (bench/bench_model.py).

With ``scale=True`` the results stay in mm: the mean is normalised after every iteration so
that its centroid size equals the average centroid size of the input meshes (centroid size
= sqrt of the sum of squared distances of the vertices from the centroid; for SGPA, x is
measured from the plane x = 0, which is not moved).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FittingError, MeshInputError
from .geometry import as_stack_array, check_vertices, finite_rows, rotations_from_covariances, transform_stack

__all__ = ["ProcrustesResult", "generalized_procrustes", "symmetric_procrustes", "rotation_about_x"]


@dataclass(frozen=True, eq=False)
class ProcrustesResult:
    """Output of :func:`generalized_procrustes` and :func:`symmetric_procrustes`.

    Attributes
    ----------
    aligned : (K, N, 3) float64
        The aligned meshes, mm: ``aligned[k] = scales[k] * shapes[k] @ rotations[k].T +
        translations[k]``.
    mean : (N, 3) float64
        The Procrustes mean, mm; equal to ``aligned.mean(axis=0)``.
    rotations : (K, 3, 3) float64
        Proper rotations (``det = +1``).
    translations : (K, 3) float64
        mm. For SGPA the x component is exactly 0.
    scales : (K,) float64
        All ones unless ``scale=True``.
    n_iter : int
        Iterations done (mean updates).
    converged : bool
        Whether the mean moved by less than ``tol`` mm rms in the last iteration.
    angles : (K,) float64 or None
        SGPA only: the rotation angle about x of each mesh, radians
        (``rotations[k] == rotation_about_x(angles[k])``).
    """

    aligned: NDArray[np.float64]
    mean: NDArray[np.float64]
    rotations: NDArray[np.float64]
    translations: NDArray[np.float64]
    scales: NDArray[np.float64]
    n_iter: int
    converged: bool
    angles: NDArray[np.float64] | None = None


def rotation_about_x(theta: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``R_x(theta)`` of eq. (6).

    Parameters
    ----------
    theta : float or (K,) float, radians

    Returns
    -------
    (3, 3) or (K, 3, 3) float64
    """
    t = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = c
    out[..., 1, 2] = -s
    out[..., 2, 1] = s
    out[..., 2, 2] = c
    return out


# ---------------------------------------------------------------------- validation
def _check_stack(shapes: ArrayLike, min_vertices: int, with_reference: bool = False) -> NDArray[np.float64]:
    x = as_stack_array(shapes, "the meshes to align")
    if x.dtype.kind not in "fiu":
        raise MeshInputError(f"the meshes to align must hold numbers, got dtype {x.dtype}")
    if x.ndim != 3 or x.shape[2] != 3:
        raise MeshInputError(
            f"the meshes to align must be a (K, N, 3) stack of vertex arrays, got shape {x.shape}"
        )
    if x.shape[0] < (1 if with_reference else 2):
        raise FittingError(
            f"Procrustes alignment needs at least 2 meshes, got {x.shape[0]}"
            + ("" if x.shape[0] == 0 else "; give a reference mesh to align a single mesh to it")
        )
    if x.shape[1] < min_vertices:
        raise MeshInputError(
            f"the meshes have {x.shape[1]} vertices; at least {min_vertices} are needed to align them"
        )
    x = x.astype(np.float64, copy=False)
    finite = finite_rows(x)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise MeshInputError(
            f"mesh {int(bad[0])} (of {bad.size} affected) has non-finite (NaN or infinite) "
            "vertex coordinates; fix or drop it before alignment"
        )
    return x


def _check_reference(reference: ArrayLike | None, n: int) -> NDArray[np.float64] | None:
    if reference is None:
        return None
    r = check_vertices(reference, "the reference mesh")
    if r.shape[0] != n:
        raise MeshInputError(f"the reference mesh has {r.shape[0]} vertices; the meshes to align have {n}")
    return r


def _check_params(tol: float, max_iter: int) -> None:
    if not (np.isfinite(tol) and tol > 0):
        raise FittingError(f"tol must be a positive number of mm, got {tol}")
    if int(max_iter) < 1:
        raise FittingError(f"max_iter must be at least 1, got {max_iter}")


def _rms(d: NDArray[np.float64]) -> float:
    """Root mean square vertex distance of an (N, 3) difference, mm."""
    return float(np.sqrt(np.einsum("ij,ij->", d, d) / d.shape[0]))


def _centroids(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 3) vertex centroids; ``ones @ x`` is several times faster than ``x.mean(axis=1)``."""
    return (np.ones(x.shape[1]) @ x) / x.shape[1]


def _cross(flat: NDArray[np.float64], mean: NDArray[np.float64]) -> NDArray[np.float64]:
    """``C[k, i, j] = sum_n X[k, n, i] M[n, j]`` for all k as one GEMM on the (K, 3N) data.

    ``M`` is spread into a (3N, 9) matrix (zero where the coordinate index differs), so the
    data are read once, contiguously, with no transposed copy.
    """
    n = mean.shape[0]
    big = np.zeros((n, 3, 3, 3))
    for i in range(3):
        big[:, i, i, :] = mean
    return (flat @ big.reshape(3 * n, 9)).reshape(-1, 3, 3)


def _combine(flat: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum_k X_k @ W_k`` (N, 3) for W (K, 3, 3), as one GEMM on the (K, 3N) data."""
    q = w.reshape(-1, 9).T @ flat  # q[(i, j), 3n + i'] = sum_k W[k, i, j] X[k, n, i']
    n = flat.shape[1] // 3
    return np.einsum("ijni->nj", q.reshape(3, 3, n, 3))


def _pose(
    x: NDArray[np.float64], rot: NDArray[np.float64], s: NDArray[np.float64], t: NDArray[np.float64],
    in_place: bool = False,
) -> NDArray[np.float64]:
    return transform_stack(x, rot * s[:, None, None], t, out=x if in_place else None)


def centred_norms2(flat: NDArray[np.float64], cent: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K,) squared norms of the centred meshes, ``||X_k - c_k||^2``, from the (K, 3N) data and (K, 3) centroids."""
    n = flat.shape[1] // 3
    return np.einsum("ij,ij->i", flat, flat) - n * np.einsum("ij,ij->i", cent, cent)


def procrustes_step(
    flat: NDArray[np.float64],
    cent: NDArray[np.float64],
    norms2: NDArray[np.float64],
    mean: NDArray[np.float64],
    solve: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
    scale: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One (S)GPA update of any block of subjects against the current mean.

    The whole-stack loop calls it on all K subjects; the out-of-core build
    (:mod:`symfactor_core.distributed`) on each chunk of subjects, and sums the partial means.

    Parameters
    ----------
    flat : (K, 3N) float64
        The block's meshes, vertex-interleaved, mm.
    cent : (K, 3) float64
        Their centroids (x zeroed for SGPA).
    norms2 : (K,) float64
        :func:`centred_norms2` of the block.
    mean : (N, 3) float64
        Current mean, mm.
    solve : callable
        ``solve(C (K, 3, 3)) -> (R (K, 3, 3), tr(R_k C_k) (K,))``: :func:`~symfactor_core.geometry.rotations_from_covariances`
        (GPA) or :func:`sgpa_solve` (SGPA).
    scale : bool

    Returns
    -------
    rot : (K, 3, 3) float64
    s : (K,) float64
        Scales before the global normalisation of the mean (ones without ``scale``).
    partial : (N, 3) float64
        ``sum_k`` of the block's posed meshes (not yet divided by the subject count).
    """
    k = flat.shape[0]
    cov = _cross(flat, mean) - cent[:, :, None] * mean.sum(axis=0)[None, None, :]
    rot, tr = solve(cov)
    s = tr / norms2 if scale else np.ones(k)
    w = s[:, None, None] * rot.transpose(0, 2, 1)
    partial = _combine(flat, w) - np.einsum("ki,kij->j", cent, w)
    return rot, s, partial


def sgpa_solve(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """SGPA's closed-form rotation about x (eq. 6) for cross-covariances (K, 3, 3): ``(R, tr(R C))``."""
    f1 = cov[:, 1, 2] - cov[:, 2, 1]
    f2 = cov[:, 1, 1] + cov[:, 2, 2]
    return rotation_about_x(np.arctan2(f1, f2)), cov[:, 0, 0] + np.hypot(f1, f2)


def sgpa_angles(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K,) angles about x of SGPA rotations, radians (``rotation_about_x(angles) == rot``)."""
    return np.arctan2(rot[:, 2, 1], rot[:, 1, 1])


def _iterate(
    x: NDArray[np.float64],
    cent: NDArray[np.float64],
    mean0: NDArray[np.float64],
    solve: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]],
    scale: bool,
    tol: float,
    max_iter: int,
    norms2: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int, bool]:
    """Shared GPA / SGPA loop on the data ``x (K, N, 3)`` centred by ``cent (K, 3)``.

    ``solve(C (K, 3, 3)) -> (R (K, 3, 3), tr (K,))`` gives the optimal rotations for the
    cross-covariances ``C[k] = (X_k - c_k)^T M`` and ``tr(R_k C_k)``. The centring is applied
    to the 3 x 3 products, never to a copy of the data. ``norms2`` is :func:`centred_norms2`
    of the data (the callers' input checks need it too).
    """
    k, n, _ = x.shape
    flat = x.reshape(k, 3 * n)
    target = float(np.mean(np.sqrt(np.maximum(norms2, 0.0))))
    mean = mean0
    if scale:
        mean = mean * (target / np.sqrt(np.einsum("ij,ij->", mean, mean)))
    converged = False
    it = 0
    for it in range(1, int(max_iter) + 1):  # noqa: B007 (the count is returned after the loop)
        rot, s, new = procrustes_step(flat, cent, norms2, mean, solve, scale)
        new /= k
        if scale:
            f = target / np.sqrt(np.einsum("ij,ij->", new, new))
            new *= f
            s = s * f
        change = _rms(new - mean)
        mean = new
        if change < tol:
            converged = True
            break
    return mean, rot, s, it, converged


def _single_to_reference(
    x: NDArray[np.float64], cent: NDArray[np.float64], norms2: NDArray[np.float64], mean0: NDArray[np.float64],
    solve: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]], scale: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int, bool]:
    """One mesh (K = 1) aligned to the fixed, centred reference ``mean0``: one closed-form step.

    The same update as every (S)GPA iteration (:func:`procrustes_step`) against a mean that is
    not updated or rescaled (with one mesh the iteration would only move the mean onto it), so
    ``scale=True`` gives the least-squares scale onto the reference itself. Returns what
    :func:`_iterate` returns, the mean being the posed mesh (``aligned.mean(axis=0)``).
    """
    k, n, _ = x.shape
    rot, s, posed = procrustes_step(x.reshape(k, 3 * n), cent, norms2, mean0, solve, scale)
    return posed, rot, s, 1, True


# ---------------------------------------------------------------------- GPA
def generalized_procrustes(
    shapes: ArrayLike,
    scale: bool = False,
    tol: float = 1e-6,
    max_iter: int = 100,
    reference: ArrayLike | None = None,
) -> ProcrustesResult:
    """Generalised Procrustes analysis: align K meshes to their common mean.

    Parameters
    ----------
    shapes : (K, N, 3) float, mm
        Meshes in correspondence, K >= 2; K = 1 with a ``reference`` (see there). Not
        modified.
    scale : bool
        Also estimate an isotropic scale per mesh. The mean is then normalised to the
        average centroid size of the inputs, so the results stay in mm.
    tol : float, mm
        Stop when the mean moves by less than this, root mean square over the vertices.
    max_iter : int
        At most this many mean updates; ``converged`` is False if ``tol`` was not reached.
    reference : (N, 3) float, optional
        Initial mean (its orientation fixes the frame of the result); default the first
        mesh. It is centred before use. With a single mesh (K = 1) the mesh is aligned to the
        centred reference itself, in one closed-form step (rotation, translation and, with
        ``scale``, the least-squares scale onto the reference; the reference is not updated or
        rescaled): ``aligned[0]`` is the mesh in the reference's frame, centroid at the origin,
        ``mean`` equals it, ``n_iter`` is 1 and ``converged`` True.

    Returns
    -------
    ProcrustesResult
        ``angles`` is None.

    Raises
    ------
    FittingError
        Fewer than two meshes (one without a reference), a mesh collapsed to a point, or bad
        ``tol`` / ``max_iter``.
    MeshInputError
        Not a (K, N, 3) numeric stack (a list of meshes of different vertex counts included),
        or non-finite coordinates.
    """
    _check_params(tol, max_iter)
    x = _check_stack(shapes, min_vertices=3, with_reference=reference is not None)
    k, n, _ = x.shape
    ref = _check_reference(reference, n)
    cent = _centroids(x)
    c2 = np.einsum("ki,ki->k", cent, cent)
    norms2 = centred_norms2(x.reshape(k, 3 * n), cent)
    spread2 = norms2 / n  # mean squared distance to the centroid
    if np.any(spread2 <= 1e-12 * (1 + c2)):
        bad = int(np.flatnonzero(spread2 <= 1e-12 * (1 + c2))[0])
        raise FittingError(f"mesh {bad} has all its vertices at one point; it cannot be aligned")
    mean0 = x[0] - cent[0] if ref is None else ref - ref.mean(axis=0)
    if not np.any(mean0):
        raise FittingError("the reference mesh has all its vertices at one point")
    if k == 1:  # only with a reference (_check_stack): the mesh aligned to it
        mean, rot, s, it, conv = _single_to_reference(x, cent, norms2, mean0, rotations_from_covariances, scale)
    else:
        mean, rot, s, it, conv = _iterate(x, cent, mean0, rotations_from_covariances, scale, tol, max_iter, norms2)
    t = -s[:, None] * np.einsum("kij,kj->ki", rot, cent)
    return ProcrustesResult(
        aligned=_pose(x, rot, s, t), mean=mean, rotations=rot, translations=t, scales=s,
        n_iter=it, converged=conv,
    )


# ---------------------------------------------------------------------- SGPA
def symmetric_procrustes(
    shapes: ArrayLike,
    scale: bool = False,
    tol: float = 1e-6,
    max_iter: int = 100,
    reference: ArrayLike | None = None,
    overwrite_input: bool = False,
) -> ProcrustesResult:
    """Symmetry-aware GPA (SGPA) of meshes already aligned to the x = 0 plane (§5.4).

    Only the degrees of freedom that keep the symmetry plane at x = 0 are estimated:
    translation in y and z (the y, z centre of mass is subtracted, eqs. 7-8), rotation about
    the x axis by ``theta = atan2(F1, F2)`` with ``F1 = sum(X2 M3 - X3 M2)`` and ``F2 =
    sum(X2 M2 + X3 M3)`` against the current mean M, and optionally an isotropic scale (the
    closed-form least-squares scale, x included, about the plane x = 0). The x coordinates are
    only scaled, never shifted or mixed with y, z.

    Parameters
    ----------
    shapes : (K, N, 3) float, mm
        Meshes with their symmetry plane at x = 0 (see ``alignment.align_to_symmetry_plane``);
        K >= 2, or K = 1 with a ``reference`` (see there).
    scale : bool
        Also estimate a scale per mesh; the mean is normalised to the average centroid size
        of the inputs (x measured from the plane x = 0), so the results stay in mm.
    tol : float, mm
        Stop when the mean moves by less than this, root mean square over the vertices.
    max_iter : int
        At most this many mean updates.
    reference : (N, 3) float, optional
        Initial mean (default the first mesh); its y, z centroid is subtracted. With a single
        mesh (K = 1) the mesh is aligned to this reference exactly as SGPA aligns each mesh to
        the mean, in one closed-form step against the fixed reference (rotation about x,
        translation in y and z, and with ``scale`` the least-squares scale onto the reference;
        the reference is not updated or rescaled): ``aligned[0]`` is the mesh in the
        reference's frame, ``mean`` equals it, ``n_iter`` is 1 and ``converged`` True. This
        brings one new head into a fitted model's frame: plane-align it
        (``alignment.align_to_symmetry_plane``), then
        ``symmetric_procrustes(head[None], reference=model.mean_.reshape(-1, 3))``
        (:func:`symfactor_core.pipeline.align_to_model` does both for a built model).
    overwrite_input : bool
        Pose the meshes in ``shapes`` itself (a float64 (K, N, 3) array the caller will not
        use again; ``aligned`` is then that array), saving a copy of the stack. Default False:
        the input is not modified.

    Returns
    -------
    ProcrustesResult
        With ``angles (K,)`` in radians, ``rotations[k] = rotation_about_x(angles[k])`` and
        ``translations[k, 0] == 0``.

    Raises
    ------
    FittingError
        Fewer than two meshes (one without a reference), a mesh with no extent in y, z, or
        bad ``tol`` / ``max_iter``.
    MeshInputError
        Not a (K, N, 3) numeric stack (a list of meshes of different vertex counts included),
        or non-finite coordinates.
    """
    _check_params(tol, max_iter)
    x = _check_stack(shapes, min_vertices=2, with_reference=reference is not None)
    k, n, _ = x.shape
    ref = _check_reference(reference, n)
    cent = _centroids(x)
    cent[:, 0] = 0.0
    c_yz = cent[:, 1:]
    c2 = np.einsum("ki,ki->k", c_yz, c_yz)
    norms2 = centred_norms2(x.reshape(k, 3 * n), cent)           # cent[:, 0] = 0: x is not centred
    xx = np.einsum("kn,kn->k", x[:, :, 0], x[:, :, 0])          # one strided read of the x column
    yz_spread = (norms2 - xx) / n  # sum of y^2 + z^2 about the y, z centroid; 2.5x faster than an einsum over x[:, :, 1:]
    flat_bad = yz_spread <= 1e-12 * (1 + c2)
    if np.any(flat_bad):
        bad = int(np.flatnonzero(flat_bad)[0])
        raise FittingError(f"mesh {bad} has no extent in y and z; it cannot be aligned")
    if ref is None:
        mean0 = x[0] - cent[0]
    else:
        mean0 = ref.copy()
        mean0[:, 1:] -= ref[:, 1:].mean(axis=0)
    if k == 1:  # only with a reference (_check_stack): the mesh aligned to it
        mean, rot, s, it, converged = _single_to_reference(x, cent, norms2, mean0, sgpa_solve, scale)
    else:
        mean, rot, s, it, converged = _iterate(x, cent, mean0, sgpa_solve, scale, tol, max_iter, norms2)
    theta = sgpa_angles(rot)
    t = -s[:, None] * np.einsum("kij,kj->ki", rot, cent)
    t[:, 0] = 0.0
    in_place = overwrite_input and x is shapes and x.flags.c_contiguous and x.flags.writeable
    return ProcrustesResult(
        aligned=_pose(x, rot, s, t, in_place=in_place), mean=mean, rotations=rot, translations=t, scales=s,
        n_iter=it, converged=converged, angles=theta.copy(),
    )
