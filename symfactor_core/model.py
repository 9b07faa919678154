"""Linear shape models: PCA and the symmetry-factored model (paper §5.5).

Both are scikit-learn style estimators: ``__init__`` stores the hyperparameters, ``fit``
returns ``self``, fitted attributes end in ``_``. Meshes are ``(K, N, 3)`` stacks in mm;
flat vectors are vertex-interleaved ``[x1, y1, z1, x2, ...]`` of length 3N.

PCA is computed exactly through the K x K Gram matrix (K << 3N), in float64, with
deterministic signs (the entry of largest magnitude of each component is positive, as
scikit-learn's ``svd_flip``; on a tie, the first in vertex-interleaved order). An asymmetric
component of the Euclidean symmetrisation is exactly antisymmetric as computed (it is expanded
from the antisymmetric part), so its largest y or z magnitude occurs at both vertices of a pair
with opposite signs: the first of the two is made positive. (Before 2026-12-18 the two differed
by rounding, which chose; so about one in six of those components has the opposite sign to a
model built from the same data before.) Components whose eigenvalue is below ``RANK_RTOL`` times the
total energy of the data are numerically zero and dropped, so ``n_components_`` can be lower
than requested.

Scores (coefficients) ``b`` are raw, in mm: ``x = mean + b @ components``. A score in SD units
is ``b / sqrt(variance)``; :meth:`SymmetryFactoredModel.shape_from_sd` and
:meth:`PCAModel.shape_from_sd` take those (slider values).

The symmetry-factored model (eqs. 9-14):

* symmetric PCA, centred, on the reduced vectors ``x_sym = topology.reduce(symmetrised)``
  (length R = 3M + 2S): ``mean_sym_``, ``components_sym_`` (orthonormal in R^R),
  ``variance_sym_`` (ddof = 1);
* asymmetric PCA, **not centred**, of ``D_asym,i = x_i - T x_sym,i`` (eq. 10):
  ``components_asym_`` (orthonormal in R^3N), ``variance_asym_ = sum_i b_i^2 / (K - 1)``
  (the second moment, so the first asymmetric mode carries the directional asymmetry);
* combined (eq. 12-14): ``mean_ = T mean_sym_`` and ``components_`` rows ``T p_sym,i`` then
  ``p_asym,j``, ``variance_`` the two variance vectors. The rows ``T p_sym,i`` are **not unit
  norm** in full space (``||T p||^2 = sum(reduced_weights * p^2)``, between 1 and 2) and are
  orthogonal only up to the midline weighting; ``variance_full_`` is the full-space variance
  each mode contributes, ``variance_ * ||row||^2``. Fitting (``fit_shape``) solves the normal
  equations of the actual rows, so it is exact whatever their norms.

One API for both models: ``fit(...)`` returns self, ``transform(shapes)`` gives raw scores,
``inverse_transform(scores)`` meshes (for the factored model the scores are ``[b_sym, b_asym]``
on the last axis), ``shape_from_sd``, ``mode_shape(kind, i, k_sd)`` (``kind`` None or
``"pca"`` for PCA, ``"sym"`` / ``"asym"`` for the factored model), ``sample``, ``fit_shape``;
``from_arrays`` builds a fitted model from stored arrays (used by :mod:`symfactor_core.modelfile`,
the one reader and writer of model files).

Size: about 800 lines, kept in one module because the two estimators share their Gram PCA, their
input checks and their score handling, and the factored model is defined against the PCA one;
more than half of the lines are numpydoc.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import fitting
from ._linalg import eigh, eigh_many
from .errors import FittingError, MeshInputError, whole_count
from .geometry import as_stack_array, check_faces, check_vertices, finite_rows
from .topology import SymmetricTopology

__all__ = ["PCAModel", "SymmetryFactoredModel", "NotFittedError", "gram_pca", "gram_eig", "fix_signs", "rank_kept",
           "RANK_RTOL"]

#: Eigenvalues below this fraction of the total energy of the data are treated as zero.
RANK_RTOL = 1e-10


# ---------------------------------------------------------------------- helpers
def gram_pca(
    data: NDArray[np.float64],
    center: bool = True,
    n_components: int | None = None,
    energy_ref: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """Exact PCA of K row vectors through the K x K Gram matrix.

    Parameters
    ----------
    data : (K, D) float
        One sample per row.
    center : bool
        Subtract the mean row first (False: PCA of the second-moment matrix).
    n_components : int, optional
        Keep at most this many components.
    energy_ref : float, optional
        Energy (sum of squares) that sets the rank threshold, default that of the (centred)
        data; components with eigenvalue <= ``RANK_RTOL * energy_ref`` are dropped.

    Returns
    -------
    mean : (D,) float64
        Zero when ``center`` is False.
    components : (k, D) float64
        Orthonormal rows, signs fixed (largest-|value| entry positive).
    eigenvalues : (k,) float64
        Eigenvalues of the Gram matrix, descending (``variance * (K - 1)``).
    energy : float
        Sum of squares of the (centred) data, the trace of the Gram matrix.
    """
    x = np.asarray(data, dtype=np.float64)
    n = x.shape[0]
    mean, gram = _centred_gram(x, center)
    data_energy = float(np.trace(gram))
    energy = data_energy if energy_ref is None else float(energy_ref)
    w, u = gram_eig(gram, energy, n - 1 if center else n, n_components)
    return mean, _project_columns(x, u / np.sqrt(w), center), w, data_energy


def _centred_gram(x: NDArray[np.float64], center: bool) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean row (D,) and (K, K) Gram matrix of the (centred) rows of x (K, D), in chunks of columns.

    No centred copy of the data: each chunk of columns is centred into one reused buffer
    (K x 8k float64, 80 MB at paper scale), then used.
    """
    n, dim = x.shape
    mean = x.mean(axis=0) if center else np.zeros(dim)
    gram = np.zeros((n, n))
    step = max(1, _COLUMNS // max(n, 1))
    buf = np.empty((n, min(step, dim))) if center else None
    for j in range(0, dim, step):
        xc = x[:, j:j + step]
        if buf is not None:
            xc = np.subtract(xc, mean[j:j + step], out=buf[:, :xc.shape[1]])
        gram += xc @ xc.T
    return mean, gram


def _project_columns(x: NDArray[np.float64], us: NDArray[np.float64], center: bool) -> NDArray[np.float64]:
    """Components ``us^T (x - mean)`` (k, D), signs fixed, of rows x (K, D) (mean: the mean row, or 0).

    Centred data are not formed: with ``c = us - 1 (1^T us) / K`` (each column's mean taken
    out), ``us^T (x - 1 mean^T) = c^T x`` exactly, because ``c^T 1 = 0`` and the centred
    data's columns sum to zero. So one product over the data and no centring pass (0.18 s a
    baseline at paper scale). The eigenvectors of a centred Gram matrix are orthogonal to 1
    only up to about ``eps |G| / lambda``; the explicit centring removes that rest, which the
    product would otherwise multiply by the mean row (about 1e4 mm in norm).
    """
    if center:
        us = us - us.mean(axis=0)
    return fix_signs(us.T @ x)


def fit_baselines(blocks: _Blocks, topology: SymmetricTopology, sgpa_aligned: NDArray[np.float64],
                  gpa_aligned: NDArray[np.float64], faces: ArrayLike | None = None, n_components: int | None = None,
                  ) -> tuple[PCAModel, PCAModel]:
    """The two baselines of §6, SGPA + PCA (its Gram matrix from the factored model's ``blocks``) and GPA + PCA.

    The same models as ``PCAModel(n_components).fit`` of ``sgpa_aligned`` and of
    ``gpa_aligned``, to rounding (``tests/test_model_blocks.py``): the SGPA + PCA Gram matrix is
    the sum of the blocks' (no product over the data), the two eigendecompositions run side by
    side, one core each, and each model's components are one product with its meshes.

    Parameters
    ----------
    blocks : _Blocks
        From ``SymmetryFactoredModel._fit(..., keep_blocks=True)`` of ``sgpa_aligned``.
    topology : SymmetricTopology
    sgpa_aligned : (K, N, 3) float64, mm
        The SGPA-aligned meshes the factored model was fitted to.
    gpa_aligned : (K, N, 3) float64, mm
        The GPA-aligned meshes.
    faces : (F, 3) int, optional
    n_components : int, optional

    Returns
    -------
    (sgpa_pca, gpa_pca) : PCAModel, PCAModel
    """
    _check_n(n_components, "n_components")
    x = _check_stack(gpa_aligned, topology.n_vertices, "the GPA-aligned meshes")
    k = x.shape[0]
    f = _check_faces(faces, topology.n_vertices)
    flat = x.reshape(k, -1)
    gram_s = blocks.centred_gram()
    mean_g, gram_g = _centred_gram(flat, True)
    energy_s, energy_g = float(np.trace(gram_s)), float(np.trace(gram_g))
    (w_s, u_s), (w_g, u_g) = gram_eig_many([(gram_s, energy_s, k - 1, n_components),
                                            (gram_g, energy_g, k - 1, n_components)])
    sgpa_pca = PCAModel(n_components=n_components)
    comps = _project_columns(np.asarray(sgpa_aligned).reshape(k, -1), u_s / np.sqrt(w_s), True)
    sgpa_pca._set_fitted(blocks.mean, comps, w_s / (k - 1), energy_s / (k - 1), k, f)
    gpa_pca = PCAModel(n_components=n_components)
    gpa_pca._set_fitted(mean_g, _project_columns(flat, u_g / np.sqrt(w_g), True), w_g / (k - 1),
                        energy_g / (k - 1), k, f)
    return sgpa_pca, gpa_pca


#: Values per column chunk of :func:`gram_pca` (1212 x 8k float64, 80 MB at paper scale)
_COLUMNS = 10_000_000


def gram_eig(gram: NDArray[np.float64], energy: float, n_max: int, n_components: int | None,
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The kept eigenpairs of a K x K Gram matrix, as :func:`gram_pca` keeps them.

    Parameters
    ----------
    gram : (K, K) float64
    energy : float
        Sets the rank threshold (:func:`rank_kept`).
    n_max : int
        At most this many (K - 1 for centred data, K otherwise).
    n_components : int or None

    Returns
    -------
    eigenvalues : (k,) float64, descending
    vectors : (K, k) float64
    """
    return gram_eig_many([(gram, energy, n_max, n_components)])[0]


def _partial(n: int, n_components: int | None) -> bool:
    """Whether only the leading ``n_components`` eigenpairs of an n x n matrix are computed."""
    return n_components is not None and 0 < int(n_components) < n // 2


def gram_eig_many(specs: Sequence[tuple[NDArray[np.float64], float, int, int | None]],
                  ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """:func:`gram_eig` of several Gram matrices, the full decompositions side by side on the cores.

    Parameters
    ----------
    specs : sequence of (gram, energy, n_max, n_components)
        The arguments of :func:`gram_eig` for each matrix.

    Returns
    -------
    list of (eigenvalues (k,) descending, vectors (K, k))
    """
    full = [i for i, (g, _, _, nc) in enumerate(specs) if not _partial(g.shape[0], nc)]
    decomposed = dict(zip(full, eigh_many([specs[i][0] for i in full])))
    out = []
    for i, (gram, energy, n_max, n_components) in enumerate(specs):
        n = gram.shape[0]
        if i in decomposed:
            w, u = decomposed[i]
        else:   # only the leading eigenpairs (much cheaper than the full decomposition)
            assert n_components is not None                  # _partial
            w, u = eigh(gram, subset_by_index=[n - int(n_components), n - 1])
        out.append(_kept_pairs(w, u, energy, n_max, n_components))
    return out


def _kept_pairs(w: NDArray[np.float64], u: NDArray[np.float64], energy: float, n_max: int,
                n_components: int | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The kept eigenpairs, descending, of an ascending decomposition ``(w, u)`` (:func:`gram_eig`)."""
    w, u = w[::-1], u[:, ::-1]
    keep = rank_kept(w, energy, n_max, n_components)
    return w[:keep], u[:, :keep]


def fix_signs(components: NDArray[np.float64]) -> NDArray[np.float64]:
    """Deterministic signs, in place: the entry of largest magnitude of each row made positive.

    Parameters
    ----------
    components : (k, D) float64

    Returns
    -------
    (k, D) float64, the same array.
    """
    for i0 in range(0, components.shape[0], 64):                 # rows in chunks: a small |c| temporary
        c = components[i0:i0 + 64]
        big = np.argmax(np.abs(c), axis=1)
        c *= np.sign(c[np.arange(c.shape[0]), big])[:, None]
    return components


def rank_kept(eigenvalues: NDArray[np.float64], energy: float, n_max: int, n_components: int | None) -> int:
    """How many eigenvalues (descending) :func:`gram_pca` keeps: those above ``RANK_RTOL * energy``,
    at most ``n_max`` and ``n_components``."""
    keep = int(np.sum(eigenvalues > RANK_RTOL * energy)) if energy > 0 else 0
    keep = min(keep, n_max)
    return keep if n_components is None else min(keep, int(n_components))


def _check_n(value: int | None, name: str) -> None:
    if value is not None and (int(value) != value or value < 0):
        raise FittingError(f"{name} must be None or a non-negative whole number, got {value!r}")


def _first_bad_mesh(x: NDArray, what: str) -> None:
    """Raise the per-mesh error (:func:`geometry.check_vertices`) of the first non-finite mesh of a stack."""
    finite = finite_rows(x)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        check_vertices(x[k], f"{what}, mesh {k}")


def _check_stack(shapes: ArrayLike, n_vertices: int | None = None, what: str = "the training meshes") -> NDArray[np.float64]:
    """(K, N, 3) float64 training meshes, K >= 2, each checked like :func:`geometry.check_vertices`."""
    x = as_stack_array(shapes, what)  # a ragged list names its odd mesh
    if x.ndim != 3 or x.shape[2] != 3:
        raise MeshInputError(f"{what} must be a (K, N, 3) stack of vertex arrays, got shape {x.shape}")
    if n_vertices is not None and x.shape[1] != n_vertices:
        raise MeshInputError(f"{what} have {x.shape[1]} vertices; the model has {n_vertices}")
    if x.shape[0] < 2:
        raise FittingError(f"a shape model needs at least 2 training meshes, got {x.shape[0]}")
    check_vertices(x[0], f"{what}, mesh 0")  # dtype (shared by the stack), shape, finiteness
    x = x.astype(np.float64, copy=False)
    _first_bad_mesh(x, what)
    return x


def _check_faces(faces: ArrayLike | None, n_vertices: int) -> NDArray[np.int64] | None:
    """None, or (F, 3) int64 triangles (:func:`geometry.check_faces`: whole-number floats accepted)."""
    if faces is None:
        return None
    return check_faces(faces, n_vertices, "the model's faces", allow_empty=True)


def _as_meshes(shapes: ArrayLike, n_vertices: int, what: str) -> tuple[NDArray[np.float64], bool]:
    """(K, N, 3) float64 and whether the input was a single (N, 3) mesh."""
    try:
        x = np.asarray(shapes)
    except (ValueError, TypeError) as exc:
        raise MeshInputError(f"{what} is not a regular array ({exc})") from exc
    single = x.ndim == 2
    if single:
        x = x[None]
    if x.ndim != 3 or x.shape[1:] != (n_vertices, 3):
        raise MeshInputError(f"{what} has shape {np.shape(shapes)}; ({n_vertices}, 3) or (K, {n_vertices}, 3) is needed")
    if x.shape[0]:
        check_vertices(x[0], what)  # dtype (shared by the stack) and finiteness of the first mesh
    elif x.dtype.kind not in "fiu":
        raise MeshInputError(f"{what} must hold numbers, got dtype {x.dtype}")
    x = x.astype(np.float64, copy=False)
    _first_bad_mesh(x, what)
    return x, single


def _fitted_array(value: ArrayLike, shape: tuple[int, ...], name: str, copy: bool = True) -> NDArray[np.float64]:
    """A finite float64 array of exactly ``shape`` (-1: any length), for :meth:`from_arrays`.

    A new array with ``copy``; otherwise ``value`` itself when it is float64 already.
    """
    a = np.array(value, dtype=np.float64) if copy else np.asarray(value, dtype=np.float64)
    if a.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("any" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise FittingError(f"the model array '{name}' has shape {a.shape}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise FittingError(f"the model array '{name}' holds non-finite values")
    return a


def _fitted_count(n_samples: int) -> int:
    if int(n_samples) != n_samples or n_samples < 2:
        raise FittingError(f"n_samples must be a whole number >= 2 (training meshes), got {n_samples!r}")
    return int(n_samples)


def _residual(topo: SymmetricTopology, flat: NDArray[np.float64], xs: NDArray[np.float64]) -> NDArray[np.float64]:
    """``X - T x_sym`` (eq. 10) as (K, 3N), with one allocation."""
    out = topo.expand(xs).reshape(flat.shape)
    np.subtract(flat, out, out=out)
    return out


def _scores(b: ArrayLike | None, k: int, what: str) -> NDArray[np.float64]:
    """Scores as (..., k), zero-padded when fewer than k are given."""
    if b is None:
        return np.zeros(k)
    a = np.asarray(b, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] > k:
        raise FittingError(f"got {a.shape[-1] if a.ndim else 'a scalar'} {what} scores; the model has {k} modes")
    if a.shape[-1] < k:
        a = np.concatenate([a, np.zeros(a.shape[:-1] + (k - a.shape[-1],))], axis=-1)
    if not np.all(np.isfinite(a)):
        raise FittingError(f"the {what} scores are not all finite")
    return a


#: Largest |b| (mm) of the symmetric part ``b`` of the asymmetric displacements that counts as
#: rounding: with the Euclidean symmetrisation ``D = X - T x_sym`` is exactly antisymmetric and
#: ``b`` is the rounding of the poses (about 1e-13 mm); its Gram matrix is then left out.
SYM_RESIDUAL_TOL = 1e-9


@dataclass(eq=False)
class _Blocks:
    """What the SGPA + PCA baseline needs of the factored model's split of the training meshes X.

    ``X = T e + anti(a)`` exactly: ``e`` (K, R) is the reduced Euclidean symmetric part
    (left entries ``(x_l + F x_r) / 2``, midline y, z), ``a`` the antisymmetric part at the left
    vertices ``a_l = (x_l - F x_r) / 2`` (K, 3M) and the midline x ``a_m`` (K, S). The two
    parts are orthogonal in R^3N, so the Gram matrix of the centred meshes is
    ``e_c W e_c^T + H (2 a_l a_l^T + a_m a_m^T) H`` (W the reduced weights 2 / 1, H the
    centring): :meth:`SymmetryFactoredModel.fit` has computed both terms already.
    """

    gram_e: NDArray[np.float64]     # (K, K) e_c W e_c^T, e_c the centred e
    gram_a: NDArray[np.float64]     # (K, K) 2 a_l a_l^T + a_m a_m^T
    mean: NDArray[np.float64]       # (3N,) mean of X

    def centred_gram(self) -> NDArray[np.float64]:
        """The centred (K, K) Gram matrix of X (no product over the data)."""
        mean_row = self.gram_a.mean(axis=0)
        return self.gram_e + (self.gram_a - mean_row[None, :] - mean_row[:, None] + mean_row.mean())


#: Subjects (or components) per chunk of the split and the expansion: bounds their temporaries
#: (128 x 3N float64 is 35 MB at 11k vertices)
_CHUNK = 128


def _split(topo: SymmetricTopology, x: NDArray[np.float64],
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``e`` (K, R), ``a_l`` (K, 3M), ``a_m`` (K, S) of a (K, N, 3) stack (see :class:`_Blocks`)."""
    k = x.shape[0]
    m3 = 3 * topo.n_pairs
    e = np.empty((k, topo.n_reduced))
    a_l = np.empty((k, m3))
    for i0 in range(0, k, _CHUNK):
        i1 = min(k, i0 + _CHUNK)
        xr = np.take(x[i0:i1], topo.right, axis=1)
        xr[..., 0] *= -1.0                                    # F x_r
        el = e[i0:i1, :m3].reshape(i1 - i0, topo.n_pairs, 3)
        np.take(x[i0:i1], topo.left, axis=1, out=el, mode="clip")  # x_l (valid indices: no buffer)
        al = a_l[i0:i1].reshape(el.shape)
        np.subtract(el, xr, out=al)
        al *= 0.5
        el -= al                                              # (x_l + F x_r) / 2
    xm = np.take(x, topo.midline, axis=1)
    a_m = xm[:, :, 0].copy()
    e[:, m3:] = xm[:, :, 1:].reshape(k, -1)
    return e, a_l, a_m


def _reduce_checked(topo: SymmetricTopology, sym: NDArray[np.float64],
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``reduce(sym)`` (K, R) and each mesh's ``max |reflect(S) - S|`` (K,), mm, in chunks.

    At a pair ``|reflect(S) - S| = |F s_r - s_l|``, on the midline ``2 |x|``.
    """
    k = sym.shape[0]
    m3 = 3 * topo.n_pairs
    xs = np.empty((k, topo.n_reduced))
    dev = np.zeros(k)
    for i0 in range(0, k, _CHUNK):
        i1 = min(k, i0 + _CHUNK)
        sl = xs[i0:i1, :m3].reshape(i1 - i0, topo.n_pairs, 3)
        np.take(sym[i0:i1], topo.left, axis=1, out=sl, mode="clip")
        sr = np.take(sym[i0:i1], topo.right, axis=1)
        sr[..., 0] *= -1.0
        sr -= sl
        if sr.size:
            dev[i0:i1] = np.abs(sr).max(axis=(1, 2))
    sm = np.take(sym, topo.midline, axis=1)
    xs[:, m3:] = sm[:, :, 1:].reshape(k, -1)
    if sm.size:
        dev = np.maximum(dev, 2.0 * np.abs(sm[:, :, 0]).max(axis=1))
    return xs, dev


def _max_abs_diff(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    """``max |a - b|`` of two (K, D) arrays, in chunks of rows (no (K, D) temporary)."""
    out = 0.0
    for i0 in range(0, a.shape[0], _CHUNK):
        out = max(out, float(np.abs(a[i0:i0 + _CHUNK] - b[i0:i0 + _CHUNK]).max(initial=0.0)))
    return out


def _project_expand(topo: SymmetricTopology, us: NDArray[np.float64], sym: NDArray[np.float64] | None,
                    a_l: NDArray[np.float64], a_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Components ``us^T X`` (k, 3N) of meshes held as ``T sym + anti(a)``, projected and expanded in chunks.

    ``us`` (K, k): eigenvectors over sqrt(eigenvalues).
    """
    kc = us.shape[1]
    out = np.empty((kc, 3 * topo.n_vertices))
    for i0 in range(0, kc, _CHUNK):
        u = us[:, i0:i0 + _CHUNK]
        c_l = u.T @ a_l
        c_m = u.T @ a_m
        _expand_parts(topo, None if sym is None else u.T @ sym, c_l, c_m, out=out[i0:i0 + _CHUNK])
    return out


def _expand_parts(topo: SymmetricTopology, sym: NDArray[np.float64] | None, a_l: NDArray[np.float64],
                  a_m: NDArray[np.float64], out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Flat (k, 3N) ``T sym + anti(a)``: left ``s_l + a_l``, right ``F s_l - F a_l``, midline ``(a_m, s_y, s_z)``.

    Written into ``out`` (a contiguous (k, 3N) array) when given: every entry is set.
    """
    k = a_l.shape[0]
    m3 = 3 * topo.n_pairs
    if out is None:
        out = np.empty((k, 3 * topo.n_vertices))
    o = out.reshape(k, topo.n_vertices, 3)
    left = a_l.reshape(k, topo.n_pairs, 3)
    right = left * np.array([1.0, -1.0, -1.0])                # -F a_l
    if sym is not None:
        sl = sym[:, :m3].reshape(k, topo.n_pairs, 3)
        left = left + sl
        right += sl * np.array([-1.0, 1.0, 1.0])              # F s_l
        o[:, topo.midline, 1:] = sym[:, m3:].reshape(k, topo.n_midline, 2)
    else:
        o[:, topo.midline, 1:] = 0.0
    o[:, topo.left] = left
    o[:, topo.right] = right
    o[:, topo.midline, 0] = a_m
    return out


def _weighted_gram(topo: SymmetricTopology, e: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(e e^T, e W e^T)`` of reduced rows e (K, R): the plain and the full-space Gram matrix."""
    m3 = 3 * topo.n_pairs
    g_l = e[:, :m3] @ e[:, :m3].T
    g_m = e[:, m3:] @ e[:, m3:].T
    plain = g_l + g_m
    g_l *= 2.0
    g_l += g_m
    return plain, g_l


class NotFittedError(FittingError, AttributeError):
    """A model was used before ``fit``; also an AttributeError, so ``hasattr`` stays False."""


class _Fitted:
    # set by symfactor_core.modelfile.load_model only (absent on a model fitted in this session)
    metadata_: dict
    settings_: dict

    def _check_fitted(self) -> None:
        if "n_samples_" not in self.__dict__:
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit(shapes) first")


# ---------------------------------------------------------------------- PCA model
class PCAModel(_Fitted):
    """Standard linear PCA shape model of meshes in correspondence.

    Parameters
    ----------
    n_components : int, optional
        Keep at most this many components (default: all, at most K - 1).

    Attributes
    ----------
    mean_ : (3N,) float64, mm
    components_ : (k, 3N) float64
        Orthonormal rows, deterministic signs.
    explained_variance_ : (k,) float64, mm^2
        Variance of the scores (ddof = 1).
    explained_variance_ratio_ : (k,) float64
        Share of ``total_variance_``.
    total_variance_ : float, mm^2
        Sum over all 3N coordinates of the training variance (ddof = 1).
    n_components_, n_samples_, n_vertices_ : int
    faces_ : (F, 3) int64 or None
    """

    kind = "pca"

    def __init__(self, n_components: int | None = None) -> None:
        self.n_components = n_components

    def fit(self, shapes: ArrayLike, faces: ArrayLike | None = None) -> PCAModel:
        """Fit the model.

        Parameters
        ----------
        shapes : (K, N, 3) float, mm
            Aligned training meshes, K >= 2.
        faces : (F, 3) int, optional
            Stored as ``faces_`` for display and export.

        Returns
        -------
        self
        """
        _check_n(self.n_components, "n_components")
        x = _check_stack(shapes)
        k, n, _ = x.shape
        f = _check_faces(faces, n)
        mean, comps, w, energy = gram_pca(x.reshape(k, 3 * n), center=True, n_components=self.n_components)
        total = energy / (k - 1)
        self._set_fitted(mean, comps, w / (k - 1), total, k, f)
        return self

    @classmethod
    def from_arrays(
        cls,
        mean: ArrayLike,
        components: ArrayLike,
        explained_variance: ArrayLike,
        total_variance: float,
        n_samples: int,
        faces: ArrayLike | None = None,
        n_components: int | None = None,
        copy: bool = True,
    ) -> PCAModel:
        """A fitted model from its defining arrays (as :func:`symfactor_core.modelfile.load_model` reads them).

        Parameters
        ----------
        mean : (3N,) float, mm
        components : (k, 3N) float
            Orthonormal rows (not checked here; the model file reader checks them).
        explained_variance : (k,) float, mm^2
        total_variance : float, mm^2
        n_samples : int
            Training meshes, >= 2.
        faces : (F, 3) int, optional
        n_components : int, optional
            The hyperparameter the model was fitted with.
        copy : bool
            Copy the arrays (default). False lets the model keep float64 arrays the caller
            will not use again (the model file reader's), saving one copy of a large model.

        Returns
        -------
        PCAModel
            Fitted; its arrays are new arrays unless ``copy`` is False.

        Raises
        ------
        FittingError
            Mis-shaped or non-finite arrays, or fewer than two samples.
        MeshInputError
            Faces that are not triangles of the model's vertices.
        """
        _check_n(n_components, "n_components")
        m = _fitted_array(mean, (-1,), "mean", copy)
        if m.size % 3 or m.size == 0:
            raise FittingError(f"the model array 'mean' has length {m.size}, not 3 per vertex")
        c = _fitted_array(components, (-1, m.size), "components", copy)
        v = _fitted_array(explained_variance, (c.shape[0],), "explained_variance", copy)
        total = float(_fitted_array(total_variance, (), "total_variance"))
        model = cls(n_components=n_components)
        model._set_fitted(m, c, v, total, _fitted_count(n_samples), _check_faces(faces, m.size // 3))
        return model

    def _set_fitted(self, mean: ArrayLike, components: ArrayLike, variance: ArrayLike, total_variance: float,
                    n_samples: int, faces: ArrayLike | None) -> None:
        self.mean_ = np.asarray(mean, dtype=np.float64)
        self.components_ = np.asarray(components, dtype=np.float64)
        self.explained_variance_ = np.asarray(variance, dtype=np.float64)
        self.total_variance_ = float(total_variance)
        self.explained_variance_ratio_ = (
            self.explained_variance_ / self.total_variance_ if self.total_variance_ > 0
            else np.zeros_like(self.explained_variance_)
        )
        self.n_components_ = int(self.components_.shape[0])
        self.n_vertices_ = int(self.mean_.size // 3)
        self.faces_ = None if faces is None else np.asarray(faces, dtype=np.int64)
        self.n_samples_ = int(n_samples)

    # -- scores and shapes
    def transform(self, shapes: ArrayLike) -> NDArray[np.float64]:
        """Raw scores (mm) of meshes: orthogonal projection onto the components.

        Parameters
        ----------
        shapes : (N, 3) or (K, N, 3) float, mm

        Returns
        -------
        (k,) or (K, k) float64
        """
        self._check_fitted()
        x, single = _as_meshes(shapes, self.n_vertices_, "the mesh to project")
        b = (x.reshape(x.shape[0], -1) - self.mean_) @ self.components_.T
        return b[0] if single else b

    def inverse_transform(self, scores: ArrayLike) -> NDArray[np.float64]:
        """Meshes from raw scores: ``mean_ + scores @ components_``.

        Parameters
        ----------
        scores : (k,) or (K, k) float, mm (fewer than k: the rest are zero)

        Returns
        -------
        (N, 3) or (K, N, 3) float64, mm
        """
        self._check_fitted()
        b = _scores(scores, self.n_components_, "PCA")
        return fitting.reconstruct_linear(self.mean_, self.components_, b)

    def shape_from_sd(self, sd: ArrayLike) -> NDArray[np.float64]:
        """Mesh(es) from scores in SD units (slider values), (k,) or (K, k)."""
        self._check_fitted()
        a = _scores(sd, self.n_components_, "PCA")
        return self.inverse_transform(a * np.sqrt(self.explained_variance_))

    def mode_shape(self, kind: str | int | None = None, i: int | float | None = None,
                   k_sd: float | None = None) -> NDArray[np.float64]:
        """``mean + k_sd * sqrt(variance_i) * component_i`` as an (N, 3) mesh, mm.

        Called as ``mode_shape(kind, i, k_sd)`` like :meth:`SymmetryFactoredModel.mode_shape`,
        with ``kind`` None or ``"pca"``; the older ``mode_shape(i, k_sd)`` means the same.
        """
        self._check_fitted()
        if kind is not None and not isinstance(kind, str):  # the older form mode_shape(i, k_sd)
            if k_sd is None:
                kind, i, k_sd = None, kind, i
            elif i is None:
                kind, i = None, kind
        if kind not in (None, "pca"):
            raise FittingError(f"a PCA model has one kind of mode; kind must be None or 'pca', got {kind!r}")
        if i is None or k_sd is None:
            raise FittingError("mode_shape needs the mode index i and the number of SDs k_sd")
        if int(i) != i or not 0 <= int(i) < self.n_components_:
            raise FittingError(f"mode {i} does not exist; the model has {self.n_components_} modes")
        i = int(i)
        x = self.mean_ + float(k_sd) * np.sqrt(self.explained_variance_[i]) * self.components_[i]
        return x.reshape(self.n_vertices_, 3)

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> NDArray[np.float64]:
        """``n`` random meshes, scores ~ N(0, explained_variance_), (n, N, 3) mm.

        Parameters
        ----------
        n : int
            How many, a whole number >= 0.
        rng : numpy Generator, int seed or None

        Returns
        -------
        (n, N, 3) float64, mm

        Raises
        ------
        FittingError
            ``n`` not a whole number >= 0 (2.9, -1, "a").
        """
        self._check_fitted()
        n = whole_count(n, "the number of samples must be a whole number >= 0")
        g = np.random.default_rng(rng)
        b = g.standard_normal((n, self.n_components_)) * np.sqrt(self.explained_variance_)
        return fitting.reconstruct_linear(self.mean_, self.components_, b)

    # -- fitting
    def fit_shape(
        self, target: ArrayLike, regularisation: float = 0.0, vertex_mask: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Least-squares raw scores of a target mesh; see :func:`fitting.fit_linear`.

        Parameters
        ----------
        target : (N, 3) or (K, N, 3) float, mm (unobserved vertices may be NaN)
        regularisation : float, mm^2 (sigma^2 of the prior)
        vertex_mask : (N,) bool or (m,) int, optional

        Returns
        -------
        (k,) or (K, k) float64; ``inverse_transform`` gives the fitted mesh.
        """
        self._check_fitted()
        return fitting.fit_linear(
            self.mean_, self.components_, target, vertex_mask, regularisation, self.explained_variance_
        )

    def __repr__(self) -> str:
        fitted = f", n_components_={self.n_components_}, n_samples_={self.n_samples_}" if hasattr(self, "n_samples_") else ""
        return f"PCAModel(n_components={self.n_components!r}{fitted})"


# ---------------------------------------------------------------------- symmetry-factored model
class SymmetryFactoredModel(_Fitted):
    """Symmetry-factored linear shape model (§5.5, eqs. 9-14).

    Parameters
    ----------
    topology : SymmetricTopology
        Symmetric topology of the meshes.
    n_sym, n_asym : int, optional
        Keep at most this many symmetric / asymmetric modes (default: all).

    Attributes
    ----------
    mean_sym_ : (R,) float64, mm
        Mean of the reduced symmetric vectors, R = 3M + 2S.
    components_sym_ : (ks, R) float64
        Orthonormal in reduced space.
    variance_sym_ : (ks,) float64, mm^2 (ddof = 1)
    components_asym_ : (ka, 3N) float64
        Orthonormal in full space.
    variance_asym_ : (ka,) float64, mm^2
        Uncentred: ``sum_i b_i^2 / (K - 1)``.
    mean_asym_scores_ : (ka,) float64 or None, mm
        Mean asymmetric scores of the training meshes (the directional asymmetry in the
        model's basis); None for a model built from arrays without them.
    mean_ : (3N,) float64
        ``T mean_sym_`` (eq. 13).
    components_ : (ks + ka, 3N) float64
        Rows ``T p_sym,i`` then ``p_asym,j`` (eq. 14); computed on first access.
    variance_ : (ks + ka,) float64
        ``[variance_sym_, variance_asym_]``: variance of the raw scores.
    variance_full_ : (ks + ka,) float64, mm^2
        Full-space variance of each mode, ``variance_ * ||components_ row||^2``.
    total_variance_ : float, mm^2
        ``sum_i ||x_i - mean_||^2 / (K - 1)`` of the training meshes.
    n_sym_, n_asym_, n_samples_, n_vertices_ : int
    faces_ : (F, 3) int64 or None
    """

    kind = "symmetry_factored"
    mean_asym_scores_: NDArray[np.float64] | None   # declared only; set when fitted

    def __init__(self, topology: SymmetricTopology, n_sym: int | None = None, n_asym: int | None = None) -> None:
        self.topology = topology
        self.n_sym = n_sym
        self.n_asym = n_asym

    def fit(
        self,
        shapes: ArrayLike,
        symmetrised: ArrayLike | None = None,
        faces: ArrayLike | None = None,
    ) -> SymmetryFactoredModel:
        """Fit the symmetric and asymmetric PCA models.

        Parameters
        ----------
        shapes : (K, N, 3) float, mm
            Training meshes aligned to x = 0 (and SGPA-aligned), K >= 2.
        symmetrised : (K, N, 3) float, mm, optional
            Their exactly symmetric versions (``Symmetriser.symmetrise_many``); default the
            left-right average ``topology.symmetric_part(shapes)``.
        faces : (F, 3) int, optional

        Returns
        -------
        self

        Raises
        ------
        MeshInputError
            Mis-shaped or non-finite meshes, or ``symmetrised`` meshes that are not symmetric
            about x = 0 (to 1e-6 mm).
        FittingError
            Fewer than two meshes, bad ``n_sym`` / ``n_asym``.
        """
        self._fit(shapes, symmetrised, faces, keep_blocks=False)
        return self

    def _fit(self, shapes: ArrayLike, symmetrised: ArrayLike | None, faces: ArrayLike | None,
             keep_blocks: bool) -> _Blocks | None:
        """:meth:`fit`; with ``keep_blocks`` also the split of the meshes for the SGPA + PCA baseline.

        The meshes are split once by their topology (:func:`_split`): the antisymmetric part
        ``a`` of each mesh, and the symmetric part ``b = e - x_sym`` of ``D = X - T x_sym``
        (zero, up to rounding, for the Euclidean symmetrisation). ``D = anti(a) + T b`` with
        the two orthogonal, so the Gram matrix of D is ``2 a_l a_l^T + a_m a_m^T`` (+ the same
        of b), computed on 3M + S (+ 3M + 2S) columns instead of 3N, and the components are
        projected there and expanded. Equal to the direct PCA of D to rounding
        (``tests/test_model_blocks.py``).
        """
        if not isinstance(self.topology, SymmetricTopology):
            raise FittingError("SymmetryFactoredModel needs a SymmetricTopology as its topology")
        _check_n(self.n_sym, "n_sym")
        _check_n(self.n_asym, "n_asym")
        topo = self.topology
        x = _check_stack(shapes, topo.n_vertices)
        k, n, _ = x.shape
        f = _check_faces(faces, n)
        e, a_l, a_m = _split(topo, x)
        b: NDArray[np.float64] | None = None
        if symmetrised is None:
            xs = e                                                 # reduce(symmetric_part(x))
        else:
            sym = _check_stack(symmetrised, n, "the symmetrised meshes")
            if sym.shape != x.shape:
                raise MeshInputError(
                    f"got {sym.shape[0]} symmetrised meshes for {k} training meshes; one each is needed"
                )
            xs, dev = _reduce_checked(topo, sym)
            if np.any(dev > 1e-6):
                i = int(np.argmax(dev))
                raise MeshInputError(
                    f"symmetrised mesh {i} is not symmetric about x = 0 (off by {dev[i]:.3g} mm); "
                    "pass the output of the symmetriser, aligned to x = 0"
                )
            del sym
            if _max_abs_diff(e, xs) > SYM_RESIDUAL_TOL:
                b = e - xs
            # else b stays None: rounding, D is antisymmetric
            if b is None or not keep_blocks:
                del e
        flat = x.reshape(k, 3 * n)
        sq = float(np.einsum("ij,ij->", flat, flat))
        col_sum = flat.sum(axis=0)
        energy = max(sq - float(col_sum @ col_sum) / k, 0.0)
        # symmetric PCA, centred, of x_sym
        mean_sym = xs.mean(axis=0)
        xs -= mean_sym
        gram_s, gram_sw = _weighted_gram(topo, xs)
        # asymmetric PCA, uncentred, of D = anti(a) + T b
        gram_a = 2.0 * (a_l @ a_l.T)
        gram_a += a_m @ a_m.T
        gram_d = gram_a
        if b is not None:
            gram_d = gram_a + _weighted_gram(topo, b)[1]
        # the two eigendecompositions side by side (one core each)
        (w_sym, u_s), (w_asym, u) = gram_eig_many([(gram_s, energy, k - 1, self.n_sym),
                                                   (gram_d, energy, k, self.n_asym)])
        comps_sym = (u_s / np.sqrt(w_sym)).T @ xs
        fix_signs(comps_sym)
        comps_asym = _project_expand(topo, u / np.sqrt(w_asym), b, a_l, a_m)
        fix_signs(comps_asym)
        mean_d = _expand_parts(topo, None if b is None else b.mean(axis=0)[None], a_l.mean(axis=0)[None],
                               a_m.mean(axis=0)[None])[0]
        mean_asym_scores = comps_asym @ mean_d
        mean_full = topo.expand(mean_sym).reshape(3 * n)
        total = max(sq - 2.0 * float(mean_full @ col_sum) + k * float(mean_full @ mean_full), 0.0) / (k - 1)
        self._set_fitted(mean_sym, comps_sym, w_sym / (k - 1), comps_asym, w_asym / (k - 1), total, k, f)
        self.mean_asym_scores_ = mean_asym_scores
        if not keep_blocks:
            return None
        # e = x_sym to rounding when b is None (its centred weighted Gram is gram_sw)
        gram_e = gram_sw if b is None else _weighted_gram(topo, e - e.mean(axis=0))[1]
        return _Blocks(gram_e=gram_e, gram_a=gram_a, mean=col_sum / k)

    @classmethod
    def from_arrays(
        cls,
        topology: SymmetricTopology,
        mean_sym: ArrayLike,
        components_sym: ArrayLike,
        variance_sym: ArrayLike,
        components_asym: ArrayLike,
        variance_asym: ArrayLike,
        total_variance: float,
        n_samples: int,
        faces: ArrayLike | None = None,
        n_sym: int | None = None,
        n_asym: int | None = None,
        copy: bool = True,
        mean_asym_scores: ArrayLike | None = None,
    ) -> SymmetryFactoredModel:
        """A fitted model from its defining arrays (as :func:`symfactor_core.modelfile.load_model` reads them).

        The combined mean, basis and full-space variances are recomputed from these.

        Parameters
        ----------
        topology : SymmetricTopology
            N vertices, reduced dimension R = 3M + 2S.
        mean_sym : (R,) float, mm
        components_sym : (ks, R) float
            Orthonormal rows in reduced space (not checked here; the model file reader does).
        variance_sym : (ks,) float, mm^2
        components_asym : (ka, 3N) float
        variance_asym : (ka,) float, mm^2
        total_variance : float, mm^2
        n_samples : int
            Training meshes, >= 2.
        faces : (F, 3) int, optional
        n_sym, n_asym : int, optional
            The hyperparameters the model was fitted with.
        copy : bool
            Copy the arrays (default); see :meth:`PCAModel.from_arrays`.
        mean_asym_scores : (ka,) float, optional
            Mean asymmetric scores of the training meshes (``mean_asym_scores_``), where the
            directional asymmetry sits; without them :meth:`sample` cannot reproduce it.

        Returns
        -------
        SymmetryFactoredModel
            Fitted; its arrays are new arrays unless ``copy`` is False.

        Raises
        ------
        FittingError
            Not a SymmetricTopology, mis-shaped or non-finite arrays, fewer than two samples.
        MeshInputError
            Faces that are not triangles of the model's vertices.
        """
        if not isinstance(topology, SymmetricTopology):
            raise FittingError("SymmetryFactoredModel needs a SymmetricTopology as its topology")
        _check_n(n_sym, "n_sym")
        _check_n(n_asym, "n_asym")
        r, n3 = topology.n_reduced, 3 * topology.n_vertices
        ms = _fitted_array(mean_sym, (r,), "mean_sym", copy)
        cs = _fitted_array(components_sym, (-1, r), "components_sym", copy)
        vs = _fitted_array(variance_sym, (cs.shape[0],), "variance_sym", copy)
        ca = _fitted_array(components_asym, (-1, n3), "components_asym", copy)
        va = _fitted_array(variance_asym, (ca.shape[0],), "variance_asym", copy)
        total = float(_fitted_array(total_variance, (), "total_variance"))
        model = cls(topology, n_sym=n_sym, n_asym=n_asym)
        model._set_fitted(ms, cs, vs, ca, va, total, _fitted_count(n_samples), _check_faces(faces, topology.n_vertices))
        if mean_asym_scores is not None:
            model.mean_asym_scores_ = _fitted_array(mean_asym_scores, (ca.shape[0],), "mean_asym_scores", copy)
            bound = va * (model.n_samples_ - 1) / model.n_samples_
            if np.any(model.mean_asym_scores_ ** 2 > bound * (1 + 1e-9) + 1e-300):
                raise FittingError("mean_asym_scores exceed what variance_asym allows (mean^2 <= variance (K - 1) / K); "
                                   "they do not belong to this model")
        return model

    def _set_fitted(
        self, mean_sym: ArrayLike, components_sym: ArrayLike, variance_sym: ArrayLike, components_asym: ArrayLike,
        variance_asym: ArrayLike, total_variance: float, n_samples: int, faces: ArrayLike | None,
    ) -> None:
        topo = self.topology
        self.mean_sym_ = np.asarray(mean_sym, dtype=np.float64)
        self.components_sym_ = np.asarray(components_sym, dtype=np.float64).reshape(-1, topo.n_reduced)
        self.variance_sym_ = np.asarray(variance_sym, dtype=np.float64)
        self.components_asym_ = np.asarray(components_asym, dtype=np.float64).reshape(-1, 3 * topo.n_vertices)
        self.variance_asym_ = np.asarray(variance_asym, dtype=np.float64)
        self.n_sym_ = int(self.components_sym_.shape[0])
        self.n_asym_ = int(self.components_asym_.shape[0])
        self.n_vertices_ = int(topo.n_vertices)
        self.mean_ = topo.expand(self.mean_sym_).reshape(3 * topo.n_vertices)
        self.variance_ = np.concatenate([self.variance_sym_, self.variance_asym_])
        sym_norm2 = self.components_sym_ ** 2 @ topo.reduced_weights()
        self.variance_full_ = self.variance_ * np.concatenate([sym_norm2, np.ones(self.n_asym_)])
        self.total_variance_ = float(total_variance)
        self.faces_ = None if faces is None else np.asarray(faces, dtype=np.int64)
        self._components_cache: NDArray[np.float64] | None = None
        self.n_samples_ = int(n_samples)
        self.mean_asym_scores_ = None

    @property
    def n_components_(self) -> int:
        """ks + ka."""
        self._check_fitted()
        return self.n_sym_ + self.n_asym_

    @property
    def components_sym_full_(self) -> NDArray[np.float64]:
        """(ks, 3N) the symmetric rows ``T p_sym,i`` in full space (first rows of components_)."""
        return self.components_[: self.n_sym_]

    @property
    def components_(self) -> NDArray[np.float64]:
        """(ks + ka, 3N) combined basis P of eq. (14); the first ks rows are not unit norm."""
        self._check_fitted()
        if self._components_cache is None:
            comb = np.empty((self.n_sym_ + self.n_asym_, 3 * self.n_vertices_))
            if self.n_sym_:
                comb[: self.n_sym_] = self.topology.expand_basis(self.components_sym_)
            comb[self.n_sym_:] = self.components_asym_
            comb.setflags(write=False)
            self._components_cache = comb
        return self._components_cache

    # -- scores and shapes
    def transform(self, shapes: ArrayLike, symmetrised: ArrayLike | None = None) -> NDArray[np.float64]:
        """Raw scores by the model's own decomposition (how the training scores arise).

        ``b_sym = (reduce(symmetrised) - mean_sym_) @ components_sym_.T`` and
        ``b_asym = (x - T reduce(symmetrised)) @ components_asym_.T``; the symmetrised mesh
        defaults to the left-right average. For a least-squares fit use :meth:`fit_shape`.

        Parameters
        ----------
        shapes : (N, 3) or (K, N, 3) float, mm, aligned like the training meshes
        symmetrised : same shape, optional

        Returns
        -------
        (ks + ka,) or (K, ks + ka) float64: ``[b_sym, b_asym]``.
        """
        self._check_fitted()
        topo = self.topology
        x, single = _as_meshes(shapes, self.n_vertices_, "the mesh to project")
        if symmetrised is not None:
            sym, _ = _as_meshes(symmetrised, self.n_vertices_, "the symmetrised mesh")
            if sym.shape != x.shape:
                raise MeshInputError("shapes and symmetrised must have the same shape")
        flat = x.reshape(x.shape[0], -1)
        xs = topo.reduce(sym) if symmetrised is not None else topo.reduce_symmetric(x)
        b_sym = (xs - self.mean_sym_) @ self.components_sym_.T
        d = _residual(topo, flat, xs)
        b = np.concatenate([b_sym, d @ self.components_asym_.T], axis=1)
        return b[0] if single else b

    def shape_from_parts(self, b_sym: ArrayLike | None = None, b_asym: ArrayLike | None = None) -> NDArray[np.float64]:
        """Mesh(es) from the raw scores of the two parts (eq. 11): ``T(mean_sym_ + P_sym b_sym) + P_asym b_asym``.

        :meth:`inverse_transform` takes the same scores concatenated, ``[b_sym, b_asym]``.

        Parameters
        ----------
        b_sym : (ks',) or (K, ks') float, mm, ks' <= ks (missing trailing scores are 0)
        b_asym : (ka',) or (K, ka') float, mm, ka' <= ka

        Returns
        -------
        (N, 3) or (K, N, 3) float64, mm. With ``b_asym`` zero the mesh is exactly symmetric.
        """
        self._check_fitted()
        bs = _scores(b_sym, self.n_sym_, "symmetric")
        ba = _scores(b_asym, self.n_asym_, "asymmetric")
        lead = np.broadcast_shapes(bs.shape[:-1], ba.shape[:-1])
        out = self.topology.expand(self.mean_sym_ + bs @ self.components_sym_)
        out = np.broadcast_to(out, lead + out.shape[-2:]).copy()
        if self.n_asym_:
            out += (ba @ self.components_asym_).reshape(ba.shape[:-1] + (self.n_vertices_, 3))
        return out

    def shape_from_scores(self, b_sym: ArrayLike | None = None, b_asym: ArrayLike | None = None) -> NDArray[np.float64]:
        """Deprecated name of :meth:`shape_from_parts` (kept for old callers)."""
        warnings.warn(
            "SymmetryFactoredModel.shape_from_scores is deprecated; use shape_from_parts(b_sym, b_asym) "
            "or inverse_transform([b_sym, b_asym])", DeprecationWarning, stacklevel=2,
        )
        return self.shape_from_parts(b_sym, b_asym)

    def shape_from_sd(self, sd_sym: ArrayLike | None = None, sd_asym: ArrayLike | None = None) -> NDArray[np.float64]:
        """Like :meth:`shape_from_parts` with scores in SD units (slider values)."""
        self._check_fitted()
        bs = _scores(sd_sym, self.n_sym_, "symmetric") * np.sqrt(self.variance_sym_)
        ba = _scores(sd_asym, self.n_asym_, "asymmetric") * np.sqrt(self.variance_asym_)
        return self.shape_from_parts(bs, ba)

    def inverse_transform(self, scores: ArrayLike) -> NDArray[np.float64]:
        """Mesh(es) from combined raw scores ``[b_sym, b_asym]``, (ks + ka,) or (K, ks + ka)."""
        self._check_fitted()
        b = np.asarray(scores, dtype=np.float64)
        if b.ndim == 0 or b.shape[-1] != self.n_components_:
            raise FittingError(f"got scores of shape {b.shape}; the model has {self.n_components_} modes")
        return self.shape_from_parts(b[..., : self.n_sym_], b[..., self.n_sym_:])

    def mode_shape(self, kind: str, i: int, k_sd: float) -> NDArray[np.float64]:
        """Mean +- ``k_sd`` SD along one mode, (N, 3) mm (Fig. 1).

        ``kind="sym"``: ``T(mean_sym_ + k_sd sqrt(variance_sym_[i]) p_sym,i)``, exactly symmetric.
        ``kind="asym"``: ``mean_ + k_sd sqrt(variance_asym_[i]) p_asym,i`` (the symmetric mean
        plus the asymmetric variation, as in §6.1).
        """
        self._check_fitted()
        if kind not in ("sym", "asym"):
            raise FittingError(f"kind must be 'sym' or 'asym', got {kind!r}")
        n = self.n_sym_ if kind == "sym" else self.n_asym_
        if not 0 <= int(i) < n:
            raise FittingError(f"{kind} mode {i} does not exist; the model has {n} {kind} modes")
        b = np.zeros(n)
        var = self.variance_sym_ if kind == "sym" else self.variance_asym_
        b[int(i)] = float(k_sd) * np.sqrt(var[int(i)])
        return self.shape_from_parts(b_sym=b) if kind == "sym" else self.shape_from_parts(b_asym=b)

    def asym_score_covariance(self) -> NDArray[np.float64]:
        """(ka, ka) covariance of the asymmetric scores about their mean, mm^2.

        The asymmetric model is uncentred: ``variance_asym_`` is the second moment
        ``sum_i b_i^2 / (K - 1)`` (the modes diagonalise it), so about the mean scores b̄ the
        covariance is ``diag(variance_asym_) - K / (K - 1) b̄ b̄^T`` (no longer diagonal). Without
        ``mean_asym_scores_`` (an old model file) it is ``diag(variance_asym_)``.
        """
        self._check_fitted()
        cov = np.diag(self.variance_asym_)
        if self.mean_asym_scores_ is not None:
            k = self.n_samples_
            cov = cov - (k / (k - 1)) * np.outer(self.mean_asym_scores_, self.mean_asym_scores_)
        return cov

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> NDArray[np.float64]:
        """``n`` random meshes with the training population's mean and covariance, (n, N, 3) mm.

        Symmetric scores ~ N(0, diag(variance_sym_)) (the symmetric model is centred).
        Asymmetric scores ~ N(b̄, C) with b̄ = ``mean_asym_scores_``, the mean scores that carry
        the directional asymmetry (the asymmetric model is uncentred, DA sits in its mean),
        and C = :meth:`asym_score_covariance`, the covariance about that mean; so the samples'
        mean asymmetry is the training DA and their spread the training FA. A model loaded
        without mean scores falls back to zero-mean scores with the uncentred variance (no DA).

        Parameters
        ----------
        n : int
            How many, a whole number >= 0.
        rng : numpy Generator, int seed or None

        Returns
        -------
        (n, N, 3) float64, mm

        Raises
        ------
        FittingError
            ``n`` not a whole number >= 0 (2.9, -1, "a").
        """
        self._check_fitted()
        n = whole_count(n, "the number of samples must be a whole number >= 0")
        g = np.random.default_rng(rng)
        bs = g.standard_normal((n, self.n_sym_)) * np.sqrt(self.variance_sym_)
        z = g.standard_normal((n, self.n_asym_))
        if self.mean_asym_scores_ is None:
            ba = z * np.sqrt(self.variance_asym_)
        else:
            w, v = np.linalg.eigh(self.asym_score_covariance())
            ba = self.mean_asym_scores_ + (z * np.sqrt(np.maximum(w, 0.0))) @ v.T
        return self.shape_from_parts(bs, ba)

    # -- fitting
    def fit_shape(
        self, target: ArrayLike, regularisation: float = 0.0, vertex_mask: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Joint least-squares raw scores ``[b_sym, b_asym]`` of eq. (12) for a target mesh.

        See :func:`fitting.fit_linear`; the prior uses ``variance_``. For a partial
        observation (e.g. half a head) use :meth:`fit_partial`.

        Returns
        -------
        (ks + ka,) or (K, ks + ka) float64
        """
        self._check_fitted()
        return fitting.fit_linear(self.mean_, self.components_, target, vertex_mask, regularisation, self.variance_)

    def fit_partial(
        self, target: ArrayLike, vertex_mask: ArrayLike | None, regularisation: float = 0.0
    ) -> NDArray[np.float64]:
        """Two-step fit of §6.4 on the observed vertices: symmetric first, then asymmetric.

        Parameters
        ----------
        target : (N, 3) or (K, N, 3) float, mm; unobserved vertices may be NaN
        vertex_mask : (N,) bool or (m,) int, e.g. ``fitting.half_head_mask(topology)``
        regularisation : float, mm^2

        Returns
        -------
        (ks + ka,) or (K, ks + ka) float64: ``[b_sym, b_asym]``; ``inverse_transform`` gives
        the completed mesh.
        """
        self._check_fitted()
        comps = self.components_
        bs, ba = fitting.fit_two_step(
            self.mean_, comps[: self.n_sym_], comps[self.n_sym_:], target, vertex_mask,
            regularisation, self.variance_sym_, self.variance_asym_,
        )
        return np.concatenate([bs, ba], axis=-1)

    def __repr__(self) -> str:
        fitted = (
            f", n_sym_={self.n_sym_}, n_asym_={self.n_asym_}, n_samples_={self.n_samples_}"
            if hasattr(self, "n_samples_") else ""
        )
        return f"SymmetryFactoredModel({self.topology!r}, n_sym={self.n_sym!r}, n_asym={self.n_asym!r}{fitted})"

