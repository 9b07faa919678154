"""Procrustes ANOVA with replicates against independent readings of Morpho and geomorph.

Issue 13, item 1. Everything on the reference side is written here from the peers'
definitions, never by calling symfactor's GPA, decomposition or ANOVA:

* Morpho ``procSym(pairedLM=..., scale, CSinit, orp)`` + ``procAOVsym(indnames=...)``: unit
  centroid size first, full Procrustes GPA (rotation by SVD, the Ten Berge / Dryden-Mardia
  eigenvector scale step), the mean normalised to unit centroid size, ``orp`` tangent
  projection ``x - (x.u)u + u``, Sym/Asym per configuration, the table with replicates from
  per-individual means, Morpho's degrees of freedom (always -4 and -7), F and parametric p.
* geomorph ``bilat.symmetry(object.sym=TRUE, ind, replicate)``: ``gpagen`` (partial Procrustes
  at unit centroid size + the same projection), once on the raw data and once on the
  originals + relabelled reflections, then the type I linear model ``Y ~ ind + side + ind/side``
  on the 2n rows with R-style contrasts by least squares, observation degrees of freedom,
  F = ind/ind:side, side/ind:side, ind:side/residual, and p by residual randomisation of the
  reduced models (written out row by row on the full data, not on a Gram matrix).

Acceptance (issue 13): every row (SS, MS, df, F, p) within 1e-8 relative. Data: generated
heads-like landmark sets with known directional asymmetry, fluctuating asymmetry and
measurement error, two replicates per individual, each replicate in its own random pose.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from symfactor_core import asymmetry as asy
from symfactor_core.errors import FittingError
from symfactor_core.topology import SymmetricTopology

REL = 1e-8
N_PAIRS, N_MID = 10, 5
PAIRS = np.stack([np.arange(N_PAIRS), np.arange(N_PAIRS, 2 * N_PAIRS)], axis=1)
MIDLINE = np.arange(2 * N_PAIRS, 2 * N_PAIRS + N_MID)
K = 2 * N_PAIRS + N_MID


@pytest.fixture
def topo() -> SymmetricTopology:
    return SymmetricTopology.from_pairs(PAIRS, K, MIDLINE)


# ----------------------------------------------------------------------------- data with known truth
def _reflect_relabel(a):
    """Morpho / geomorph: x -> -x, then the paired rows swapped (midline unchanged)."""
    b = a * np.array([-1.0, 1.0, 1.0])
    out = b.copy()
    out[..., PAIRS[:, 0], :] = b[..., PAIRS[:, 1], :]
    out[..., PAIRS[:, 1], :] = b[..., PAIRS[:, 0], :]
    return out


def _sym(d):
    return 0.5 * (d + _reflect_relabel(d))


def _antisym(d):
    return 0.5 * (d - _reflect_relabel(d))


def population(rng, n_ind=12, n_rep=2, da=1.0, fa=0.5, me=0.3, sym=4.0, pose=True):
    """(n_ind * n_rep, K, 3) mm, individual ids, in replicate-major order (ids shuffled).

    Symmetric base (about 40 mm across) + symmetric individual variation (sd ``sym``) + one
    shared antisymmetric displacement (DA, sd ``da``) + individual antisymmetric displacement
    (FA, sd ``fa``) + per-scan isotropic noise (measurement error, sd ``me``), then a random
    rigid pose per scan.
    """
    base = rng.normal(scale=40.0, size=(K, 3))
    base[PAIRS[:, 0], 0] = np.abs(base[PAIRS[:, 0], 0]) + 10
    base = _sym(base)
    d_da = _antisym(rng.normal(scale=da, size=(K, 3)))
    shapes, ids = [], []
    for i in range(n_ind):
        ind = base + _sym(rng.normal(scale=sym, size=(K, 3))) + d_da + _antisym(rng.normal(scale=fa, size=(K, 3)))
        for _ in range(n_rep):
            s = ind + rng.normal(scale=me, size=(K, 3))
            if pose:
                r = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
                s = s @ r.T + rng.uniform(-30, 30, 3)
            shapes.append(s)
            ids.append(f"subject-{i:02d}")
    order = rng.permutation(len(shapes))
    return np.array(shapes)[order], [ids[j] for j in order]


# ----------------------------------------------------------------------------- independent Morpho
def _kabsch_reflect(x, m):
    """Orthogonal matrix (reflection allowed, as Morpho's default reflect=TRUE) fitting x onto m."""
    u, _, vt = np.linalg.svd(x.T @ m)
    return u @ vt


def _kabsch_proper(x, m):
    u, _, vt = np.linalg.svd(x.T @ m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def morpho_gpa(a, scale, csinit, tol=1e-14, max_iter=5000):
    """ProcGPA: centre (and unit CS if csinit), rotate onto the mean, Ten Berge scale step."""
    x = [c - c.mean(0) for c in a]
    if csinit:
        x = [c / np.sqrt(np.sum(c ** 2)) for c in x]
    mshape = x[0].copy()
    for _ in range(max_iter):
        x = [c @ _kabsch_reflect(c, mshape) for c in x]
        if scale:
            v = np.array([c.ravel() for c in x])
            norms = np.sqrt(np.sum(v ** 2, axis=1))
            corr = (v @ v.T) / np.outer(norms, norms)
            w, vec = np.linalg.eigh(corr)
            phi = np.abs(vec[:, -1])
            beta = np.sqrt(np.sum(norms ** 2) / norms ** 2) * phi
            x = [b * c for b, c in zip(beta, x)]
        new = np.mean(x, axis=0)
        if csinit:
            size = np.sqrt(np.sum(new ** 2))
            new = new / size
            if scale:
                x = [c / size for c in x]
        done = np.sqrt(np.mean((new - mshape) ** 2)) < tol
        mshape = new
        if done:
            break
    assert all(np.linalg.det(_kabsch_reflect(c, mshape)) > 0 for c in x)   # no reflection was used
    return np.array(x), mshape


def morpho_orp(x, mshape):
    u = mshape.ravel() / np.sqrt(np.sum(mshape ** 2))
    flat = x.reshape(len(x), -1)
    return np.array([(f - (f @ u) * u + u).reshape(mshape.shape) for f in flat])


def morpho_procsym(a, scale=True, csinit=True, orp=True):
    n = len(a)
    rot, mshape = morpho_gpa(np.concatenate([a, _reflect_relabel(a)]), scale, csinit)
    procrot = morpho_orp(rot, mshape) if (orp and csinit) else rot
    sym = np.array([(procrot[i] + procrot[n + i]) / 2 for i in range(n)])
    asym = np.array([procrot[i] - sym[i] for i in range(n)])
    asymmean = asym.mean(axis=0)
    return {"Symtan": np.array([(s - mshape).ravel() for s in sym]),
            "Asymtan": np.array([(s - asymmean).ravel() for s in asym]), "asymmean": asymmean, "n": n}


def morpho_procaovsym(ps, indnames):
    """procAOVsym: rows ind, side, ind.x.side, error -> SS, MS, df, F, p."""
    levels = sorted(set(indnames))
    groups = [[j for j, name in enumerate(indnames) if name == lev] for lev in levels]
    r = len(groups[0])
    assert all(len(g) == r for g in groups)
    nlev, pl, sl = len(levels), N_PAIRS, N_MID
    df = [(nlev - 1) * (3 * pl + 2 * sl - 4), 3 * pl + sl - 3, (nlev - 1) * (3 * pl + sl - 3),
          (r - 1) * nlev * (3 * (2 * pl + sl) - 7)]
    side = float(np.sum(ps["asymmean"] ** 2)) * ps["n"]
    if r > 1:
        ind = sum(float(np.sum(ps["Symtan"][g].mean(axis=0) ** 2)) * len(g) for g in groups)
        ixs = sum(float(np.sum(ps["Asymtan"][g].mean(axis=0) ** 2)) * len(g) for g in groups)
    else:
        ind, ixs = float(np.sum(ps["Symtan"] ** 2)), float(np.sum(ps["Asymtan"] ** 2))
    allsq = float(np.sum(ps["Asymtan"] ** 2 + ps["Symtan"] ** 2)) + side
    res = allsq - (ind + ixs + side)
    ss = [ind, side, ixs, res]
    ms = [s / d if d else float("nan") for s, d in zip(ss, df)]
    f = [ms[0] / ms[2], ms[1] / ms[2], ms[2] / ms[3] if r > 1 else float("nan")]
    p = [stats.f.sf(f[0], df[0], df[2]), stats.f.sf(f[1], df[1], df[2]),
         stats.f.sf(f[2], df[2], df[3]) if r > 1 else float("nan")]
    names = ["individual", "side", "individual x side", "error"]
    return {nm: {"SS": ss[j], "MS": ms[j], "df": df[j], "F": f[j] if j < 3 else float("nan"),
                 "p": p[j] if j < 3 else float("nan")} for j, nm in enumerate(names)}


# ----------------------------------------------------------------------------- independent geomorph
def gpagen(a, tol=1e-14, max_iter=5000):
    """Partial Procrustes at unit centroid size (proper rotations), then the tangent projection."""
    x = [c - c.mean(0) for c in a]
    x = [c / np.sqrt(np.sum(c ** 2)) for c in x]
    m = x[0].copy()
    for _ in range(max_iter):
        x = [c @ _kabsch_proper(c, m) for c in x]
        new = np.mean(x, axis=0)
        new = new / np.sqrt(np.sum(new ** 2))
        done = np.sqrt(np.mean((new - m) ** 2)) < tol
        m = new
        if done:
            break
    return morpho_orp(np.array(x), m)


def _dummies(labels):
    """R treatment contrasts: one column per level but the first."""
    levels = sorted(set(labels))
    return np.array([[1.0 if lab == lev else 0.0 for lev in levels[1:]] for lab in labels])


def geomorph_designs(ind, side):
    """Cumulative model matrices for Y ~ ind + side + ind:side (model.matrix with contrasts)."""
    one = np.ones((len(ind), 1))
    di, ds = _dummies(ind), _dummies(side)
    inter = np.stack([di[:, a] * ds[:, 0] for a in range(di.shape[1])], axis=1)
    x1 = np.hstack([one, di])
    x2 = np.hstack([x1, ds])
    x3 = np.hstack([x2, inter])
    return [one, x1, x2, x3]


def _fit(x, y):
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    return x @ coef


def _rss(x, y):
    return float(np.sum((y - _fit(x, y)) ** 2))


def geomorph_table(y, ind, side, replicated, perms):
    """Type I SS, observation df, geomorph's F and RRPP p on the 2n rows ``y`` (2n, 3k)."""
    xs = geomorph_designs(ind, side)
    if not replicated:
        xs = xs[:3]                      # Y ~ ind + side: ind:side is the residual
    dfs = [np.linalg.matrix_rank(xs[j]) - np.linalg.matrix_rank(xs[j - 1]) for j in range(1, len(xs))]
    df_res = len(y) - np.linalg.matrix_rank(xs[-1])

    def ss_terms(yy):
        out = [_rss(xs[j - 1], yy) - _rss(xs[j], yy) for j in range(1, len(xs))]
        return out + [_rss(xs[-1], yy)]

    ss = ss_terms(y)
    df = dfs + [df_res]
    names = ["individual", "side", "individual x side", "error"][:len(ss)]
    if not replicated:
        names = ["individual", "side", "individual x side"]
    # F: ind and side against ind:side (the residual without replicates), ind:side against the residual
    tests = {0: 2, 1: 2} if replicated else {0: 2, 1: 2}
    if replicated:
        tests[2] = 3

    def f_of(sss, j, d):
        return (sss[j] / df[j]) / (sss[d] / df[d])

    p = {}
    f_obs = {j: f_of(ss, j, d) for j, d in tests.items()}
    for j, d in tests.items():
        fit_red = _fit(xs[j], y)           # the reduced model of term j+1 is xs[j]
        res_red = y - fit_red
        count = 0
        for perm in np.concatenate([np.arange(len(y))[None, :], perms]):
            yb = fit_red + res_red[perm]
            fb = f_of(ss_terms(yb), j, d)
            count += fb >= f_obs[j] * (1 - 1e-10)
        p[j] = count / (len(perms) + 1)
    return {nm: {"SS": ss[j], "df": df[j], "MS": ss[j] / df[j], "F": f_obs.get(j, float("nan")),
                 "p": p.get(j, float("nan"))} for j, nm in enumerate(names)}


def geomorph_bilat(a, ids, perms):
    """bilat.symmetry(object.sym=TRUE): gpagen, reflect + relabel, gpagen, the linear model."""
    first = gpagen(a)
    both = gpagen(np.concatenate([first, _reflect_relabel(first)]))
    y = both.reshape(len(both), -1)
    n = len(a)
    replicated = len(set(ids)) < n
    return geomorph_table(y, list(ids) * 2, [1] * n + [2] * n, replicated, perms), first


def rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


# ----------------------------------------------------------------------------- acceptance: Morpho
@pytest.mark.parametrize("tangent", ["orp", "none"])
def test_anova_with_replicates_equals_morpho(topo, rng, tangent):
    """procSym(scale=TRUE, CSinit=TRUE, orp) + procAOVsym(indnames): every row within 1e-8."""
    shapes, ids = population(rng)
    ref = morpho_procaovsym(morpho_procsym(shapes, orp=(tangent == "orp")), ids)
    ours = asy.object_symmetry(shapes, topo, scale=True, individuals=ids, tangent=tangent, tol=1e-14, max_iter=5000)
    an = asy.procrustes_anova(ours, topo, df_convention="morpho")
    assert [r.effect for r in an.rows] == ["individual", "side", "individual x side", "error"]
    assert an.n_individuals == 12 and an.n_replicates == 2
    worst = {}
    for r in an.rows:
        m = ref[r.effect]
        assert r.df == m["df"], r.effect
        diffs = {"SS": rel(r.ss_shape, m["SS"]), "MS": rel(r.ms_shape, m["MS"])}
        # mm^2 against Procrustes units: the factor is the squared mean centroid size
        diffs["SS_mm2"] = rel(r.ss, m["SS"] * an.centroid_size ** 2)
        if r.effect != "error":
            diffs["F"], diffs["p"] = rel(r.f, m["F"]), rel(r.p, m["p"])
        worst[r.effect] = max(diffs.values())
        assert worst[r.effect] < REL, (r.effect, diffs)
    print(f"max relative difference to Morpho (tangent={tangent}):", {k: f"{v:.1e}" for k, v in worst.items()})
    # the effects are real: DA, FA and measurement error are each detected against the next
    assert an.row("side").p < 1e-3 and an.row("individual x side").p < 1e-3


def test_anova_unscaled_equals_morpho_in_mm(topo, rng):
    """procSym(scale=FALSE, CSinit=FALSE): SS in mm^2 directly; df as Morpho ('morpho') and exact."""
    shapes, ids = population(rng)
    ref = morpho_procaovsym(morpho_procsym(shapes, scale=False, csinit=False, orp=False), ids)
    ours = asy.object_symmetry(shapes, topo, scale=False, individuals=ids, tol=1e-14, max_iter=5000)
    an = asy.procrustes_anova(ours, topo, df_convention="morpho")
    worst = {}
    for r in an.rows:
        m = ref[r.effect]
        assert r.df == m["df"]
        diffs = [rel(r.ss, m["SS"]), rel(r.ms, m["MS"])]
        if r.effect != "error":
            diffs += [rel(r.f, m["F"]), rel(r.p, m["p"])]
        worst[r.effect] = max(diffs)
        assert worst[r.effect] < REL, r.effect
    print("max relative difference to Morpho (unscaled, mm^2):", {k: f"{v:.1e}" for k, v in worst.items()})
    exact = asy.procrustes_anova(ours, topo)            # the default: size is a shape-space dimension here
    n, p, s = 12, N_PAIRS, N_MID
    assert exact.df_convention == "exact"
    assert exact.row("individual").df == (n - 1) * (3 * p + 2 * s - 3)
    assert exact.row("error").df == n * (3 * K - 6)
    assert exact.row("side").df == an.row("side").df


# ----------------------------------------------------------------------------- acceptance: geomorph
def test_anova_with_replicates_equals_geomorph(topo, rng):
    """bilat.symmetry(object.sym=TRUE, replicate): 2x our SS, its df, F and RRPP p within 1e-8.

    geomorph runs gpagen on the raw data before reflecting, and that first projection changes
    the shapes slightly; we are given its first-stage coordinates (as a geomorph user would
    pass ``gpagen(A)$coords``), then the second stage is ours.
    """
    shapes, ids = population(rng, n_ind=8, da=0.1)         # weak DA: side's p is not at its floor
    n_perm, seed = 99, 7
    perms = np.array(_perms(2 * len(shapes), n_perm, seed))
    ref, first = geomorph_bilat(shapes, ids, perms)
    ours = asy.object_symmetry(first, topo, scale=True, scaling="partial", tangent="orp", individuals=ids,
                               tol=1e-14, max_iter=5000)
    an = asy.procrustes_anova(ours, topo, df_convention="geomorph", permutations=n_perm, seed=seed)
    worst = {}
    for r in an.rows:
        g = ref[r.effect]
        assert r.df == g["df"], r.effect
        diffs = {"SS": rel(2 * r.ss_shape, g["SS"]), "MS": rel(2 * r.ms_shape, g["MS"])}
        if r.effect != "error":
            diffs["F"] = rel(r.f, g["F"])
            assert r.p_perm == g["p"], r.effect                 # same permutations, same count
        worst[r.effect] = max(diffs.values())
        assert worst[r.effect] < REL, (r.effect, diffs)
    print("max relative difference to geomorph:", {k: f"{v:.1e}" for k, v in worst.items()},
          "p_perm:", {r.effect: r.p_perm for r in an.rows})
    assert an.n_permutations == n_perm and an.seed == seed


def test_the_parity_tests_can_fail(topo, rng):
    """The options the tests above pin down change the table by far more than their tolerance."""
    shapes, ids = population(rng)

    def table(**kw):
        o = asy.object_symmetry(shapes, topo, scale=True, individuals=ids, tol=1e-14, max_iter=5000, **kw)
        return asy.procrustes_anova(o, topo)

    morpho, plain, partial = table(tangent="orp"), table(tangent="none"), table(tangent="orp", scaling="partial")
    # orp moves only the symmetric part (Asym is orthogonal to the symmetric tangent point)
    assert rel(plain.row("individual").ss, morpho.row("individual").ss) > 1e3 * REL
    assert rel(plain.row("error").ss, morpho.row("error").ss) > 1e3 * REL
    assert rel(plain.row("side").ss, morpho.row("side").ss) < 1e-12
    assert all(rel(a.ss, b.ss) > 1e3 * REL for a, b in zip(partial.rows, morpho.rows))
    unscaled = asy.procrustes_anova(asy.object_symmetry(shapes, topo, individuals=ids), topo)
    assert unscaled.row("individual").df != asy.procrustes_anova(
        asy.object_symmetry(shapes, topo, individuals=ids), topo, df_convention="morpho").row("individual").df


def _perms(n_rows, n, seed):
    """The documented permutation stream: default_rng(seed).permutation(n_rows), n times."""
    rng = np.random.default_rng(seed)
    return [rng.permutation(n_rows) for _ in range(n)]


def test_geomorph_without_replicates(topo, rng):
    """One scan per individual: Y ~ ind + side, ind:side is the residual; SS x2 and F agree."""
    shapes, ids = population(rng, n_ind=10, n_rep=1, me=0.0)
    perms = np.array(_perms(2 * len(shapes), 19, 3))
    ref, first = geomorph_bilat(shapes, ids, perms)
    ours = asy.object_symmetry(first, topo, scale=True, scaling="partial", tangent="orp", tol=1e-14, max_iter=5000)
    an = asy.procrustes_anova(ours, topo, df_convention="geomorph", permutations=19, seed=3)
    assert [r.effect for r in an.rows] == ["individual", "side", "individual x side"]
    for r in an.rows:
        g = ref[r.effect]
        assert r.df == g["df"] and rel(2 * r.ss_shape, g["SS"]) < REL
    for e in ("individual", "side"):
        assert rel(an.row(e).f, ref[e]["F"]) < REL and an.row(e).p_perm == ref[e]["p"]


# ----------------------------------------------------------------------------- ground truth
def test_permutation_p_values_follow_the_truth(topo, rng):
    """Strong DA: side at the smallest possible p; no FA beyond measurement error: ind x side not
    significant; measurement error well below FA: ind x side at the smallest p."""
    n_perm = 199
    shapes, ids = population(rng, n_ind=10, da=1.5, fa=0.0, me=0.4)
    an = asy.procrustes_anova(asy.object_symmetry(shapes, topo, scale=True, individuals=ids), topo,
                              permutations=n_perm, seed=1)
    assert an.row("side").p_perm == pytest.approx(1 / (n_perm + 1))
    assert an.row("individual x side").p_perm > 0.05
    assert an.row("individual x side").p > 0.05
    shapes, ids = population(rng, n_ind=10, da=0.0, fa=1.0, me=0.2)
    an = asy.procrustes_anova(asy.object_symmetry(shapes, topo, scale=True, individuals=ids), topo,
                              permutations=n_perm, seed=1)
    assert an.row("individual x side").p_perm == pytest.approx(1 / (n_perm + 1))
    assert an.row("side").p_perm > 0.01
    # the error mean square estimates the measurement-error variance per coordinate: with two scans
    # per individual and isotropic noise of sd sigma, SS_error = sum_i ||e_i1 - e_i2||^2 / 2 less what
    # the unscaled GPA absorbs (6 rigid dimensions per scan), E = n sigma^2 (3K - 6) = sigma^2 df (exact df)
    shapes, ids = population(rng, n_ind=30, da=0.5, fa=0.5, me=0.4)
    an = asy.procrustes_anova(asy.object_symmetry(shapes, topo, scale=False, individuals=ids), topo)
    assert an.row("error").ms == pytest.approx(0.4 ** 2, rel=0.1)        # chi^2 on 2070 df: sd 3 %


def test_replicates_separate_fa_from_measurement_error(topo, rng):
    """Averaging two scans per individual halves the measurement-error variance in the FA estimate."""
    shapes, ids = population(rng, n_ind=30, da=0.5, fa=0.0, me=0.4, pose=False)
    osym = asy.object_symmetry(shapes, topo, individuals=ids)
    per_mesh = float(np.mean(np.sum(osym.fluctuating ** 2, axis=(1, 2))))
    per_ind = float(np.mean(np.sum(osym.individual_fluctuating() ** 2, axis=(1, 2))))
    assert osym.individual_fluctuating().shape == (30, K, 3)
    assert per_ind / per_mesh == pytest.approx(0.5, rel=0.1)     # no FA: only error, averaged over 2
    np.testing.assert_array_equal(asy.object_symmetry(shapes, topo).individual_fluctuating(),
                                  asy.object_symmetry(shapes, topo).fluctuating)


def test_sums_of_squares_add_up_with_replicates(topo, rng):
    """Over the 2n aligned configurations sum ||Y - M||^2 = 2 (SS_ind + SS_side + SS_ixs + SS_error)."""
    shapes, ids = population(rng)
    ours = asy.object_symmetry(shapes, topo, scale=True, individuals=ids)
    an = asy.procrustes_anova(ours, topo)
    total = float(np.sum((ours.aligned - ours.mean) ** 2))
    assert total == pytest.approx(2 * sum(r.ss for r in an.rows), rel=1e-10)
    assert sum(r.share for r in an.rows) == pytest.approx(1.0, rel=1e-12)


def test_replicate_input_is_checked(topo, rng):
    shapes, ids = population(rng, n_ind=4)
    with pytest.raises(FittingError, match="one id per mesh"):
        asy.object_symmetry(shapes, topo, individuals=ids[:-1])
    with pytest.raises(FittingError, match="same number of replicates"):
        asy.object_symmetry(shapes[:-1], topo, individuals=ids[:-1])
    with pytest.raises(FittingError, match="needs scale=True"):
        asy.object_symmetry(shapes, topo, tangent="orp")
    with pytest.raises(FittingError, match="df convention"):
        asy.anova_degrees_of_freedom(4, N_PAIRS, N_MID, convention="bogus")  # type: ignore[arg-type]
    # the ids may be any labels; order does not matter
    a = asy.procrustes_anova(asy.object_symmetry(shapes, topo, individuals=ids), topo)
    codes = {name: j for j, name in enumerate(sorted(set(ids)))}
    b = asy.procrustes_anova(asy.object_symmetry(shapes, topo, individuals=[codes[i] * 7 + 3 for i in ids]), topo)
    for ra, rb in zip(a.rows, b.rows):
        assert ra.ss == pytest.approx(rb.ss, rel=1e-12)
