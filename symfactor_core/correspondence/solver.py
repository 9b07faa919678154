"""The linear algebra of the non-rigid ICP (§5.1): unknowns, regulariser and the per-step solver.

One translation per template vertex, penalised by a bending (uniform Laplacian) or membrane
(edge difference) term; with a symmetric topology the antisymmetric part gets an extra
stiffness and ridge. Each stiffness step factorises once (scipy ``splu``, or CHOLMOD for a
symmetric morph's half-size blocks when scikit-sparse is installed) and later iterations, where
only the match weights change, run preconditioned conjugate gradients with that factorisation,
made again when CG has become slow (:data:`REFACTOR_AFTER`). See
:mod:`symfactor_core.correspondence.nicp` for the model and the measurements.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import splu

from .._cholmod import CholmodPattern, have_cholmod
from ..errors import MeshInputError
from ..topology import SymmetricTopology

__all__ = ["Parameterisation", "Solver", "pcg", "pcg_counted", "REFACTOR_AFTER",
           "edge_laplacian", "bending_matrix", "factorise", "PatternFactor"]

#: CHOLMOD (scikit-sparse, optional accelerator: the extra "fast"; scripts/setup.sh tries it).
HAVE_CHOLMOD = have_cholmod()
#: A symmetric morph's preconditioner (the half-size blocks, factorised with left-right averaged
#: match weights) is made again with the current weights when its last conjugate-gradient solve
#: took more than this many steps and more than half again as many as the first solve after the
#: last factorisation (weights that stay one-sided precondition no better when factorised again,
#: so they do not make every solve factorise); before, it was made once per stiffness step, and
#: at the low stiffness that ends a morph, where rejections change the weights from one iteration to the next,
#: CG took 40-50 steps a solve. Together with CHOLMOD for the blocks (symbolic analysis kept across
#: the steps): a 60k-vertex scan 10 mm off the model (bench/bench_asymmetry.py, scan 1) 30.3 ->
#: 19.1 s with the prior and 30.5 -> 21.2 s template only; in the model's range 6.8 -> 6.5 s and
#: 4.0 -> 3.1 s (the same result to the fourth digit there; at 10 mm, where the morph has not
#: converged after its 30 iterations a step, median 2.519 -> 2.515 mm). 10 refactorised too often
#: (23.1 s).
REFACTOR_AFTER = 20


def _reflection_permutation(topology: SymmetricTopology) -> sp.csr_matrix:
    n = topology.n_vertices
    return sp.csr_matrix((np.ones(n), (np.arange(n), topology.mirror)), shape=(n, n))


def edge_laplacian(edges: NDArray, n: int) -> sp.csr_matrix:
    """``E^T E`` of the (n, n) edge-difference operator ``E`` of an edge list (membrane term)."""
    ne = len(edges)
    emat = sp.csr_matrix(
        (np.r_[np.ones(ne), -np.ones(ne)], (np.r_[np.arange(ne), np.arange(ne)], np.r_[edges[:, 0], edges[:, 1]])),
        shape=(ne, n),
    )
    return (emat.T @ emat).tocsr()


def bending_matrix(edges: NDArray, n: int, weight: float) -> sp.csr_matrix:
    """``weight * L^T L`` with ``L`` the uniform Laplacian (degree-normalised) of an edge list."""
    lap = edge_laplacian(edges, n)
    lu = sp.diags(1.0 / np.maximum(np.asarray(lap.diagonal()), 1.0)) @ lap
    return (weight * (lu.T @ lu)).tocsr()


def factorise(a: sp.spmatrix) -> Any:  # a scipy SuperLU (scipy is untyped)
    """Sparse LU of a symmetric positive definite matrix, in the fill-reducing order used here."""
    return splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


class PatternFactor:
    """Factorisations of SPD matrices that share one sparsity pattern (the off-model field's).

    CHOLMOD (simplicial, METIS ordering) when scikit-sparse is installed: the ordering and the
    symbolic analysis are made once, each :meth:`factor` is then numeric only (an 11,248-vertex
    field matrix: 76 ms against SuperLU's 130 ms, solves 1.6 against 3.0 ms, the same solution
    to 1e-14 relative, at load 2). Without it, :func:`factorise` each time.
    """

    def __init__(self) -> None:
        self._cholmod = CholmodPattern()

    def factor(self, a: sp.spmatrix) -> Callable[[NDArray], NDArray]:
        """A solver ``b -> a^-1 b`` (b (n,) or (n, k)) of the SPD matrix ``a``."""
        if not HAVE_CHOLMOD:
            return factorise(a).solve
        a = sp.csc_matrix(a)
        a.sort_indices()
        return self._cholmod.factor(a)


def pcg(a: Callable, b: NDArray, x0: NDArray, solve: Callable, tol: float, max_iter: int = 50) -> NDArray:
    """Preconditioned conjugate gradients, column-wise vectorised over the RHS columns of b.

    ``a`` is the matrix product ``x -> A x`` on (n, k) blocks.
    """
    return pcg_counted(a, b, x0, solve, tol, max_iter)[0]


def pcg_counted(a: Callable, b: NDArray, x0: NDArray, solve: Callable, tol: float,
                max_iter: int = 50) -> tuple[NDArray, int]:
    """:func:`pcg`, and the number of its iterations."""
    x = x0.copy()
    rr = b - a(x)
    z = solve(rr)
    p = z.copy()
    rz = np.sum(rr * z, axis=0)
    bnorm = np.maximum(np.linalg.norm(b, axis=0), 1e-30)
    n_it = 0
    for n_it in range(max_iter + 1):
        if n_it == max_iter or np.all(np.linalg.norm(rr, axis=0) <= tol * bnorm):
            break
        ap = a(p)
        alpha = rz / np.maximum(np.sum(p * ap, axis=0), 1e-300)
        x += p * alpha
        rr -= ap * alpha
        z = solve(rr)
        rz_new = np.sum(rr * z, axis=0)
        p = z + p * (rz_new / np.maximum(rz, 1e-300))
        rz = rz_new
    return x, n_it


class Parameterisation:
    """Unknowns of the NICP and their regulariser.

    One translation per vertex, ``x = v + d``, penalised by ``||E d||^2`` (membrane: edge
    differences) or ``bending_weight * ||L d||^2`` (bending: uniform Laplacian ``L``).
    (A per-vertex affine variant as in Amberg 2007 was measured slower and less accurate on
    ``ict_head`` scans; ``trimesh.registration.nricp_amberg`` is that reference.)
    With a topology, the antisymmetric part of the unknowns (with respect to the mirror)
    gets an extra penalty: see :func:`morph_template`.
    """

    def __init__(
        self, v: NDArray, edges: NDArray, topology: SymmetricTopology | None, kind: str, bending_weight: float
    ) -> None:
        n = len(v)
        self.v = v
        self.kind = kind
        if kind == "bending":
            lap = bending_matrix(edges, n, bending_weight)
        elif kind == "membrane":
            lap = edge_laplacian(edges, n)
        else:
            raise MeshInputError(f"unknown regulariser {kind!r}; use 'bending' or 'membrane'")
        self.reg = lap
        self.topology = topology
        self._half: dict[tuple[int, int], PatternFactor] = {}
        if topology is not None:
            # reflection of a displacement column: d*_i = s_c d_sym(i), s = -1 for x, +1 for y, z;
            # pa = (I - s P) / 2 projects onto the antisymmetric part
            refl = _reflection_permutation(topology)
            self.proj = {}
            self.bases = {}
            lft, r, m = topology.left, topology.right, topology.midline
            h = np.sqrt(0.5)
            for sgn in (-1.0, 1.0):
                pa = (0.5 * (sp.identity(n, format="csr") - sgn * refl)).tocsr()
                self.proj[sgn] = (pa, (pa @ lap @ pa).tocsr())
                # orthonormal bases of the symmetric and antisymmetric fields of a column with
                # reflection sign sgn: pairs (e_l +- sgn e_r)/sqrt 2; midline entries are
                # symmetric for y, z (sgn = +1) and antisymmetric for x (sgn = -1)
                bases = []
                for part in (1.0, -1.0):  # symmetric, antisymmetric
                    k = np.arange(lft.size)
                    rows = [lft, r]
                    cols = [k, k]
                    vals = [np.full(lft.size, h), np.full(lft.size, part * sgn * h)]
                    if part * sgn > 0:
                        rows.append(m)
                        cols.append(lft.size + np.arange(m.size))
                        vals.append(np.ones(m.size))
                    width = lft.size + (m.size if part * sgn > 0 else 0)
                    bases.append(sp.csr_matrix(
                        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, width)
                    ))
                self.bases[sgn] = bases

    def half_factor(self, block: int, part: int, a: sp.spmatrix) -> Callable[[NDArray], NDArray]:
        """A solver of one half-size SPD block (symmetric or antisymmetric field of a coordinate
        block); its symbolic analysis is kept for the next stiffness step (same pattern)."""
        return self._half.setdefault((block, part), PatternFactor()).factor(a)

    def initial(self) -> NDArray:
        return np.zeros((len(self.v), 3))

    def vertices(self, p: NDArray) -> NDArray:
        return self.v + p

    def solver(self, alpha: float, asym_stiffness: float, asym_ridge: float) -> Solver:
        a2 = alpha * alpha
        blocks: list[tuple] = []  # (columns, regulariser[, symmetric / antisymmetric bases])
        if self.topology is None:
            blocks.append(([0, 1, 2], (a2 * self.reg).tocsr()))
        else:
            for cols, sgn in (([0], -1.0), ([1, 2], 1.0)):
                pa, pkp = self.proj[sgn]
                reg = a2 * self.reg + (a2 * (asym_stiffness**2 - 1.0)) * pkp + asym_ridge * pa
                blocks.append((cols, reg.tocsr(), self.bases[sgn]))
        return Solver(blocks, self)


class Solver:
    """Normal equations ``(reg + W) d = W (u - v)`` per coordinate block.

    Without a topology: factorised (scipy ``splu``) at the first solve of a stiffness step;
    later solves, where only the match weights W changed, run preconditioned CG with that
    factorisation. With a topology, two half-size factorisations (symmetric and antisymmetric
    fields; CHOLMOD when scikit-sparse is installed, its symbolic analysis kept by the
    :class:`Parameterisation` across steps) per coordinate block precondition CG from the first
    solve; they are made again with the current weights when CG has become slow
    (:data:`REFACTOR_AFTER`).
    """

    def __init__(self, blocks: list[tuple], param: Parameterisation) -> None:
        self.blocks = blocks
        self.param = param
        self.factors: list = [None] * len(blocks)
        #: CG steps of each block's last solve, and of its first solve after its last factorisation
        self.cg_its = [0] * len(blocks)
        self.cg_fresh = [0] * len(blocks)
        #: factorisations made per block (the first one included)
        self.refactorised = [0] * len(blocks)
        #: relative residual of the CG solves; the step's own stopping test (eps) is coarser
        self.cg_tol = 1e-4

    def solve(self, w: NDArray, target: NDArray, p0: NDArray) -> NDArray:
        par = self.param
        rhs = target - w[:, None] * par.v
        out = np.empty_like(p0)
        for j, block in enumerate(self.blocks):
            cols, reg = block[0], block[1]

            def a(x: NDArray, reg: Any = reg) -> NDArray:  # (reg + diag(w)) x without forming it
                return reg @ x + w[:, None] * x

            if len(block) == 3:
                # symmetric morphing: the regulariser is block-diagonal in the symmetric /
                # antisymmetric basis, and so is the whole matrix when the weights are
                # mirror-symmetric. Factorise the two half-size blocks once per step with the
                # left-right averaged weights; CG on the true system absorbs the difference.
                # Made again with the current weights when CG has become slow: more than
                # REFACTOR_AFTER steps, and more than half again the steps of the first solve after
                # the last factorisation (weights that stay one-sided precondition no better
                # when factorised again)
                fresh = self.factors[j] is None or self.cg_its[j] > max(REFACTOR_AFTER, 1.5 * self.cg_fresh[j])
                if fresh:
                    assert par.topology is not None  # bases exist only with a topology
                    wbar = 0.5 * (w + w[par.topology.mirror])
                    abar = reg + sp.diags(wbar)
                    self.factors[j] = [(q, par.half_factor(j, k, q.T @ abar @ q)) for k, q in enumerate(block[2])]
                    self.refactorised[j] += 1
                parts = self.factors[j]

                def precond(r: NDArray, parts: list[tuple[Any, Any]] = parts) -> NDArray:
                    return sum(q @ solve(np.ascontiguousarray(q.T @ r)) for q, solve in parts)

                out[:, cols], self.cg_its[j] = pcg_counted(a, rhs[:, cols], p0[:, cols], precond, self.cg_tol)
                if fresh:
                    self.cg_fresh[j] = self.cg_its[j]
                continue
            if self.factors[j] is None:
                self.factors[j] = factorise(reg + sp.diags(w))
                out[:, cols] = self.factors[j].solve(np.ascontiguousarray(rhs[:, cols]))
            else:
                out[:, cols] = pcg(a, rhs[:, cols], p0[:, cols], self.factors[j].solve, self.cg_tol)
        return out
