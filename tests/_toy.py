"""A toy symmetric topology and random symmetric / asymmetric shapes on it, shared by the
fitting and evaluation tests (the fixture ``small_topology`` is in conftest.py)."""

from __future__ import annotations

import numpy as np

from symfactor_core.topology import SymmetricTopology


def symmetric_base(top: SymmetricTopology, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) exactly symmetric shape, mm, left vertices at x >= 5."""
    v = rng.normal(scale=30.0, size=(top.n_vertices, 3))
    v[top.left, 0] = np.abs(v[top.left, 0]) + 5.0
    return top.symmetric_part(v)


def sym_modes(top: SymmetricTopology, rng: np.random.Generator, k: int) -> np.ndarray:
    """(k, N, 3) random symmetric displacements."""
    return top.symmetric_part(rng.normal(size=(k, top.n_vertices, 3)))


def asym_modes(top: SymmetricTopology, rng: np.random.Generator, k: int) -> np.ndarray:
    """(k, N, 3) random asymmetric displacements."""
    return top.asymmetric_part(rng.normal(size=(k, top.n_vertices, 3)))
