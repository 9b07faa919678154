"""Reproduce the experiments of §6 of the paper on the shipped data; writes docs/reproduction.md.

Run from the repository root (about 10 minutes at full size on this 2-core machine)::

    OPENBLAS_NUM_THREADS=1 python bench/reproduce_paper.py

Options: ``--subjects`` (ict_head population, default 1212 as in the paper), ``--makehuman``
(age-labelled population for Table 1, default 1212), ``--seed``, ``--out`` (default ``docs``).
Writes ``docs/reproduction.md``, the plots and metrics in ``docs/reproduction/`` (with the full
generated report) and the classification report in ``docs/reproduction/makehuman/``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from symfactor_core.datasets import generate_ict_population, generate_makehuman_population, load_dataset  # noqa: E402
from symfactor_core.pipeline import build_model  # noqa: E402
from symfactor_core.report import EvaluationSettings, evaluate_result, write_report  # noqa: E402

#: The paper's Table 1 (precision, recall, F-score).
PAPER_TABLE1 = {"PCA": (0.733, 0.735, 0.731), "Sym": (0.737, 0.741, 0.736), "Asym": (0.709, 0.712, 0.710),
                "Sym+Asym": (0.739, 0.741, 0.741)}


#: Component counts of the mean per-vertex generalisation curve (the rms curve has every count).
GRID = (1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 12, 15, 20, 25, 30, 40, 50, 60, 70, 80, 90, 100)


#: Component count of the second, low-count fitting and completion run.
LOW = 20


class Bars:
    """tqdm bars per stage (stderr)."""

    def __init__(self) -> None:
        self.bars = {}

    def __call__(self, stage, done, total):
        from tqdm import tqdm

        b = self.bars.get(stage)
        if b is None:
            b = self.bars[stage] = tqdm(total=total, desc=f"{stage:<14}", file=sys.stderr)
        b.n = done
        b.refresh()
        if done >= total:
            b.close()


def _at(curve: list, m: int, ms: list | None = None) -> float:
    """Value at m of a curve over 1..len (ms None) or over the counts ms."""
    return float(curve[m - 1] if ms is None else curve[list(ms).index(m)])


def verdict(ok: bool) -> str:
    return "**agrees**" if ok else "**does not agree**"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--subjects", type=int, default=1212)
    p.add_argument("--makehuman", type=int, default=1212)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--components", type=int, default=100)
    p.add_argument("--out", default=str(ROOT / "docs"))
    a = p.parse_args()
    out = Path(a.out)
    figdir = out / "reproduction"
    cmd = f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')} python bench/reproduce_paper.py" + (
        "" if len(sys.argv) == 1 else " " + " ".join(sys.argv[1:]))
    t_start = time.perf_counter()
    times = {}
    bars = Bars()

    # ------------------------------------------------------------------ ict_head population
    K = a.subjects
    t0 = time.perf_counter()
    pop = generate_ict_population(K, seed=a.seed)
    head = load_dataset("ict_head")
    res = build_model(pop.vertices, pop.topology, faces=pop.faces, baselines=True, progress=bars)
    times["ict pipeline"] = time.perf_counter() - t0
    grid = [m for m in GRID if m <= min(a.components, K - 2)]
    settings = EvaluationSettings(n_components=grid, specificity_samples=100,
                                  specificity_components=[1, 2, 5, 10, 20, 50, 100], seed=a.seed, dtype="float32")
    t0 = time.perf_counter()
    metrics, arrays = evaluate_result(res, settings, region=head.region, region_names=head.region_names,
                                      progress=bars, experiments=["spectra", "generalisation", "specificity",
                                                                  "fitting", "completion", "asymmetry"])
    # the same fitting and completion with few components (the paper's sizes leave no error to compare)
    m_low, _ = evaluate_result(res, EvaluationSettings(fit_components=LOW, seed=a.seed), experiments=["fitting", "completion"])
    metrics["fitting_low"], metrics["completion_low"] = m_low["fitting"], m_low["completion"]
    metrics["split_low"] = m_low["split"]
    times["ict evaluation"] = time.perf_counter() - t0
    metrics["source"] = {"description": f"{K} subjects from generate_ict_population(seed={a.seed}), random pose"}
    write_report(figdir, metrics, arrays, title="Reproduction: ict_head population",
                 intro=f"{K} subjects generated from ict_head (100 identity modes, random pose, no noise).")

    # ------------------------------------------------------------------ makehuman population (Table 1)
    t0 = time.perf_counter()
    mh = generate_makehuman_population(a.makehuman, seed=a.seed)
    res_mh = build_model(mh.vertices, mh.topology, faces=mh.faces, baselines=True, progress=bars)
    m_mh, arr_mh = evaluate_result(res_mh, EvaluationSettings(seed=a.seed), labels=mh.labels,
                                   label_names=mh.label_names, progress=bars,
                                   experiments=["spectra", "classification"])
    write_report(figdir / "makehuman", m_mh, arr_mh, title="Reproduction: makehuman_head age classification",
                 intro=f"{a.makehuman} subjects from generate_makehuman_population(seed={a.seed}).")
    times["makehuman"] = time.perf_counter() - t0
    total = time.perf_counter() - t_start

    # ------------------------------------------------------------------ narrative
    gen = metrics["generalisation"]
    comp = metrics["compactness"]
    spec = metrics["spectra_mm2"]
    fit = metrics["fitting"]
    cmpl = metrics["completion"]
    gms = gen["gpa_pca"]["n_components"]
    ms = [m for m in (5, 10, 20, 50, 100) if m in gms]
    L = []
    w = L.append
    w("# Reproduction of the paper's experiments (§6)")
    w("")
    w(f"Produced by one command, `{cmd}`, in {total / 60:.1f} minutes on this 2-core machine "
      f"(pipeline {times['ict pipeline']:.0f} s, ict evaluation {times['ict evaluation']:.0f} s, "
      f"makehuman {times['makehuman']:.0f} s). Every number is in `reproduction/metrics.json`; the full "
      "generated reports are `reproduction/report.md` and `reproduction/makehuman/report.md`.")
    w("")
    w("## Data, and why it is not the paper's")
    w("")
    w(f"The paper uses 1212 real head scans (the LYHM/Headspace data), which are not openly licensed. We use "
      f"**{K} subjects generated from `ict_head`** (ICT-FaceKit, MIT): the neutral head plus 100 identity "
      "modes with N(0, 1) weights, each subject in a random pose (up to 30°, 50 mm). 74 of the modes are "
      "exactly symmetric, 25 exactly antisymmetric and one mixed, and asymmetric variation is about "
      f"{100 * metrics['asymmetric_share_of_variance']:.1f} % of the total. So before posing the population lies on an exact "
      "100-dimensional affine subspace (75 symmetric + 26 asymmetric directions); after alignment a small "
      "pose residual spreads over many more directions. Real scans instead have a long tail of small modes "
      "and measurement noise. The pipeline is the paper's "
      f"(plane alignment, {res.config.symmetrisation} symmetrisation, SGPA, symmetric + asymmetric PCA) with "
      "the two baselines GPA + PCA and SGPA + PCA. For Table 1 we use "
      f"**{a.makehuman} subjects generated from `makehuman_head`** (CC0) with the four age groups of §6.5 "
      "(age targets blended by age, plus random shape and asymmetry targets).")
    w("")
    w("Errors are mean per-vertex Euclidean distances in mm (the generalisation curve at the counts "
      f"{', '.join(map(str, grid))} to keep the run short; `metrics.json` also has the root-mean-square "
      "error at every count). The symmetry-factored model with m components "
      "uses ceil(m/2) symmetric + floor(m/2) asymmetric ones (the fair count of §6.3). Generalisation is "
      "exact leave-one-out (each held-out subject reconstructed by the model of the other "
      f"{K - 1}); the alignment (GPA / SGPA) was done once on all subjects, as usual.")
    w("")

    # -- Fig. 4
    def n_for(var, share):
        v = np.asarray(var, float)
        c = np.cumsum(v) / v.sum()
        return int(np.searchsorted(c, share) + 1)

    ns = {k: n_for(spec[k], 0.95) for k in ("gpa_pca", "symmetric", "asymmetric")}
    ok4 = ns["asymmetric"] <= ns["symmetric"] <= ns["gpa_pca"]
    w("## Eigenvalues (Fig. 4)")
    w("")
    w("Paper: the asymmetry model needs fewer components to express its variation than the symmetry model, "
      "which needs fewer than the PCA model.")
    w("")
    w(f"Ours: 95 % of each model's own variance takes {ns['asymmetric']} asymmetric, {ns['symmetric']} "
      f"symmetric and {ns['gpa_pca']} GPA + PCA components. The claim {verdict(ok4)}.")
    w("")
    w("![Eigenvalues](reproduction/eigenvalues.png)")
    w("")

    # -- Fig. 5
    w("## Compactness (Fig. 5)")
    w("")
    w("Paper: with the fair count, the proposed model is slightly more compact than GPA + PCA and more "
      "compact than SGPA + PCA.")
    w("")
    w("| m | GPA + PCA | SGPA + PCA | symmetry-factored |")
    w("|---|---|---|---|")
    for m in ms:
        w(f"| {m} | {_at(comp['gpa_pca'], m):.4f} | {_at(comp['sgpa_pca'], m):.4f} | {_at(comp['symmetry_factored'], m):.4f} |")
    ok5 = all(_at(comp["symmetry_factored"], m) >= _at(comp["gpa_pca"], m) for m in ms if m < 50)
    w("")
    w(f"The claim {verdict(ok5)}. " + (
        "" if ok5 else
        "Giving half of the components to an asymmetric model that holds only a few per cent of the variance "
        "cannot capture as much variance as the same number of PCA components, which are by construction the "
        "most compact linear basis of the data. The paper's finding would need asymmetric eigenvalues comparable to the "
        "symmetric ones at the same rank, which is not the case in our data."))
    w("")
    w("![Compactness](reproduction/compactness.png)")
    w("")

    # -- Fig. 6
    w("## Generalisation (Fig. 6)")
    w("")
    w("Paper: the proposed model generalises significantly better than the PCA models; SGPA + PCA has "
      "slightly lower error than GPA + PCA.")
    w("")
    w("| m | GPA + PCA (mm) | SGPA + PCA (mm) | symmetry-factored (mm) |")
    w("|---|---|---|---|")
    for m in ms:
        w(f"| {m} | {_at(gen['gpa_pca']['mean_error_mm'], m, gms):.3f} | {_at(gen['sgpa_pca']['mean_error_mm'], m, gms):.3f} | "
          f"{_at(gen['symmetry_factored']['mean_error_mm'], m, gms):.3f} |")
    def ge(name, m):
        return _at(gen[name]["mean_error_mm"], m, gms)

    better_sf = [m for m in ms if ge("symmetry_factored", m) < ge("gpa_pca", m)]
    sg_better = [m for m in ms if ge("sgpa_pca", m) < ge("gpa_pca", m)]
    diff_sg = [abs(ge("sgpa_pca", m) - ge("gpa_pca", m)) for m in ms]
    m_last = max(gms)
    pca_last = ge("gpa_pca", m_last)
    w("")
    w(f"Symmetry-factored better than GPA + PCA at m = {better_sf or 'none of'} {'' if better_sf else 'these'}: the "
      f"first claim {verdict(len(better_sf) == len(ms))}. " + (
          "" if len(better_sf) == len(ms) else
          "At equal total components PCA spends them all on the largest directions of variation, while the "
          "fair count spends half on asymmetric modes worth ~3 % of the variance; on data like ours, where "
          "symmetric variation dominates and is spread over 75 directions, that costs more symmetric accuracy "
          "than the asymmetric modes gain" + (
              f" (with {m_last} components GPA + PCA is down to {pca_last:.3f} mm: the population is "
              "100-dimensional up to the alignment residual, while 50 symmetric modes cannot span its 75 "
              "symmetric directions)" if m_last >= 100 else "") + ". The paper's gain may come from its real data (noise and a long tail of modes that a "
          "symmetric model averages out) or from evaluating differently; the paper does not say how its "
          "leave-one-out fit treats symmetrisation of the held-out scan."))
    w(f"SGPA + PCA lower than GPA + PCA at m = {sg_better or 'none'}; the largest difference is "
      f"{max(diff_sg):.4f} mm: the second claim {verdict(len(sg_better) == len(ms))}" + (
          "." if len(sg_better) == len(ms) else
          f". The two stay within {max(diff_sg):.3f} mm. GPA minimises exactly the squared distances that PCA "
          "then models; SGPA fixes three of the six rigid degrees of freedom by each subject's own symmetry "
          "plane, which the subject's asymmetry tilts slightly, so it leaves a little more pose variation for "
          "PCA to model. Our subjects differ from an exact shape model only by a rigid pose, so there is no "
          "scanning noise or non-rigid misalignment for SGPA's constraint to protect against."))
    w("")
    w("![Generalisation](reproduction/generalisation.png)")
    w("")
    # specificity
    sp = metrics["specificity"]
    w("Specificity (not in the paper; ShapeWorks' definition, 100 samples per point): "
      + ", ".join(f"m = {m}: GPA + PCA {e1:.2f}, SGPA + PCA {e2:.2f}, symmetry-factored {e3:.2f} mm"
                  for m, e1, e2, e3 in zip(sp["gpa_pca"]["n_components"], sp["gpa_pca"]["mean_error_mm"],
                                           sp["sgpa_pca"]["mean_error_mm"], sp["symmetry_factored"]["mean_error_mm"])
                  if m in (10, 50, 100)) + ".")
    w("")
    w("![Specificity](reproduction/specificity.png)")
    w("")

    # -- Fig. 3
    sp_ = metrics["split"]
    cross = fit.get("crossing_mm_sf_vs_gpa_pca")
    t = np.asarray(fit["cdf_thresholds_mm"])
    w("## Fitting held-out subjects (Fig. 3)")
    w("")
    w("Paper: for per-vertex errors below 0.487 mm the standard PCA model is better; for larger errors "
      "(91.3 % of the data) the proposed model is better; SGPA improves PCA.")
    w("")
    w(f"Ours: {sp_['n_train']} training and {sp_['n_test']} held-out subjects, {sp_['pca_components']} PCA "
      f"components against {sp_['sym_components']} + {sp_['asym_components']}. Mean per-vertex error: "
      f"GPA + PCA {fit['gpa_pca']['mean_mm']:.3f}, SGPA + PCA {fit['sgpa_pca']['mean_mm']:.3f}, "
      f"symmetry-factored {fit['symmetry_factored']['mean_mm']:.3f} mm.")
    if cross is not None:
        share_above = float(1 - np.interp(cross, t, fit["cdf"]["symmetry_factored"]))
        w(f"The symmetry-factored curve is above GPA + PCA for errors above {cross:.3f} mm "
          f"({100 * share_above:.1f} % of the vertices have larger errors): the claim "
          f"{verdict(fit['symmetry_factored']['mean_mm'] < fit['gpa_pca']['mean_mm'])} in shape.")
    else:
        w("The symmetry-factored curve is never above GPA + PCA at the larger errors: the claim "
          f"{verdict(False)} at this size. With 200 components the PCA models span the whole "
          "100-dimensional population and fit held-out subjects up to the alignment residual; 100 symmetric "
          "modes also span its 75 symmetric directions, so all errors are a few hundredths of a millimetre "
          "and what is left is the alignment residual, which 200 free modes absorb slightly better than "
          "100 + 100 constrained ones.")
    fl, sl = metrics["fitting_low"], metrics["split_low"]
    cross_l = fl.get("crossing_mm_sf_vs_gpa_pca")
    ok3 = fl["symmetry_factored"]["mean_mm"] < fl["gpa_pca"]["mean_mm"]
    w("")
    w(f"With few components ({sl['pca_components']} PCA against {sl['sym_components']} + {sl['asym_components']}, "
      "same split), where the models cannot span the population: mean per-vertex error GPA + PCA "
      f"{fl['gpa_pca']['mean_mm']:.3f}, SGPA + PCA {fl['sgpa_pca']['mean_mm']:.3f}, symmetry-factored "
      f"{fl['symmetry_factored']['mean_mm']:.3f} mm"
      + (f"; the symmetry-factored curve is above GPA + PCA for errors above {cross_l:.3f} mm" if cross_l is not None else "")
      + f". Here the claim {verdict(ok3)} (a joint least-squares fit of all components, eq. 12).")
    w("")
    w("![Fitting CDF](reproduction/fitting_cdf.png)")
    w("")

    # -- Fig. 8
    w("## Half-head completion (Fig. 8)")
    w("")
    w("Paper: from one half of the head (plus the midline) the two-step symmetry-factored fit completes the "
      "other half better than mirroring and than a PCA fit (606 training subjects, 200 PCA components against "
      "100 + 100).")
    w("")
    w("| method | mean (mm) | median (mm) | 95th percentile (mm) |")
    w("|---|---|---|---|")
    for k, name in (("mirroring", "mirroring"), ("sgpa_pca", "SGPA + PCA fit"), ("symmetry_factored", "two-step symmetry-factored")):
        w(f"| {name} | {cmpl[k]['mean_mm']:.3f} | {cmpl[k]['median_mm']:.3f} | {cmpl[k]['p95_mm']:.3f} |")
    ok8 = cmpl["symmetry_factored"]["mean_mm"] < min(cmpl["mirroring"]["mean_mm"], cmpl["sgpa_pca"]["mean_mm"])
    ok8m = cmpl["symmetry_factored"]["mean_mm"] < cmpl["mirroring"]["mean_mm"]
    w("")
    w(f"Better than mirroring: {verdict(ok8m)}; better than both: {verdict(ok8)}. " + (
        "" if ok8 else
        "A half head is fitted equally well by symmetric and antisymmetric patterns (on one side they are the "
        "same displacements), so step (i) of the two-step fit lets the symmetric modes absorb part of the "
        "subject's asymmetry, which step (ii) cannot take back; a joint least-squares PCA fit has no such "
        "bias when, as here, the population is low-dimensional and every subject lies in the model's span."))
    w("")
    cl_ = metrics["completion_low"]
    w(f"With {metrics['split_low']['pca_components']} PCA components against "
      f"{metrics['split_low']['sym_components']} + {metrics['split_low']['asym_components']}: mirroring "
      f"{cl_['mirroring']['mean_mm']:.3f}, SGPA + PCA {cl_['sgpa_pca']['mean_mm']:.3f}, two-step "
      f"symmetry-factored {cl_['symmetry_factored']['mean_mm']:.3f} mm.")
    w("")
    w("![Completion CDF](reproduction/completion_cdf.png)")
    w("")
    if "region_completion" in metrics:
        rc = metrics["region_completion"]
        w(f"Completing a missing region (not in the paper): '{rc['completed']}' from '{rc['observed']}': "
          f"SGPA + PCA {rc['sgpa_pca']['mean_mm']:.3f} mm, two-step symmetry-factored "
          f"{rc['symmetry_factored']['mean_mm']:.3f} mm mean per-vertex error.")
        w("")
        w("![Region completion CDF](reproduction/region_completion_cdf.png)")
        w("")

    # -- Table 1
    cl = m_mh["classification"]["results"]
    w("## Age classification (Table 1)")
    w("")
    w(f"Linear SVM (standardised features), {m_mh['classification']['results']['PCA']['n_folds']}-fold stratified "
      f"cross-validation, four age groups {m_mh['classification']['label_names']} with "
      f"{m_mh['classification']['counts']} subjects; macro-averaged scores.")
    w("")
    w("| features | paper P / R / F | ours P / R / F |")
    w("|---|---|---|")
    for k, (pp, pr, pf) in PAPER_TABLE1.items():
        r = cl[k]
        w(f"| {k} | {pp:.3f} / {pr:.3f} / {pf:.3f} | {r['precision']:.3f} / {r['recall']:.3f} / {r['f_score']:.3f} |")
    f = {k: v["f_score"] for k, v in cl.items()}
    claims = [("Sym better than PCA", f["Sym"] > f["PCA"]), ("Asym worse than PCA", f["Asym"] < f["PCA"]),
              ("Sym+Asym better than PCA and than Sym", f["Sym+Asym"] > max(f["PCA"], f["Sym"]))]
    w("")
    w("Paper's ordering: " + "; ".join(f"{n}: {verdict(ok)}" for n, ok in claims) + ". "
      "The makehuman population's age groups come from artist-made age targets, which are symmetric, so "
      "age is written almost only in the symmetric shape; its asymmetry targets are drawn independently of "
      "age, so asymmetric parameters carry little age information. The absolute scores depend on how "
      "strongly the generator mixes age with other shape variation and are not comparable to the paper's.")
    w("")
    w("![Classification](reproduction/makehuman/classification.png)")
    w("")

    # -- asymmetry
    asy_ = metrics["asymmetry"]
    da = asy_["directional_fluctuating"]
    an = asy_["procrustes_anova"]
    w("## Clinical asymmetry (not in the paper)")
    w("")
    w(f"Whole-head asymmetry index (mean distance to the symmetrised mesh) over the population: "
      f"{asy_['population_whole_mean_mm']['mean']:.3f} ± {asy_['population_whole_mean_mm']['sd']:.3f} mm. "
      f"Directional asymmetry (object symmetry, Morpho's definitions) carries "
      f"{100 * da['directional_share_of_asymmetry']:.2f} % of the asymmetric sum of squares, "
      f"{da['directional_vertex_mean_mm']:.3f} mm per vertex on average against "
      f"{da['fluctuating_vertex_rms_mean_mm']:.3f} mm of fluctuating asymmetry. The generator draws the "
      "asymmetric weights with zero mean and the template is symmetric (0.00006 mm), so the true DA is zero "
      "and what we see is the sampling mean of the subjects' asymmetry. The Procrustes ANOVA gives "
      f"F = {an['side']['F']:.3f} for side with a nominal p = {an['side']['p']:.3g}, and F = "
      f"{an['individual']['F']:.1f} for individual. Read the side test with care: its degrees of freedom "
      f"({an['side']['df']} and {an['individual x side']['df']}) count every vertex coordinate as varying "
      "independently, but the asymmetry of this population lives in about 26 directions; the sampling spread "
      "of F around 1 is then about sqrt(2/26) = 0.28, so " + (
          f"F = {an['side']['F']:.2f} is ordinary noise even though the nominal p-value is tiny"
          if abs(an['side']['F'] - 1) < 3 * 0.28 else
          f"F = {an['side']['F']:.2f} does point to a real DA") + ". The same caveat applies to dense meshes of real heads, whose neighbouring vertices "
      "move together.")
    w("")
    w("![Asymmetry map](reproduction/asymmetry_map.png)")
    w("")
    w("![DA and FA](reproduction/directional_fluctuating.png)")
    w("")
    (out / "reproduction.md").write_text("\n".join(L) + "\n")
    print(f"wrote {out / 'reproduction.md'} in {total:.0f} s ({json.dumps({k: round(v) for k, v in times.items()})})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
