"""Limits on what symfactor reads, stated once.

Every reader checks the sizes a file *declares* (header counts, array shapes) against these
limits and against the file's own size before it allocates anything, so a small damaged or
hostile file cannot make symfactor allocate gigabytes or run for minutes.

Each limit can be changed for one run with an environment variable of the same name prefixed
``SYMFACTOR_`` (for example ``SYMFACTOR_MAX_VERTICES=50000000``); :func:`limit` reads it. The
value must be a plain positive number (``50000000``, ``5e7``; a whole number for the counts)
no larger than the limit's hard ceiling: anything else (``abc``, ``nan``, ``-5``, ``0``,
``1e300``) raises :class:`LimitError` naming the variable, rather than being ignored.

=====================  ===========  ==============  ==========================================
name                   default      ceiling         what
=====================  ===========  ==============  ==========================================
``MAX_VERTICES``       20,000,000   1,000,000,000   vertices of one mesh (a 130k-vertex scan is
                                                    0.65 % of the default)
``MAX_FACES``          40,000,000   2,000,000,000   triangles of one mesh (after polygons are
                                                    split)
``MAX_COORDINATE_MM``  1e6          1e9             largest absolute coordinate, mm (1 km:
                                                    anything larger is not a head in mm; at
                                                    1e9 squares of sums still fit a float64
                                                    solver comfortably)
``MAX_LANDMARKS``      100,000      10,000,000      rows of a landmark file (a head has tens
                                                    to hundreds)
``MAX_FILE_BYTES``     8 GiB        1 TiB           bytes read from any one input file
=====================  ===========  ==============  ==========================================

The ceilings keep every count within what numpy's int64 indexing and the readers' memory
checks can bear, and every coordinate far from float64 overflow in the solvers.
"""

from __future__ import annotations

import math
import os
import re

from .errors import MeshInputError

__all__ = [
    "MAX_VERTICES", "MAX_FACES", "MAX_COORDINATE_MM", "MAX_LANDMARKS", "MAX_FILE_BYTES",
    "CEILINGS", "LimitError", "limit",
]

MAX_VERTICES = 20_000_000
MAX_FACES = 40_000_000
MAX_COORDINATE_MM = 1e6
MAX_LANDMARKS = 100_000
MAX_FILE_BYTES = 8 << 30

_DEFAULTS = {
    "MAX_VERTICES": MAX_VERTICES,
    "MAX_FACES": MAX_FACES,
    "MAX_COORDINATE_MM": MAX_COORDINATE_MM,
    "MAX_LANDMARKS": MAX_LANDMARKS,
    "MAX_FILE_BYTES": MAX_FILE_BYTES,
}


#: Hard ceilings: no environment value may set a limit above these.
CEILINGS = {
    "MAX_VERTICES": 1_000_000_000,
    "MAX_FACES": 2_000_000_000,
    "MAX_COORDINATE_MM": 1e9,
    "MAX_LANDMARKS": 10_000_000,
    "MAX_FILE_BYTES": 1 << 40,
}

_NUMBER = re.compile(r"[0-9]+(\.[0-9]*)?([eE][+-]?[0-9]+)?|\.[0-9]+([eE][+-]?[0-9]+)?")


class LimitError(MeshInputError):
    """A ``SYMFACTOR_*`` limit variable holds a value that is not a usable limit."""


def _parse(name: str, text: str) -> float:
    """The value of ``SYMFACTOR_<name>`` = ``text``, checked, as a float.

    Parameters
    ----------
    name : str
        The limit's name (``MAX_VERTICES`` ...).
    text : str
        The environment value.

    Returns
    -------
    float
        A positive finite value no larger than the ceiling (whole for count limits).

    Raises
    ------
    LimitError
        Naming the variable and what it must be.
    """
    whole = isinstance(_DEFAULTS[name], int)
    ceiling = CEILINGS[name]
    if whole:
        want = f"SYMFACTOR_{name} must be a whole number from 1 to {ceiling:,}"
    else:
        want = f"SYMFACTOR_{name} must be a number above 0 and at most {ceiling:g}"
    stripped = text.strip()
    if not _NUMBER.fullmatch(stripped):
        raise LimitError(f"{want}, got {stripped[:40]!r}")
    value = float(stripped)
    if not math.isfinite(value) or value <= 0 or (whole and (value != int(value) or value < 1)):
        raise LimitError(f"{want}, got {stripped[:40]!r}")
    if value > ceiling:
        raise LimitError(f"{want} (its hard ceiling), got {stripped[:40]!r}")
    return value


def limit(name: str) -> float:
    """The limit ``name`` in force: ``SYMFACTOR_<name>`` from the environment, else the default.

    Parameters
    ----------
    name : str
        One of ``MAX_VERTICES``, ``MAX_FACES``, ``MAX_COORDINATE_MM``, ``MAX_LANDMARKS``,
        ``MAX_FILE_BYTES``.

    Returns
    -------
    int or float
        The same type as the default.

    Raises
    ------
    LimitError
        If the variable is set but is not a plain positive number within the ceiling
        (:data:`CEILINGS`); an empty variable counts as unset.
    """
    default = _DEFAULTS[name]
    text = os.environ.get(f"SYMFACTOR_{name}")
    if text is None or not text.strip():
        return default
    value = _parse(name, text)
    return int(value) if isinstance(default, int) else value
