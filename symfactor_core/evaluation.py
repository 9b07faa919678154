"""Model evaluation of §6: spectra, compactness, generalisation, specificity and age classification.

The §6.2 fits and the §6.4 half-head and region completion are in :mod:`symfactor_core.fitting`
(with :class:`~symfactor_core.fitting.ModelBasis` and its builders, which this module uses); the
synthetic residual fields are in :mod:`symfactor_core.synthetic`.

Everything works on plain arrays ``(K, N, 3)`` in mm and on fitted models of
:mod:`symfactor_core.model` (their ``mean_``, ``components_`` and variances); nothing here
builds a model differently from :mod:`symfactor_core.model`, except the exact fast
leave-one-out of :func:`generalisation`, which needs every leave-one-out model at once.

Conventions
-----------
* Errors are per-vertex Euclidean distances in mm; "error" of a mesh is the mean of them.
* The fair component count of §6.3: ``m`` components of a PCA model against
  ``ceil(m / 2)`` symmetric + ``floor(m / 2)`` asymmetric components of the symmetry-factored
  model (:func:`split_components`).

Fast exact leave-one-out
------------------------
Let ``C`` (K, D) be the centred data and ``C = U S V^T`` its thin SVD. Every training set
without subject i, centred at its own mean, and the held-out vector ``x_i - mean_{-i}`` lie in
the row space of ``C``, so in the coordinates ``A = U S`` (K, r) everything is r-dimensional.
The scatter matrix of the training set is a rank-one downdate of a diagonal matrix:
``S^2 - rho a_i a_i^T`` with ``rho = K / (K - 1)`` (``rho = 1`` for uncentred models); its top
eigenpairs are the roots of the secular equation ``1 = rho sum_j a_ij^2 / (s_j^2 - mu)``, one
in each interval between consecutive ``s_j^2``, with eigenvectors ``(S^2 - mu)^-1 a_i``. Each
fold costs O(r m) instead of an O(r^3) eigen-decomposition; a fold whose eigenvectors fail an
orthonormality check (clustered eigenvalues) falls back to ``numpy.linalg.eigh``. The residuals
for 0..m components are mapped back to mesh space with one matrix product per batch of folds,
which is where the time goes (``dtype=np.float32`` halves it; the coordinates stay float64).

Size: about 830 lines, over the ~500 guideline because the exact fast leave-one-out (the secular
equation solver and the batched mesh-space products, about 260 lines) only serves the two
generalisation functions here and is kept next to them. The exact nearest-shape search of
:func:`specificity` is in :mod:`symfactor_core.nearest`, the pose of a half head from its visible
vertices in :mod:`symfactor_core.visible_pose` (both re-exported here).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, DTypeLike, NDArray
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support
from sklearn.model_selection import StratifiedKFold, cross_val_predict
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import LinearSVC

from ._linalg import eigh
from .errors import FittingError, MeshInputError
from .fitting import ModelBasis, check_shapes
from .nearest import nearest_mean_distance, vertex_blocks
from .progress import Cancel, Progress, check_cancel, report
from .topology import SymmetricTopology
from .visible_pose import complete_from_visible, rigid_fit

__all__ = [
    "loo_fallbacks",
    "split_components",
    "per_vertex_error",
    "mean_vertex_error",
    "error_cdf",
    "compactness",
    "compactness_symmetry_factored",
    "GeneralisationResult",
    "generalisation",
    "generalisation_symmetry_factored",
    "SpecificityResult",
    "specificity",
    "vertex_blocks",
    "nearest_mean_distance",
    "components_for_share",
    "rigid_fit",
    "complete_from_visible",
    "region_mask",
    "symmetry_factored_scores",
    "ClassificationResult",
    "classify",
]

#: Problems with K * K * D above this use the Gram route in :func:`_span`.
_GRAM_MIN = 5e7
#: How many leave-one-out folds fell back to numpy.linalg.eigh (clustered eigenvalues).
_FALLBACKS = 0


# ----------------------------------------------------------------------------- helpers
def loo_fallbacks() -> int:
    """How many leave-one-out folds so far fell back to ``numpy.linalg.eigh`` (clustered eigenvalues)."""
    return _FALLBACKS


def split_components(m: int) -> tuple[int, int]:
    """Fair split of §6.3: ``m`` PCA components <-> (``ceil(m/2)`` sym, ``floor(m/2)`` asym)."""
    m = int(m)
    if m < 0:
        raise FittingError(f"the number of components must be >= 0, got {m}")
    return (m + 1) // 2, m // 2



def per_vertex_error(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Euclidean distance between corresponding vertices.

    Parameters
    ----------
    a, b : (..., N, 3) float, mm

    Returns
    -------
    (..., N) float, mm
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise MeshInputError(f"meshes of shapes {a.shape} and {b.shape} are not in correspondence")
    return np.sqrt(np.sum((a - b) ** 2, axis=-1))


def mean_vertex_error(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64] | float:
    """Mean per-vertex distance (mm), (...,) or a float for single meshes."""
    e = per_vertex_error(a, b).mean(axis=-1)
    return float(e) if np.ndim(e) == 0 else e


def error_cdf(errors: ArrayLike, thresholds: ArrayLike | None = None, n: int = 200
              ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cumulative distribution of errors (Fig. 3 and 8).

    Parameters
    ----------
    errors : array of float, mm
        Any shape; flattened.
    thresholds : (T,) float, mm, optional
        Default: ``n`` points from 0 to the 99.5th percentile.

    Returns
    -------
    thresholds : (T,) float, mm
    fraction : (T,) float
        Share of errors <= each threshold, in [0, 1].
    """
    e = np.sort(np.asarray(errors, dtype=float).ravel())
    if e.size == 0:
        raise FittingError("no errors to summarise")
    if thresholds is None:
        top = float(np.percentile(e, 99.5)) or 1.0
        thresholds = np.linspace(0.0, top, n)
    t = np.asarray(thresholds, dtype=float)
    return t, np.searchsorted(e, t, side="right") / e.size


