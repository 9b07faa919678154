"""The off-model field's floor (issue 16): per scan, does the head need the free field?

Ground truth: subjects made of a shape prior's own modes (so the model expresses them exactly)
plus shape no model contains: a 10 mm one-sided occipital flattening (a local deformity) or
5 mm (area-weighted RMS) of smooth bumps along the normals (a head off the model everywhere).
Each is scanned to another topology (about 20k vertices, 0.2 mm noise, 3 holes, random pose,
landmarks clicked with 1.5 mm SD noise), so the true position of every template vertex, and the
true mean asymmetry, are known. The free field (``prior_field_floor_mm=0``, the default before
the floor) runs on the same scans, so each test can fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.asymmetry import asymmetry_map
from symfactor_core.correspondence import ShapePrior, morph_template
from symfactor_core.perturb import normal_bump_field, occipital_flattening
from symfactor_core.synthetic import make_raw_scan

FREE = dict(prior_field_floor_mm=0.0)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def prior(head, template):
    """30 modes of the template's correspondence (every third the raw, asymmetric identity mode)."""
    modes = head.extra["identity_modes"].astype(np.float64)[:30]
    basis = np.stack([head.topology.symmetric_part(m) if k % 3 else m for k, m in enumerate(modes)])
    return ShapePrior(mean=template, basis=basis)


@pytest.fixture(scope="module")
def in_span(prior):
    """A subject the prior expresses exactly, (N, 3) mm."""
    c = np.random.default_rng(3).normal(size=prior.n_modes)
    return prior.mean + np.tensordot(c, prior.basis, axes=1)


def _morph(head, template, prior, true, seed, **kw):
    s = make_raw_scan(true, head.faces, seed=seed, max_edge_mm=6.0, noise_mm=0.2,
                      landmarks=head.landmarks, landmark_noise_mm=1.5)
    res = morph_template(template, head.faces, head.topology, s.vertices, s.faces,
                         head.landmarks, s.landmarks, shape_prior=prior, **kw)
    return res, s


def _err(res, s):
    return np.linalg.norm(res.vertices - s.true_vertices, axis=1)


def test_floor_reads_a_flattened_head_without_bias(head, template, prior, in_span):
    """A head the model expresses, with a 10 mm right occipital flattening it cannot.

    The floor holds the field to zero where the model explains the scan and leaves the dent to
    it. Measured: mean asymmetry -0.1 % (free field -2.3 %; true mean 2.0 mm), correspondence
    median 0.14 mm (free 0.35), 98 % of the planted displacement recovered (free 97 %).
    """
    flat = occipital_flattening(in_span, head.faces, 10.0, side="right")
    true = in_span + flat
    floor, s = _morph(head, template, prior, true, seed=21)
    free, _ = _morph(head, template, prior, true, seed=21, **FREE)
    truth = float(asymmetry_map(s.true_vertices, head.topology).mean())
    assert truth > 0.5  # mm: a clearly asymmetric head
    bias = float(asymmetry_map(floor.vertices, head.topology).mean()) / truth - 1.0
    assert abs(bias) < 0.05, bias
    # the floor is what gives the position: the free field takes smooth shape from the modes
    assert np.median(_err(floor, s)) < 0.75 * np.median(_err(free, s)), (np.median(_err(floor, s)),
                                                                          np.median(_err(free, s)))
    # the dent itself is followed, not pulled back towards the model: along the true normals,
    # the morph's displacement from the unflattened head over the dent, against the planted one
    patch = np.linalg.norm(flat, axis=1) > 2.0
    x_c = (floor.vertices - s.translation) @ s.rotation  # back to the head's own frame
    t_c = (s.true_vertices - s.translation) @ s.rotation
    got = np.sum((x_c - in_span)[patch] * flat[patch]) / np.sum((t_c - in_span)[patch] * flat[patch])
    assert got > 0.9, got


def test_floor_test_keeps_the_free_field_for_a_head_off_the_model(head, template, prior, in_span):
    """5 mm of smooth bumps everywhere: the floor's fit matches the scan worse, so the free
    field's fit is kept (the same vertices as with the floor off), which is the better one here.

    Measured on the smooth bump field (since 2026-12-18): the floor's fit forced (tolerance 10,
    so always kept) 0.90 mm median against 0.56 mm; mean asymmetry -28 % against -8 % (20k-vertex
    scan, 30-mode prior). On the earlier, dented field: 1.24 against 0.64 mm, -31 against -9 %.
    """
    true = in_span + normal_bump_field(in_span, head.faces, 5.0, rng=5)
    floor, s = _morph(head, template, prior, true, seed=17)
    free, _ = _morph(head, template, prior, true, seed=17, **FREE)
    np.testing.assert_allclose(floor.vertices, free.vertices, atol=1e-9)
    forced, _ = _morph(head, template, prior, true, seed=17, prior_field_tolerance=10.0)
    assert np.median(_err(forced, s)) > 1.2 * np.median(_err(free, s)), (np.median(_err(forced, s)),
                                                                          np.median(_err(free, s)))
