"""Ground-truth tests of model fitting, partial fitting and half-head completion (§6.2, §6.4)."""

from __future__ import annotations

import numpy as np
import pytest
from _toy import asym_modes, sym_modes, symmetric_base

from symfactor_core import evaluation as ev
from symfactor_core import fitting as fit
from symfactor_core.errors import FittingError, MeshInputError
from symfactor_core.fitting import (
    complete_from_subset,
    fit_linear,
    fit_two_step,
    half_head_mask,
    reconstruct_linear,
)
from symfactor_core.model import PCAModel, SymmetryFactoredModel


@pytest.fixture(scope="module")
def ict_linear(ict_npz):
    """A non-orthonormal linear model: ICT neutral + its first 20 identity modes (1 SD each)."""
    mean = ict_npz["vertices"].astype(np.float64).ravel()
    basis = ict_npz["identity_modes"][:20].astype(np.float64).reshape(20, -1)
    return mean, basis


@pytest.fixture(scope="module")
def heads(ict_npz, ict_topology):
    """30 heads with exact symmetric / antisymmetric parts, mm: (symmetric, asymmetric)."""
    e = ict_npz["identity_mode_asym_energy"]
    modes = ict_npz["identity_modes"].astype(np.float64)
    rng = np.random.default_rng(11)
    sym = ict_npz["vertices"] + np.einsum("kj,jnd->knd", rng.normal(size=(30, 40)), modes[e < 1e-3][:40])
    asym = np.einsum("kj,jnd->knd", rng.normal(size=(30, 20)), modes[e > 0.99][:20])
    return ict_topology.symmetric_part(sym), ict_topology.asymmetric_part(asym)


@pytest.fixture(scope="module")
def sfm(heads, ict_topology):
    sym, asym = heads
    return SymmetryFactoredModel(ict_topology).fit(sym + asym)


def test_fit_linear_recovers_known_coefficients_exactly(ict_linear, rng):
    mean, basis = ict_linear
    b = rng.normal(0, 2.0, size=20)
    target = (mean + b @ basis).reshape(-1, 3)
    np.testing.assert_allclose(fit_linear(mean, basis, target), b, atol=1e-9)
    # a vertex subset (every 7th vertex) still determines the 20 coefficients
    mask = np.zeros(len(target), bool)
    mask[::7] = True
    partial = np.where(mask[:, None], target, np.nan)  # unobserved vertices are never read
    np.testing.assert_allclose(fit_linear(mean, basis, partial, vertex_mask=mask), b, atol=1e-9)
    np.testing.assert_allclose(fit_linear(mean, basis, target, vertex_mask=np.flatnonzero(mask)), b, atol=1e-9)
    # a stack of targets at once
    bb = rng.normal(size=(3, 20))
    stack = (mean + bb @ basis).reshape(3, -1, 3)
    np.testing.assert_allclose(fit_linear(mean, basis, stack), bb, atol=1e-9)
    np.testing.assert_allclose(reconstruct_linear(mean, basis, bb), stack, atol=1e-9)


def test_regularised_fit_is_the_statismo_posterior(ict_linear, rng):
    mean, basis = ict_linear
    lam = np.linspace(4.0, 0.1, 20)
    target = (mean + rng.normal(size=20) @ basis + rng.normal(0, 0.5, size=mean.size)).reshape(-1, 3)
    sigma2 = 0.7
    mask = np.zeros(len(target), bool)
    mask[:2000] = True
    b = fit_linear(mean, basis, target, vertex_mask=mask, regularisation=sigma2, variances=lam)
    # statismo: alpha = (Q^T Q + sigma^2 I)^-1 Q^T (s - mu), Q = U diag(sqrt(lambda)), b = sqrt(lambda) alpha
    cols = np.flatnonzero(np.repeat(mask, 3))
    q = basis[:, cols].T * np.sqrt(lam)
    r = target.ravel()[cols] - mean[cols]
    alpha = np.linalg.solve(q.T @ q + sigma2 * np.eye(20), q.T @ r)
    np.testing.assert_allclose(b, np.sqrt(lam) * alpha, rtol=1e-8, atol=1e-10)
    # strong regularisation pulls the coefficients to the mean (0)
    b_big = fit_linear(mean, basis, target, regularisation=1e12, variances=lam)
    assert np.abs(b_big).max() < 1e-3
    with pytest.raises(FittingError, match="variances"):
        fit_linear(mean, basis, target, regularisation=1.0)


