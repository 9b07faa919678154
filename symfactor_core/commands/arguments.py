"""Argument types shared by the commands of the core and of the app (``argparse`` ``type=``)."""

from __future__ import annotations

import argparse
import math

__all__ = ["non_negative_number"]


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
