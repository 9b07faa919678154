"""Fitting linear shape models to meshes: full, partial and half-head fits, and the §6.4 completion.

A linear model is ``x = mean + basis.T @ b`` with ``mean (3N,)`` and ``basis (k, 3N)``
(vertex-interleaved flat vectors, mm); the rows need not be orthonormal (the symmetric rows
of a :class:`~symfactor_core.model.SymmetryFactoredModel` are ``T p`` and have norms between
1 and sqrt(2)). :func:`fit_linear` finds the coefficients ``b`` (the model's raw scores, mm)
by least squares on all or a subset of the vertices, optionally with the Tikhonov prior of
statismo's posterior model::

    b = argmin ||A b - (s - mu)||^2 + sigma^2 * sum_i b_i^2 / lambda_i
      = (A^T A + sigma^2 diag(1 / lambda))^-1 A^T (s - mu)

(A = basis rows restricted to the observed coordinates, ``sigma^2 = regularisation`` in mm^2,
``lambda`` the model variances). In statismo's SD units ``alpha = b / sqrt(lambda)`` this is
``alpha = (Q^T Q + sigma^2 I)^-1 Q^T (s - mu)`` with ``Q = A diag(sqrt(lambda))``.
Only k x k systems are formed and solved.

:func:`fit_two_step` is the half-head completion of §6.4: (i) fit the symmetric coefficients
with the symmetric basis alone, (ii) fit the asymmetric coefficients to the residual.

Sections
--------
Fitting on arrays
    :func:`fit_linear`, :func:`fit_two_step`, :func:`reconstruct_linear`, :func:`half_head_mask`,
    :func:`complete_from_subset` (on a fitted model object).
Model bases
    :class:`ModelBasis` (``x = mean + b @ components``), built from fitted models by
    :func:`pca_basis` and :func:`symmetry_factored_basis` (with the fair split of §6.3 they give
    the m-component models the evaluation compares); :func:`check_shapes` checks a stack of meshes.
§6.2 fits and §6.4 completion on a basis
    :func:`fit_shapes`, :func:`fit_shapes_two_step`, :func:`complete_by_mirroring` (a),
    :func:`complete_partial` (b), :func:`complete_two_step` (c), :func:`complete_posterior` and
    :func:`unexplained_variance` (its noise level). :mod:`symfactor_core.evaluation` imports
    from here, never the other way round.

Size: about 550 lines, just over the ~500 guideline: the three sections are the one home of
fitting a linear model to meshes (§6.2, §6.4), and splitting them would separate the completion
functions from the two solvers they call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._linalg import eigh
from .errors import FittingError, MeshInputError
from .topology import SymmetricTopology

__all__ = [
    "fit_linear",
    "fit_two_step",
    "reconstruct_linear",
    "half_head_mask",
    "complete_from_subset",
    "observed_columns",
    "check_shapes",
    "ModelBasis",
    "pca_basis",
    "symmetry_factored_basis",
    "check_basis",
    "fit_shapes",
    "fit_shapes_two_step",
    "complete_by_mirroring",
    "complete_partial",
    "complete_two_step",
    "complete_posterior",
    "unexplained_variance",
]

#: Smallest allowed ratio of the smallest to the largest eigenvalue of the k x k normal
#: matrix; below it the observed vertices do not determine the coefficients.
MIN_RCOND = 1e-12


def observed_columns(vertex_mask: ArrayLike | None, n_vertices: int) -> NDArray[np.int64]:
    """Flat coordinate indices (3 per vertex) of the observed vertices.

    Parameters
    ----------
    vertex_mask : (N,) bool, or (m,) int vertex indices, or None (all vertices)
    n_vertices : int

    Returns
    -------
    (3m,) int64, ascending.

    Raises
    ------
    FittingError
        For a mask of the wrong length, an index out of range, or no observed vertex.
    """
    if vertex_mask is None:
        return np.arange(3 * n_vertices, dtype=np.int64)
    m = np.asarray(vertex_mask)
    if m.dtype == bool:
        if m.shape != (n_vertices,):
            raise FittingError(
                f"the vertex mask has shape {m.shape}; a boolean mask needs one entry per vertex ({n_vertices},)"
            )
        idx = np.flatnonzero(m)
    elif m.dtype.kind in "iu":
        idx = np.unique(m.ravel()).astype(np.int64)
        if idx.size and (idx[0] < 0 or idx[-1] >= n_vertices):
            raise FittingError(f"the vertex list names a vertex outside 0..{n_vertices - 1}")
    else:
        raise FittingError(f"the vertex mask must be booleans or vertex indices, got dtype {m.dtype}")
    if idx.size == 0:
        raise FittingError("the vertex mask selects no vertex; nothing to fit")
    return (3 * idx[:, None] + np.arange(3)).ravel()


def _flat(a: ArrayLike, n3: int, what: str) -> NDArray[np.float64]:
    x = np.asarray(a)
    if x.dtype.kind not in "fiu":
        raise MeshInputError(f"{what} must hold numbers, got dtype {x.dtype}")
    if x.ndim >= 2 and x.shape[-2:] == (n3 // 3, 3):
        x = x.reshape(*x.shape[:-2], n3)
    if x.ndim < 1 or x.shape[-1] != n3:
        raise MeshInputError(
            f"{what} has shape {x.shape}; the model has {n3 // 3} vertices, so (..., {n3 // 3}, 3) "
            f"or (..., {n3}) is needed"
        )
    return x.astype(np.float64, copy=False)


def fit_linear(
    mean: ArrayLike,
    basis: ArrayLike,
    target: ArrayLike,
    vertex_mask: ArrayLike | None = None,
    regularisation: float = 0.0,
    variances: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """Least-squares coefficients of a linear model for one or more target meshes.

    Parameters
    ----------
    mean : (3N,) or (N, 3) float, mm
        Model mean (or one mean per target, (..., 3N), broadcast against ``target``).
    basis : (k, 3N) float
        Model basis, one flat vector per row; need not be orthonormal.
    target : (N, 3) or (..., N, 3) float, mm
        Mesh(es) in correspondence with the model. Only the observed vertices are read, so
        the others may be NaN.
    vertex_mask : (N,) bool or (m,) int, optional
        Observed vertices; default all.
    regularisation : float, mm^2
        ``sigma^2`` of the prior ``sigma^2 * sum b_i^2 / lambda_i`` (0 = plain least squares).
    variances : (k,) float, mm^2
        ``lambda_i``, the variance of each coefficient; required when ``regularisation > 0``.

    Returns
    -------
    (k,) or (..., k) float64
        Coefficients b (raw scores, mm), such that ``mean + b @ basis`` is the fit.

    Raises
    ------
    FittingError
        Bad mask or regularisation, or observed vertices that do not determine the
        coefficients (then observe more vertices, use fewer modes or regularise).
    MeshInputError
        Mis-shaped arrays, or non-finite coordinates at observed vertices.
    """
    p = np.asarray(basis)
    if p.ndim != 2:
        raise MeshInputError(f"the model basis must be (k, 3N), got shape {p.shape}")
    k, n3 = p.shape
    if n3 % 3:
        raise MeshInputError(f"the model basis rows have length {n3}, not a multiple of 3")
    mu = _flat(mean, n3, "the model mean")
    tgt = _flat(target, n3, "the target mesh")
    cols = observed_columns(vertex_mask, n3 // 3)
    r = tgt[..., cols] - mu[..., cols]
    if not np.all(np.isfinite(r)):
        raise MeshInputError(
            "the target mesh has non-finite (NaN or infinite) coordinates at observed vertices; "
            "leave those vertices out of the vertex mask"
        )
    reg = float(regularisation)
    if not np.isfinite(reg) or reg < 0:
        raise FittingError(f"regularisation must be a non-negative number (mm^2), got {regularisation}")
    if k == 0:
        return np.zeros(r.shape[:-1] + (0,))
    a = np.asarray(p[:, cols], dtype=np.float64)
    gram = a @ a.T
    # (k, m) @ (m, K) then transpose: OpenBLAS is much slower on the (K, m) @ (m, k) form here
    rhs = (a @ r.reshape(-1, r.shape[-1]).T).T.reshape(r.shape[:-1] + (k,))
    if reg > 0:
        if variances is None:
            raise FittingError("regularisation needs the model variances (one per basis row)")
        lam = np.asarray(variances, dtype=np.float64)
        if lam.shape != (k,) or not np.all(lam > 0):
            raise FittingError(f"the variances must be {k} positive numbers, got shape {lam.shape}")
        gram = gram + np.diag(reg / lam)
    evals, evecs = eigh(gram)
    if evals[-1] <= 0 or evals[0] <= MIN_RCOND * evals[-1]:
        raise FittingError(
            f"the {cols.size // 3} observed vertices do not determine the {k} model coefficients "
            "(the fit is ill-posed); observe more vertices, use fewer modes or set regularisation > 0"
        )
    return ((rhs @ evecs) / evals) @ evecs.T


def reconstruct_linear(mean: ArrayLike, basis: ArrayLike, coefficients: ArrayLike) -> NDArray[np.float64]:
    """``mean + coefficients @ basis`` as meshes.

    Parameters
    ----------
    mean : (3N,) float, mm
    basis : (k, 3N) float
    coefficients : (k,) or (..., k) float

    Returns
    -------
    (N, 3) or (..., N, 3) float64, mm
    """
    mu = np.asarray(mean, dtype=np.float64).reshape(-1)
    p = np.asarray(basis, dtype=np.float64)
    b = np.asarray(coefficients, dtype=np.float64)
    if b.shape[-1:] != (p.shape[0],):
        raise FittingError(f"got {b.shape[-1:]} coefficients for a model with {p.shape[0]} modes")
    x = mu + b @ p
    return x.reshape(*b.shape[:-1], mu.size // 3, 3)


def fit_two_step(
    mean: ArrayLike,
    basis_sym: ArrayLike,
    basis_asym: ArrayLike,
    target: ArrayLike,
    vertex_mask: ArrayLike | None = None,
    regularisation: float = 0.0,
    variances_sym: ArrayLike | None = None,
    variances_asym: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two-step symmetric-then-asymmetric fit of §6.4.

    (i) ``b_sym`` by least squares with the symmetric basis alone on the observed vertices;
    (ii) ``b_asym`` by least squares of the residual ``target - (mean + b_sym @ basis_sym)``
    on the same vertices.

    Parameters
    ----------
    mean : (3N,) float, mm
    basis_sym : (ks, 3N) float
        Full-space symmetric basis (rows ``T p_sym``).
    basis_asym : (ka, 3N) float
    target : (N, 3) or (..., N, 3) float, mm
    vertex_mask, regularisation
        As for :func:`fit_linear`, used in both steps.
    variances_sym, variances_asym : (ks,), (ka,) float, mm^2
        Needed when ``regularisation > 0``.

    Returns
    -------
    b_sym : (ks,) or (..., ks) float64
    b_asym : (ka,) or (..., ka) float64
    """
    ps = np.asarray(basis_sym)
    pa = np.asarray(basis_asym)
    b_sym = fit_linear(mean, ps, target, vertex_mask, regularisation, variances_sym)
    mu = _flat(mean, ps.shape[1], "the model mean")
    sym_fit = mu + b_sym @ ps if ps.shape[0] else np.broadcast_to(mu, b_sym.shape[:-1] + mu.shape)
    b_asym = fit_linear(sym_fit, pa, target, vertex_mask, regularisation, variances_asym)
    return b_sym, b_asym