def test_fit_linear_errors(ict_linear):
    mean, basis = ict_linear
    target = mean.reshape(-1, 3).copy()
    with pytest.raises(FittingError, match="ill-posed"):
        fit_linear(mean, basis, target, vertex_mask=np.array([0, 1]))  # 6 values, 20 unknowns
    with pytest.raises(FittingError, match="no vertex"):
        fit_linear(mean, basis, target, vertex_mask=np.zeros(len(target), bool))
    with pytest.raises(FittingError, match="one entry per vertex"):
        fit_linear(mean, basis, target, vertex_mask=np.ones(10, bool))
    with pytest.raises(FittingError, match="outside"):
        fit_linear(mean, basis, target, vertex_mask=np.array([10**6]))
    bad = target.copy()
    bad[5] = np.nan
    with pytest.raises(MeshInputError, match="non-finite"):
        fit_linear(mean, basis, bad)
    with pytest.raises(MeshInputError, match="vertices"):
        fit_linear(mean, basis, target[:100])
    with pytest.raises(FittingError, match="regularisation"):
        fit_linear(mean, basis, target, regularisation=-1.0, variances=np.ones(20))


def test_half_head_mask(ict_topology):
    left = half_head_mask(ict_topology, "left")
    right = half_head_mask(ict_topology, "right")
    assert left.sum() == ict_topology.n_pairs + ict_topology.n_midline
    assert not left[ict_topology.right].any() and left[ict_topology.midline].all()
    np.testing.assert_array_equal(left & right, np.isin(np.arange(ict_topology.n_vertices), ict_topology.midline))
    with pytest.raises(FittingError, match="side"):
        half_head_mask(ict_topology, "top")


def test_full_fit_of_factored_model_recovers_scores(sfm, heads, ict_topology, rng):
    sym, asym = heads
    x = sym[:4] + asym[:4]
    b_true = sfm.transform(x)
    # joint least squares on the non-unit-norm combined basis gives the model's own scores
    np.testing.assert_allclose(sfm.fit_shape(x), b_true, atol=1e-8)
    # with the whole mesh observed the two-step fit equals the joint fit (sym rows _|_ asym rows)
    np.testing.assert_allclose(sfm.fit_partial(x, None), b_true, atol=1e-8)
    np.testing.assert_allclose(sfm.inverse_transform(sfm.fit_shape(x)), x, atol=1e-8)
    # a synthetic subject with known scores in SD units
    sd_s, sd_a = rng.normal(size=sfm.n_sym_), rng.normal(size=sfm.n_asym_)
    subject = sfm.shape_from_sd(sd_s, sd_a)
    b = sfm.fit_shape(subject)
    np.testing.assert_allclose(b[: sfm.n_sym_] / np.sqrt(sfm.variance_sym_), sd_s, atol=1e-7)
    np.testing.assert_allclose(b[sfm.n_sym_:] / np.sqrt(sfm.variance_asym_), sd_a, atol=1e-7)


@pytest.mark.parametrize("side", ["left", "right"])
def test_partial_fit_of_symmetric_subject_from_half_head(sfm, ict_topology, rng, side):
    subject = sfm.shape_from_sd(sd_sym=rng.normal(size=sfm.n_sym_))  # exactly symmetric
    mask = half_head_mask(ict_topology, side)
    observed = np.where(mask[:, None], subject, np.nan)
    b = sfm.fit_partial(observed, mask)
    np.testing.assert_allclose(b[sfm.n_sym_:], 0.0, atol=1e-8)  # no asymmetry invented
    completed = sfm.inverse_transform(b)
    err = np.linalg.norm(completed - subject, axis=1)
    assert err.max() < 1e-8  # mm, on the unseen half too
    np.testing.assert_allclose(complete_from_subset(sfm, observed, mask), completed, atol=1e-12)


def test_two_step_from_half_head_of_a_real_asymmetric_subject(sfm, heads, ict_topology):
    """Step (i) recovers the symmetric shape from one half; (ii) only fits the residual."""
    sym, asym = heads
    subject = sym[0] + asym[0]
    mask = half_head_mask(ict_topology, "left")
    b = sfm.fit_partial(np.where(mask[:, None], subject, np.nan), mask)
    completed = sfm.inverse_transform(b)
    sym_only = sfm.shape_from_parts(b[: sfm.n_sym_])
    # step (i) is the least-squares symmetric fit of the observed half: no other symmetric
    # model shape fits it better (perturbing b_sym only increases the residual)
    def ss(shape):
        return np.sum((shape[mask] - subject[mask]) ** 2)

    for i in range(3):
        for d in (-0.05, 0.05):
            bs = b[: sfm.n_sym_].copy()
            bs[i] += d
            assert ss(sfm.shape_from_parts(bs)) > ss(sym_only)
    # step (ii) adds asymmetry and can only lower the residual on the observed vertices
    assert np.abs(b[sfm.n_sym_:]).max() > 0.1
    assert ss(completed) < ss(sym_only)
    # and it really is two steps: the joint fit of the same half is a different answer
    assert not np.allclose(b[: sfm.n_sym_], sfm.transform(subject)[: sfm.n_sym_], atol=1e-3)


