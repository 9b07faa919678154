"""CHOLMOD factorisations of SPD matrices that share one sparsity pattern (scikit-sparse, optional).

The fill-reducing ordering (METIS, else AMD) and the symbolic analysis are made once per pattern;
each :meth:`CholmodPattern.factor` is then numeric only. Used by the per-mesh Laplacian
symmetrisation (:mod:`symfactor_core.symmetrise`) and the shape prior's off-model field
(:mod:`symfactor_core.correspondence.solver`). scikit-sparse is imported on first use, so that
importing this module costs nothing.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["have_cholmod", "CholmodPattern"]


@lru_cache(maxsize=1)
def _analyze() -> Any:
    """scikit-sparse's ``cholmod.analyze``, or None when it is not installed (or does not load)."""
    try:  # optional accelerator (the extra "fast"; scripts/setup.sh tries it)
        from sksparse.cholmod import analyze
    except Exception:  # pragma: no cover - depends on the machine
        return None
    return analyze


def have_cholmod() -> bool:
    """Whether scikit-sparse's CHOLMOD can be used here."""
    return _analyze() is not None


class CholmodPattern:
    """Numeric CHOLMOD factorisations of SPD matrices with one (cached) symbolic analysis.

    A matrix with another sparsity pattern than the last one is analysed again.
    """

    def __init__(self) -> None:
        self._analysis: Any = None  # a sksparse.cholmod Factor (untyped)
        self._pattern: tuple[NDArray, NDArray] | None = None

    def factor(self, a: Any) -> Any:
        """The factor (callable: ``b -> a^-1 b``) of ``a``, a scipy CSC matrix with sorted indices.

        Raises
        ------
        RuntimeError
            scikit-sparse is not installed (check :func:`have_cholmod` first).
        sksparse.cholmod.CholmodNotPositiveDefiniteError
            ``a`` is not positive definite.
        """
        analyze = _analyze()
        if analyze is None:
            raise RuntimeError("scikit-sparse (CHOLMOD) is not installed")
        same = (self._pattern is not None
                and self._pattern[0].shape == a.indptr.shape and self._pattern[1].shape == a.indices.shape
                and np.array_equal(self._pattern[0], a.indptr) and np.array_equal(self._pattern[1], a.indices))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # CHOLMOD's notice that it converts to its own format
            if not same:
                try:  # METIS orders these bi-Laplacian and field matrices with ~15 % less fill
                    self._analysis = analyze(a, mode="simplicial", ordering_method="metis")
                except Exception:  # CHOLMOD built without METIS
                    self._analysis = analyze(a, mode="simplicial", ordering_method="amd")
                self._pattern = (a.indptr.copy(), a.indices.copy())
            return self._analysis.cholesky(a)
