"""Symmetry plane of a raw scan without correspondence: trimmed point-to-plane mirror ICP.

Ground truth: generated ICT heads (exactly symmetric about the canonical x = 0), remeshed to
an irregular ~20k-vertex topology with 0.2 mm noise along the normals, 3 holes and a random
pose (``make_raw_scan``); the true normal in the scan frame is ``rotation @ e_x``.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.datasets import load_dataset
from symfactor_core.errors import MeshInputError
from symfactor_core.perturb import occipital_flattening
from symfactor_core.scan_plane import fit_scan_symmetry_plane
from symfactor_core.synthetic import generate_ict_population, make_raw_scan


def _error_deg(fit, scan):
    return float(np.degrees(np.arccos(min(1.0, abs(fit.plane.normal @ (scan.rotation @ [1.0, 0, 0]))))))


@pytest.fixture(scope="module")
def faces():
    return load_dataset("ict_head").faces


@pytest.mark.parametrize("depth_mm", [0.0, 10.0])
def test_scan_plane_is_the_true_plane_despite_holes_noise_and_a_deformity(faces, depth_mm):
    """Measured: 0.002-0.012 degrees on symmetric heads, 0.004-0.007 with a 10 mm one-sided
    flattening (trim 0.7); with every match kept (trim 1) the flattening tilts it by 0.14-0.21."""
    pop = generate_ict_population(4, seed=303, pose=False)
    errs, untrimmed = [], []
    for k in range(4):
        head = pop.symmetric[k]
        if depth_mm:
            head = head + occipital_flattening(head, faces, depth_mm, side="right")
        scan = make_raw_scan(head, faces, seed=50 + k, max_edge_mm=6.0, noise_mm=0.2)
        fit = fit_scan_symmetry_plane(scan.vertices, scan.faces)
        errs.append(_error_deg(fit, scan))
        assert fit.plane.normal[0] > 0                        # signed to the input's +x side
        assert fit.trimmed_rms_mm < 0.5                       # the matches are on the surface: noise level
        if depth_mm:
            untrimmed.append(_error_deg(fit_scan_symmetry_plane(scan.vertices, scan.faces, trim=1.0), scan))
    assert max(errs) < 0.05, errs
    if depth_mm:
        assert min(untrimmed) > 0.05, untrimmed                # trimming is what removes the deformity's pull


def test_scan_plane_bad_input(faces):
    with pytest.raises(MeshInputError, match="at least 10"):
        fit_scan_symmetry_plane(np.eye(3), [[0, 1, 2]])
    pop = generate_ict_population(1, seed=1, pose=False)
    with pytest.raises(MeshInputError, match="trim"):
        fit_scan_symmetry_plane(pop.symmetric[0], faces, trim=0.0)