def test_fit_two_step_function_and_pca_fit(ict_linear, heads, rng):
    mean, basis = ict_linear
    bs_true, ba_true = rng.normal(size=12), rng.normal(size=8)
    target = (mean + bs_true @ basis[:12] + ba_true @ basis[12:]).reshape(-1, 3)
    bs, ba = fit_two_step(mean, basis[:12], basis[12:], target)
    # basis blocks not orthogonal: step (i) absorbs part of the asymmetric blocks' effect,
    # step (ii) fits the residual; the total reconstruction is still the least-squares one
    recon = (mean + bs @ basis[:12] + ba @ basis[12:]).reshape(-1, 3)
    joint = reconstruct_linear(mean, basis, fit_linear(mean, basis, target))
    assert np.abs(recon - target).max() >= np.abs(joint - target).max() - 1e-9
    # PCA model: fit_shape of a training mesh = orthogonal projection = transform
    sym, asym = heads
    x = sym + asym
    pca = PCAModel(n_components=10).fit(x)
    np.testing.assert_allclose(pca.fit_shape(x[:3]), pca.transform(x[:3]), atol=1e-8)
    mask = np.zeros(x.shape[1], bool)
    mask[::3] = True
    inside = pca.inverse_transform(rng.normal(size=10) * np.sqrt(pca.explained_variance_))
    np.testing.assert_allclose(complete_from_subset(pca, inside, mask), inside, atol=1e-8)


# ----------------------------------------------------------------------------- §6.4 completion on a ModelBasis
# (moved from test_evaluation.py with the completion functions)



# ----------------------------------------------------------------------------- fitting and completion
def _sf_population(top, rng, K=30, n_sym=5, n_asym=4):
    base = symmetric_base(top, rng)
    ps = sym_modes(top, rng, n_sym) * 4
    pa = asym_modes(top, rng, n_asym)
    sym = base + np.einsum("kj,jnc->knc", rng.normal(size=(K, n_sym)), ps)
    asym = np.einsum("kj,jnc->knc", rng.normal(size=(K, n_asym)), pa)
    return sym, asym, ps, pa, base


def test_symmetric_subject_is_completed_exactly_from_one_side(small_topology, rng):
    top = small_topology
    sym, asym, ps, pa, base = _sf_population(top, rng)
    x = sym + asym
    model = SymmetryFactoredModel(top).fit(x, top.symmetric_part(x))
    new = base + np.einsum("j,jnc->nc", rng.normal(size=5), ps)   # exactly symmetric, in the model span
    obs = half_head_mask(top, "left")
    assert obs.sum() == top.n_pairs + top.n_midline
    np.testing.assert_allclose(fit.complete_by_mirroring(new, top, "left"), new, atol=1e-12)
    basis = fit.symmetry_factored_basis(model, model.n_sym_, model.n_asym_)
    rec = fit.complete_two_step(basis, new[None], obs)[0]
    np.testing.assert_allclose(rec, new, atol=1e-8)


def test_asymmetric_subject_half_completion(small_topology, rng):
    """Mirroring loses real asymmetry; a joint least-squares fit of an in-span subject from one
    side is exact. (The two-step fit of §6.4 is not exact from one side: on half a mesh the
    symmetric modes also explain part of the asymmetry, and step (i) takes that part.)"""
    top = small_topology
    sym, asym, ps, pa, base = _sf_population(top, rng)
    x = sym + asym
    new = base + np.einsum("j,jnc->nc", rng.normal(size=5), ps) + np.einsum("j,jnc->nc", 3 * rng.normal(size=4), pa)
    obs = half_head_mask(top, "left")
    mir = fit.complete_by_mirroring(new, top, "left")
    assert ev.mean_vertex_error(mir, new) > 0.1
    np.testing.assert_allclose(mir[obs], new[obs])        # the observed side is kept
    pca = PCAModel().fit(x)
    np.testing.assert_allclose(fit.complete_partial(fit.pca_basis(pca), new[None], obs)[0], new, atol=1e-8)
    # the two-step fit on the whole mesh is exact: symmetric and antisymmetric modes are orthogonal
    model = SymmetryFactoredModel(top).fit(x, top.symmetric_part(x))
    basis = fit.symmetry_factored_basis(model, model.n_sym_, model.n_asym_)
    np.testing.assert_allclose(fit.complete_two_step(basis, new[None])[0], new, atol=1e-8)
    half = fit.complete_two_step(basis, new[None], obs)[0]
    assert ev.mean_vertex_error(half, new) < ev.mean_vertex_error(mir, new)


