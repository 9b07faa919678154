"""Shared fixtures: the shipped datasets, their topologies and a seeded RNG."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from symfactor_core.topology import SymmetricTopology

# Property-based (fuzz) tests: a short default run in the suite, a long one on request with
# `python3 -m pytest -m fuzz --hypothesis-profile=long` (docs/reliability.md). Tests do not set
# max_examples themselves, so the profile decides.
_FUZZ_CHECKS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture]
settings.register_profile("default", max_examples=40, deadline=None, suppress_health_check=_FUZZ_CHECKS)
settings.register_profile("long", max_examples=2500, deadline=None, suppress_health_check=_FUZZ_CHECKS)
settings.load_profile(os.environ.get("SYMFACTOR_HYPOTHESIS_PROFILE", "default"))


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


@pytest.fixture(scope="session")
def head():
    """The shipped ``ict_head`` dataset (HeadDataset; read-only by convention)."""
    from symfactor_core.datasets import load_dataset

    return load_dataset("ict_head")


@pytest.fixture(scope="session")
def template(head):
    """The ict_head neutral made exactly symmetric (it is symmetric to 0.05 mm as shipped), (N, 3) mm."""
    return head.topology.symmetric_part(head.vertices)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def small_topology() -> SymmetricTopology:
    """12 pairs + 4 midline vertices (N = 28)."""
    pairs = np.stack([np.arange(12), np.arange(12, 24)], axis=1)
    return SymmetricTopology.from_pairs(pairs, 28, np.arange(24, 28))


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Built defaults (reference population, shape prior) go to a temporary cache, never the user's."""
    old = os.environ.get("SYMFACTOR_CACHE_DIR")
    os.environ["SYMFACTOR_CACHE_DIR"] = str(tmp_path_factory.mktemp("symfactor-cache"))
    yield
    if old is None:
        os.environ.pop("SYMFACTOR_CACHE_DIR", None)
    else:
        os.environ["SYMFACTOR_CACHE_DIR"] = old
