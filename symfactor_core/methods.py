"""Names, labels and defaults of the symmetrisation methods (§5.3), without the solver.

:mod:`symfactor_core.symmetrise` re-exports everything here. This module imports numpy only, so
that the viewer's start (which lists the methods in its panels) does not import scipy's sparse
solvers before its first frame.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .errors import MeshInputError

__all__ = ["Method", "LaplacianKind", "Backend", "METHODS", "DEFAULT_METHOD", "METHOD_LABELS",
           "DEFAULT_WEIGHT", "resolved_weight"]

#: The accepted ``method``, ``laplacian`` and ``backend`` values, as types.
Method = Literal["euclidean", "laplacian", "regularised"]
LaplacianKind = Literal["per_mesh", "template"]
Backend = Literal["auto", "cholmod", "scipy"]

METHODS = ("euclidean", "laplacian", "regularised")
#: The default operator: the closest exactly symmetric mesh (left-right average), whose distance
#: map is the asymmetry itself. The pure Laplacian drifts many mm on open meshes (neck, mouth and
#: eye boundaries; 12 mm mean on a demo head against 0.8 mm).
DEFAULT_METHOD: Method = "euclidean"
#: What each method is, as command-line help, the viewer and captions say it.
METHOD_LABELS = {
    "euclidean": "Euclidean (left-right average; default)",
    "laplacian": "Laplacian (bending only; drifts many mm on open meshes)",
    "regularised": "Regularised (Laplacian + Euclidean term)",
}

#: Default weight w of the identity term of the "regularised" method (dimensionless: the
#: cotangent Laplacian maps mm to mm). Measured, see the module docstring.
DEFAULT_WEIGHT = 1e-3


def resolved_weight(method: str, weight: float | None) -> float | None:
    """The identity weight ``w`` a symmetrisation actually uses, resolved once.

    Parameters
    ----------
    method : {"euclidean", "laplacian", "regularised"}
    weight : float or None
        What the caller asked for (None: the default).

    Returns
    -------
    float or None
        ``weight`` or :data:`DEFAULT_WEIGHT` for the regularised operator; None for the other
        two, which have no identity term.

    Raises
    ------
    MeshInputError
        A weight given for a method that has none, or a weight that is not a positive number.
    """
    if method != "regularised":
        if weight is not None:
            raise MeshInputError(
                f"a regularisation weight applies to the regularised symmetrisation only, not {method!r}"
            )
        return None
    w = DEFAULT_WEIGHT if weight is None else float(weight)
    if not (np.isfinite(w) and w > 0):
        raise MeshInputError(f"the regularisation weight must be a positive number, got {weight}")
    return w
