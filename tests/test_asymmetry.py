"""Asymmetry maps, directional / fluctuating asymmetry and the Procrustes ANOVA.

The object-symmetry decomposition and the ANOVA sums of squares are checked against an
independent implementation written here from the Morpho definitions in
``shared/notes/references.md`` (own Kabsch GPA, explicit loops over subjects).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from symfactor_core import asymmetry as asy
from symfactor_core.errors import FittingError, MeshInputError
from symfactor_core.topology import SymmetricTopology


@pytest.fixture
def topo() -> SymmetricTopology:
    """10 pairs + 5 midline landmarks."""
    pairs = np.stack([np.arange(10), np.arange(10, 20)], axis=1)
    return SymmetricTopology.from_pairs(pairs, 25, np.arange(20, 25))


def _base(topo, rng):
    v = rng.normal(scale=40.0, size=(topo.n_vertices, 3))
    v[topo.left, 0] = np.abs(v[topo.left, 0]) + 10
    return topo.symmetric_part(v)


def _antisym_yz(topo, rng, scale=1.0):
    """Antisymmetric displacement with no x component (keeps every midpoint on x = 0)."""
    d = topo.asymmetric_part(rng.normal(scale=scale, size=(topo.n_vertices, 3)))
    d[:, 0] = 0.0
    return d


def _posed(x, rng, deg=25.0, mm=30.0):
    r = Rotation.from_rotvec(rng.normal(size=3) * np.deg2rad(deg) / 1.7).as_matrix()
    return x @ r.T + rng.uniform(-mm, mm, 3)


# ----------------------------------------------------------------------------- independent reference
def _kabsch(x, ref):
    """Rotation R and translation t with x @ R.T + t closest to ref (no scaling)."""
    xc, rc = x.mean(0), ref.mean(0)
    h = (x - xc).T @ (ref - rc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    return r, rc - xc @ r.T


def reference_gpa(shapes, tol=1e-13, max_iter=2000):
    y = [s - s.mean(0) for s in shapes]
    mean = y[0].copy()
    for _ in range(max_iter):
        y = [s @ _kabsch(s, mean)[0].T for s in y]
        new = np.mean(y, axis=0)
        if np.sqrt(np.mean((new - mean) ** 2)) < tol:
            mean = new
            break
        mean = new
    return np.array(y), mean


def reference_object_symmetry(shapes, mirror):
    """Morpho procSym(pairedLM): GPA of originals + relabelled reflections, then Sym/Asym/DA."""
    n = len(shapes)
    refl = [s[mirror] * np.array([-1.0, 1, 1]) for s in shapes]
    y, m = reference_gpa(list(shapes) + refl)
    sym = [(y[i] + y[n + i]) / 2 for i in range(n)]
    asym_ = [(y[i] - y[n + i]) / 2 for i in range(n)]
    da = sum(asym_) / n
    ss_side = n * float(np.sum(da ** 2))
    ss_ind = sum(float(np.sum((s - m) ** 2)) for s in sym)
    ss_ixs = sum(float(np.sum((a - da) ** 2)) for a in asym_)
    return {"sym": sym, "asym": asym_, "da": da, "mean": m, "ss_side": ss_side, "ss_ind": ss_ind, "ss_ixs": ss_ixs}


# ----------------------------------------------------------------------------- asymmetry maps
def test_asymmetry_map_recovers_known_asymmetry_in_any_pose(topo, rng):
    base = _base(topo, rng)
    d = _antisym_yz(topo, rng, 2.0)
    mesh = _posed(base + d, rng)
    amap = asy.asymmetry_map(mesh, topo)
    np.testing.assert_allclose(amap, np.linalg.norm(d, axis=1), atol=1e-8)  # mm
    assert amap[topo.midline].max() < 1e-8
    # a symmetric mesh has none, whatever its pose
    assert asy.asymmetry_map(_posed(base, rng), topo).max() < 1e-8


def test_asymmetry_map_with_given_symmetrised_and_maps(topo, rng):
    base = _base(topo, rng)
    d = _antisym_yz(topo, rng)
    np.testing.assert_allclose(asy.asymmetry_map(base + d, topo, symmetrised=base), np.linalg.norm(d, axis=1))
    stack = np.stack([base + d, base - 2 * d])
    maps = asy.asymmetry_maps(stack, topo)
    np.testing.assert_allclose(maps[1], 2 * np.linalg.norm(d, axis=1), atol=1e-12)
    with pytest.raises(MeshInputError, match="vertices"):
        asy.asymmetry_map(base[:-1], topo)


def test_asymmetry_indices_per_region():
    amap = np.array([1.0, 1.0, 3.0, 3.0, 5.0])
    out = asy.asymmetry_indices(amap, np.array([0, 0, 1, 1, 1]), ["face", "head_and_neck"])
    assert out["whole"]["mean_mm"] == pytest.approx(2.6)
    assert out["whole"]["max_mm"] == 5.0
    assert out["regions"]["face"]["mean_mm"] == pytest.approx(1.0)
    assert out["regions"]["head_and_neck"]["mean_mm"] == pytest.approx(11 / 3)
    assert out["regions"]["head_and_neck"]["rms_mm"] == pytest.approx(np.sqrt((9 + 9 + 25) / 3))
    with pytest.raises(MeshInputError, match="region array has 4 entries"):
        asy.asymmetry_indices(amap, np.array([0, 0, 1, 1]))


# ----------------------------------------------------------------------------- object symmetry
def _population(topo, rng, n=8, da_scale=1.5, fa_scale=0.4, pose=True):
    base = _base(topo, rng)
    da = _antisym_yz(topo, rng, da_scale)
    shapes = []
    for _ in range(n):
        s = base + topo.symmetric_part(rng.normal(scale=3.0, size=base.shape)) + da \
            + topo.asymmetric_part(rng.normal(scale=fa_scale, size=base.shape))
        shapes.append(_posed(s, rng) if pose else s)
    return np.array(shapes), da


def test_object_symmetry_matches_independent_implementation(topo, rng):
    shapes, _ = _population(topo, rng)
    ours = asy.object_symmetry(shapes, topo, tol=1e-13, max_iter=2000)
    ref = reference_object_symmetry(shapes, topo.mirror)
    an = asy.procrustes_anova(ours, topo).as_dict()
    for key, effect in (("ss_side", "side"), ("ss_ind", "individual"), ("ss_ixs", "individual x side")):
        assert an[effect]["SS"] == pytest.approx(ref[key], rel=1e-8, abs=1e-8)
    # the GPA frames may differ by one global rotation; compare rotation-invariant Gram matrices
    def gram(a):
        f = np.array([x.ravel() for x in a])
        return f @ f.T

    np.testing.assert_allclose(gram(ours.symmetric - ours.mean), gram([s - ref["mean"] for s in ref["sym"]]),
                               atol=1e-8)
    np.testing.assert_allclose(gram(ours.fluctuating), gram([a - ref["da"] for a in ref["asym"]]), atol=1e-8)
    assert np.sqrt(np.sum(ours.directional ** 2)) == pytest.approx(np.sqrt(np.sum(ref["da"] ** 2)), abs=1e-8)


def test_decomposition_arrays_match_definitions_exactly(topo, rng):
    """Given the same aligned 2n configurations, Sym, Asym, DA and FA agree to rounding."""
    shapes, _ = _population(topo, rng, pose=False)
    n = len(shapes)
    both = np.concatenate([shapes, topo.reflect(shapes)])
    ours = asy.decompose_object_symmetry(both)
    for i in range(n):
        np.testing.assert_allclose(ours.symmetric[i], (both[i] + both[n + i]) / 2, atol=1e-12)
        np.testing.assert_allclose(ours.asymmetric[i], (both[i] - both[n + i]) / 2, atol=1e-12)
    np.testing.assert_allclose(ours.directional, sum((both[i] - both[n + i]) / 2 for i in range(n)) / n, atol=1e-12)
    np.testing.assert_allclose(ours.fluctuating.sum(axis=0), 0, atol=1e-10)


def test_anova_sums_of_squares_decompose_total(topo, rng):
    """sum over the 2n aligned configurations of ||Y - M||^2 = 2 (SS_ind + SS_side + SS_ixs)."""
    shapes, _ = _population(topo, rng)
    ours = asy.object_symmetry(shapes, topo)
    an = asy.procrustes_anova(ours, topo)
    total = float(np.sum((ours.aligned - ours.mean) ** 2))
    parts = sum(r.ss for r in an.rows)
    assert total == pytest.approx(2 * parts, rel=1e-10)


def test_directional_asymmetry_is_recovered(topo, rng):
    """A population sharing one asymmetry D (plus small individual asymmetry) has DA close to D."""
    shapes, da = _population(topo, rng, n=40, da_scale=2.0, fa_scale=0.2)
    ours = asy.object_symmetry(shapes, topo)
    # the part of D that is an (infinitesimal) rigid motion of the mean is taken by the GPA:
    # expected DA = D minus its least-squares rigid component at the mean shape
    m = ours.mean - ours.mean.mean(0)
    rigid = [np.tile(e, (len(m), 1)) for e in np.eye(3)] + [np.cross(e, m) for e in np.eye(3)]
    b = np.array([r.ravel() for r in rigid]).T
    d_flat = da.ravel()
    expected = d_flat - b @ np.linalg.lstsq(b, d_flat, rcond=None)[0]
    # compare sizes (the frame is the GPA's): within 5 %
    assert np.sqrt(np.sum(ours.directional ** 2)) == pytest.approx(np.linalg.norm(expected), rel=0.05)
    s = ours.summary()
    assert s["directional_share_of_asymmetry"] > 0.8
    an = asy.procrustes_anova(ours, topo)
    assert an.row("side").p < 1e-6                     # DA is significant
    # and a population without DA: side is not significant
    shapes0, _ = _population(topo, rng, n=40, da_scale=0.0, fa_scale=0.5)
    an0 = asy.procrustes_anova(asy.object_symmetry(shapes0, topo), topo)
    assert an0.row("side").p > 0.01


def test_anova_table_values(topo, rng):
    shapes, _ = _population(topo, rng, n=6)
    ours = asy.object_symmetry(shapes, topo)
    an = asy.procrustes_anova(ours, topo)
    p, s, n = topo.n_pairs, topo.n_midline, 6
    df = asy.anova_degrees_of_freedom(n, p, s, scale=True)
    assert df == {"individual": (n - 1) * (3 * p + 2 * s - 4), "side": 3 * p + s - 3,
                  "individual x side": (n - 1) * (3 * p + s - 3)}
    ind, side, ixs = an.row("individual"), an.row("side"), an.row("individual x side")
    assert ind.df == (n - 1) * (3 * p + 2 * s - 3)       # unscaled GPA keeps the size dimension
    assert side.ms == pytest.approx(side.ss / side.df)
    assert ind.f == pytest.approx(ind.ms / ixs.ms)
    assert ind.p == pytest.approx(stats.f.sf(ind.f, ind.df, ixs.df))
    assert np.isnan(ixs.f)


def test_object_symmetry_bad_input(topo, rng):
    with pytest.raises(FittingError, match="at least two"):
        asy.object_symmetry(_base(topo, rng)[None], topo)
    with pytest.raises(MeshInputError):
        asy.decompose_object_symmetry(np.zeros((3, 25, 3)))


# ----------------------------------------------------------------------------- tangent projection, permutations
def test_tangent_projection_is_orthogonal_at_the_mean(rng):
    x = rng.normal(size=(6, 9, 3))
    m = x.mean(axis=0)
    t = asy.tangent_projection(x, m, 2.5)
    u = (m / np.linalg.norm(m)).ravel()
    resid = (t - 2.5 * u.reshape(m.shape)).reshape(6, -1)
    np.testing.assert_allclose(resid @ u, 0.0, atol=1e-12)              # on the tangent plane at 2.5 u
    np.testing.assert_allclose(t.mean(axis=0), 2.5 * u.reshape(m.shape), atol=1e-12)
    assert not np.shares_memory(t, x)


def test_permutation_p_values_are_seeded_and_counted(topo, rng):
    shapes, _ = _population(topo, rng, n=10, da_scale=0.05, fa_scale=0.5)
    osym = asy.object_symmetry(shapes, topo)
    a = asy.procrustes_anova(osym, topo, permutations=99, seed=3)
    b = asy.procrustes_anova(osym, topo, permutations=99, seed=3)
    c = asy.procrustes_anova(osym, topo, permutations=99, seed=4)
    np.testing.assert_array_equal([r.p_perm for r in a.rows], [r.p_perm for r in b.rows])   # NaN == NaN here
    for row in (a.row("individual"), a.row("side")):
        assert (row.p_perm * 100) == pytest.approx(round(row.p_perm * 100))   # a count over 100 values
        assert 0.01 <= row.p_perm <= 1.0
    assert np.isnan(a.row("individual x side").p_perm)                     # no replicates: nothing to test it against
    assert a.settings()["n_permutations"] == 99 and a.settings()["seed"] == 3
    assert any(x.p_perm != y.p_perm for x, y in zip(a.rows[:2], c.rows[:2]))   # another seed, other draws
    with pytest.raises(FittingError, match="permutations"):
        asy.procrustes_anova(osym, topo, permutations=-1)