def half_head_mask(topology: SymmetricTopology, side: str = "left") -> NDArray[np.bool_]:
    """Vertices of one half of the head plus the midline.

    Parameters
    ----------
    topology : SymmetricTopology
    side : {"left", "right"}
        The subject's left is +x.

    Returns
    -------
    (N,) bool
    """
    if side not in ("left", "right"):
        raise FittingError(f"side must be 'left' or 'right', got {side!r}")
    mask = np.zeros(topology.n_vertices, dtype=bool)
    mask[topology.left if side == "left" else topology.right] = True
    mask[topology.midline] = True
    return mask


def complete_from_subset(
    model: Any, target: ArrayLike, vertex_mask: ArrayLike, regularisation: float = 0.0
) -> NDArray[np.float64]:
    """Whole mesh from a partial observation (e.g. a half head).

    A :class:`~symfactor_core.model.SymmetryFactoredModel` uses the two-step fit
    (``model.fit_partial``); any other model (a ``PCAModel``) its joint least-squares
    ``model.fit_shape``.

    Parameters
    ----------
    model : fitted PCAModel or SymmetryFactoredModel
    target : (N, 3) float, mm; unobserved vertices may be NaN
    vertex_mask : (N,) bool or (m,) int
    regularisation : float, mm^2

    Returns
    -------
    (N, 3) float64, mm
        The model's reconstruction of the whole mesh.
    """
    if hasattr(model, "fit_partial"):
        b = model.fit_partial(target, vertex_mask, regularisation=regularisation)
    else:
        b = model.fit_shape(target, regularisation=regularisation, vertex_mask=vertex_mask)
    return model.inverse_transform(b)


