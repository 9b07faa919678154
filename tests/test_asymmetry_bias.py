"""Does a morphed template report a head's asymmetry without bias (issue 16)?

Ground truth: generated ICT heads from a draw no prior here is built from (seed 4242; the
prior's model is of 40 other subjects, seed 777), with asymmetry that no model contains (a
10 mm one-sided occipital flattening; smooth bumps along the normals), scanned to another
topology (about 20k vertices, 0.2 mm noise, 3 holes, random pose, landmarks clicked with 1.5 mm
SD noise). The asymmetry a clinician reads is the mean of ``asymmetry_map`` of the morphed
template; it must come back within 5 % of the same mean of the true head, on average over
three scans of the head (one scan's reading scatters by up to +-12 % with the scan's noise,
holes and landmark clicks), or with a prior, in mean absolute value over two heads. The
previous defaults (antisymmetric stiffness 3, ridge 0.02, no off-model field) run on the same
scans and miss, so the tests can fail. The 60k-vertex figures
are in ``bench/bench_asymmetry.py`` and BENCHMARKS.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.asymmetry import asymmetry_map
from symfactor_core.correspondence import ShapePrior, morph_template
from symfactor_core.perturb import normal_bump_field, occipital_flattening
from symfactor_core.synthetic import generate_ict_population, make_raw_scan

BEFORE = dict(asym_stiffness=3.0, asym_ridge=0.02, prior_field_stiffness=0.0)
PRIOR_BEFORE = dict(BEFORE, prior_iterations=20, prior_stiffness=None)

pytestmark = pytest.mark.slow


def _scan(head, true, seed):
    return make_raw_scan(true, head.faces, seed=seed, max_edge_mm=6.0, noise_mm=0.2,
                         landmarks=head.landmarks, landmark_noise_mm=1.5)


def _relative_bias(head, template, true, seeds, **kw):
    """Mean over scans of (mean asymmetry read / true mean asymmetry - 1), and the true mean (mm)."""
    truth = float(asymmetry_map(true, head.topology).mean())
    out = []
    for seed in seeds:
        s = _scan(head, true, seed)
        x = morph_template(template, head.faces, head.topology, s.vertices, s.faces,
                           head.landmarks, s.landmarks, **kw).vertices
        out.append(float(asymmetry_map(x, head.topology).mean()) / truth - 1.0)
    return float(np.mean(out)), truth


@pytest.mark.parametrize("asym_scale", [1.0, 2.0])
def test_template_only_morph_reads_the_true_mean_asymmetry(head, template, asym_scale):
    """A head with its generated asymmetry (x1 or x2) and a 10 mm right occipital flattening.

    Measured (mean of three scans): x1 +3.1 % (before -9.0 %), x2 -4.9 % (before -20.1 %).
    """
    base = generate_ict_population(1, seed=4242, asym_scale=asym_scale, pose=False).vertices[0]
    true = base + occipital_flattening(base, head.faces, 10.0, side="right")
    seeds = (16, 21, 22)
    bias, truth = _relative_bias(head, template, true, seeds)
    before, _ = _relative_bias(head, template, true, seeds, **BEFORE)
    assert truth > 0.5  # mm: a clearly asymmetric head
    assert abs(bias) < 0.05, (bias, before)
    # the previous default under-reported it: its symmetric term damped real asymmetry
    assert before < -0.05, (bias, before)


@pytest.fixture(scope="module")
def prior(head):
    from symfactor_core.pipeline import build_model

    train = generate_ict_population(40, seed=777)
    return ShapePrior.from_model(build_model(train.vertices, head.topology, faces=head.faces).model)


def test_morph_with_a_prior_reads_the_asymmetry_of_heads_off_the_model(head, template, prior):
    """Two heads with 5 mm (area-weighted RMS) of smooth shape the prior cannot express.

    Measured on the smooth bump field (since 2026-12-18): +0.6 % and -0.8 %, median correspondence
    error 0.95 and 0.93 mm, with the field solved jointly with the model (stiffness 2, 20
    iterations, then the NICP at 0.5 and 0.2); before the field +44.8 % and +9.8 %, 1.92 and
    1.43 mm (the prior pulled the bumps into its modes, and the modes slid the vertices). On the
    earlier, dented field: -2.7 % and +1.6 %, 1.16 and 0.94 mm; alternating field +0.6 % and
    -6.1 %; before the field +49.3 % and -10.0 % (20k-vertex scans; the 60k-vertex bench has the
    position errors over more heads).
    """
    base = generate_ict_population(2, seed=4242, pose=False).vertices[1]
    got, before = [], []
    for rng in (5, 6):
        true = base + normal_bump_field(base, head.faces, 5.0, rng=rng)
        s = _scan(head, true, seed=17)
        truth = float(asymmetry_map(s.true_vertices, head.topology).mean())
        for kw, out in (({}, got), (PRIOR_BEFORE, before)):
            res = morph_template(template, head.faces, head.topology, s.vertices, s.faces,
                                 head.landmarks, s.landmarks, shape_prior=prior, **kw)
            out.append(float(asymmetry_map(res.vertices, head.topology).mean()) / truth - 1.0)
            if kw == {}:  # the report says how far off the model the head is
                assert res.report.shape_prior.off_model_rms_mm > 1.0
    assert np.mean(np.abs(got)) < 0.05, (got, before)
    assert max(np.abs(got)) < 0.08, (got, before)  # neither head far off
    assert np.mean(np.abs(before)) > 0.1, (got, before)
