"""Ground-truth tests of PCAModel and SymmetryFactoredModel (paper §5.5, eqs. 9-14)."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.errors import FittingError, MeshInputError
from symfactor_core.model import PCAModel, SymmetryFactoredModel
from symfactor_core.topology import SymmetricTopology


@pytest.fixture(scope="module")
def ict_modes(ict_npz):
    """(neutral (N, 3), symmetric modes (74, N, 3), antisymmetric modes (25, N, 3)), mm.

    The shipped modes are symmetric / antisymmetric up to float16 rounding; the population
    below projects them exactly.
    """
    e = ict_npz["identity_mode_asym_energy"]
    modes = ict_npz["identity_modes"].astype(np.float64)
    return ict_npz["vertices"].astype(np.float64), modes[e < 1e-3], modes[e > 0.99]


def population(ict_modes, topo, k, seed, sym_sd=1.0, asym_sd=1.0, n_sym=30, n_asym=15):
    """K heads with known symmetric and antisymmetric parts (mm), unposed."""
    neutral, sym_modes, asym_modes = ict_modes
    rng = np.random.default_rng(seed)
    base = topo.symmetric_part(neutral)
    sym = base + np.einsum("kj,jnd->knd", rng.normal(0, sym_sd, (k, n_sym)), sym_modes[:n_sym])
    sym = topo.symmetric_part(sym)
    asym = np.einsum("kj,jnd->knd", rng.normal(0, asym_sd, (k, n_asym)), asym_modes[:n_asym])
    return sym, topo.asymmetric_part(asym)


@pytest.fixture(scope="module")
def pop(ict_modes, ict_topology):
    return population(ict_modes, ict_topology, 24, seed=3)


@pytest.fixture(scope="module")
def sfm(pop, ict_topology, ict_faces):
    sym, asym = pop
    return SymmetryFactoredModel(ict_topology).fit(sym + asym, faces=ict_faces)


# ---------------------------------------------------------------------- PCA
def test_pca_exact_on_a_known_subspace(rng):
    n, dim = 300, 5
    q, _ = np.linalg.qr(rng.normal(size=(3 * n, dim)))
    mean = rng.normal(0, 50, size=3 * n)
    coef = rng.normal(0, 1, size=(40, dim)) * np.array([30.0, 10.0, 5.0, 2.0, 0.5])
    x = (mean + coef @ q.T).reshape(40, n, 3)
    m = PCAModel().fit(x)
    assert m.n_components_ == dim  # the rank is found: no spurious noise components
    c = m.components_
    np.testing.assert_allclose(c @ c.T, np.eye(dim), atol=1e-10)
    # the components span exactly the true subspace
    np.testing.assert_allclose(q.T - (q.T @ c.T) @ c, 0.0, atol=1e-10)
    np.testing.assert_allclose(m.mean_, x.reshape(40, -1).mean(axis=0), atol=1e-10)
    # variances = eigenvalues of the sample covariance of the true coefficients (ddof=1)
    cov = np.cov(coef.T, ddof=1)
    np.testing.assert_allclose(m.explained_variance_, np.sort(np.linalg.eigvalsh(cov))[::-1], rtol=1e-9)
    assert m.explained_variance_.sum() == pytest.approx(m.total_variance_, rel=1e-12)
    np.testing.assert_allclose(m.explained_variance_ratio_.sum(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(m.inverse_transform(m.transform(x)), x, atol=1e-9)
    assert PCAModel(n_components=2).fit(x).n_components_ == 2


def test_pca_matches_sklearn_and_signs_are_deterministic(rng):
    from sklearn.decomposition import PCA

    x = rng.normal(size=(30, 50, 3)) * np.linspace(0.1, 3, 150).reshape(50, 3)
    m = PCAModel(n_components=10).fit(x)
    ref = PCA(n_components=10, svd_solver="full").fit(x.reshape(30, -1))
    np.testing.assert_allclose(m.explained_variance_, ref.explained_variance_, rtol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(m.components_ * ref.components_, axis=1)), 1.0, atol=1e-9)
    big = np.argmax(np.abs(m.components_), axis=1)
    assert np.all(m.components_[np.arange(10), big] > 0)
    # the mirrored data set (2 mean - x) gives the very same components
    m2 = PCAModel(n_components=10).fit(2 * x.mean(axis=0) - x)
    np.testing.assert_allclose(m2.components_, m.components_, atol=1e-10)


def test_pca_mode_shape_sample_and_errors(rng):
    x = rng.normal(size=(12, 20, 3))
    m = PCAModel().fit(x)
    sd = np.sqrt(m.explained_variance_[1])
    np.testing.assert_allclose(m.mode_shape(1, 2.0).ravel(), m.mean_ + 2.0 * sd * m.components_[1], atol=1e-12)
    np.testing.assert_allclose(m.shape_from_sd([0, 2.0]), m.mode_shape(1, 2.0), atol=1e-12)
    s = m.sample(3, rng=5)
    assert s.shape == (3, 20, 3)
    np.testing.assert_array_equal(s, m.sample(3, rng=5))
    with pytest.raises(FittingError, match="mode 99"):
        m.mode_shape(99, 1.0)
    with pytest.raises(FittingError, match="not fitted"):
        PCAModel().transform(x)
    with pytest.raises(FittingError, match="at least 2"):
        PCAModel().fit(x[:1])
    with pytest.raises(MeshInputError, match="non-finite"):
        bad = x.copy()
        bad[3, 2, 1] = np.inf
        PCAModel().fit(bad)
    with pytest.raises(MeshInputError):
        m.transform(np.zeros((21, 3)))


# ---------------------------------------------------------------------- factored model
def test_factored_model_recovers_the_true_decomposition(sfm, pop, ict_topology):
    sym, asym = pop
    x = sym + asym
    b = sfm.transform(x)
    bs, ba = b[:, : sfm.n_sym_], b[:, sfm.n_sym_:]
    # the symmetric model reproduces each true symmetric shape, the asymmetric the displacement
    np.testing.assert_allclose(sfm.shape_from_parts(bs), sym, atol=1e-8)
    np.testing.assert_allclose(sfm.shape_from_parts(bs, ba) - sfm.shape_from_parts(bs), asym, atol=1e-8)
    np.testing.assert_allclose(sfm.inverse_transform(b), x, atol=1e-8)
    # ranks: 30 symmetric generators (23 = K - 1 at most), 15 antisymmetric (all found)
    assert sfm.n_sym_ == 23 and sfm.n_asym_ == 15
    # eq. (13): mean_ = T mean_sym_ = mean of the symmetric parts
    np.testing.assert_allclose(sfm.mean_.reshape(-1, 3), sym.mean(axis=0), atol=1e-9)
    # asymmetric model is uncentred: its variance is the second moment, sum b^2 / (K - 1)
    np.testing.assert_allclose(sfm.variance_asym_, np.sum(ba**2, axis=0) / (len(x) - 1), rtol=1e-9)
    np.testing.assert_allclose(sfm.variance_sym_, np.var(bs, axis=0, ddof=1), rtol=1e-9)
    np.testing.assert_allclose(bs.mean(axis=0), 0.0, atol=1e-8)


def test_combined_basis_eq14_norms_and_orthogonality(sfm, ict_topology):
    c = sfm.components_
    ks = sfm.n_sym_
    assert c.shape == (ks + sfm.n_asym_, 3 * ict_topology.n_vertices)
    np.testing.assert_array_equal(c[:ks], ict_topology.expand_basis(sfm.components_sym_))
    np.testing.assert_array_equal(c[ks:], sfm.components_asym_)
    # reduced sym components orthonormal; their T images have norm^2 = sum(w p^2) in [1, 2]
    ps = sfm.components_sym_
    np.testing.assert_allclose(ps @ ps.T, np.eye(ks), atol=1e-10)
    norm2 = np.sum(c[:ks] ** 2, axis=1)
    np.testing.assert_allclose(norm2, ps**2 @ ict_topology.reduced_weights(), rtol=1e-12)
    assert np.all((norm2 > 1) & (norm2 <= 2))
    pa = sfm.components_asym_
    np.testing.assert_allclose(pa @ pa.T, np.eye(sfm.n_asym_), atol=1e-10)
    # symmetric rows are orthogonal to antisymmetric rows (Euclidean symmetrisation)
    assert np.abs(c[:ks] @ pa.T).max() < 1e-9


def test_reduced_and_full_variance_are_consistent(sfm, pop, ict_topology):
    sym, asym = pop
    k = len(sym)
    # full-space variance of the symmetric parts = sum_i variance_sym_i ||T p_i||^2
    full_sym = np.sum((sym - sym.mean(axis=0)) ** 2) / (k - 1)
    assert sfm.variance_full_[: sfm.n_sym_].sum() == pytest.approx(full_sym, rel=1e-10)
    # ... while the reduced-space variance is smaller (left-side entries count once, not twice)
    red = ict_topology.reduce(sym)
    assert sfm.variance_sym_.sum() == pytest.approx(np.sum((red - red.mean(0)) ** 2) / (k - 1), rel=1e-10)
    assert sfm.variance_sym_.sum() < full_sym < 2 * sfm.variance_sym_.sum()
    # with all modes kept the model accounts for the whole training variance
    assert sfm.variance_full_.sum() == pytest.approx(sfm.total_variance_, rel=1e-10)
    assert sfm.variance_full_[sfm.n_sym_:].sum() == pytest.approx(np.sum(asym**2) / (k - 1), rel=1e-10)


def test_symmetric_only_population_has_no_asymmetric_variance(ict_modes, ict_topology):
    sym, _ = population(ict_modes, ict_topology, 12, seed=4, asym_sd=0.0)
    m = SymmetryFactoredModel(ict_topology).fit(sym)
    assert m.variance_asym_.sum() < 1e-12  # mm^2: only numerically-zero modes, dropped
    assert m.n_sym_ == 11
    assert m.variance_sym_.sum() > 1e3


def test_asymmetric_only_population_has_no_symmetric_variance(ict_modes, ict_topology):
    sym, asym = population(ict_modes, ict_topology, 12, seed=5, sym_sd=0.0)
    m = SymmetryFactoredModel(ict_topology).fit(sym + asym)
    assert m.variance_sym_.sum() < 1e-12
    assert m.n_asym_ == 12  # uncentred: rank K
    assert m.variance_asym_.sum() == pytest.approx(np.sum(asym**2) / 11, rel=1e-10)


@pytest.mark.parametrize("k_sd", [-5.0, -0.3, 1.0, 5.0])
def test_symmetric_mode_shapes_are_exactly_symmetric(sfm, ict_topology, k_sd):
    for i in (0, 3, sfm.n_sym_ - 1):
        shape = sfm.mode_shape("sym", i, k_sd)
        assert ict_topology.is_symmetric(shape, atol=0.0)
        disp = shape.ravel() - sfm.mean_
        expected = k_sd * np.sqrt(sfm.variance_sym_[i]) * sfm.components_[i]
        np.testing.assert_allclose(disp, expected, atol=1e-9)
    # asymmetric modes move the symmetric mean antisymmetrically (§6.1)
    a = sfm.mode_shape("asym", 0, k_sd)
    np.testing.assert_allclose(ict_topology.symmetric_part(a).ravel(), sfm.mean_, atol=1e-9)
    rms = np.sqrt(np.mean(np.sum((a.ravel() - sfm.mean_).reshape(-1, 3) ** 2, axis=1)))
    assert rms == pytest.approx(abs(k_sd) * np.sqrt(sfm.variance_asym_[0] / ict_topology.n_vertices), rel=1e-9)


def test_scores_sd_units_and_sampling(sfm, ict_topology):
    sd = np.array([1.5, -2.0])
    np.testing.assert_allclose(
        sfm.shape_from_sd(sd_sym=sd), sfm.shape_from_parts(b_sym=sd * np.sqrt(sfm.variance_sym_[:2])), atol=1e-12
    )
    s = sfm.sample(4, rng=0)
    assert s.shape == (4, ict_topology.n_vertices, 3)
    np.testing.assert_array_equal(s, sfm.sample(4, rng=0))
    with pytest.raises(FittingError, match="kind"):
        sfm.mode_shape("both", 0, 1.0)
    with pytest.raises(FittingError, match="asym mode"):
        sfm.mode_shape("asym", sfm.n_asym_, 1.0)


def test_sample_statistics_match_variances(rng):
    """Small synthetic topology: empirical variance of sampled scores ~ model variance."""
    topo = SymmetricTopology.from_pairs(np.array([[0, 1], [2, 3], [4, 5]]), 8, np.array([6, 7]))
    x = rng.normal(size=(20, 8, 3))
    m = SymmetryFactoredModel(topo).fit(x)
    s = m.sample(4000, rng=1)
    b = m.transform(s)
    np.testing.assert_allclose(np.mean(b**2, axis=0) / m.variance_, 1.0, atol=0.12)


def test_symmetrised_argument_and_its_checks(pop, ict_topology, ict_modes):
    sym, asym = pop
    x = sym + asym
    # a different (non-Euclidean) symmetrisation: the true symmetric part plus a symmetric bump
    _, sym_modes, _ = ict_modes
    other = sym + 0.5 * ict_topology.symmetric_part(sym_modes[40])
    m = SymmetryFactoredModel(ict_topology).fit(x, symmetrised=other)
    b = m.transform(x, symmetrised=other)
    np.testing.assert_allclose(m.shape_from_parts(b[:, : m.n_sym_]), other, atol=1e-8)
    np.testing.assert_allclose(m.inverse_transform(b), x, atol=1e-8)
    with pytest.raises(MeshInputError, match="not symmetric"):
        SymmetryFactoredModel(ict_topology).fit(x, symmetrised=x)
    with pytest.raises(MeshInputError):
        SymmetryFactoredModel(ict_topology).fit(x[:, :100])


def test_mode_caps_and_no_input_mutation(pop, ict_topology):
    sym, asym = pop
    x = sym + asym
    before = x.copy()
    m = SymmetryFactoredModel(ict_topology, n_sym=5, n_asym=3).fit(x)
    assert (m.n_sym_, m.n_asym_) == (5, 3)
    assert m.components_.shape == (8, 3 * ict_topology.n_vertices)
    np.testing.assert_array_equal(x, before)
    full = SymmetryFactoredModel(ict_topology).fit(x)
    np.testing.assert_allclose(m.variance_sym_, full.variance_sym_[:5], rtol=1e-10)
    np.testing.assert_allclose(m.components_asym_, full.components_asym_[:3], atol=1e-10)
    with pytest.raises(FittingError, match="not fitted"):
        SymmetryFactoredModel(ict_topology).sample(2)
    with pytest.raises(FittingError, match="n_sym"):
        SymmetryFactoredModel(ict_topology, n_sym=-1).fit(x)


def test_unfitted_models_have_no_fitted_attributes(ict_topology):
    m = SymmetryFactoredModel(ict_topology)
    assert not hasattr(m, "components_") and not hasattr(m, "n_components_")
    assert not hasattr(PCAModel(), "components_")
    with pytest.raises(FittingError, match="not fitted"):
        _ = m.components_
    assert "n_sym=None" in repr(m)


# ---------------------------------------------------------------------- one API for both models
def test_pca_mode_shape_takes_the_shared_kind_argument(rng):
    m = PCAModel().fit(rng.normal(size=(12, 20, 3)))
    old = m.mode_shape(1, 2.0)
    np.testing.assert_array_equal(m.mode_shape(None, 1, 2.0), old)
    np.testing.assert_array_equal(m.mode_shape("pca", 1, 2.0), old)
    np.testing.assert_array_equal(m.mode_shape(i=1, k_sd=2.0), old)
    np.testing.assert_array_equal(m.mode_shape(1, k_sd=2.0), old)
    with pytest.raises(FittingError, match="kind"):
        m.mode_shape("sym", 1, 2.0)
    assert not hasattr(m, "shape_from_scores") and not hasattr(m, "reconstruct")


def test_factored_shape_from_parts_matches_inverse_transform(sfm):
    b = np.arange(1.0, 1.0 + sfm.n_components_) / sfm.n_components_
    bs, ba = b[: sfm.n_sym_], b[sfm.n_sym_:]
    np.testing.assert_array_equal(sfm.shape_from_parts(bs, ba), sfm.inverse_transform(b))
    with pytest.warns(DeprecationWarning, match="shape_from_parts"):
        old = sfm.shape_from_scores(bs, ba)
    np.testing.assert_array_equal(old, sfm.shape_from_parts(bs, ba))


def test_from_arrays_rebuilds_fitted_models(sfm, ict_topology, rng):
    m = SymmetryFactoredModel.from_arrays(
        ict_topology, sfm.mean_sym_, sfm.components_sym_, sfm.variance_sym_, sfm.components_asym_,
        sfm.variance_asym_, sfm.total_variance_, sfm.n_samples_, sfm.faces_,
    )
    for name in ("mean_", "components_", "variance_", "variance_full_", "faces_"):
        np.testing.assert_array_equal(getattr(m, name), getattr(sfm, name))
    assert not np.shares_memory(m.mean_sym_, sfm.mean_sym_)
    p = PCAModel().fit(rng.normal(size=(8, 10, 3)))
    q = PCAModel.from_arrays(p.mean_, p.components_, p.explained_variance_, p.total_variance_, p.n_samples_)
    np.testing.assert_array_equal(q.shape_from_sd([1.0, -1.0]), p.shape_from_sd([1.0, -1.0]))
    with pytest.raises(FittingError, match="components"):
        PCAModel.from_arrays(p.mean_, p.components_[:, :-1], p.explained_variance_, p.total_variance_, 8)
    with pytest.raises(FittingError, match="n_samples"):
        PCAModel.from_arrays(p.mean_, p.components_, p.explained_variance_, p.total_variance_, 1)
    with pytest.raises(FittingError, match="variance_sym"):
        SymmetryFactoredModel.from_arrays(
            ict_topology, sfm.mean_sym_, sfm.components_sym_, sfm.variance_sym_[:-1], sfm.components_asym_,
            sfm.variance_asym_, sfm.total_variance_, sfm.n_samples_,
        )


def test_faces_as_whole_number_floats_are_accepted(rng):
    x = rng.normal(size=(6, 5, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    m = PCAModel().fit(x, faces=faces.astype(np.float64))
    assert m.faces_.dtype == np.int64
    np.testing.assert_array_equal(m.faces_, faces)
    with pytest.raises(MeshInputError, match="whole numbers"):
        PCAModel().fit(x, faces=faces + 0.5)
    with pytest.raises(MeshInputError, match="outside"):
        PCAModel().fit(x, faces=faces + 3)


def test_non_finite_messages_name_the_mesh(rng):
    x = rng.normal(size=(6, 5, 3))
    x[4, 2, 0] = np.nan
    with pytest.raises(MeshInputError, match="mesh 4.*vertex 2"):
        PCAModel().fit(x)


# ---------------------------------------------------------------------- sampling with directional asymmetry
def test_samples_carry_the_directional_asymmetry(ict_modes, ict_topology):
    """Issue 13, item 3: the asymmetric model is uncentred, DA sits in its mean scores.

    A population with a known shared asymmetry D (plus FA): the mean asymmetric part of 2000
    samples must equal the training DA within 4 standard errors of a mean of 2000 draws, and the
    spread about it the training FA (trace of the covariance within 5 %). Zero-mean sampling
    (the old behaviour) puts the mean at 0, off by all of ||DA||, which is > 10 standard errors.
    """
    topo = ict_topology
    _, _, asym_modes = ict_modes
    sym, fa = population(ict_modes, topo, 30, seed=11, asym_sd=0.5)
    rng = np.random.default_rng(12)
    da_true = topo.asymmetric_part(np.einsum("j,jnd->nd", rng.normal(0, 3.0, 10), asym_modes[:10]))
    x = sym + da_true + fa
    m = SymmetryFactoredModel(topo).fit(x)
    train_asym = topo.asymmetric_part(x)
    da = train_asym.mean(axis=0)
    train_tr = float(np.sum((train_asym - da) ** 2)) / (len(x) - 1)       # trace of the FA covariance, mm^2
    assert np.linalg.norm(da - da_true) < 0.2 * np.linalg.norm(da_true)     # the population has the planted DA

    n, batch = 2000, 250
    total = np.zeros_like(da)
    sq = 0.0
    for b in range(n // batch):
        a = topo.asymmetric_part(m.sample(batch, rng=100 + b))
        total += a.sum(axis=0)
        sq += float(np.sum(a ** 2))
    mean = total / n
    sample_tr = (sq - n * float(np.sum(mean ** 2))) / (n - 1)
    se = np.sqrt(train_tr / n)                                                # standard error of the mean's norm
    assert np.linalg.norm(da) > 10 * se
    assert np.linalg.norm(mean - da) < 4 * se, (np.linalg.norm(mean - da), se)
    assert sample_tr == pytest.approx(train_tr, rel=0.05)
    # the covariance about the mean is the centred one: PSD, and its trace is the training FA's
    c = m.asym_score_covariance()
    assert np.linalg.eigvalsh(c).min() > -1e-9 * c.trace()
    assert c.trace() == pytest.approx(train_tr, rel=1e-9)
    # a model rebuilt from arrays keeps the DA only if given the mean scores
    args = (topo, m.mean_sym_, m.components_sym_, m.variance_sym_, m.components_asym_, m.variance_asym_,
            m.total_variance_, m.n_samples_)
    kept = SymmetryFactoredModel.from_arrays(*args, mean_asym_scores=m.mean_asym_scores_)
    np.testing.assert_array_equal(kept.sample(3, rng=1), m.sample(3, rng=1))
    assert SymmetryFactoredModel.from_arrays(*args).mean_asym_scores_ is None
    with pytest.raises(FittingError, match="mean_asym_scores"):
        SymmetryFactoredModel.from_arrays(*args, mean_asym_scores=m.mean_asym_scores_ * 10)


@pytest.mark.parametrize("n", [2.9, -1, "a", True, float("nan"), None])
def test_sample_refuses_a_count_that_is_not_a_whole_number(sfm, rng, n):
    """sample(2.9) gave 2 meshes; -1 and "a" gave numpy's ValueError."""
    pca = PCAModel().fit(rng.normal(size=(6, 20, 3)))
    for model in (pca, sfm):
        with pytest.raises(FittingError, match="whole number >= 0"):
            model.sample(n)
    assert sfm.sample(2.0, rng=1).shape == (2, sfm.n_vertices_, 3)
    assert pca.sample(np.int64(0)).shape == (0, 20, 3)
