"""Symmetrisation of a mesh with symmetric topology (paper §5.3, eq. 4-5).

Given a mesh ``X`` (N, 3) in mm whose symmetry plane is already x = 0 (see
:mod:`symfactor_core.alignment`), find the exactly symmetric mesh ``T x_sym`` (eq. 1) that
minimises a distortion ``||M_a T x_sym - M_b x||^2``. Three choices of operator:

``"euclidean"``
    ``M_a = M_b = I``: the left-right average ``(X + X*) / 2``
    (:meth:`SymmetricTopology.symmetric_part`), closed form and vectorised over a stack.
    The moment rows of eq. (5) are *not* appended here: with ``M = I`` there is no
    translational ambiguity to resolve and they would bias the average.
``"laplacian"``
    ``M_a = M_b = L`` applied to each coordinate (``vec(L X) = M vec(X)``), L the cotangent
    Laplacian of the *input* mesh (or of a template, see below). This is eq. (4) exactly.
    ``L 1 = 0``, so the solution is defined up to a y, z translation (one per connected
    component of the mesh-plus-mirror graph; for a mesh component that is not its own mirror
    image also an x shift of the pair). Eq. (5) resolves it with the zeroth-moment rows; we
    resolve it equivalently by grounding one unknown per null vector, then choose the null
    component that is closest to the input in the Euclidean sense. For a connected mesh this
    means: **the output is translated so that its y, z centroid equals the input's** (the
    Euclidean output satisfies the same convention). The paper's convention (sum of the
    reduced y, z = 0) differs from ours by a pure y, z translation.
``"regularised"``
    The stacked operator ``M = [L; sqrt(w) I]``: minimises ``||L (Y - X)||^2 + w ||Y - X||^2``
    over symmetric ``Y``. Pure Laplacian symmetrisation of an open head mesh is badly
    conditioned (low-frequency bends are almost free in ``||L d||``) and drifts several mm
    from the input; a small identity term pins those frequencies. ``L`` is symmetric, so the
    optimum's y, z centroid equals the input's (the same shift step as for "laplacian" is
    applied, and only removes rounding error).

Both the x system and the (shared) y, z system are solved separately: the unknowns are the
x of the left vertices (right x = -left x, midline x = 0) and the y, z of left + midline
vertices (right = left), about 5.7k each at paper scale, and y and z share one matrix. The
normal equations ``B^T B`` (``B = L T`` folded by columns) are SPD after grounding and are
factorised by CHOLMOD when scikit-sparse is installed (symbolic analysis done once per
sparsity pattern and reused), otherwise by SuperLU in symmetric mode with a minimum-degree
ordering (pure scipy). No 3N x 3N matrix is ever formed.

``laplacian="per_mesh"`` (default) uses the exact L of each input mesh and factorises per
mesh. ``laplacian="template"`` computes L once on a template mesh and factorises once; every
mesh is then a pair of triangular solves (and a stack is solved with all right-hand sides at
once).

Measured choice of the regularisation weight ``w`` (``DEFAULT_WEIGHT``): three generated
subjects of ict_head (neutral + 100 identity modes, N(0, 1) weights, seed 0, 11,248
vertices), per-mesh L, means over the subjects. ``drift`` is the rms distance output - input
(mm), ``||L d||`` the Frobenius norm of ``L (output - input)`` (mm), and ``gain`` the share of
the pure Laplacian's reduction of ``||L d||`` (relative to the Euclidean average) that is kept:

=========== ============ =========== ====== ============================================
w           drift (mm)   ||L d||     gain   note
=========== ============ =========== ====== ============================================
0 (Lapl.)   9.42         18.33       100%   pure eq. (4): drifts far from the input
1e-4        1.68         18.48       85%    drift +32% over the average
1e-3        1.32         18.56       77%    **default**: the knee, drift +4%
1e-2        1.28         18.65       68%
1e-1        1.27         18.75       60%
1           1.27         18.84       51%
euclidean   1.27         19.40       0%     left-right average
=========== ============ =========== ====== ============================================

(``python bench/bench_symmetrise.py --weights``; the table is reproduced by that command.)

The cotangent Laplacian itself is in :mod:`symfactor_core.laplacian`. Size: about 620 lines, over
the ~500 guideline because the solver (folds, null space, shared factorisations) is one piece,
and the literal, slow eq. (4)-(5) of the paper (``_symmetrise_literal``, the oracle of the tests
and the benchmark) is kept beside it so that the two cannot drift apart.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import uuid
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components

from ._cholmod import CholmodPattern, have_cholmod
from ._workers import children_ignore_ctrl_c, worker_start
from .errors import FittingError, MeshInputError
from .geometry import check_faces, check_vertices
from .laplacian import LaplacianPattern, cotangent_laplacian, cotangent_weights
from .methods import (  # noqa: F401 (re-exported: the symmetrisation's public names)
    DEFAULT_METHOD,
    DEFAULT_WEIGHT,
    METHOD_LABELS,
    METHODS,
    Backend,
    LaplacianKind,
    Method,
    resolved_weight,
)
from .progress import Cancel, Progress, check_cancel
from .topology import SymmetricTopology

__all__ = [
    "Symmetriser",
    "symmetrise",
    "METHODS",
    "DEFAULT_METHOD",
    "METHOD_LABELS",
    "resolved_weight",
    "DEFAULT_WEIGHT",
    "HAVE_CHOLMOD",
]

#: CHOLMOD (scikit-sparse, optional accelerator) can be used here.
HAVE_CHOLMOD = have_cholmod()


# ---------------------------------------------------------------------------------- solvers
class _SPDSolver:
    """Factorisation of SPD matrices sharing one sparsity pattern.

    CHOLMOD (simplicial, METIS ordering, symbolic analysis once per pattern) when available,
    else SuperLU
    in symmetric mode with a minimum-degree ordering on A + A^T and no pivoting.
    """

    def __init__(self, backend: str = "auto") -> None:
        if backend not in ("auto", "cholmod", "scipy"):
            raise MeshInputError(f"solver backend '{backend}' is unknown; use 'auto', 'cholmod' or 'scipy'")
        if backend == "cholmod" and not HAVE_CHOLMOD:
            raise MeshInputError(
                "solver backend 'cholmod' needs scikit-sparse (pip install scikit-sparse, with "
                "libsuitesparse-dev); use backend='auto' to fall back to scipy"
            )
        self.use_cholmod = HAVE_CHOLMOD and backend in ("auto", "cholmod")
        self._cholmod = CholmodPattern()  # the symbolic analysis is reused while the pattern is the same

    def factor(self, A: sp.csc_matrix) -> Callable[[NDArray], NDArray]:
        A = sp.csc_matrix(A)
        A.sort_indices()
        if A.shape[0] == 0:
            return lambda b: np.zeros_like(np.asarray(b, dtype=float))
        try:
            return self._factor(A)
        except Exception as exc:  # CholmodNotPositiveDefiniteError, SuperLU "singular"
            raise MeshInputError(
                "the symmetrisation system of this mesh is singular or not positive definite "
                f"({type(exc).__name__}: {exc}); the mesh may have collapsed or duplicated "
                "faces. Try method='regularised' or 'euclidean'."
            ) from exc

    def _factor(self, A: sp.csc_matrix) -> Callable[[NDArray], NDArray]:
        if self.use_cholmod:
            return self._cholmod.factor(A)
        lu = spla.splu(
            A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
        )
        return lu.solve


# ---------------------------------------------------------------------------------- symmetriser
class _System:
    """Factorised normal equations of one operator (x system and shared y, z system)."""

    def __init__(self, solve_x: Callable[[NDArray], NDArray], solve_yz: Callable[[NDArray], NDArray],
                 keep_x: NDArray | None, keep_y: NDArray | None) -> None:
        self.solve_x = solve_x
        self.solve_yz = solve_yz
        self.keep_x = keep_x
        self.keep_y = keep_y


class _NormalProducts:
    """``T^T L^T L T`` of every mesh with the fixed Laplacian pattern, from L's values alone.

    ``B = L T`` has, in row r, the entries ``L[r, j] sign(j)`` in column ``col(j)`` (T has one
    entry per row), so ``(B^T B)[c1, c2] = sum_r sum_{j1, j2 in row r} L[r, j1] L[r, j2]
    sign(j1) sign(j2)`` over ``col(j1) = c1, col(j2) = c2``. Every term is a product of two
    entries of ``L.data``: the pairs, their signs and the output slot in the (grounded) normal
    matrix's fixed CSC pattern are found once here, and each mesh's matrix is then one gather,
    one product and one ``bincount`` (no sparse matrix product, no slicing). Equal to the sparse
    products to rounding (``tests/test_symmetrise.py``).

    Parameters
    ----------
    pattern : LaplacianPattern
    col, sign : (N,) int, float
        T as a column per vertex (-1: no column, a midline vertex of Tx) and its sign.
    n_cols : int
    keep : (n,) int or None
        The columns kept after grounding (None: all), in order.
    """

    def __init__(self, pattern: LaplacianPattern, col: NDArray[np.int64], sign: NDArray[np.float64],
                 n_cols: int, keep: NDArray[np.int64] | None) -> None:
        indptr, indices = pattern.indptr.astype(np.int64), pattern.indices.astype(np.int64)
        nnz_row = np.diff(indptr)
        rows = np.repeat(np.arange(pattern.n), nnz_row)
        # all ordered pairs (p1, p2) of positions in the same row of L
        per_row = nnz_row ** 2
        starts = np.repeat(indptr[:-1], per_row)
        offs = np.arange(per_row.sum()) - np.repeat(np.cumsum(per_row) - per_row, per_row)
        width = np.repeat(nnz_row, per_row)
        p1 = starts + offs // width
        p2 = starts + offs % width
        del rows
        remap = np.full(n_cols, -1, dtype=np.int64)
        kept = np.arange(n_cols) if keep is None else np.asarray(keep, dtype=np.int64)
        remap[kept] = np.arange(kept.size)
        c1 = np.where(col[indices[p1]] >= 0, remap[np.maximum(col[indices[p1]], 0)], -1)
        c2 = np.where(col[indices[p2]] >= 0, remap[np.maximum(col[indices[p2]], 0)], -1)
        ok = (c1 >= 0) & (c2 >= 0)
        p1, p2, c1, c2 = p1[ok], p2[ok], c1[ok], c2[ok]
        n = kept.size
        key = c2 * n + c1                                         # CSC: column-major, sorted rows
        uniq, slot = np.unique(key, return_inverse=True)
        self.p1, self.p2 = p1.astype(np.int32), p2.astype(np.int32)
        self.coef = sign[indices[p1]] * sign[indices[p2]]
        self.slot = slot.astype(np.int64)
        self.nnz = uniq.size
        self.n = n
        self.indices = (uniq % n).astype(np.int32)
        self.indptr = np.searchsorted(uniq // n, np.arange(n + 1)).astype(np.int32)
        self.diag = np.searchsorted(uniq, np.arange(n) * n + np.arange(n))   # slots of (c, c)

    def matrix(self, values: NDArray[np.float64], add_diag: NDArray[np.float64] | None = None) -> sp.csc_matrix:
        """The normal matrix for L's ``values`` (its CSR data), plus ``diag(add_diag)``."""
        data = np.asarray(np.bincount(self.slot, weights=values[self.p1] * values[self.p2] * self.coef,
                                      minlength=self.nnz), dtype=np.float64)
        if add_diag is not None:
            data[self.diag] += add_diag
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