# ----------------------------------------------------------------------------- compactness
def compactness(variance: ArrayLike) -> NDArray[np.float64]:
    """Cumulative share of variance of the first m modes, m = 1..k (ShapeWorks).

    Parameters
    ----------
    variance : (k,) float, mm^2
        Eigenvalues, largest first.

    Returns
    -------
    (k,) float in [0, 1]

    Raises
    ------
    FittingError
        No eigenvalues, a non-finite or non-numeric one, a negative one beyond rounding
        (below ``-EIGEN_RTOL`` times the largest; those above it count as 0), or none
        positive.
    """
    v = _eigenvalues(variance, "compactness")
    return np.cumsum(v) / v.sum()


#: Negative eigenvalues down to this fraction of the largest are rounding and count as 0 in
#: :func:`compactness` (a Gram or covariance eigendecomposition gives them for rank-deficient data).
EIGEN_RTOL = 1e-10


def _eigenvalues(values: ArrayLike, what: str, allow_zero: bool = False) -> NDArray[np.float64]:
    """(k,) float64 eigenvalues, rounding-level negatives set to 0; bad values refused with ``what`` named.
    ``allow_zero``: only numbers and finite are checked (one part of a spectrum checked whole after)."""
    try:
        v = np.array(values, dtype=np.float64).ravel()  # a copy: the caller's array is not changed
    except (ValueError, TypeError):
        raise FittingError(f"{what} needs the eigenvalues as numbers, got {values!r:.60}") from None
    if not np.isfinite(v).all():
        bad = int(np.flatnonzero(~np.isfinite(v))[0])
        raise FittingError(f"{what} needs finite eigenvalues; eigenvalue {bad} is {v[bad]}")
    if allow_zero:
        return v
    if v.size == 0:
        raise FittingError(f"{what} needs at least one positive eigenvalue, got none")
    top = float(v.max())
    if top <= 0:
        raise FittingError(f"{what} needs at least one positive eigenvalue, the largest is {top:g}")
    low = int(np.argmin(v))
    if v[low] < -EIGEN_RTOL * top:
        raise FittingError(f"{what} needs non-negative eigenvalues (variances); eigenvalue {low} is {v[low]:g}, "
                           f"beyond rounding of the largest {top:g}")
    return np.maximum(v, 0.0)


def compactness_symmetry_factored(variance_sym: ArrayLike, variance_asym: ArrayLike,
                                  n_components: int | None = None) -> NDArray[np.float64]:
    """Compactness of the symmetry-factored model with the fair count of §6.3.

    Entry ``m - 1`` is the share of the model's total variance (symmetric + asymmetric, mm^2)
    carried by ``ceil(m/2)`` symmetric and ``floor(m/2)`` asymmetric modes.

    Parameters
    ----------
    variance_sym : (ks,) float, mm^2
    variance_asym : (ka,) float, mm^2
    n_components : int, optional
        Largest m; default ``ks + ka`` limited so that both splits exist (``2 min(ks, ka)``).
    """
    # both spectra checked as one (numbers, finite, non-negative beyond rounding of the largest, one positive)
    parts = [_eigenvalues(x, "compactness", allow_zero=True) for x in (variance_sym, variance_asym)]
    both = _eigenvalues(np.concatenate(parts), "compactness")
    vs, va = both[:parts[0].size], both[parts[0].size:]
    total = vs.sum() + va.sum()
    mmax = 2 * min(vs.size, va.size) if n_components is None else int(n_components)
    cs = np.concatenate([[0.0], np.cumsum(vs)])
    ca = np.concatenate([[0.0], np.cumsum(va)])
    out = np.empty(mmax)
    for m in range(1, mmax + 1):
        s, a = split_components(m)
        out[m - 1] = (cs[min(s, vs.size)] + ca[min(a, va.size)]) / total
    return out


