"""The factored model and the SGPA + PCA baseline from the split meshes (issue 15) equal the
direct PCAs they replaced.

``SymmetryFactoredModel.fit`` now splits the meshes once by their topology and takes the Gram
matrix of the asymmetric displacements on 3M + S columns (antisymmetric part) plus, when the
symmetrisation is not Euclidean, 3M + 2S (their symmetric part), instead of the full 3N; the
pipeline's SGPA + PCA baseline reuses those Gram matrices (``model.fit_baselines``, which also fits
GPA + PCA, the two eigendecompositions side by side on two threads). The
reference here is the code before: ``gram_pca`` of ``reduce(symmetrised)`` and of the full
``D = X - T x_sym``, and ``PCAModel.fit`` of the meshes. Components are unit vectors: they agree
to 1e-9 per entry (up to the sign, which both fix by the same rule), variances to 1e-10 relative.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.alignment import align_many
from symfactor_core.datasets import load_dataset
from symfactor_core.model import PCAModel, SymmetryFactoredModel, fit_baselines, gram_pca
from symfactor_core.procrustes import generalized_procrustes, symmetric_procrustes
from symfactor_core.symmetrise import Symmetriser
from symfactor_core.synthetic import generate_ict_population


@pytest.fixture(scope="module")
def data():
    """24 SGPA-aligned heads, their Euclidean and their regularised (template Laplacian) symmetrisations."""
    head = load_dataset("ict_head")
    topo = head.topology
    pop = generate_ict_population(24, seed=1234)
    pa, _, _ = align_many(pop.vertices, topo, method="robust")
    out = {}
    for name, sym in (("euclidean", Symmetriser(topo, "euclidean")),
                      ("regularised", Symmetriser(topo, "regularised", faces=head.faces, laplacian="template",
                                                  template=topo.symmetric_part(pa[0])))):
        s = sym.symmetrise_many(pa)
        g = symmetric_procrustes(s)
        x = np.matmul(pa, g.rotations.transpose(0, 2, 1)) + g.translations[:, None, :]
        out[name] = (x, g.aligned)
    return topo, out


def _old_fit(topo, x, sym):
    """The factored model's PCAs as computed before issue 15 (direct, full space)."""
    k, n, _ = x.shape
    flat = x.reshape(k, 3 * n)
    col_sum = flat.sum(axis=0)
    energy = float(np.einsum("ij,ij->", flat, flat)) - float(col_sum @ col_sum) / k
    xs = topo.reduce(sym)
    mean_sym, comps_sym, w_sym, _ = gram_pca(xs, center=True, energy_ref=energy)
    d = flat - topo.expand(xs).reshape(k, 3 * n)
    _, comps_asym, w_asym, _ = gram_pca(d, center=False, energy_ref=energy)
    return mean_sym, comps_sym, w_sym / (k - 1), comps_asym, w_asym / (k - 1), comps_asym @ d.mean(axis=0)


def _same_rows(new, old, atol=1e-9):
    """Rows equal up to sign; returns the signs."""
    assert new.shape == old.shape
    signs = np.sign(np.einsum("ij,ij->i", new, old))
    np.testing.assert_allclose(new, old * signs[:, None], atol=atol)
    return signs


@pytest.mark.parametrize("method", ["euclidean", "regularised"])
def test_factored_model_equals_the_direct_pcas(data, method):
    topo, out = data
    x, sym = out[method]
    model = SymmetryFactoredModel(topo).fit(x, symmetrised=sym)
    mean_sym, cs, vs, ca, va, mscores = _old_fit(topo, x, sym)
    np.testing.assert_allclose(model.mean_sym_, mean_sym, atol=1e-10)            # mm
    np.testing.assert_allclose(model.variance_sym_, vs, rtol=1e-10)
    np.testing.assert_allclose(model.variance_asym_, va, rtol=1e-10)
    _same_rows(model.components_sym_, cs)
    signs = _same_rows(model.components_asym_, ca)
    np.testing.assert_allclose(model.mean_asym_scores_, mscores * signs, atol=1e-9)  # mm
    # the signs follow the rule (largest-magnitude entry positive, first occurrence)
    for c in (model.components_sym_, model.components_asym_):
        big = np.argmax(np.abs(c), axis=1)
        assert np.all(c[np.arange(len(c)), big] > 0)
    # the training meshes are reconstructed exactly from their scores
    recon = model.inverse_transform(model.transform(x, symmetrised=sym))
    np.testing.assert_allclose(recon, x, atol=1e-8)                                # mm


