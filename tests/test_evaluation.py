"""Ground-truth tests of symfactor_core.evaluation (§6 metrics)."""

from __future__ import annotations

import numpy as np
import pytest
from _toy import asym_modes, sym_modes, symmetric_base

from symfactor_core import evaluation as ev
from symfactor_core import fitting as fit
from symfactor_core.errors import Cancelled, FittingError, MeshInputError
from symfactor_core.model import PCAModel, SymmetryFactoredModel

# ----------------------------------------------------------------------------- fixtures


def naive_pca_loo(x: np.ndarray, m: int) -> np.ndarray:
    """Leave-one-out with one PCAModel fit per subject (the slow, obvious way)."""
    K = x.shape[0]
    out = np.empty((K, m))
    for i in range(K):
        model = PCAModel().fit(np.delete(x, i, axis=0))
        d = x[i].ravel() - model.mean_
        for k in range(1, m + 1):
            c = model.components_[:k]
            rec = model.mean_ + (d @ c.T) @ c
            out[i, k - 1] = np.linalg.norm((rec - x[i].ravel()).reshape(-1, 3), axis=1).mean()
    return out


def naive_sf_loo(x, xs, top, m):
    K = x.shape[0]
    out = np.empty((K, m))
    for i in range(K):
        model = SymmetryFactoredModel(top).fit(np.delete(x, i, 0), np.delete(xs, i, 0))
        b = model.transform(x[i], xs[i])
        bs, ba = b[: model.n_sym_], b[model.n_sym_:]
        for j in range(1, m + 1):
            s, a = ev.split_components(j)
            rec = model.shape_from_parts(bs[:s], ba[:a])
            out[i, j - 1] = np.linalg.norm(rec - x[i], axis=1).mean()
    return out


# ----------------------------------------------------------------------------- basics
def test_split_components_fair_count():
    assert [ev.split_components(m) for m in (1, 2, 3, 10, 11)] == [(1, 0), (1, 1), (2, 1), (5, 5), (6, 5)]
    with pytest.raises(FittingError):
        ev.split_components(-1)


def test_per_vertex_error_and_cdf():
    a = np.zeros((4, 3))
    b = np.array([[3.0, 4, 0], [0, 0, 1], [0, 2, 0], [0, 0, 0]])
    np.testing.assert_allclose(ev.per_vertex_error(a, b), [5, 1, 2, 0])
    assert ev.mean_vertex_error(a, b) == pytest.approx(2.0)
    t, f = ev.error_cdf([5, 1, 2, 0], [0, 1, 1.5, 2, 5, 6])
    np.testing.assert_allclose(f, [0.25, 0.5, 0.5, 0.75, 1.0, 1.0])
    with pytest.raises(MeshInputError):
        ev.per_vertex_error(a, b[:3])


def test_compactness_known_spectrum():
    np.testing.assert_allclose(ev.compactness([6, 3, 1]), [0.6, 0.9, 1.0])
    # fair count: m=1 -> 1 sym, m=2 -> 1+1, m=3 -> 2+1, m=4 -> 2+2
    c = ev.compactness_symmetry_factored([5, 2], [2, 1])
    np.testing.assert_allclose(c, [0.5, 0.7, 0.9, 1.0])
    with pytest.raises(FittingError):
        ev.compactness([0, 0])


# ----------------------------------------------------------------------------- generalisation
def test_fast_loo_equals_naive_loo(rng):
    K, N = 12, 25
    x = rng.normal(size=(K, N, 3)) * np.linspace(4, 0.2, N)[None, :, None] + 10.0
    fast = ev.generalisation(x, K - 2)
    slow = naive_pca_loo(x, K - 2)
    np.testing.assert_allclose(fast.per_subject, slow, atol=1e-8)
    np.testing.assert_allclose(fast.mean_error, slow.mean(axis=0), atol=1e-8)
    assert fast.method == "loo" and fast.n_folds == K
    # the error falls with more components and reaches 0 only for a full model
    assert np.all(np.diff(fast.mean_error) < 0)


def test_fast_loo_gram_route_equals_naive(rng, monkeypatch):
    """The Gram-matrix route (used at paper scale) gives the same curve to 1e-8 mm."""
    monkeypatch.setattr(ev, "_GRAM_MIN", 0)
    K, N = 9, 40
    x = rng.normal(size=(K, N, 3)) * np.linspace(3, 0.1, N)[None, :, None]
    fast = ev.generalisation(x, [1, 3, 7])
    slow = naive_pca_loo(x, 7)[:, [0, 2, 6]]
    np.testing.assert_allclose(fast.per_subject, slow, atol=1e-8)
    np.testing.assert_array_equal(fast.n_components, [1, 3, 7])


