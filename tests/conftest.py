"""Shared fixtures: the shipped datasets, their topologies and a seeded RNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from symfactor_core.topology import SymmetricTopology

DATA = Path(__file__).resolve().parents[1] / "resources" / "data"


@pytest.fixture(scope="session")
def ict_npz():
    """The raw arrays of resources/data/ict_head.npz (read-only dict of arrays)."""
    with np.load(DATA / "ict_head.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="session")
def ict_topology(ict_npz) -> SymmetricTopology:
    return SymmetricTopology.from_pairs(ict_npz["pairs"], len(ict_npz["vertices"]), ict_npz["midline"])


@pytest.fixture(scope="session")
def ict_faces(ict_npz) -> np.ndarray:
    return ict_npz["triangles"].astype(np.int64)


@pytest.fixture(scope="session")
def makehuman_npz():
    with np.load(DATA / "makehuman_head.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
