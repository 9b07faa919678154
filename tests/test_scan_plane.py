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
    """Measured: 0.001-0.007 degrees on symmetric heads, 0.003-0.011 with a 10 mm one-sided
    flattening (trim 0.7, then Tukey weights; 0.002-0.012 and 0.004-0.007 with the trim alone);
    with every match kept and weighted alike (trim 1, no Tukey) the flattening tilts it by
    0.14-0.21; trim 1 then Tukey: 0.003-0.011."""
    pop = generate_ict_population(4, seed=303, pose=False)
    errs, untrimmed, robust_only = [], [], []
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
            untrimmed.append(_error_deg(fit_scan_symmetry_plane(scan.vertices, scan.faces, trim=1.0, tukey_c=None),
                                        scan))
            robust_only.append(_error_deg(fit_scan_symmetry_plane(scan.vertices, scan.faces, trim=1.0), scan))
    assert max(errs) < 0.05, errs
    if depth_mm:
        # every match kept and weighted alike, the deformity pulls the plane; the trim, or the
        # Tukey weights after an untrimmed start, remove that pull
        assert min(untrimmed) > 0.05, untrimmed
        assert max(robust_only) < 0.05, robust_only


def test_scan_plane_bad_input(faces):
    with pytest.raises(MeshInputError, match="at least 10"):
        fit_scan_symmetry_plane(np.eye(3), [[0, 1, 2]])
    pop = generate_ict_population(1, seed=1, pose=False)
    with pytest.raises(MeshInputError, match="trim"):
        fit_scan_symmetry_plane(pop.symmetric[0], faces, trim=0.0)


def test_scan_plane_is_found_when_a_head_is_as_wide_as_it_is_tall(faces):
    """A posed head with directional and fluctuating asymmetry whose spread has two nearly equal
    eigenvalues (2350 and 2374 mm^2: its left-right axis is any mix of the two), from the plane
    bench's third population (DA draw 2204, head 0 of seed 1204). The three principal axes alone
    started 31 and 51 degrees off the plane and at the coronal plane, and the fit ended at the
    coronal plane, 90 degrees off (trimmed RMS 3.85 mm, against 0.64 mm at the true plane); the
    six half-way starts find it: 0.7 degrees from x = 0, which the generator's asymmetry allows
    (this head's own mirror plane is not exactly x = 0)."""
    from symfactor_core.synthetic import random_rotations

    pop = generate_ict_population(20, seed=1204, pose=False)
    da = generate_ict_population(1, seed=2204, sym_scale=0.0, pose=False).asymmetric[0]
    rng = np.random.default_rng(3204)
    rot = random_rotations(20, rng, 30.0)[0]
    head = pop.symmetric[0] + pop.asymmetric[0] + da
    head = head + occipital_flattening(head, faces, 10.0, side="right")
    posed = head @ rot.T + rng.uniform(-50, 50, 3)
    fit = fit_scan_symmetry_plane(posed, faces)
    err = float(np.degrees(np.arccos(min(1.0, abs(fit.plane.normal @ rot[:, 0])))))
    assert err < 2.0, err
    assert fit.trimmed_rms_mm < 1.0