# ----------------------------------------------------------------------------- model bases
def check_shapes(shapes: ArrayLike, what: str = "shapes", min_count: int = 1) -> NDArray[np.float64]:
    """Return a stack of meshes in correspondence as (K, N, 3) float64, or raise.

    Parameters
    ----------
    shapes : (K, N, 3) array_like of numbers, mm
    what : str
        Names the meshes in the message ("shapes to fit").
    min_count : int
        Fewest meshes accepted.

    Raises
    ------
    MeshInputError
        Not a numeric (K, N, 3) stack, or NaN / infinite coordinates.
    FittingError
        Fewer than ``min_count`` meshes.
    """
    x = np.asarray(shapes)
    if x.dtype.kind not in "fiu":
        raise MeshInputError(f"{what}: coordinates must be numbers, got dtype {x.dtype}")
    if x.ndim != 3 or x.shape[-1] != 3:
        raise MeshInputError(f"{what} must be a (K, N, 3) stack of meshes in mm, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise MeshInputError(f"{what} contain non-finite (NaN or infinite) coordinates")
    if x.shape[0] < min_count:
        raise FittingError(f"{what}: {x.shape[0]} meshes given, at least {min_count} are needed")
    return np.asarray(x, dtype=np.float64)



@dataclass(frozen=True)
class ModelBasis:
    """A linear model reduced to what fitting and evaluation need: ``x = mean + b @ components``.

    Attributes
    ----------
    mean : (3N,) float, mm
    components : (k, 3N) float
        Rows; not necessarily orthonormal (the symmetric rows of the symmetry-factored model are
        ``T p_sym``).
    variance : (k,) float, mm^2
        Variance of each coefficient.
    n_sym : int
        How many of the first rows are symmetric modes (0 for a PCA model).
    """

    mean: NDArray[np.float64]
    components: NDArray[np.float64]
    variance: NDArray[np.float64]
    n_sym: int = 0

    @property
    def n_vertices(self) -> int:
        return self.mean.size // 3


def pca_basis(model: Any, n_components: int | None = None) -> ModelBasis:
    """First ``n_components`` modes of a fitted :class:`~symfactor_core.model.PCAModel`."""
    k = model.components_.shape[0] if n_components is None else int(n_components)
    if k > model.components_.shape[0]:
        raise FittingError(f"the PCA model has {model.components_.shape[0]} components, {k} were asked for")
    return ModelBasis(np.asarray(model.mean_, float), np.asarray(model.components_[:k], float),
                      np.asarray(model.explained_variance_[:k], float), 0)


def symmetry_factored_basis(model: Any, n_sym: int, n_asym: int) -> ModelBasis:
    """``n_sym`` symmetric + ``n_asym`` asymmetric modes of a fitted
    :class:`~symfactor_core.model.SymmetryFactoredModel` (eq. 12-14)."""
    ks = model.components_sym_.shape[0]
    ka = model.components_asym_.shape[0]
    if n_sym > ks or n_asym > ka:
        raise FittingError(
            f"the symmetry-factored model has {ks} symmetric and {ka} asymmetric components; "
            f"{n_sym} + {n_asym} were asked for")
    comps = np.concatenate([model.components_[:n_sym], model.components_[ks:ks + n_asym]])
    var = np.concatenate([model.variance_[:n_sym], model.variance_[ks:ks + n_asym]])
    return ModelBasis(np.asarray(model.mean_, float), np.asarray(comps, float), np.asarray(var, float), int(n_sym))



# ----------------------------------------------------------------------------- §6.2 fits and §6.4 completion
def check_basis(basis: ModelBasis, N: int) -> None:
    """Raise :class:`MeshInputError` unless ``basis`` models meshes of ``N`` vertices."""
    if basis.mean.size != 3 * N:
        raise MeshInputError(f"the model has {basis.mean.size // 3} vertices, the meshes have {N}")


def fit_shapes(basis: ModelBasis, shapes: ArrayLike) -> NDArray[np.float64]:
    """Joint least-squares fit of a linear model to meshes in its frame (§6.2), (K, N, 3) mm.

    ``b = argmin || mean + b @ components - x ||^2`` (:func:`fit_linear`).
    """
    x = check_shapes(shapes, "shapes to fit", 1)
    check_basis(basis, x.shape[1])
    b = fit_linear(basis.mean, basis.components, x)
    return reconstruct_linear(basis.mean, basis.components, b)



def complete_by_mirroring(shapes: ArrayLike, topology: SymmetricTopology, side: str = "left") -> NDArray[np.float64]:
    """Complete meshes seen from one side by reflecting that side about x = 0 (§6.4 (a)).

    Parameters
    ----------
    shapes : (..., N, 3) float, mm, in the x = 0 frame
        Only the observed side and the midline are used.
    side : {"left", "right"}
        The observed side.

    Returns
    -------
    (..., N, 3) float: observed vertices unchanged, the other side the mirror image.
    """
    x = topology.check_vertices(shapes, "shapes").astype(float)
    out = x.copy()
    src, dst = (topology.left, topology.right) if side == "left" else (topology.right, topology.left)
    if side not in ("left", "right"):
        raise FittingError(f"side must be 'left' or 'right', got {side!r}")
    out[..., dst, :] = x[..., src, :] * np.array([-1.0, 1.0, 1.0])
    return out


def _observed_rows(mask: NDArray[np.bool_], N: int) -> NDArray[np.bool_]:
    m = np.asarray(mask, dtype=bool).ravel()
    if m.size != N:
        raise MeshInputError(f"the observed-vertex mask has {m.size} entries, the mesh has {N} vertices")
    if not m.any():
        raise FittingError("no vertex is observed; nothing to fit")
    return np.repeat(m, 3)


def complete_partial(basis: ModelBasis, shapes: ArrayLike, observed: ArrayLike) -> NDArray[np.float64]:
    """Complete meshes from their observed vertices by a joint least-squares fit (§6.4 (b)).

    ``b = argmin || (mean + b @ components - x)[observed] ||^2`` (:func:`fit_linear`);
    returns ``mean + b @ components`` everywhere, (K, N, 3) mm.
    """
    x = check_shapes(shapes, "shapes to complete", 1)
    K, N, _ = x.shape
    check_basis(basis, N)
    _observed_rows(np.asarray(observed), N)
    b = fit_linear(basis.mean, basis.components, x, np.asarray(observed, dtype=bool))
    return reconstruct_linear(basis.mean, basis.components, b)


def unexplained_variance(basis: ModelBasis, shapes: ArrayLike) -> float:
    """Mean squared residual per coordinate (mm^2) of a full least-squares fit of the model.

    ``mean over shapes and coordinates of (x - fit(x))^2``, with ``fit`` the joint
    least-squares fit of :func:`fit_shapes`. On the training shapes this is the model's
    unexplained variance, the natural noise level ``sigma^2`` of :func:`complete_posterior`.
    """
    x = check_shapes(shapes, "shapes", 1)
    fitted = fit_shapes(basis, x)
    return float(np.mean((fitted - x) ** 2))


def complete_posterior(basis: ModelBasis, shapes: ArrayLike, observed: ArrayLike,
                       noise_variance: float) -> NDArray[np.float64]:
    """Complete meshes by the posterior mean of the model given the observed vertices.

    The model as a Gaussian, ``x = mean + b @ components`` with ``b_i ~ N(0, variance_i)``,
    observed with i.i.d. N(0, ``noise_variance``) noise per coordinate: the posterior mean of
    ``b`` is the Tikhonov fit ``argmin ||(mean + b @ components - x)[observed]||^2 +
    noise_variance * sum_i b_i^2 / variance_i`` (:func:`fit_linear` with
    ``regularisation``; statismo's posterior model). Unlike :func:`complete_partial` it keeps
    small-variance modes (e.g. the asymmetric ones) small unless the data needs them.

    Parameters
    ----------
    basis : ModelBasis
    shapes : (K, N, 3) float, mm, in the model frame
    observed : (N,) bool
    noise_variance : float, mm^2
        E.g. :func:`unexplained_variance` of the training shapes. 0 gives the plain fit.

    Returns
    -------
    (K, N, 3) float, mm
    """
    x = check_shapes(shapes, "shapes to complete", 1)
    K, N, _ = x.shape
    check_basis(basis, N)
    _observed_rows(np.asarray(observed), N)
    nv = float(noise_variance)
    if not np.isfinite(nv) or nv < 0:
        raise FittingError(f"the noise variance must be a non-negative number of mm^2, got {noise_variance}")
    keep = basis.variance > 0
    comps, var = basis.components[keep], basis.variance[keep]
    b = fit_linear(basis.mean, comps, x, np.asarray(observed, dtype=bool), regularisation=nv,
                   variances=var if nv > 0 else None)
    return reconstruct_linear(basis.mean, comps, b)


def complete_two_step(basis: ModelBasis, shapes: ArrayLike, observed: ArrayLike | None = None) -> NDArray[np.float64]:
    """Two-step symmetry-factored fit of §6.4 (c) (:func:`fit_two_step`).

    (i) the symmetric parameters by least squares on the observed vertices, (ii) the asymmetric
    parameters by least squares on what the symmetric fit leaves. ``basis.n_sym`` tells which
    rows are symmetric (see :func:`symmetry_factored_basis`).

    Parameters
    ----------
    basis : ModelBasis
    shapes : (K, N, 3) float, mm, in the model frame
    observed : (N,) bool, optional (default: every vertex)

    Returns
    -------
    (K, N, 3) float, mm
    """
    x = check_shapes(shapes, "shapes to complete", 1)
    K, N, _ = x.shape
    check_basis(basis, N)
    mask = None
    if observed is not None:
        _observed_rows(np.asarray(observed), N)
        mask = np.asarray(observed, dtype=bool)
    ns = basis.n_sym
    bs, ba = fit_two_step(basis.mean, basis.components[:ns], basis.components[ns:], x, mask)
    return reconstruct_linear(basis.mean, basis.components, np.concatenate([bs, ba], axis=-1))


def fit_shapes_two_step(basis: ModelBasis, shapes: ArrayLike) -> NDArray[np.float64]:
    """Full-mesh two-step fit (symmetric, then asymmetric), (K, N, 3) mm."""
    return complete_two_step(basis, shapes, None)

