"""Argument types shared by the commands of the core and of the app (``argparse`` ``type=``)."""

from __future__ import annotations

import argparse
import math

__all__ = ["non_negative_number", "add_plane_argument", "DEFAULT_PLANE", "PLANE_CHOICES"]


def non_negative_number(text: str) -> float:
    """A finite number >= 0 (NaN and inf refused), for options such as ``--off-model-stiffness``
    and ``compare-images --tolerance``."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(val) and val >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return val


#: Symmetry-plane fits the ``build``, ``symmetrise`` and ``render`` commands offer
#: (:func:`symfactor_core.alignment.fit_symmetry_plane`).
PLANE_CHOICES = ("robust", "midpoints", "eq3")

#: Their default. Measured by ``python3 bench/bench_symmetry_plane.py`` (issue 13) on heads with
#: directional + fluctuating asymmetry and a one-sided 10 mm flattening (100 heads, true plane
#: known): median / max error 0.30 / 0.65 degrees for ``robust``, 0.58 / 1.87 for ``eq3`` and
#: 0.80 / 2.36 for ``midpoints``, at about 10, 1 and 1 ms per head (a few ms each when a build
#: fits them together). A plane tilted by a one-sided deformity tilts every asymmetry measured
#: from it, so the robust fit is worth its cost; ``midpoints`` is the paper's §5.2 fit (and the API's default).
DEFAULT_PLANE = "robust"


def add_plane_argument(parser: argparse.ArgumentParser, where: str = "") -> None:
    """``--plane robust|midpoints|eq3`` (default :data:`DEFAULT_PLANE`); ``where`` adds to the help
    which of the command's outputs use it (e.g. ``render``'s contour and compare views)."""
    parser.add_argument(
        "--plane", choices=PLANE_CHOICES, default=DEFAULT_PLANE,
        help="how each mesh's symmetry plane is fitted (§5.2)" + (f" {where}" if where else "") + ": 'robust' "
             "(default) reweights the left-right pairs so that a one-sided deformity does not tilt the plane "
             "(0.30 degrees median error against 0.80 for 'midpoints' on asymmetric heads, a few ms per mesh); "
             "'midpoints' is the paper's fit to the pair midpoints, 'eq3' the exact minimiser of eq. (3)")