def test_rms_error_matches_definition(rng):
    K, N = 10, 20
    x = rng.normal(size=(K, N, 3))
    g = ev.generalisation(x, 4)
    rms = []
    for i in range(K):
        model = PCAModel().fit(np.delete(x, i, 0))
        d = x[i].ravel() - model.mean_
        c = model.components_[:4]
        r = d - (d @ c.T) @ c
        rms.append(np.sqrt(np.sum(r ** 2) / N))
    assert g.rms_error[3] == pytest.approx(np.mean(rms), abs=1e-10)


def test_subspace_data_has_zero_error_from_k_modes(rng):
    """Shapes on an exact 3-dimensional affine subspace: 3 modes reconstruct any held-out one."""
    K, N, k = 15, 30, 3
    basis = rng.normal(size=(k, 3 * N))
    x = (50.0 + rng.normal(size=(K, k)) @ basis).reshape(K, N, 3)
    g = ev.generalisation(x, 5)
    assert g.mean_error[k - 2] > 0.05          # 2 modes are not enough (mm)
    assert np.all(g.mean_error[k - 1:] < 1e-9)  # 3, 4, 5 modes: exact (mm)


def test_fast_sf_loo_equals_naive(small_topology, rng):
    top = small_topology
    K = 10
    base = symmetric_base(top, rng)
    sym = base + np.einsum("kj,jnc->knc", rng.normal(size=(K, 4)), sym_modes(top, rng, 4) * 3)
    asym = np.einsum("kj,jnc->knc", rng.normal(size=(K, 3)), asym_modes(top, rng, 3)) + asym_modes(top, rng, 1)
    x = sym + asym + 0.05 * rng.normal(size=sym.shape)
    xs = top.symmetric_part(x)
    m = 2 * (K - 2)
    fast = ev.generalisation_symmetry_factored(x, xs, top, m)
    slow = naive_sf_loo(x, xs, top, m)
    np.testing.assert_allclose(fast.per_subject, slow, atol=1e-8)
    # rms_error: orthogonal sym/asym residuals, mean over subjects
    assert np.all(fast.rms_error > 0)


def test_kfold_equals_naive_kfold(rng):
    K, N = 12, 15
    x = rng.normal(size=(K, N, 3))
    g = ev.generalisation(x, 4, n_folds=3, seed=1)
    folds = ev._make_folds(K, 3, 1)
    slow = np.empty((K, 4))
    for test in folds:
        model = PCAModel().fit(np.delete(x, test, 0))
        for i in test:
            d = x[i].ravel() - model.mean_
            for k in range(1, 5):
                c = model.components_[:k]
                slow[i, k - 1] = np.linalg.norm((d - (d @ c.T) @ c).reshape(-1, 3), axis=1).mean()
    np.testing.assert_allclose(g.per_subject, slow, atol=1e-8)
    assert g.method == "k-fold" and g.n_folds == 3


def test_downdate_with_clustered_eigenvalues_is_still_exact(rng):
    """Equal eigenvalues defeat the secular-equation vectors; the fold must fall back to eigh."""
    lam = np.array([9.0, 4.0, 4.0, 4.0, 1.0, 0.5])
    z = rng.normal(size=6)
    q = ev._downdate_eig(lam, z, 1.1, 4)
    mat = np.diag(lam) - 1.1 * np.outer(z, z)
    w, v = np.linalg.eigh(mat)
    top = v[:, ::-1][:, :4]
    np.testing.assert_allclose(q.T @ q, np.eye(4), atol=1e-10)
    np.testing.assert_allclose(q @ q.T, top @ top.T, atol=1e-8)  # same subspace


def test_generalisation_bad_inputs(rng):
    with pytest.raises(FittingError, match="at least 3"):
        ev.generalisation(rng.normal(size=(2, 5, 3)), 1)
    with pytest.raises(FittingError, match="at most"):
        ev.generalisation(rng.normal(size=(6, 5, 3)), 5)
    with pytest.raises(MeshInputError, match="non-finite"):
        x = rng.normal(size=(6, 5, 3))
        x[0, 0, 0] = np.nan
        ev.generalisation(x, 2)
    with pytest.raises(MeshInputError, match=r"\(K, N, 3\)"):
        ev.generalisation(rng.normal(size=(6, 15)), 2)