class Symmetriser:
    """Symmetrise meshes of one symmetric topology (eq. 4-5), factorising once where possible.

    Parameters
    ----------
    topology : SymmetricTopology
    method : {"euclidean", "laplacian", "regularised"}
        See the module docstring.
    faces : (F, 3) int, optional
        Triangles; required by "laplacian" and "regularised".
    weight : float
        w of ``M = [L; sqrt(w) I]`` for "regularised" (dimensionless, > 0). Ignored otherwise.
    laplacian : {"per_mesh", "template"}
        "per_mesh": exact, L of each input mesh, one factorisation per mesh.
        "template": L of ``template`` only, factorised here once and reused for every mesh.
    template : (N, 3) float, optional
        The mesh whose L is used with ``laplacian="template"`` (mm).
    backend : {"auto", "cholmod", "scipy"}
        Sparse Cholesky: CHOLMOD via scikit-sparse if installed ("auto"), or pure scipy.

    Notes
    -----
    Inputs must already be aligned to the x = 0 plane. Output is exactly symmetric: it is
    built by :meth:`SymmetricTopology.expand` from the solved reduced vector, so partners
    mirror to rounding and midline x is exactly 0. Inputs are never modified.

    Examples
    --------
    >>> import numpy as np
    >>> from symfactor_core.topology import SymmetricTopology
    >>> top = SymmetricTopology.from_pairs([[0, 1]], 4)          # vertices 2, 3 on the midline
    >>> X = np.array([[10.0, 0, 0], [-11, 1, 0], [0.5, 5, 2], [0, -5, 2]])
    >>> s = Symmetriser(top, "laplacian", faces=[[0, 2, 3], [1, 3, 2]])
    >>> Y = s.symmetrise(X)
    >>> bool(top.is_symmetric(Y)), float(Y[2, 0])
    (True, 0.0)
    """

    def __init__(
        self,
        topology: SymmetricTopology,
        method: Method = "euclidean",
        faces: ArrayLike | None = None,
        weight: float = DEFAULT_WEIGHT,
        laplacian: LaplacianKind = "per_mesh",
        template: ArrayLike | None = None,
        backend: Backend = "auto",
    ) -> None:
        if not isinstance(topology, SymmetricTopology):
            raise MeshInputError("topology must be a SymmetricTopology")
        if method not in METHODS:
            raise MeshInputError(f"symmetrisation method '{method}' is unknown; use one of {METHODS}")
        if laplacian not in ("per_mesh", "template"):
            raise MeshInputError(f"laplacian='{laplacian}' is unknown; use 'per_mesh' or 'template'")
        w = float(weight)
        if method == "regularised" and not (np.isfinite(w) and w > 0):
            raise MeshInputError(f"the regularisation weight must be a positive number, got {weight}")
        self.topology = topology
        self.method = method
        self._pool_token = uuid.uuid4().hex  # a pool worker makes this symmetriser once (_symmetrise_chunk)
        self.weight = w
        self.laplacian = laplacian
        self.backend = backend
        self._solver_x = _SPDSolver(backend)  # one per pattern: the analysis is reused
        self._solver_y = _SPDSolver(backend)
        self.faces: NDArray[np.int64] | None = None  # None only for method='euclidean'
        self._template_system: _System | None = None
        if method == "euclidean":
            return
        if faces is None:
            raise MeshInputError(
                f"the '{method}' symmetrisation needs the mesh faces (triangles); pass faces="
            )
        n = topology.n_vertices
        self.faces = check_faces(faces, n, "mesh")
        self.faces.setflags(write=False)
        self._pattern = LaplacianPattern(self.faces, n)
        self._build_folds()
        self._build_nullspace()
        self._build_products()
        if laplacian == "template":
            if template is None:
                raise MeshInputError("laplacian='template' needs the template mesh; pass template=")
            tv = topology.check_vertices(template, "template").astype(np.float64)
            if tv.ndim != 2:
                raise MeshInputError(f"template must be one (N, 3) mesh, got shape {tv.shape}")
            L = self._pattern.matrix(cotangent_weights(tv, self.faces, "template"))
            self._template_L = L
            self._template_system = self._factorise(L)

    # ------------------------------------------------------------------ setup
    def _build_folds(self) -> None:
        t = self.topology
        n, m, s = t.n_vertices, t.n_pairs, t.n_midline
        ar_m = np.arange(m)
        # Tx: N x M, +1 at left, -1 at right.  Ty: N x (M + S), 1 at left, right and midline.
        self._Tx = sp.csr_matrix(
            (np.r_[np.ones(m), -np.ones(m)], (np.r_[t.left, t.right], np.r_[ar_m, ar_m])), shape=(n, m)
        )
        self._Ty = sp.csr_matrix(
            (np.ones(n), (np.r_[t.left, t.right, t.midline], np.r_[ar_m, ar_m, m + np.arange(s)])),
            shape=(n, m + s),
        )
        self._wx = np.full(m, 2.0)  # diag Tx^T Tx
        self._wy = np.r_[np.full(m, 2.0), np.ones(s)]  # diag Ty^T Ty

    def _build_nullspace(self) -> None:
        """Null vectors of L T: y, z constants per class, x +-constants per split class."""
        t = self.topology
        n, m = t.n_vertices, t.n_pairs
        f = self.faces
        assert f is not None  # only the Laplacian methods (which have faces) build it
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        n_comp, comp = connected_components(g, directed=False)
        mir = sp.coo_matrix((np.ones(n), (np.arange(n), t.mirror)), shape=(n, n))
        n_cls, cls = connected_components(g + mir, directed=False)
        # y unknowns: [left pairs, midline]; their class
        y_vert = np.r_[t.left, t.midline]
        y_cls = cls[y_vert]
        self._null_y = []  # (y unknowns of the class, (N,) bool vertex mask)
        for c in range(n_cls):
            idx = np.flatnonzero(y_cls == c)  # the y unknowns of this class
            self._null_y.append((idx, cls == c))
        # x unknowns: Tx u piecewise constant with x[right] = -x[left] and x = 0 on the
        # midline. Per class, 2-colour the components joined by pairs; an odd cycle (e.g. a
        # component that is its own mirror image) or a midline vertex leaves no null vector.
        self._null_x = []  # (ground index, (M,) sign vector, (N,) full image)
        comp_l, comp_r = comp[t.left], comp[t.right]
        for c in range(n_cls):
            in_c = cls[t.left] == c
            if np.any(cls[t.midline] == c) or not np.any(in_c):
                continue
            edges = np.unique(np.stack([comp_l[in_c], comp_r[in_c]], axis=1), axis=0)
            if np.any(edges[:, 0] == edges[:, 1]):
                continue
            colour: dict[int, float] = {int(edges[0, 0]): 1.0}
            ok, changed = True, True
            while changed and ok:
                changed = False
                for a, b in edges.tolist():
                    for p, q in ((a, b), (b, a)):
                        if p in colour:
                            if q not in colour:
                                colour[q] = -colour[p]
                                changed = True
                            elif colour[q] != -colour[p]:
                                ok = False
            if not ok:
                continue
            sign = np.zeros(m)
            sign[in_c] = [colour[int(a)] for a in comp_l[in_c]]
            image = np.zeros(n)
            members = np.flatnonzero(cls == c)
            image[members] = [colour[int(a)] for a in comp[members]]
            self._null_x.append((int(np.flatnonzero(in_c)[0]), sign, image))
        self.n_components_ = int(n_comp)
        self._ground_x = np.array(sorted(i for i, _, _ in self._null_x), dtype=np.int64)
        self._ground_y = np.array(sorted(int(i[0]) for i, _ in self._null_y), dtype=np.int64)

    def _build_products(self) -> None:
        """The two normal matrices' product maps (:class:`_NormalProducts`), grounded as :meth:`_factorise` needs."""
        t = self.topology
        n, m, s = t.n_vertices, t.n_pairs, t.n_midline
        col_x = np.full(n, -1, dtype=np.int64)
        col_x[t.left] = np.arange(m)
        col_x[t.right] = np.arange(m)
        sign_x = np.zeros(n)
        sign_x[t.left], sign_x[t.right] = 1.0, -1.0
        col_y = np.empty(n, dtype=np.int64)
        col_y[t.left] = np.arange(m)
        col_y[t.right] = np.arange(m)
        col_y[t.midline] = m + np.arange(s)
        if self.method == "regularised":
            self._keep_x = self._keep_y = None
        else:
            self._keep_x = np.setdiff1d(np.arange(m), self._ground_x) if self._ground_x.size else None
            self._keep_y = np.setdiff1d(np.arange(m + s), self._ground_y)
        self._prod_x = _NormalProducts(self._pattern, col_x, sign_x, m, self._keep_x)
        self._prod_y = _NormalProducts(self._pattern, col_y, np.ones(n), m + s, self._keep_y)

    def _factorise(self, L: sp.csr_matrix) -> _System:
        """Factorised grounded normal matrices of one L (on the fixed pattern) by the product maps."""
        if self.method == "regularised":
            ax = self._prod_x.matrix(L.data, self.weight * self._wx)
            ay = self._prod_y.matrix(L.data, self.weight * self._wy)
        else:
            ax = self._prod_x.matrix(L.data)
            ay = self._prod_y.matrix(L.data)
        return _System(self._solver_x.factor(ax), self._solver_y.factor(ay), self._keep_x, self._keep_y)

    def _factorise_sparse(self, L: sp.csr_matrix) -> _System:
        """:meth:`_factorise` by sparse matrix products and slicing (the reference of the tests)."""
        Bx = (L @ self._Tx).tocsc()
        By = (L @ self._Ty).tocsc()
        Ax = (Bx.T @ Bx).tocsc()
        Ay = (By.T @ By).tocsc()
        m, ny = Ax.shape[0], Ay.shape[0]
        if self.method == "regularised":
            Ax = (Ax + sp.diags(self.weight * self._wx)).tocsc()
            Ay = (Ay + sp.diags(self.weight * self._wy)).tocsc()
            keep_x = keep_y = None
        else:
            keep_x = np.setdiff1d(np.arange(m), self._ground_x) if self._ground_x.size else None
            keep_y = np.setdiff1d(np.arange(ny), self._ground_y)
            if keep_x is not None:
                Ax = Ax[keep_x][:, keep_x]
            Ay = Ay[keep_y][:, keep_y]
        return _System(self._solver_x.factor(Ax), self._solver_y.factor(Ay), keep_x, keep_y)

    # ------------------------------------------------------------------ solving
    def _solve(self, system: _System, L: sp.csr_matrix, V: NDArray[np.float64]) -> NDArray[np.float64]:
        """Reduced solution for a stack V (K, N, 3) with one operator L -> (K, 3M + 2S)."""
        t = self.topology
        k, n = V.shape[0], V.shape[1]
        m, s = t.n_pairs, t.n_midline
        X = V[:, :, 0].T  # (N, K)
        YZ = V[:, :, 1:].transpose(1, 2, 0).reshape(n, 2 * k)  # (N, 2K): y of each mesh, then z
        LX = L @ X
        LYZ = L @ YZ
        bx = self._Tx.T @ (L.T @ LX)
        by = self._Ty.T @ (L.T @ LYZ)
        if self.method == "regularised":
            bx = bx + self.weight * (self._Tx.T @ X)
            by = by + self.weight * (self._Ty.T @ YZ)
        u = np.zeros((m, k))
        wyz = np.zeros((m + s, 2 * k))
        if system.keep_x is None:
            u[:] = np.asarray(system.solve_x(np.asarray(bx))).reshape(m, k)
        else:
            u[system.keep_x] = np.asarray(system.solve_x(np.asarray(bx)[system.keep_x])).reshape(-1, k)
        if system.keep_y is None:
            wyz[:] = np.asarray(system.solve_yz(np.asarray(by))).reshape(m + s, 2 * k)
        else:
            wyz[system.keep_y] = np.asarray(system.solve_yz(np.asarray(by)[system.keep_y])).reshape(-1, 2 * k)
        # Laplacian: choose the null-space component closest to the input (Euclidean).
        # Regularised: the optimum already has this property (L is symmetric and L 1 = 0, so
        # the normal equations give 1^T (Y - X) = 0 per class); the shift only removes rounding.
        out_yz = self._Ty @ wyz  # (N, 2K)
        for sel, mask in self._null_y:
            wyz[sel] += (YZ[mask] - out_yz[mask]).mean(axis=0)
        if self._null_x:
            out_x = self._Tx @ u
            for _g, sign, image in self._null_x:
                nz = image != 0
                alpha = (image[nz] @ (X[nz] - out_x[nz])) / np.count_nonzero(nz)
                u += np.outer(sign, alpha)
        wyz = wyz.reshape(m + s, 2, k)
        left = np.stack([u, wyz[:m, 0], wyz[:m, 1]], axis=-1)  # (M, K, 3)
        mid = np.stack([wyz[m:, 0], wyz[m:, 1]], axis=-1)  # (S, K, 2)
        return np.concatenate(
            [left.transpose(1, 0, 2).reshape(k, 3 * m), mid.transpose(1, 0, 2).reshape(k, 2 * s)], axis=1
        )

    def _mesh_L(self, v: NDArray[np.float64], what: str) -> sp.csr_matrix:
        assert self.faces is not None  # only the Laplacian methods (which have faces) get here
        return self._pattern.matrix(cotangent_weights(v, self.faces, what))

    def settings(self) -> dict:
        """The settings actually used, for files: method, weight (None unless "regularised"),
        laplacian ("per_mesh" or "template", None for "euclidean") and the sparse solver
        ("cholmod" or "scipy", None for "euclidean")."""
        euclidean = self.method == "euclidean"
        return {
            "method": self.method,
            "weight": self.weight if self.method == "regularised" else None,
            "laplacian": None if euclidean else self.laplacian,
            "solver": None if euclidean else ("cholmod" if self._solver_x.use_cholmod else "scipy"),
        }

    def symmetrise(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Symmetrise one mesh.

        Parameters
        ----------
        vertices : (N, 3) float
            Mesh aligned to the x = 0 plane, mm. Not modified.

        Returns
        -------
        (N, 3) float64
            Exactly symmetric mesh (pairs mirror, midline x == 0), mm.

        Raises
        ------
        MeshInputError
            Wrong shape, non-finite coordinates, or (Laplacian methods) a degenerate triangle.
        """
        v = self.topology.check_vertices(vertices, "mesh")
        if v.ndim != 2:
            raise MeshInputError(
                f"mesh has vertex array of shape {v.shape}; symmetrise() takes one (N, 3) mesh, "
                "use symmetrise_many() for a stack"
            )
        return self._symmetrise_block(v[None].astype(np.float64), "mesh")[0]

    def symmetrise_many(
        self,
        stack: ArrayLike,
        progress: Progress | None = None,
        cancel: Cancel | None = None,
        n_jobs: int | None = None,
    ) -> NDArray[np.float64]:
        """Symmetrise a stack of meshes.

        Parameters
        ----------
        stack : (K, N, 3) float
            Meshes aligned to x = 0, mm. Not modified.
        progress : callable(done, total, text=""), optional
            The shared protocol of :mod:`symfactor_core.progress`: called after each mesh (or
            block of meshes) as ``progress(done, K)`` (the caller names the stage; ``text`` is
            left at its default).
        cancel : callable() -> bool, optional
            Polled before each mesh (or block); returning True raises
            :class:`~symfactor_core.errors.Cancelled`.
        n_jobs : int, optional
            Worker processes for the exact per-mesh Laplacian methods, whose meshes each need
            their own two factorisations (CHOLMOD holds the GIL, so threads would not help):
            None or 1 solves here, -1 uses every core this process may run on. A pool is used
            only from :data:`POOL_MIN_MESHES` meshes per worker (a worker's start costs about
            a second); the result is the same either way, bit for bit. Ignored by
            ``"euclidean"`` and ``laplacian="template"``, which factorise at most once.

        Returns
        -------
        (K, N, 3) float64

        Raises
        ------
        MeshInputError
            Bad meshes (the first bad one named), or a bad ``n_jobs``.
        FittingError
            A worker process died (killed, or out of memory).
        """
        v = self.topology.check_vertices(stack, "mesh stack")
        if v.ndim != 3:
            raise MeshInputError(f"mesh stack has shape {v.shape}; expected (K, N, 3)")
        k = v.shape[0]
        jobs = min(resolved_jobs(n_jobs), k // POOL_MIN_MESHES)
        if jobs > 1 and self.method != "euclidean" and self.laplacian == "per_mesh":
            return self._symmetrise_pool(v, jobs, progress, cancel)
        out = np.empty(v.shape, dtype=np.float64)
        block = 1 if (self.method != "euclidean" and self.laplacian == "per_mesh") else 64
        done = 0
        while done < k:
            check_cancel(cancel, f"symmetrisation (after {done} of {k} meshes)")
            stop = min(k, done + block)
            if self.method == "euclidean":
                _euclidean_into(self.topology, np.asarray(v[done:stop], dtype=np.float64), out[done:stop])
            else:
                out[done:stop] = self._symmetrise_block(
                    v[done:stop].astype(np.float64), f"mesh {done}" if stop - done == 1 else "mesh stack"
                )
            done = stop
            if progress is not None:
                progress(done, k)
        return out

    def _pool_spec(self) -> dict:
        """What a pool worker needs to make this symmetriser again (small, picklable)."""
        return {"token": self._pool_token, "topology": self.topology, "method": self.method,
                "faces": self.faces, "weight": self.weight, "backend": self.backend}

    def _symmetrise_pool(self, v: NDArray, jobs: int, progress: Progress | None,
                         cancel: Cancel | None) -> NDArray[np.float64]:
        """:meth:`symmetrise_many` on ``jobs`` worker processes, a chunk of meshes per task."""
        k = v.shape[0]
        out = np.empty(v.shape, dtype=np.float64)
        spec = self._pool_spec()
        step = max(1, min(POOL_CHUNK, -(-k // (4 * jobs))))  # at least 4 tasks a worker: even finish
        check_cancel(cancel, f"symmetrisation (after 0 of {k} meshes)")
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                   initializer=worker_start, initargs=(os.getpid(),))
        try:
            with children_ignore_ctrl_c():  # the submits spawn the workers
                running: dict[Future, int] = {
                    pool.submit(_symmetrise_chunk, spec, i, np.asarray(v[i:i + step], dtype=np.float64)): i
                    for i in range(0, k, step)}
            done = 0
            while running:
                finished, _ = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = running.pop(fut)
                    try:
                        out[i:i + step] = fut.result()
                    except BrokenProcessPool as exc:
                        raise FittingError(
                            f"a symmetrisation worker process died (meshes {i}-{min(k, i + step) - 1}): "
                            "it was killed or ran out of memory; try n_jobs=1 (symfactor build --jobs 1)"
                        ) from exc
                    done += min(step, k - i)
                    if progress is not None:
                        progress(done, k)
                if running:
                    check_cancel(cancel, f"symmetrisation (after {done} of {k} meshes)")
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return out

    def _symmetrise_block(self, V: NDArray[np.float64], what: str) -> NDArray[np.float64]:
        t = self.topology
        if self.method == "euclidean":
            return t.expand(t.reduce(t.symmetric_part(V)))
        if self._template_system is not None:
            return t.expand(self._solve(self._template_system, self._template_L, V))
        out = np.empty_like(V)
        for i in range(V.shape[0]):
            L = self._mesh_L(V[i], what)
            out[i] = t.expand(self._solve(self._factorise(L), L, V[i : i + 1])[0])
        return out


#: Fewest meshes per worker process for which :meth:`Symmetriser.symmetrise_many` starts a pool
#: (a spawned worker's start costs 1-1.5 s of imports and set-up, about 20 meshes' work; with 35
#: meshes a worker, 70 in all, the pool was slower than one process on a busy machine), and most
#: meshes per task (about 1 s of work each at paper scale, so progress and cancel stay responsive).
POOL_MIN_MESHES = 100
POOL_CHUNK = 16

#: The symmetriser of each pool worker, made on its first task (by the spec's token).
_WORKER_SYMMETRISER: dict[str, Symmetriser] = {}


def resolved_jobs(n_jobs: int | None) -> int:
    """Worker processes for ``n_jobs``: None -> 1, -1 -> the cores this process may use, N -> N.

    Raises
    ------
    MeshInputError
        Anything else (0, < -1, not a whole number).
    """
    if n_jobs is None:
        return 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, (int, np.integer)) or n_jobs == 0 or n_jobs < -1:
        raise MeshInputError(f"n_jobs must be a positive number of processes or -1 (every core), got {n_jobs!r}")
    if n_jobs == -1:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not Linux
            return max(1, os.cpu_count() or 1)
    return int(n_jobs)


def _symmetrise_chunk(spec: dict, start: int, v: NDArray[np.float64]) -> NDArray[np.float64]:
    """A pool task: meshes ``start, start + 1, ...`` of a stack, with the worker's symmetriser."""
    s = _WORKER_SYMMETRISER.get(spec["token"])
    if s is None:
        _WORKER_SYMMETRISER.clear()
        s = _WORKER_SYMMETRISER[spec["token"]] = Symmetriser(
            spec["topology"], spec["method"], faces=spec["faces"], weight=spec["weight"],
            laplacian="per_mesh", backend=spec["backend"])
    out = np.empty_like(v)
    for j in range(v.shape[0]):
        out[j] = s._symmetrise_block(v[j:j + 1], f"mesh {start + j}")[0]
    return out


def _euclidean_into(topology: SymmetricTopology, v: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """``out = (v + reflect(v)) / 2`` for a (B, N, 3) block: one gather of whole vertices, three passes.

    Bitwise equal to ``expand(reduce(symmetric_part(v)))``: at a right vertex the value is the
    left one's with x negated (negation and a commutative sum are exact), and on the midline
    ``x + (-x) = +0``, so the result is exactly symmetric as computed.
    """
    np.take(v, topology.mirror, axis=1, out=out, mode="clip")    # indices are valid: no buffer
    out[..., 0] *= -1.0
    out += v
    out *= 0.5


def symmetrise(
    vertices: ArrayLike,
    topology: SymmetricTopology,
    method: Method = "euclidean",
    faces: ArrayLike | None = None,
    **kw: Any,
) -> NDArray[np.float64]:
    """Symmetrise one mesh (N, 3) or a stack (K, N, 3) aligned to x = 0.

    One-off form of :class:`Symmetriser`; ``kw`` are its other parameters (``weight``,
    ``laplacian``, ``template``, ``backend``). Returns float64 of the input's shape, mm,
    exactly symmetric.

    Examples
    --------
    >>> import numpy as np
    >>> from symfactor_core.topology import SymmetricTopology
    >>> top = SymmetricTopology.from_pairs([[0, 1]], 3)
    >>> X = np.array([[1.0, 0, 0], [-3.0, 2, 0], [0.5, 1, 1]])
    >>> symmetrise(X, top)
    array([[ 2.,  1.,  0.],
           [-2.,  1.,  0.],
           [ 0.,  1.,  1.]])
    """
    s = Symmetriser(topology, method, faces=faces, **kw)
    v = topology.check_vertices(vertices, "mesh")
    if v.ndim == 2:
        return s.symmetrise(v)
    lead = v.shape[:-2]
    return s.symmetrise_many(v.reshape(-1, *v.shape[-2:])).reshape(*lead, *v.shape[-2:])


# ---------------------------------------------------------------------------------- literal eq. 4
def _paper_T(topology: SymmetricTopology) -> sp.csr_matrix:
    """T of eq. (1) in the paper's vertex order (left, self, right), as printed."""
    m, s = topology.n_pairs, topology.n_midline
    F = sp.diags([-1.0, 1.0, 1.0])
    G = sp.kron(sp.identity(m), F)
    S_minus_self = sp.hstack([sp.identity(3 * m), sp.csr_matrix((3 * m, 3 * s))])
    top = sp.vstack([sp.identity(3 * m + 3 * s), G @ S_minus_self])
    E = sp.csr_matrix(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    right = sp.bmat([[sp.identity(3 * m), None], [None, sp.kron(sp.identity(s), E)]])
    return (top @ right).tocsr()


def _paper_M(L: sp.spmatrix, literal_index_formula: bool = False) -> sp.csr_matrix:
    """M with vec(L X) = M vec(X) for the vertex-interleaved vec.

    With ``literal_index_formula`` the matrix is built from the printed formula
    ``M_ij = L_{ceil(i/3), (j-1 mod N)+1}`` (which does *not* satisfy that property: each row
    triple is identical); otherwise it is ``kron(L, I_3)``, which does.
    """
    L = sp.csr_matrix(L)
    n = L.shape[0]
    if not literal_index_formula:
        return sp.kron(L, sp.identity(3), format="csr")
    Lc = L.tocoo()
    rows, cols, vals = [], [], []
    for r_off in range(3):  # i = 3*(row) + r_off  (0-based: ceil(i/3) -> i // 3)
        for c_off in range(3):  # j = col + c_off * N  ((j mod N) -> col)
            rows.append(3 * Lc.row + r_off)
            cols.append(Lc.col + c_off * n)
            vals.append(Lc.data)
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(3 * n, 3 * n)
    )


def _symmetrise_literal(
    vertices: ArrayLike,
    topology: SymmetricTopology,
    faces: ArrayLike,
    atol: float = 1e-14,
    iter_lim: int = 200000,
) -> tuple[NDArray[np.float64], int]:
    """Eq. (4)-(5) for M_a = M_b = M(L) exactly as printed, solved with LSQR (reference only).

    Q = [M T; moment rows] in the paper's vertex order, rhs [M x; 0; 0]. Returns the full mesh
    (N, 3) in the input's vertex order with the paper's translation convention (sum of the
    reduced y, z = 0), and the LSQR iteration count. Slow: for benchmarks and tests only.
    """
    v = check_vertices(vertices, "mesh")
    order = topology.order
    L = cotangent_laplacian(v, faces)
    Lp = L[order][:, order]
    M = _paper_M(Lp)
    T = _paper_T(topology)
    m, s = topology.n_pairs, topology.n_midline
    mom = sp.hstack(
        [
            sp.kron(np.ones((1, m)), sp.csr_matrix(np.array([[0.0, 1, 0], [0, 0, 1]]))),
            sp.kron(np.ones((1, s)), sp.identity(2)),
        ]
    )
    Q = sp.vstack([M @ T, mom]).tocsr()
    x = v[order].reshape(-1)
    rhs = np.concatenate([M @ x, np.zeros(2)])
    res = spla.lsqr(Q, rhs, atol=atol, btol=atol, iter_lim=iter_lim)
    x_sym = res[0]
    full_p = (T @ x_sym).reshape(-1, 3)
    out = np.empty_like(full_p)
    out[order] = full_p
    return out, int(res[2])
