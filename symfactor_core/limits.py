"""Limits on what symfactor reads, stated once.

Every reader checks the sizes a file *declares* (header counts, array shapes) against these
limits and against the file's own size before it allocates anything, so a small damaged or
hostile file cannot make symfactor allocate gigabytes or run for minutes.

Each limit can be raised for one run with an environment variable of the same name prefixed
``SYMFACTOR_`` (for example ``SYMFACTOR_MAX_VERTICES=50000000``); :func:`limit` reads it.

=====================  ===========  ==========================================================
name                   default      what
=====================  ===========  ==========================================================
``MAX_VERTICES``       20,000,000   vertices of one mesh (a 130k-vertex scan is 0.65 % of it)
``MAX_FACES``          40,000,000   triangles of one mesh (after polygons are split)
``MAX_COORDINATE_MM``  1e6          largest absolute coordinate, mm (1 km: anything larger is
                                    not a head in mm, and squares of it overflow the solvers)
``MAX_LANDMARKS``      100,000      rows of a landmark file (a head has tens to hundreds)
``MAX_FILE_BYTES``     8 GiB        bytes read from any one input file
=====================  ===========  ==========================================================
"""

from __future__ import annotations

import os

__all__ = ["MAX_VERTICES", "MAX_FACES", "MAX_COORDINATE_MM", "MAX_LANDMARKS", "MAX_FILE_BYTES", "limit"]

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
        The same type as the default. A malformed or non-positive environment value is
        ignored (the default applies).
    """
    default = _DEFAULTS[name]
    text = os.environ.get(f"SYMFACTOR_{name}")
    if not text:
        return default
    try:
        value = type(default)(float(text)) if isinstance(default, int) else float(text)
    except (ValueError, OverflowError):
        return default
    return value if value > 0 else default
