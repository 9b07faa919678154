"""Dense eigen-decompositions of small (K x K) matrices, run on one BLAS thread.

LAPACK's symmetric eigensolvers on matrices of a few hundred to a few thousand rows gain little
from OpenBLAS threads and lose a lot when the other core is busy: on this project's 2-core
machines ``numpy.linalg.eigh`` of a 1212 x 1212 Gram matrix took 0.3 s on one thread and
2.5 to 10 s on two while another process ran. Large matrix products keep every thread.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread", "eigh", "eigh_many"]


@lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    """One controller, made on first use (it inspects the loaded BLAS libraries)."""
    return ThreadpoolController()


@contextmanager
def one_blas_thread():
    """Limit BLAS/LAPACK to one thread inside the block (cheap: about 10 µs).

    Enter it from the main thread: the Python threads :func:`eigh_many` starts inside it run
    their LAPACK calls on one BLAS thread each.
    """
    with _controller().limit(limits=1, user_api="blas"):
        yield


def eigh_many(matrices: Sequence[NDArray[np.float64]]) -> list[tuple[NDArray, NDArray]]:
    """:func:`eigh` of several symmetric matrices at once, each on its own core.

    LAPACK releases the GIL, so the decompositions run in Python threads, each on one BLAS
    thread (two 1212 x 1212 Gram matrices: 0.34 s against 0.67 s one after the other on a
    2-core machine). Results are those of :func:`eigh` bit for bit.

    Parameters
    ----------
    matrices : sequence of (n_i, n_i) float

    Returns
    -------
    list of (eigenvalues ascending (n_i,), eigenvectors (n_i, n_i))
    """
    if len(matrices) <= 1 or (os.cpu_count() or 1) < 2:
        return [eigh(a) for a in matrices]
    with one_blas_thread(), ThreadPoolExecutor(max_workers=min(len(matrices), os.cpu_count() or 1)) as pool:
        return list(pool.map(np.linalg.eigh, matrices))


def eigh(a: NDArray[np.float64], subset_by_index: list[int] | None = None) -> tuple[NDArray, NDArray]:
    """Eigenvalues (ascending) and eigenvectors of a symmetric matrix, on one BLAS thread.

    Parameters
    ----------
    a : (n, n) float
    subset_by_index : [lo, hi], optional
        Only the eigenpairs lo..hi (ascending order, inclusive), LAPACK's MRRR driver.
    """
    with one_blas_thread():
        if subset_by_index is None:
            return np.linalg.eigh(a)
        from scipy.linalg import eigh as sp_eigh  # here: the viewer's start needs this module, not scipy

        return sp_eigh(a, subset_by_index=subset_by_index, driver="evr")