def test_fit_shapes_recovers_in_span_subject(small_topology, rng):
    top = small_topology
    sym, asym, *_ = _sf_population(top, rng)
    x = sym + asym
    pca = PCAModel().fit(x[:-1])
    fitted = fit.fit_shapes(fit.pca_basis(pca), x[-1:])
    np.testing.assert_allclose(fitted, x[-1:], atol=1e-8)
    sf = SymmetryFactoredModel(top).fit(x[:-1], top.symmetric_part(x[:-1]))
    basis = fit.symmetry_factored_basis(sf, sf.n_sym_, sf.n_asym_)
    np.testing.assert_allclose(fit.fit_shapes_two_step(basis, x[-1:]), x[-1:], atol=1e-8)



def test_region_completion_on_ict_face(ict_npz, ict_topology, rng):
    """Cranium from the face: the model fit is exact for an in-span subject (ict modes)."""
    modes = ict_npz["identity_modes"][:6].astype(np.float64)
    neutral = ict_npz["vertices"].astype(np.float64)
    x = neutral + np.einsum("kj,jnc->knc", rng.normal(size=(10, 6)), modes)
    pca = PCAModel().fit(x[:-1])
    face = ev.region_mask(ict_npz["region"], ["face", "head_and_neck"], "face")
    rec = fit.complete_partial(fit.pca_basis(pca), x[-1:], face)
    assert ev.per_vertex_error(rec[0], x[-1])[~face].max() < 1e-6



# ----------------------------------------------------------------------------- joint completion
def test_joint_half_completion_is_exact_in_span_and_two_step_is_not(small_topology, rng):
    """The joint least-squares fit of the symmetry-factored model (all b_sym, b_asym at once,
    reported beside the paper's two-step fit) completes an in-span asymmetric subject exactly
    from one side + midline; the two-step fit lets the symmetric modes take the visible
    asymmetry in step (i) and leaves a real error on the hidden side."""
    top = small_topology
    sym, asym, ps, pa, base = _sf_population(top, rng)
    x = sym + asym
    model = SymmetryFactoredModel(top).fit(x, top.symmetric_part(x))
    basis = fit.symmetry_factored_basis(model, model.n_sym_, model.n_asym_)
    new = base + np.einsum("j,jnc->nc", rng.normal(size=5), ps) + np.einsum("j,jnc->nc", 3 * rng.normal(size=4), pa)
    obs = half_head_mask(top, "left")
    joint = fit.complete_partial(basis, new[None], obs)[0]
    np.testing.assert_allclose(joint, new, atol=1e-8)                  # mm
    two = fit.complete_two_step(basis, new[None], obs)[0]
    assert ev.mean_vertex_error(two[~obs], new[~obs]) > 0.05           # mm, a real bias
    np.testing.assert_allclose(two[obs][:, 1:], new[obs][:, 1:], atol=50)  # sanity: same frame



def test_posterior_completion_equals_gaussian_conditioning(small_topology, rng):
    """complete_posterior is the conditional mean of the Gaussian model x = mu + P^T b,
    b ~ N(0, diag(var)), observed with N(0, s2) noise: mu_h + C_ho (C_oo + s2 I)^-1 (x_o - mu_o)
    with C = P^T diag(var) P, computed here independently with the full covariance."""
    top = small_topology
    N = top.n_vertices
    k = 6
    comps = rng.normal(size=(k, 3 * N))
    var = np.array([9.0, 4.0, 2.0, 1.0, 0.5, 0.1])                   # mm^2
    mean = rng.normal(scale=10.0, size=3 * N)
    basis = fit.ModelBasis(mean, comps, var, 0)
    x = rng.normal(scale=10.0, size=(2, N, 3))
    obs = half_head_mask(top, "left")
    cols = np.repeat(obs, 3)
    s2 = 0.7
    C = comps.T @ np.diag(var) @ comps
    r = x.reshape(2, -1)[:, cols] - mean[cols]
    expected = mean + (C[:, cols] @ np.linalg.solve(C[np.ix_(cols, cols)] + s2 * np.eye(cols.sum()), r.T)).T
    got = fit.complete_posterior(basis, x, obs, s2)
    np.testing.assert_allclose(got.reshape(2, -1), expected, atol=1e-8)
    # no noise: the plain least-squares completion
    np.testing.assert_allclose(fit.complete_posterior(basis, x, obs, 0.0), fit.complete_partial(basis, x, obs),
                               atol=1e-8)
    # the unexplained variance of in-span shapes is zero, of shapes off the span positive
    inspan = (mean + rng.normal(size=(3, k)) @ comps).reshape(3, N, 3)
    assert fit.unexplained_variance(basis, inspan) < 1e-20
    assert fit.unexplained_variance(basis, x) > 1.0
    with pytest.raises(FittingError, match="noise variance"):
        fit.complete_posterior(basis, x, obs, -1.0)
