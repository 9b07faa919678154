"""Shipped data loaders (the generated populations are tested in test_synthetic.py)."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.datasets import DATASETS, load_dataset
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