def components_for_share(variance: ArrayLike, share: float, total: float | None = None) -> int | None:
    """Fewest leading modes whose variance reaches ``share`` of the total (Fig. 4 counts).

    Parameters
    ----------
    variance : (k,) float, mm^2
        Eigenvalues, largest first; may be a truncated spectrum.
    share : float in (0, 1]
    total : float, mm^2, optional
        The model's total variance (all modes, e.g. the trace of the data covariance). Default
        ``variance.sum()``, which overstates the share of each mode when the spectrum is
        truncated.

    Returns
    -------
    int or None
        The count m (1-based), or None when the given modes do not reach the share.
    """
    v = np.asarray(variance, dtype=float).ravel()
    tot = float(v.sum()) if total is None else float(total)
    if not 0.0 < float(share) <= 1.0:
        raise FittingError(f"the share must be in (0, 1], got {share}")
    if tot <= 0 or v.size == 0:
        raise FittingError("the variance shares need a positive total variance")
    c = np.cumsum(v) / tot
    i = int(np.searchsorted(c, float(share) * (1 - 1e-12)))
    return None if i >= v.size else i + 1


# ----------------------------------------------------------------------------- fast LOO core
def _svd_span(c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    try:
        u, s, vt = scipy.linalg.svd(c, full_matrices=False, lapack_driver="gesdd")
    except np.linalg.LinAlgError:  # pragma: no cover - gesdd rarely fails to converge
        u, s, vt = scipy.linalg.svd(c, full_matrices=False, lapack_driver="gesvd")
    tol = s[0] * max(c.shape) * np.finfo(float).eps if s.size and s[0] > 0 else 0.0
    r = int(np.sum(s > tol))
    return u[:, :r] * s[:r], s[:r] ** 2, vt[:r]


def _span(
    data: NDArray[np.float64], centre: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Coordinates of the (centred) data in an orthonormal basis of its row space.

    Returns mean (D,), coords A (K, r) with ``A^T A = diag(lam)`` (lam descending), lam (r,)
    and Vt (r, D) with ``C = A Vt``. Large sets go through the K x K Gram matrix ``C C^T =
    U diag(lam) U^T``: ``A = U sqrt(lam)`` and ``Vt = diag(lam^-1/2) U^T C``. ``Vt`` is only
    used to map residual coordinates back to mesh space, where its error on the direction j is
    bounded by that direction's share of the data, so mesh-space residuals are accurate to
    about ``eps * ||C||_2`` mm. Small sets take the SVD of C.
    """
    mean = data.mean(axis=0) if centre else np.zeros(data.shape[1])
    c = data - mean
    K, D = c.shape
    if K * K * D > _GRAM_MIN and D > 4 * K:
        w, u = eigh(c @ c.T)
        w, u = w[::-1], u[:, ::-1]
        if w[0] > 0:
            r = int(np.sum(w > w[0] * 1e-14))
            s = np.sqrt(w[:r])
            return mean, u[:, :r] * s, w[:r], (u[:, :r].T @ c) / s[:, None]
    a, lam, vt = _svd_span(c)
    return mean, a, lam, vt


def _downdate_eig(lam: NDArray, z: NDArray, rho: float, m: int) -> NDArray[np.float64]:
    """Top ``m`` eigenvectors (r, m) of ``diag(lam) - rho z z^T`` (lam descending, > 0)."""
    with np.errstate(all="ignore"):
        return _downdate_eig_impl(lam, z, rho, m)


def _downdate_eig_impl(lam: NDArray, z: NDArray, rho: float, m: int) -> NDArray[np.float64]:
    r = lam.size
    m = min(m, r)
    z2 = rho * z * z
    upper = lam[:m]
    lower = np.empty(m)
    nb = min(m, r - 1)
    lower[:nb] = lam[1:nb + 1]
    if m == r:
        lower[r - 1] = min(0.0, lam[r - 1] - z2.sum())
    # origin at the nearer pole (accurate lam_j - mu); f decreasing between poles
    mid = 0.5 * (lower + upper)
    f_mid = 1.0 - np.sum(z2[None, :] / (lam[None, :] - mid[:, None]), axis=1)
    at_upper = f_mid > 0
    if m == r:
        at_upper[r - 1] = True
    k = np.arange(m)
    origin = np.where(at_upper, k, np.minimum(k + 1, r - 1))
    shift = lam[origin]
    delta = lam[None, :] - shift[:, None]                     # (m, r)
    lo = np.where(at_upper, mid - upper, 0.0)
    hi = np.where(at_upper, 0.0, mid - lower)
    tau = 0.5 * (lo + hi)
    scale = np.maximum(np.abs(lo), np.abs(hi))
    # two-pole rational interpolation (the "middle way" of LAPACK's dlaed4), safeguarded by
    # the bracket [lo, hi], which every evaluation of f tightens
    d_u = lam[:m] - shift                                     # pole above the root
    d_l = lower - shift                                       # pole (or bound) below
    above = np.arange(r)[None, :] <= k[:, None]               # (m, r) poles >= upper pole
    eps = np.finfo(float).eps
    for _ in range(100):
        d = delta - tau[:, None]
        t1 = z2[None, :] / d
        t2 = t1 / d
        psi_u = np.where(above, t1, 0.0).sum(axis=1)
        psi_l = t1.sum(axis=1) - psi_u
        dpsi_u = np.where(above, t2, 0.0).sum(axis=1)
        dpsi_l = t2.sum(axis=1) - dpsi_u
        f = 1.0 - psi_u - psi_l
        conv = np.abs(f) <= 16 * eps * (1.0 + psi_u - psi_l)
        pos = f > 0
        lo = np.where(pos, tau, lo)
        hi = np.where(pos, hi, tau)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            b_u = dpsi_u * (d_u - tau) ** 2
            b_l = dpsi_l * (d_l - tau) ** 2
            c = 1.0 - (psi_u - b_u / (d_u - tau)) - (psi_l - b_l / (d_l - tau))
            qa = c
            qb = -(c * (d_u + d_l) - b_u - b_l)
            qc = c * d_u * d_l - b_u * d_l - b_l * d_u
            disc = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
            qq = -0.5 * (qb + np.where(qb >= 0, disc, -disc))
            r1 = qq / qa
            r2 = qc / qq
        in1 = (r1 > lo) & (r1 < hi)
        in2 = (r2 > lo) & (r2 < hi)
        tn = np.where(in1, r1, np.where(in2, r2, 0.5 * (lo + hi)))
        done = conv | (np.abs(tn - tau) <= 4 * eps * np.maximum(np.abs(tau), 1e-300)) | \
               (hi - lo <= 4 * eps * scale)
        tau = np.where(conv, tau, tn)
        if np.all(done):
            break
    d = delta - tau[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        q = (z[None, :] / d).T                                  # (r, m)
        q /= np.linalg.norm(q, axis=0)
    ok = np.all(np.isfinite(q))
    if ok:
        err = np.abs(q.T @ q - np.eye(m)).max()
        ok = err < 1e-10
    if not ok:
        global _FALLBACKS
        _FALLBACKS += 1
        mat = np.diag(lam) - rho * np.outer(z, z)
        w, vec = eigh(mat)
        q = vec[:, ::-1][:, :m]
    return q


def _residual_coords(q: NDArray, e: NDArray, m: int) -> NDArray[np.float64]:
    """Residual of ``e`` after projection on the first 0..m columns of q, (r, m + 1)."""
    out = np.empty((e.size, m + 1))
    out[:, 0] = e
    mq = min(m, q.shape[1])
    if mq:
        b = q[:, :mq].T @ e
        out[:, 1:mq + 1] = e[:, None] - np.cumsum(q[:, :mq] * b[None, :], axis=1)
    if m > mq:
        out[:, mq + 1:] = out[:, mq:mq + 1]
    return out


def _fold_residuals(data: NDArray[np.float64], centre: bool, m: int, folds: list[NDArray] | None,
                    cancel: Cancel | None = None, what: str = "generalisation",
                    ) -> tuple[NDArray, list[tuple[NDArray, NDArray]]]:
    """Residual coordinates of every held-out subject for 0..m components.

    Returns ``Vt (r, D)`` and a list of (subject indices, residual coords (n_i, r, m+1)).
    ``cancel`` is polled before each fold.
    """
    K = data.shape[0]
    mean, A, lam, vt = _span(data, centre)
    out = []
    if folds is None:
        rho = K / (K - 1) if centre else 1.0
        gain = K / (K - 1) if centre else 1.0
        for i in range(K):
            check_cancel(cancel, what)
            q = _downdate_eig(lam, A[i], rho, m) if lam.size else np.zeros((0, 0))
            out.append((np.array([i]), _residual_coords(q, gain * A[i], m)[None]))
    else:
        for test in folds:
            check_cancel(cancel, what)
            train = np.setdiff1d(np.arange(K), test)
            at = A[train]
            mu = at.mean(axis=0) if centre else np.zeros(A.shape[1])
            _, s, wt = np.linalg.svd(at - mu, full_matrices=False)
            q = wt.T
            res = np.stack([_residual_coords(q, A[i] - mu, m) for i in test])
            out.append((np.asarray(test), res))
    return vt, out


def _check_m(m: int, limit: int, what: str) -> int:
    m = int(m)
    if m < 1:
        raise FittingError(f"{what}: the number of components must be >= 1, got {m}")
    if m > limit:
        raise FittingError(
            f"{what}: {m} components were asked for but each training set supports at most {limit}; "
            "use fewer components or more subjects")
    return m


def _make_folds(K: int, n_folds: int | None, seed: int) -> list[NDArray] | None:
    if n_folds is None or n_folds >= K:
        return None
    if n_folds < 2:
        raise FittingError(f"k-fold generalisation needs at least 2 folds, got {n_folds}")
    perm = np.random.default_rng(seed).permutation(K)
    return [np.sort(f) for f in np.array_split(perm, n_folds)]


@dataclass
class GeneralisationResult:
    """Generalisation error curve.

    Attributes
    ----------
    n_components : (j,) int
        Component counts m at which the mean per-vertex error was computed (total components;
        for the symmetry-factored model split by :func:`split_components`).
    mean_error : (j,) float, mm
        Mean over held-out subjects of their mean per-vertex distance.
    std_error : (j,) float, mm
        Standard deviation of that over the held-out subjects.
    per_subject : (K, j) float, mm
    rms_error : (mmax,) float, mm
        Mean over held-out subjects of the root-mean-square per-vertex distance, for every
        m = 1..mmax (cheap: computed in the coordinates of the data span).
    method : str
        "loo" or "k-fold".
    n_folds : int
    """

    n_components: NDArray[np.int64]
    mean_error: NDArray[np.float64]
    std_error: NDArray[np.float64]
    per_subject: NDArray[np.float64]
    rms_error: NDArray[np.float64]
    method: str
    n_folds: int

    def as_dict(self) -> dict:
        return {"n_components": self.n_components.tolist(), "mean_error_mm": self.mean_error.tolist(),
                "std_error_mm": self.std_error.tolist(), "rms_error_mm": self.rms_error.tolist(),
                "method": self.method, "n_folds": self.n_folds}


def _result(ms: NDArray, per: NDArray, rms: NDArray, folds: list[NDArray] | None, K: int) -> GeneralisationResult:
    return GeneralisationResult(np.asarray(ms), per.mean(axis=0), per.std(axis=0), per, rms.mean(axis=0),
                                "loo" if folds is None else "k-fold", K if folds is None else len(folds))


def _batches(items: list, size: int) -> Iterator[list]:
    for i in range(0, len(items), size):
        yield items[i:i + size]


def _coordinate_major(vt: NDArray, dtype: DTypeLike) -> NDArray:
    """Basis rows (r, 3N) vertex-interleaved -> (r, 3N) as [x_1..x_N, y_1..y_N, z_1..z_N]."""
    r = vt.shape[0]
    return np.ascontiguousarray(vt.reshape(r, -1, 3).transpose(0, 2, 1).reshape(r, -1), dtype=dtype)


def _mean_vertex_distance(coeffs: NDArray, basis_cm: NDArray, N: int) -> NDArray[np.float64]:
    """Mean per-vertex length of the mesh-space vectors ``coeffs @ basis`` (n,), mm.

    ``basis_cm`` is coordinate-major (see :func:`_coordinate_major`), so the x, y, z blocks of
    the product are contiguous.
    """
    full = coeffs.astype(basis_cm.dtype, copy=False) @ basis_cm
    sq = full[:, :N] ** 2
    sq += full[:, N:2 * N] ** 2
    sq += full[:, 2 * N:] ** 2
    np.sqrt(sq, out=sq)
    return sq.mean(axis=1, dtype=np.float64)


def _component_list(n_components: int | Sequence[int], limit: int, what: str) -> NDArray[np.int64]:
    if np.ndim(n_components) == 0:
        m = _check_m(int(cast(int, n_components)), limit, what)  # a scalar (ndim 0)
        return np.arange(1, m + 1)
    ms = np.unique(np.asarray(n_components, dtype=np.int64).ravel())
    if ms.size == 0:
        raise FittingError(f"{what}: no component counts were given")
    _check_m(int(ms[0]), limit, what)
    _check_m(int(ms[-1]), limit, what)
    return ms


def generalisation(shapes: ArrayLike, n_components: int | Sequence[int], n_folds: int | None = None,
                   seed: int = 0, dtype: type = np.float64, batch: int = 8,
                   progress: Progress | None = None, cancel: Cancel | None = None) -> GeneralisationResult:
    """Generalisation error of a PCA model (§6.3), exact leave-one-out or k-fold.

    For each held-out subject i and each m: build the PCA model of the other subjects (centred
    at their mean), reconstruct ``x_i`` with its first m modes by orthogonal projection, and take
    the mean per-vertex distance (mm). See the module docstring for how every leave-one-out
    model is obtained without an SVD per fold.

    Parameters
    ----------
    shapes : (K, N, 3) float, mm
        Aligned meshes (GPA or SGPA output). Not modified.
    n_components : int or sequence of int
        An int m gives the curve for 1..m; a sequence gives those counts only (the mean
        per-vertex error costs one mesh-space product per count; ``rms_error`` is always
        computed for every count up to the largest). At most ``K - 2`` for leave-one-out (a
        training set of K - 1 shapes has K - 2 modes).
    n_folds : int, optional
        None (default) = leave-one-out; otherwise shuffled k-fold with ``seed``.
    dtype : numpy dtype
        Precision of the mesh-space product (float32 is about twice as fast; errors in mm
        change by ~1e-6 relative). The coordinates are always float64.
    batch : int
        Folds per matrix product.
    progress : callable(done, total, text=""), optional
        Called after each batch of held-out subjects (``done`` of K, text "generalisation");
        see :mod:`symfactor_core.progress`.
    cancel : callable() -> bool, optional
        Polled before each fold and each batch; True raises :class:`~symfactor_core.errors.Cancelled`.

    Returns
    -------
    GeneralisationResult

    Raises
    ------
    FittingError
        Fewer than 3 subjects, or too many components for the training sets.
    Cancelled
        When ``cancel()`` returned True.

    Examples
    --------
    Data on an exact 2-dimensional affine subspace is reproduced exactly by 2 modes:

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = (rng.normal(size=(8, 2)) @ rng.normal(size=(2, 30))).reshape(8, 10, 3) + 5.0
    >>> g = generalisation(X, 3)
    >>> bool(g.mean_error[0] > 0.01), bool(g.mean_error[1] < 1e-9)
    (True, True)
    """
    x = check_shapes(shapes, "shapes", 3)
    K, N, _ = x.shape
    folds = _make_folds(K, n_folds, seed)
    n_train_min = K - 1 if folds is None else K - max(len(f) for f in folds)
    ms = _component_list(n_components, n_train_min - 1, "generalisation")
    m = int(ms[-1])
    vt, res = _fold_residuals(x.reshape(K, 3 * N), True, m, folds, cancel)
    per = np.empty((K, ms.size))
    rms = np.empty((K, m))
    basis = _coordinate_major(vt, dtype)
    done = 0
    for chunk in _batches(res, batch):
        check_cancel(cancel, "generalisation")
        idx = np.concatenate([c[0] for c in chunk])
        R = np.concatenate([c[1] for c in chunk])             # (b, r, m+1)
        b = R.shape[0]
        rms[idx] = np.sqrt(np.sum(R[:, :, 1:] ** 2, axis=1) / N)
        Rm = R[:, :, ms].transpose(0, 2, 1).reshape(b * ms.size, -1)
        per[idx] = _mean_vertex_distance(Rm, basis, N).reshape(b, ms.size)
        done += b
        report(progress, done, K, "generalisation")
    return _result(ms, per, rms, folds, K)


def generalisation_symmetry_factored(shapes: ArrayLike, symmetrised: ArrayLike, topology: SymmetricTopology,
                                     n_components: int | Sequence[int], n_folds: int | None = None,
                                     seed: int = 0, dtype: type = np.float64, batch: int = 8,
                                     progress: Progress | None = None, cancel: Cancel | None = None
                                     ) -> GeneralisationResult:
    """Generalisation error of the symmetry-factored model with the fair count (§6.3).

    For m total components the held-out subject is reconstructed with ``ceil(m/2)`` symmetric
    modes (centred PCA of the reduced symmetrised meshes of the other subjects, projection in the
    reduced space, eq. 9) plus ``floor(m/2)`` asymmetric modes (uncentred PCA of their
    displacements ``x - T x_sym``, eq. 10, orthogonal projection). The error is the mean
    per-vertex distance to the held-out mesh ``x_i`` (mm).

    Parameters
    ----------
    shapes : (K, N, 3) float, mm
        SGPA-aligned meshes in the x = 0 frame.
    symmetrised : (K, N, 3) float, mm
        Their symmetrised versions (exactly symmetric), same frame.
    topology : SymmetricTopology
    n_components : int or sequence of int
        Total m (see :func:`generalisation`); ``ceil(m/2) <= K - 2`` for leave-one-out.
    n_folds, seed, dtype, batch, progress, cancel
        As in :func:`generalisation` (progress text "symmetry-factored generalisation").
    """
    x = check_shapes(shapes, "shapes", 3)
    xs = check_shapes(symmetrised, "symmetrised shapes", 3)
    if xs.shape != x.shape:
        raise MeshInputError(f"symmetrised shapes {xs.shape} do not match the shapes {x.shape}")
    topology.check_vertices(x, "shapes")
    K, N, _ = x.shape
    folds = _make_folds(K, n_folds, seed)
    n_train = K - 1 if folds is None else K - max(len(f) for f in folds)
    mlist = _component_list(n_components, 2 * (n_train - 1), "symmetry-factored generalisation")
    m = int(mlist[-1])
    ms, ma = split_components(m)
    red = topology.reduce(xs)
    asym = (x - topology.expand(red)).reshape(K, 3 * N)
    what = "symmetry-factored generalisation"
    vts, res_s = _fold_residuals(red, True, ms, folds, cancel, what)
    vta, res_a = _fold_residuals(asym, False, ma, folds, cancel, what)
    # both bases in mesh space, stacked: a residual is [Rs; Ra] @ [T Vs; Va]
    full_s = topology.expand_basis(vts) if vts.shape[0] else np.zeros((0, 3 * N))
    stacked = np.concatenate([full_s, vta])
    gram = stacked @ stacked.T                                # for the rms error at every m
    del full_s
    basis = _coordinate_major(stacked, dtype)
    del stacked
    splits_all = np.array([split_components(j) for j in range(1, m + 1)])   # (m, 2)
    splits = np.array([split_components(int(j)) for j in mlist])              # (j, 2)
    per = np.empty((K, mlist.size))
    rms = np.empty((K, m))
    done = 0
    for cs, ca in zip(_batches(res_s, batch), _batches(res_a, batch)):
        check_cancel(cancel, what)
        idx = np.concatenate([c[0] for c in cs])
        Rs = np.concatenate([c[1] for c in cs])               # (b, rs, ms+1)
        Ra = np.concatenate([c[1] for c in ca])               # (b, ra, ma+1)
        b = Rs.shape[0]
        both = np.concatenate([Rs[:, :, splits_all[:, 0]], Ra[:, :, splits_all[:, 1]]], axis=1)  # (b, rs+ra, m)
        sq = np.einsum("brm,rq,bqm->bm", both, gram, both, optimize=True)
        rms[idx] = np.sqrt(np.maximum(sq, 0) / N)
        sel = np.concatenate([Rs[:, :, splits[:, 0]], Ra[:, :, splits[:, 1]]], axis=1)
        coeffs = sel.transpose(0, 2, 1).reshape(b * mlist.size, -1)
        per[idx] = _mean_vertex_distance(coeffs, basis, N).reshape(b, mlist.size)
        done += b
        report(progress, done, K, what)
    return _result(mlist, per, rms, folds, K)


# ----------------------------------------------------------------------------- specificity
@dataclass
class SpecificityResult:
    """Specificity curve: mean distance (mm) of model samples to the nearest training shape.

    Attributes
    ----------
    n_components : (j,) int
    mean_error, std_error : (j,) float, mm
    n_samples : int
    exact_evaluations : (j,) float
        Mean number of training shapes whose distance to a sample was computed exactly (the
        others were ruled out by the lower bound of :func:`nearest_mean_distance`).
    """

    n_components: NDArray[np.int64]
    mean_error: NDArray[np.float64]
    std_error: NDArray[np.float64]
    n_samples: int
    exact_evaluations: NDArray[np.float64] | None = None

    def as_dict(self) -> dict:
        out = {"n_components": self.n_components.tolist(), "mean_error_mm": self.mean_error.tolist(),
               "std_error_mm": self.std_error.tolist(), "n_samples": self.n_samples,
               "nearest": "exact (lower-bound pruning, every training shape considered)"}
        if self.exact_evaluations is not None:
            out["exact_evaluations_mean"] = self.exact_evaluations.tolist()
        return out


def specificity(basis_for: Callable[[int], ModelBasis], training: ArrayLike, n_components: Sequence[int],
                n_samples: int = 200, rng: np.random.Generator | int | None = 0,
                progress: Progress | None = None, cancel: Cancel | None = None) -> SpecificityResult:
    """Specificity (ShapeWorks): random samples against the nearest training shape.

    For each m, ``n_samples`` shapes ``mean + sum_k sqrt(var_k) alpha_k p_k`` with
    ``alpha ~ N(0, 1)`` are drawn from the first m modes; each sample's error is the smallest
    mean per-vertex distance (mm) to a training shape, found exactly over all training shapes
    (:func:`nearest_mean_distance`; an earlier version searched only the 5 nearest by rms
    distance, an upper bound).

    Parameters
    ----------
    basis_for : callable(m) -> ModelBasis
        E.g. ``lambda m: fitting.pca_basis(model, m)`` or, with the fair count,
        ``lambda m: fitting.symmetry_factored_basis(sf, *split_components(m))``.
    training : (K, N, 3) float, mm
        The training shapes, in the model's frame.
    n_components : sequence of int
    n_samples : int
    rng : Generator or seed
    progress : callable(done, total, text=""), optional
        Called after each component count (text "specificity").
    cancel : callable() -> bool, optional
        Polled before each component count.
    """
    t = check_shapes(training, "training shapes", 1)
    K, N, _ = t.shape
    if n_samples < 1:
        raise FittingError(f"specificity needs at least one sample, got {n_samples}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    blocks = vertex_blocks(t.mean(axis=0))
    ms = [int(v) for v in n_components]
    means, stds, evals = [], [], []
    for j, m in enumerate(ms):
        check_cancel(cancel, "specificity")
        basis = basis_for(m)
        if basis.mean.size != 3 * N:
            raise MeshInputError(f"the model has {basis.mean.size // 3} vertices, the training shapes {N}")
        alpha = gen.standard_normal((n_samples, basis.components.shape[0]))
        samples = basis.mean + (alpha * np.sqrt(np.maximum(basis.variance, 0))) @ basis.components
        best, _, n_eval = nearest_mean_distance(samples.reshape(n_samples, N, 3), t, blocks)
        means.append(best.mean())
        stds.append(best.std())
        evals.append(n_eval.mean())
        report(progress, j + 1, len(ms), "specificity")
    return SpecificityResult(np.array(ms), np.array(means), np.array(stds), int(n_samples), np.array(evals))


def region_mask(region: ArrayLike | None, names: Sequence[str], keep: str | int,
                n_vertices: int | None = None) -> NDArray[np.bool_]:
    """(N,) bool, True on the vertices of region ``keep`` (a name from ``names`` or an id).

    Raises
    ------
    MeshInputError
        If the data has no regions or the region is unknown.
    """
    if region is None:
        raise MeshInputError("this dataset has no vertex regions; region completion needs a 'region' array")
    reg = np.asarray(region).ravel()
    if n_vertices is not None and reg.size != n_vertices:
        raise MeshInputError(f"the region array has {reg.size} entries, the mesh has {n_vertices} vertices")
    if isinstance(keep, str):
        if keep not in list(names):
            raise MeshInputError(f"unknown region {keep!r}; the regions are {', '.join(map(str, names))}")
        rid = list(names).index(keep)
    else:
        rid = int(keep)
        if rid not in set(reg.tolist()):
            raise MeshInputError(f"unknown region id {rid}; the ids present are {sorted(set(reg.tolist()))}")
    return reg == rid



# ----------------------------------------------------------------------------- scores + SVM
def symmetry_factored_scores(model: Any, shapes: ArrayLike, symmetrised: ArrayLike,
                             topology: SymmetricTopology) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Symmetric and asymmetric parameters of meshes (eq. 9-11).

    ``b_sym = P_sym^T (x_sym - mean_sym)`` of the reduced symmetrised mesh and
    ``b_asym = P_asym^T (x - T x_sym)``.

    Returns
    -------
    b_sym : (K, ks) float, mm
    b_asym : (K, ka) float, mm
    """
    b = np.asarray(model.transform(check_shapes(shapes, "shapes", 1), check_shapes(symmetrised, "symmetrised shapes", 1)))
    return b[:, :model.n_sym_], b[:, model.n_sym_:]


@dataclass
class ClassificationResult:
    """Cross-validated classification scores (Table 1), macro averages over classes.

    Attributes
    ----------
    precision, recall, f_score, accuracy : float
    confusion : (C, C) int, rows = true class
    n_folds : int
    """

    precision: float
    recall: float
    f_score: float
    accuracy: float
    confusion: NDArray[np.int64]
    n_folds: int

    def as_dict(self) -> dict:
        d = asdict(self)
        d["confusion"] = np.asarray(self.confusion).tolist()
        return d


def classify(features: ArrayLike, labels: ArrayLike, n_folds: int = 10, seed: int = 0,
             C: float = 1.0) -> ClassificationResult:
    """Linear SVM with stratified k-fold cross-validation (§6.5).

    Features are standardised inside each training fold (``StandardScaler`` + ``LinearSVC``);
    the predictions of all folds give macro-averaged precision, recall and F-score.

    Parameters
    ----------
    features : (K, f) float
        E.g. the first 10 PCA parameters of each subject.
    labels : (K,) int
        Class of each subject (age group).
    n_folds : int
    seed : int
        Shuffling of the folds.

    Raises
    ------
    FittingError
        If the labels do not match the subjects or a class has fewer than ``n_folds`` members.
    """
    X = np.asarray(features, dtype=float)
    y = np.asarray(labels).ravel()
    if X.ndim != 2:
        raise FittingError(f"features must be a (subjects, features) table, got shape {X.shape}")
    if y.size != X.shape[0]:
        raise FittingError(f"{y.size} labels were given for {X.shape[0]} subjects; give one label per subject")
    if not np.all(np.isfinite(X)):
        raise FittingError("the features contain NaN or infinite values")
    classes, counts = np.unique(y, return_counts=True)
    if classes.size < 2:
        raise FittingError("classification needs at least two classes")
    if counts.min() < n_folds:
        c = classes[np.argmin(counts)]
        raise FittingError(
            f"class {c} has only {counts.min()} subjects, fewer than the {n_folds} folds; "
            "use fewer folds or more subjects")
    clf = make_pipeline(StandardScaler(), LinearSVC(C=C, max_iter=20000))
    cv = StratifiedKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    pred = cross_val_predict(clf, X, y, cv=cv)
    p, r, f, _ = precision_recall_fscore_support(y, pred, average="macro", zero_division=0)
    return ClassificationResult(float(p), float(r), float(f), float(np.mean(pred == y)),
                                confusion_matrix(y, pred, labels=classes), int(n_folds))
