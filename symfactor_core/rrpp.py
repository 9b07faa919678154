"""Permutation tests for a sequential (type I) linear model by residual randomisation (RRPP).

This is the procedure of geomorph's ``procD.lm`` / RRPP's ``lm.rrpp`` (Collyer & Adams) written
for nested designs given as cumulative design matrices ``X_0 ⊂ X_1 ⊂ ... ⊂ X_m`` on the same
rows (``X_0`` the intercept). Term j adds ``col(X_j) ⊖ col(X_{j-1})``; its sum of squares is
``SS_j = ||(H_j - H_{j-1}) Y||^2`` and the error sum of squares is ``||(I - H_m) Y||^2``.

For each permutation ``perm`` of the rows and each tested term j, the residuals of the
reduced model ``X_{j-1}`` are permuted and added back to its fitted values,
``Y_b = H_{j-1} Y + E_{j-1}[perm]``; the term's statistic ``F_j = (SS_j / df_j) / (SS_d / df_d)``
is recomputed on ``Y_b``, numerator and denominator from the same randomised data
(``d`` a later term or the error). The p-value is the share of the ``n + 1`` statistics
(the observed one included, as geomorph counts) at least as large as the observed one.

Everything is computed on the (R, R) Gram matrix of the rows, never on the (R, D) data:
``SS = trace(Z^T W[perm][:, perm] Z) = <Z Z^T, W[perm][:, perm]>`` with ``W = E E^T`` and
``Z`` an orthonormal basis of the term, so one permutation costs O(R^2) whatever the number
of coordinates D (999 permutations of 200 meshes, R = 400: about 7 s on a loaded 2-core machine).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import FittingError

__all__ = ["orthonormal_basis", "RrppTest", "row_permutations", "rrpp_pvalues"]

#: relative slack when counting permuted statistics ``>=`` the observed one (rounding ties)
TIE_TOLERANCE = 1e-10


def orthonormal_basis(x: ArrayLike, rtol: float = 1e-10) -> NDArray[np.float64]:
    """Orthonormal basis of the column space of ``x``.

    Parameters
    ----------
    x : (R, q) float
    rtol : float
        Singular values below ``rtol`` times the largest are treated as zero.

    Returns
    -------
    (R, r) float64, r = rank of ``x``.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] == 0:
        return np.zeros((a.shape[0], 0))
    u, s, _ = np.linalg.svd(a, full_matrices=False)
    if s.size == 0 or s[0] == 0:
        return np.zeros((a.shape[0], 0))
    return u[:, s > rtol * s[0]]


def _complement_basis(q_small: NDArray[np.float64], x_big: NDArray[np.float64]) -> NDArray[np.float64]:
    """Orthonormal basis of ``col(x_big)`` minus ``col(q_small)`` (q_small orthonormal)."""
    qb = orthonormal_basis(x_big)
    rest = qb - q_small @ (q_small.T @ qb)
    return orthonormal_basis(rest, rtol=1e-8)


@dataclass(frozen=True)
class RrppTest:
    """One F test: term ``term`` (index into the cumulative designs, >= 1) against ``against``.

    ``against`` is a later term's index or ``None`` for the error (the residual of the last
    design). ``df`` and ``df_against`` only scale F; they do not change the p-value.
    """

    term: int
    against: int | None
    df: float = 1.0
    df_against: float = 1.0


def row_permutations(n_rows: int, n: int, seed: int | None) -> NDArray[np.intp]:
    """The ``n`` row permutations used for a given seed, (n, n_rows) int.

    ``rng = numpy.random.default_rng(seed)`` then ``rng.permutation(n_rows)`` n times, in
    order; anyone can regenerate them.
    """
    rng = np.random.default_rng(seed)
    if n <= 0:
        return np.zeros((0, n_rows), dtype=np.intp)
    return np.stack([rng.permutation(n_rows) for _ in range(int(n))])


def rrpp_pvalues(gram: ArrayLike, designs: Sequence[ArrayLike], tests: Sequence[RrppTest],
                 permutations: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Permutation p-values of sequential F tests by residual randomisation.

    Parameters
    ----------
    gram : (R, R) float
        ``Y Y^T`` of the R rows (any units; e.g. mm^2 for coordinates in mm).
    designs : sequence of (R, q_j) float
        Cumulative design matrices, ``designs[0]`` the intercept, each column space containing
        the previous one.
    tests : sequence of RrppTest
    permutations : (B, R) int
        Row permutations (see :func:`row_permutations`); the identity is added as the first.

    Returns
    -------
    f : (B + 1, T) float
        The statistics, row 0 the observed ones.
    p : (T,) float
        ``#{b : F_b >= F_0} / (B + 1)`` over the B + 1 rows (observed included), with a
        relative slack of ``TIE_TOLERANCE`` for rounding.
    """
    g = np.asarray(gram, dtype=np.float64)
    r = g.shape[0]
    if g.shape != (r, r):
        raise FittingError(f"the Gram matrix must be square, got shape {g.shape}")
    perms = np.asarray(permutations, dtype=np.intp).reshape(-1, r)
    qs = [orthonormal_basis(np.asarray(x, dtype=np.float64)) for x in designs]
    terms = [np.zeros((r, 0))] + [_complement_basis(qs[j - 1], np.asarray(designs[j], dtype=np.float64))
                                  for j in range(1, len(qs))]
    q_full = qs[-1]
    allp = np.concatenate([np.arange(r)[None, :], perms])
    f = np.empty((allp.shape[0], len(tests)))
    for t, test in enumerate(tests):
        if not 1 <= test.term < len(qs) or (test.against is not None and not test.term < test.against < len(qs)):
            raise FittingError(f"bad test {test}: the term must be >= 1 and its denominator a later term")
        qr = qs[test.term - 1]
        e = g - qr @ (qr.T @ g)
        w = e - (e @ qr) @ qr.T                      # (I - H_r) G (I - H_r)
        # SS = trace(Z^T W_p Z) = <Z Z^T, W_p>: one elementwise product per permutation
        h = terms[test.term] @ terms[test.term].T
        if test.against is None:
            hd, offset, sign = q_full @ q_full.T, float(np.trace(w)), -1.0
        else:
            hd, offset, sign = terms[test.against] @ terms[test.against].T, 0.0, 1.0
        for b, perm in enumerate(allp):
            wp = w.take(perm, axis=0).take(perm, axis=1)
            # einsum's own loop: BLAS dot is many times slower here on a loaded machine
            ss = float(np.einsum("ij,ij->", h, wp))
            den = offset + sign * float(np.einsum("ij,ij->", hd, wp))
            f[b, t] = (ss / test.df) / (den / test.df_against) if den > 0 else np.inf
    obs = f[0]
    p = np.mean(f >= obs * (1.0 - TIE_TOLERANCE), axis=0)
    return f, p