def test_evaluation_loops_follow_the_progress_protocol(small_topology, rng):
    """progress(done, total, text) with a monotone count, and cancel() -> Cancelled (symfactor_core.progress)."""
    x = rng.normal(size=(9, 6, 3))
    calls = []
    ev.generalisation(x, 3, batch=2, progress=lambda d, t, text="": calls.append((d, t, text)))
    assert calls[-1] == (9, 9, "generalisation") and [c[0] for c in calls] == sorted(c[0] for c in calls)
    with pytest.raises(Cancelled, match="generalisation was cancelled"):
        ev.generalisation(x, 3, cancel=lambda: True)
    top = small_topology
    xs = top.symmetric_part(rng.normal(size=(7, top.n_vertices, 3)))
    with pytest.raises(Cancelled, match="symmetry-factored generalisation"):
        ev.generalisation_symmetry_factored(xs, xs, top, 2, cancel=lambda: True)
    pca = PCAModel().fit(x)
    calls.clear()
    ev.specificity(lambda m: fit.pca_basis(pca, m), x, [1, 2], n_samples=5,
                   progress=lambda d, t, text="": calls.append((d, t, text)))
    assert calls == [(1, 2, "specificity"), (2, 2, "specificity")]
    with pytest.raises(Cancelled, match="specificity"):
        ev.specificity(lambda m: fit.pca_basis(pca, m), x, [1, 2], n_samples=5, cancel=lambda: True)


