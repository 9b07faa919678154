"""Exceptions raised by symfactor.

Every error that bad input can cause is one of these, with a message that says what is
wrong and what to do about it, naming the file where there is one. Catch
:class:`SymfactorError` to catch them all.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "SymfactorError",
    "TopologyError",
    "MeshInputError",
    "ModelFileError",
    "FittingError",
    "LandmarkError",
    "Cancelled",
    "whole_count",
]


class SymfactorError(Exception):
    """Base class of every error symfactor raises on purpose."""


class TopologyError(SymfactorError, ValueError):
    """A symmetric topology (mirror array, pairs, midline) is inconsistent."""


class MeshInputError(SymfactorError, ValueError):
    """A mesh file or array cannot be used.

    Parameters
    ----------
    problem : str
        What is wrong, in words a user can act on.
    path : str or Path, optional
        The file concerned; it is put at the start of the message.
    """

    def __init__(self, problem: str, path: str | os.PathLike[str] | None = None) -> None:
        self.problem = problem
        self.path = None if path is None else Path(path)
        super().__init__(f"{self.path}: {problem}" if self.path is not None else problem)


class ModelFileError(MeshInputError):
    """A model file is missing, damaged, of another format or of an unknown version."""


class LandmarkError(MeshInputError):
    """A landmark file or landmark array cannot be used."""


class FittingError(SymfactorError, ValueError):
    """A model cannot be fitted or evaluated with the data given (too few shapes, bad mask...)."""


class Cancelled(SymfactorError):
    """Long work was cancelled by the caller (a cancel callback returned True)."""



def whole_count(value: object, message: str) -> int:
    """``value`` as an int, when it is a whole number >= 0 (an int, or a float such as 3.0).

    A bool, a fraction (2.5), a negative, NaN or a non-number raises :class:`FittingError` with
    ``message`` followed by ``, got <value>``: the one check behind ``sample(n)``, the ANOVA's
    ``permutations`` and a build's ``n_sym`` / ``n_asym``.
    """
    import numpy as np  # numpy is loaded with the package anyway; not needed by the exceptions above

    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not np.isfinite(value) or int(value) != value or value < 0:
        raise FittingError(f"{message}, got {value!r}")
    return int(value)