def test_euclidean_split_has_no_symmetric_displacement(data):
    """With the left-right average the symmetric part b of D is rounding (its Gram is left out)."""
    topo, out = data
    x, sym = out["euclidean"]
    from symfactor_core.model import SYM_RESIDUAL_TOL, _split

    e, _, _ = _split(topo, x)
    assert np.abs(e - topo.reduce(sym)).max() <= SYM_RESIDUAL_TOL
    x2, sym2 = out["regularised"]
    e2, _, _ = _split(topo, x2)
    assert np.abs(e2 - topo.reduce(sym2)).max() > 1e-3                              # mm: kept


@pytest.mark.parametrize(("method", "symmetrised_given"),
                         [("euclidean", True), ("euclidean", False), ("regularised", True)])
def test_baselines_from_the_blocks_equal_pca_of_the_meshes(data, method, symmetrised_given):
    """SGPA + PCA from the blocks and GPA + PCA (eigendecompositions on two threads) equal
    ``PCAModel.fit`` of their meshes; without the symmetrised meshes the model takes the
    left-right average itself (the pipeline's Euclidean path)."""
    topo, out = data
    x, sym = out[method]
    blocks = SymmetryFactoredModel(topo)._fit(x, sym if symmetrised_given else None, None, keep_blocks=True)
    gpa = generalized_procrustes(x[::-1]).aligned            # any other alignment of the same heads
    fast, fast_gpa = fit_baselines(blocks, topo, x, gpa)
    for new, ref in ((fast, PCAModel().fit(x)), (fast_gpa, PCAModel().fit(gpa))):
        np.testing.assert_allclose(new.mean_, ref.mean_, atol=1e-10)                   # mm
        np.testing.assert_allclose(new.explained_variance_, ref.explained_variance_, rtol=1e-10)
        assert new.total_variance_ == pytest.approx(ref.total_variance_, rel=1e-12)
        _same_rows(new.components_, ref.components_)
        assert new.n_samples_ == ref.n_samples_ == x.shape[0]


def test_components_without_a_centred_copy_keep_the_weak_modes():
    """PCA components are projected from the raw rows with the eigenvectors' column means taken out
    (``us^T (x - mean) = c^T x``). Far from the origin (mean 1000 mm) and with ten modes over 4.5
    decades of spread (SD 100 mm down to 0.003 mm, the weakest just above the rank threshold),
    every component equals the product with the explicitly centred rows to 1e-9 per entry (2e-11
    seen) and is as orthonormal as those (1.8e-8 for the weakest, the Gram route's own rounding).
    The same product without the eigenvectors' centring is 7.7e-3 off in the weakest mode.
    """
    rng = np.random.default_rng(7)
    k, d, m = 40, 600, 10
    basis = np.linalg.qr(rng.standard_normal((d, m)))[0].T            # m orthonormal directions
    x = 1000.0 + rng.standard_normal((k, m)) * np.logspace(2, -2.5, m) @ basis
    _, comps, w, _ = gram_pca(x, center=True)
    assert comps.shape[0] == m, "a weak mode was dropped; the test would not see it"
    xc = x - x.mean(axis=0)
    w_ref, u_ref = np.linalg.eigh(xc @ xc.T)
    us = u_ref[:, ::-1][:, :m] / np.sqrt(w_ref[::-1][:m])
    ref = us.T @ xc
    np.testing.assert_allclose(w, w_ref[::-1][:m], rtol=1e-6)
    _same_rows(comps, ref, atol=1e-9)
    off = np.abs(ref @ ref.T - np.eye(m)).max()
    assert np.abs(comps @ comps.T - np.eye(m)).max() <= 1.01 * off + 1e-12
    # the data make the eigenvectors' centring matter (so the comparison above can fail): the
    # same product without it is far off in the weakest mode
    naive = us.T @ x
    assert np.abs(np.abs(naive[-1]) - np.abs(ref[-1])).max() > 1e-4