# ----------------------------------------------------------------------------- specificity
def test_specificity_known_distance():
    """A model without variance samples only its mean; the nearest training shape is 2 mm away."""
    N = 10
    mean = np.zeros((N, 3))
    basis = fit.ModelBasis(mean.ravel(), np.eye(3 * N)[:2], np.zeros(2))
    train = np.stack([mean + [2.0, 0, 0], mean + [0, 0, 5.0], mean - [0, 3.0, 0]])
    r = ev.specificity(lambda m: basis, train, [1, 2], n_samples=7)
    np.testing.assert_allclose(r.mean_error, [2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(r.std_error, 0, atol=1e-12)


def test_specificity_of_pca_model_grows_with_modes(rng):
    K, N = 30, 20
    x = rng.normal(size=(K, N, 3)) * np.linspace(3, 0.5, N)[None, :, None]
    model = PCAModel().fit(x)
    r = ev.specificity(lambda m: fit.pca_basis(model, m), x, [1, 10], n_samples=50, rng=1)
    assert r.mean_error[1] > r.mean_error[0] > 0


def test_region_mask_and_errors():
    reg = np.array([0, 0, 1, 1, 1])
    np.testing.assert_array_equal(ev.region_mask(reg, ["face", "head_and_neck"], "face"), [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(ev.region_mask(reg, ["face", "head_and_neck"], 1), [0, 0, 1, 1, 1])
    with pytest.raises(MeshInputError, match="unknown region 'ear'"):
        ev.region_mask(reg, ["face", "head_and_neck"], "ear")
    with pytest.raises(MeshInputError, match="no vertex regions"):
        ev.region_mask(None, [], "face")
    with pytest.raises(MeshInputError, match="entries"):
        ev.region_mask(reg, ["face", "head_and_neck"], "face", n_vertices=6)


# ----------------------------------------------------------------------------- classification
def test_classification_separable_and_bad_labels(rng):
    y = np.repeat(np.arange(4), 15)
    X = rng.normal(size=(60, 3)) * 0.1 + np.eye(4)[y][:, :3] * 5 + (y == 3)[:, None] * -5
    r = ev.classify(X, y, n_folds=5)
    assert r.precision == pytest.approx(1.0) and r.recall == pytest.approx(1.0) and r.f_score == pytest.approx(1.0)
    assert r.confusion.trace() == 60
    noise = ev.classify(rng.normal(size=(60, 3)), y, n_folds=5)
    assert noise.f_score < 0.6
    with pytest.raises(FittingError, match="59 labels were given for 60 subjects"):
        ev.classify(X, y[:-1])
    with pytest.raises(FittingError, match="fewer than the 10 folds"):
        ev.classify(X, y, n_folds=10) if False else ev.classify(X[:20], np.r_[np.zeros(12), np.ones(8)], n_folds=10)


# ----------------------------------------------------------------------------- exact specificity (issue 13)
def test_specificity_is_exact_where_the_rms_ranking_misleads():
    """The nearest shape by mean distance is not among the 5 nearest by rms: a spike of 50 mm at
    one vertex of 100 (mean 0.5 mm, rms 5 mm) against six uniform 1 mm shifts (mean 1, rms 1)."""
    N = 100
    mean = np.zeros((N, 3))
    basis = fit.ModelBasis(mean.ravel(), np.eye(3 * N)[:1], np.zeros(1))
    spike = mean.copy()
    spike[7, 0] = 50.0
    shifts = [mean + 1.0 * np.eye(3)[k % 3] * (1 if k < 3 else -1) for k in range(6)]
    train = np.stack(shifts + [spike])
    r = ev.specificity(lambda m: basis, train, [1], n_samples=3)
    np.testing.assert_allclose(r.mean_error, [0.5], atol=1e-12)
    # the former search (5 candidates by rms) would have answered 1.0 mm
    rms = np.sqrt(np.mean(np.sum(train ** 2, -1), -1))
    assert 6 not in np.argsort(rms)[:5]


def test_nearest_mean_distance_equals_brute_force(rng):
    """Smooth and rough differences, shapes far and near: the pruned search finds the exact minimum."""
    K, N, S = 40, 300, 12
    base = rng.normal(size=(N, 3)) * 30
    smooth = np.sin(base[:, :1] / 20.0 + rng.normal(size=(K, 1, 3)))     # (K, N, 3)
    train = base + smooth * rng.uniform(0.5, 3, (K, 1, 1)) + rng.normal(size=(K, N, 3)) * rng.uniform(0, 1, (K, 1, 1))
    samples = base + rng.normal(size=(S, N, 3)) * rng.uniform(0.1, 2, (S, 1, 1))
    samples[:3] = train[[4, 9, 30]] + 1e-3                                # near a training shape
    d, idx, n_eval = ev.nearest_mean_distance(samples, train, ev.vertex_blocks(base, 16), batch=3)
    brute = np.sqrt(np.sum((samples[:, None] - train[None]) ** 2, -1)).mean(-1)
    np.testing.assert_allclose(d, brute.min(1), rtol=1e-12)
    np.testing.assert_array_equal(idx, brute.argmin(1))
    assert np.all(n_eval >= 3) and np.all(n_eval <= K)


def test_vertex_blocks_partition_and_are_small(rng):
    v = rng.normal(size=(1000, 3)) * [100, 10, 1]
    blocks = ev.vertex_blocks(v, 16)
    allv = np.sort(np.concatenate(blocks))
    np.testing.assert_array_equal(allv, np.arange(1000))
    assert max(b.size for b in blocks) <= 16
    # compact: a block spans far less than the cloud along its long axis
    assert np.median([np.ptp(v[b, 0]) for b in blocks]) < 0.1 * np.ptp(v[:, 0])


# ----------------------------------------------------------------------------- Fig. 4 counts (issue 13)
def test_components_for_share_divides_by_the_total():
    """Spectrum 4, 3, 2, 1 (total 10) given only its first two eigenvalues."""
    assert ev.components_for_share([4, 3], 0.7, total=10.0) == 2
    assert ev.components_for_share([4, 3], 0.95, total=10.0) is None   # 7 of 10 never reaches 95 %
    assert ev.components_for_share([4, 3], 0.95) == 2                  # the old count: 7 / 7
    assert ev.components_for_share([4, 3, 2, 1], 0.95) == 4
    assert ev.components_for_share([4, 3, 2, 1], 0.4) == 1
    with pytest.raises(FittingError):
        ev.components_for_share([4, 3], 1.5)


# ----------------------------------------------------------------------------- pose from the visible half (issue 13)
def test_rigid_fit_recovers_similarity_and_rotation(rng):
    from symfactor_core.synthetic import random_rotations

    a = rng.normal(size=(5, 40, 3))
    R = random_rotations(5, rng, 170.0)
    t = rng.normal(size=(5, 3)) * 20
    s = rng.uniform(0.5, 2.0, 5)
    b = s[:, None, None] * np.einsum("knj,kij->kni", a, R) + t[:, None]
    r2, t2, s2 = ev.rigid_fit(a, b, scale=True)
    np.testing.assert_allclose(r2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-10)
    np.testing.assert_allclose(s2, s, atol=1e-12)
    r3, _, s3 = ev.rigid_fit(a, b / s[:, None, None], scale=False)
    np.testing.assert_allclose(r3, R, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r3), 1.0)
    np.testing.assert_array_equal(s3, 1.0)


def _visible_problem(top, rng):
    """A PCA model of toy symmetric heads, an in-span target in a random pose, a half mask."""
    from symfactor_core.synthetic import random_rotations

    base = symmetric_base(top, rng)
    modes = np.concatenate([sym_modes(top, rng, 4), asym_modes(top, rng, 2)])
    x = base + np.einsum("km,mnc->knc", rng.normal(size=(40, modes.shape[0])), modes)
    pcb = fit.pca_basis(PCAModel().fit(x))
    obs = fit.half_head_mask(top, "left")
    target = pcb.mean.reshape(-1, 3) + np.einsum("m,mn->n", rng.normal(size=6) * np.sqrt(pcb.variance[:6]),
                                                 pcb.components[:6]).reshape(-1, 3)
    R = random_rotations(2, rng, 25.0)
    moved = np.einsum("nj,kij->kni", target, R) + rng.uniform(-30, 30, (2, 1, 3))
    return pcb, obs, target, moved


def test_complete_from_visible_uses_only_the_visible_vertices(small_topology, rng):
    pcb, obs, target, moved = _visible_problem(small_topology, rng)

    def complete(y):
        return fit.complete_partial(pcb, y, obs)

    mean = pcb.mean.reshape(-1, 3)
    done, posed, info = ev.complete_from_visible(complete, moved, obs, mean, n_iter=3)
    # the hidden vertices of the input are never read: scramble them, same answer
    scrambled = moved.copy()
    scrambled[:, ~obs] = rng.normal(size=scrambled[:, ~obs].shape) * 100
    done2, _, _ = ev.complete_from_visible(complete, scrambled, obs, mean, n_iter=3)
    np.testing.assert_allclose(done2, done, atol=1e-9)
    # and the answer does not depend on the input pose (both copies are the same head)
    np.testing.assert_allclose(done[0], done[1], atol=1e-8)
    assert info["iterations"] == 3 and len(info["misfit_rms_mm"]) == 4


def test_complete_from_visible_finds_the_true_pose_in_span(small_topology, rng):
    """An in-span target: the Procrustes start onto the mean is off, two Gauss-Newton steps on the
    pose reach the truth (the pose that moves the target back onto itself) to 1e-6 mm."""
    pcb, obs, target, moved = _visible_problem(small_topology, rng)

    def complete(y):
        return fit.complete_partial(pcb, y, obs)

    mean = pcb.mean.reshape(-1, 3)
    done0, posed0, _ = ev.complete_from_visible(complete, moved, obs, mean, n_iter=0)
    err0 = ev.per_vertex_error(done0, posed0)[:, ~obs].mean()
    done, posed, info = ev.complete_from_visible(complete, moved, obs, mean, n_iter=3)
    assert err0 > 0.05
    np.testing.assert_allclose(done, np.broadcast_to(target, done.shape), atol=1e-6)
    np.testing.assert_allclose(posed, np.broadcast_to(target, posed.shape), atol=1e-6)
    assert info["misfit_rms_mm"][-1] < 1e-8 < info["misfit_rms_mm"][0]


def test_compactness_refuses_non_finite_and_negative_eigenvalues_but_not_rounding():
    """[1, nan] gave nan; [2, 1, -1e-12] (rounding of a rank-deficient spectrum) was refused."""
    np.testing.assert_allclose(ev.compactness([2, 1, -1e-12]), [2 / 3, 1.0, 1.0])
    values = np.array([2.0, 1.0, -1e-12])
    ev.compactness(values)
    assert values[2] == -1e-12                                  # the input is not modified
    with pytest.raises(FittingError, match="finite"):
        ev.compactness([1, np.nan])
    with pytest.raises(FittingError, match="finite"):
        ev.compactness([np.inf, 1])
    with pytest.raises(FittingError, match="non-negative.*eigenvalue 2 is -0.5"):
        ev.compactness([2, 1, -0.5])
    with pytest.raises(FittingError, match="numbers"):
        ev.compactness(["a"])
    with pytest.raises(FittingError, match="positive"):
        ev.compactness([])


def test_symmetry_factored_compactness_checks_both_spectra():
    """The symmetry-factored compactness took NaN and negative eigenvalues (the plain one did not)."""
    np.testing.assert_allclose(ev.compactness_symmetry_factored([3, 2, 1], [1, 0.5, -1e-13])[:2], [3 / 7.5, 4 / 7.5])
    with pytest.raises(FittingError, match="finite"):
        ev.compactness_symmetry_factored([1, np.nan], [1])
    with pytest.raises(FittingError, match="non-negative"):
        ev.compactness_symmetry_factored([1, 2], [-1])
    with pytest.raises(FittingError, match="positive"):
        ev.compactness_symmetry_factored([0], [0])
    with pytest.raises(FittingError, match="numbers"):
        ev.compactness_symmetry_factored([1], ["b"])
