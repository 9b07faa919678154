"""Shipped data loaders and the seeded ground-truth populations."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.datasets import (
    AGE_GROUPS,
    DATASETS,
    generate_ict_population,
    generate_makehuman_population,
    load_dataset,
    random_rotations,
)
from symfactor_core.errors import MeshInputError


@pytest.mark.parametrize("name, n", [("ict_head", 11248), ("makehuman_head", 4069), ("meshmonk_faces", 7160)])
def test_load_dataset(name, n):
    d = load_dataset(name)
    assert d.vertices.shape == (n, 3)
    assert d.faces.max() < n and d.faces.shape[1] == 3
    assert d.topology.n_vertices == n
    # the template is symmetric to the precision of the float32 file (< 0.05 mm)
    assert np.abs(d.topology.reflect(d.vertices) - d.vertices).max() < 0.05
    assert np.all(d.vertices[d.topology.left, 0] > 0)


def test_unknown_dataset():
    with pytest.raises(MeshInputError, match="unknown dataset"):
        load_dataset("nope")
    assert len(DATASETS) == 3


def test_random_rotations_are_proper(rng):
    r = random_rotations(50, rng, 30.0)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    # each Euler angle within 30 degrees: the rotation angle is at most sqrt(3) * 30 deg
    angle = np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angle.max() <= np.sqrt(3) * 30 + 1e-9


def test_ict_population_ground_truth():
    pop = generate_ict_population(6, seed=3, noise_mm=0.0)
    top = pop.topology
    assert pop.vertices.shape == (6, 11248, 3)
    for k in range(6):
        assert top.is_symmetric(pop.symmetric[k], atol=1e-9)
        np.testing.assert_allclose(top.reflect(pop.asymmetric[k]), -pop.asymmetric[k], atol=1e-9)
        posed = pop.canonical[k] @ pop.rotations[k].T + pop.translations[k]
        np.testing.assert_allclose(pop.vertices[k], posed, atol=1e-9)
    assert np.abs(pop.translations).max() <= 50.0
    # asymmetry is a small share of the shape variation, as in real heads
    a = np.sqrt(np.mean(np.sum(pop.asymmetric**2, -1)))
    s = np.sqrt(np.mean(np.sum((pop.symmetric - pop.symmetric.mean(0)) ** 2, -1)))
    assert 0.05 < a / s < 0.5


def test_ict_population_is_seeded_and_switchable():
    a = generate_ict_population(2, seed=7)
    b = generate_ict_population(2, seed=7)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    sym_only = generate_ict_population(3, seed=1, asym_scale=0.0, pose=False)
    assert np.abs(sym_only.asymmetric).max() == 0.0
    assert np.abs(sym_only.vertices - sym_only.topology.reflect(sym_only.vertices)).max() < 1e-9
    noisy = generate_ict_population(2, seed=7, noise_mm=0.5)
    d = noisy.vertices - a.vertices
    assert 0.45 < d.std() < 0.55


def test_makehuman_population_labels_and_age_asymmetry():
    pop = generate_makehuman_population(80, seed=0)
    assert pop.labels.shape == (80,)
    assert np.bincount(pop.labels).tolist() == [20, 20, 20, 20]
    assert pop.label_names == tuple(g[0] for g in AGE_GROUPS)
    for g, (_, lo, hi) in enumerate(AGE_GROUPS):
        ages = pop.ages[pop.labels == g]
        assert ages.min() >= lo and ages.max() <= hi
    asym = np.sqrt(np.mean(np.sum(pop.asymmetric**2, -1), -1))
    young, old = asym[pop.labels == 0].mean(), asym[pop.labels == 3].mean()
    assert old > 1.5 * young  # asymmetry grows with age
