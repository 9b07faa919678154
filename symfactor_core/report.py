"""The §6 evaluation as one run, and its report: ``report.md``, ``report.html``, PNG plots and
``metrics.json`` (every number).

:func:`evaluate_result` runs every experiment of §6 on a :class:`~symfactor_core.pipeline.PipelineResult`
and returns a plain ``dict`` of metrics (JSON-ready) plus the arrays the plots need;
:func:`write_report` writes the files. Plots use matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import asymmetry as asy
from . import evaluation as ev
from . import fitting as fit
from ._files import atomic_write
from ._json import jsonable
from .errors import FittingError, MeshInputError
from .model import PCAModel, SymmetryFactoredModel
from .progress import Cancel, Progress, check_cancel, sub_progress

__all__ = [
    "EvaluationSettings",
    "Report",
    "evaluate_result",
    "write_report",
    "REPORT_FILES",
]

#: Names of the PNG plots a full report writes (some are skipped when the data lacks labels or
#: regions; the report says so).
REPORT_FILES = (
    "report.md", "report.html", "metrics.json", "eigenvalues.png", "compactness.png",
    "generalisation.png", "specificity.png", "fitting_cdf.png", "completion_cdf.png",
    "classification.png", "anova.png", "asymmetry_map.png", "directional_fluctuating.png",
)

#: The stages of :func:`evaluate_result` in order: (experiment, progress text).
STAGES = (("spectra", "spectra"), ("generalisation", "LOO GPA+PCA"), ("generalisation", "LOO SGPA+PCA"),
          ("generalisation", "LOO sym-fact"), ("specificity", "specificity"), ("fitting", "fitting"),
          ("completion", "completion"), ("classification", "classification"), ("asymmetry", "asymmetry"))
#: Progress texts of the stages.
STAGE_NAMES = tuple(st[1] for st in STAGES)
#: Progress units per stage (the total is this times the number of stages run).
STAGE_UNITS = 100

MODEL_LABELS = {"gpa_pca": "GPA + PCA", "sgpa_pca": "SGPA + PCA", "symmetry_factored": "symmetry-factored"}
#: Labels of the completion methods (§6.4): the paper's three plus the joint fit.
COMPLETION_LABELS = {"mirroring": "mirroring", "sgpa_pca": "SGPA + PCA fit",
                     "symmetry_factored": "two-step symmetry-factored",
                     "symmetry_factored_joint": "joint symmetry-factored",
                     "sgpa_pca_posterior": "SGPA + PCA posterior",
                     "symmetry_factored_posterior": "symmetry-factored posterior"}
COLOURS = {"gpa_pca": "#1f77b4", "sgpa_pca": "#ff7f0e", "symmetry_factored": "#2ca02c",
           "symmetry_factored_joint": "#9467bd", "sgpa_pca_posterior": "#8c564b",
           "symmetry_factored_posterior": "#e377c2",
           "mirroring": "#7f7f7f", "symmetric": "#2ca02c", "asymmetric": "#d62728"}

#: GPA + PCA dashed so that it shows where it lies on top of SGPA + PCA.
STYLES = {"gpa_pca": "--", "symmetry_factored_joint": "-.", "sgpa_pca_posterior": ":",
          "symmetry_factored_posterior": ":"}


# ----------------------------------------------------------------------------- settings
@dataclass
class EvaluationSettings:
    """What :func:`evaluate_result` computes and at what size.

    Attributes
    ----------
    n_components : int, sequence of int, or None
        Generalisation curve: 1..n (an int; default ``min(100, K - 2)``) or the given counts
        (the root-mean-square error is always reported for every count up to the largest).
    n_folds : int or None
        None = leave-one-out; else k-fold.
    specificity_components : sequence of int or None
        Component counts for specificity (default a spread up to ``n_components``).
    specificity_samples : int
        Random samples per count (ShapeWorks uses 1000).
    fit_components : int or None
        PCA components for fitting and completion (paper: 200, against 100 + 100); default
        ``min(200, 2 * (n_train - 1))``.
    seed : int
        Train/test split, samples and folds.
    dtype : str
        "float64" or "float32" for the mesh-space products of leave-one-out.
    classification_folds : int
    asymmetry_subject : int
        Subject whose asymmetry map is drawn.
    """

    n_components: int | Sequence[int] | None = None
    n_folds: int | None = None
    specificity_components: Sequence[int] | None = None
    specificity_samples: int = 200
    fit_components: int | None = None
    seed: int = 0
    dtype: str = "float64"
    classification_folds: int = 10
    asymmetry_subject: int = 0


# ----------------------------------------------------------------------------- report builder
class Report:
    """A small document: headings, paragraphs, tables and figures, rendered to Markdown and HTML."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.blocks: list[tuple] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def paragraph(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        self.blocks.append(("table", list(header), [list(r) for r in rows]))

    def figure(self, filename: str, caption: str) -> None:
        self.blocks.append(("fig", filename, caption))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            if b[0] == "h":
                out += ["#" * b[1] + " " + b[2], ""]
            elif b[0] == "p":
                out += [b[1], ""]
            elif b[0] == "table":
                out.append("| " + " | ".join(map(str, b[1])) + " |")
                out.append("|" + "|".join("---" for _ in b[1]) + "|")
                out += ["| " + " | ".join(map(str, r)) + " |" for r in b[2]]
                out.append("")
            elif b[0] == "fig":
                out += [f"![{b[2]}]({b[1]})", "", f"*{b[2]}*", ""]
        return "\n".join(out)

    def html(self) -> str:
        e = html.escape
        body = [f"<h1>{e(self.title)}</h1>"]
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                body.append(f"<p>{_inline_html(b[1])}</p>")
            elif b[0] == "table":
                head = "".join(f"<th>{e(str(h))}</th>" for h in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{_inline_html(str(c))}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif b[0] == "fig":
                body.append(f'<figure><img src="{e(b[1])}" alt="{e(b[2])}"><figcaption>{e(b[2])}</figcaption></figure>')
        style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
                 "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #999;padding:.25em .6em;"
                 "text-align:right}th{background:#eee}img{max-width:100%}figcaption{font-style:italic}")
        return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(self.title)}</title>"
                f"<style>{style}</style></head><body>{''.join(body)}</body></html>")


def _inline_html(text: str) -> str:
    """Escape, then turn `code` and **bold** into tags."""
    import re

    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)


# ----------------------------------------------------------------------------- plots
def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    _savefig(fig, path)


def _savefig(fig, path: Path) -> None:
    """Save ``fig`` as a PNG atomically (a temporary file moved into place), then close it.

    Raises
    ------
    MeshInputError
        The file cannot be written (e.g. "no space left on device"), naming it.
    """
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"), overwrite=True,
                     error=MeshInputError, what="report plot")
    finally:
        _plt().close(fig)


def _write_text(path: Path, text: str, what: str) -> None:
    """Write a text file of the report atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), overwrite=True,
                 error=MeshInputError, what=what)


def plot_eigenvalues(spectra: dict[str, NDArray], path: Path, n_show: int = 100) -> None:
    """Eigenvalue spectra (Fig. 4), log scale, mm^2."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, var in spectra.items():
        v = np.asarray(var)[:n_show]
        v = v[v > 0]
        ax.semilogy(np.arange(1, v.size + 1), v, label=_label(name), color=COLOURS.get(name),
                    ls=STYLES.get(name, "-"))
    ax.set_xlabel("principal component")
    ax.set_ylabel("eigenvalue (variance, mm²)")
    ax.set_title("Eigenvalue spectra")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(fig, path)


def plot_curves(curves: dict[str, tuple[NDArray, NDArray, NDArray | None]], path: Path, xlabel: str,
                ylabel: str, title: str, ylim01: bool = False, labels: dict[str, str] | None = None) -> None:
    """Line plot of several (x, y, optional std band) curves (``labels`` overrides legend names)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, (x, y, sd) in curves.items():
        c = COLOURS.get(name)
        ax.plot(x, y, label=(labels or {}).get(name, _label(name)), color=c, ls=STYLES.get(name, "-"),
                marker="o" if len(x) < 25 else None, ms=3)
        if sd is not None:
            ax.fill_between(x, np.asarray(y) - sd, np.asarray(y) + sd, color=c, alpha=0.12, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ylim01:
        ax.set_ylim(0, 1.01)
    ax.grid(True, alpha=0.3)
    ax.legend()
    _save(fig, path)


def plot_table(header: Sequence[str], rows: Sequence[Sequence[Any]], path: Path, title: str) -> None:
    """A table as an image."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.6 * len(header) + 0.5, 0.32 * len(rows) + 0.9))
    ax.axis("off")
    t = ax.table(cellText=[[str(c) for c in r] for r in rows], colLabels=list(header), loc="center",
                 cellLoc="center")
    t.auto_set_font_size(False)
    t.set_fontsize(9)
    t.scale(1, 1.4)
    for (r, _), cell in t.get_celld().items():
        if r == 0:
            cell.set_facecolor("#e6e6e6")
            cell.set_text_props(weight="bold")
    ax.set_title(title)
    _save(fig, path)


def plot_vertex_maps(vertices: NDArray, maps: dict[str, NDArray], path: Path, title: str,
                     vmax: float | None = None) -> None:
    """Per-vertex scalar maps (mm) drawn as coloured points, front (x-y) and side (z-y) views.

    One shared colour range (0..``vmax`` mm) for all panels, with a colour bar in mm.
    """
    plt = _plt()
    v = np.asarray(vertices)
    n = len(maps)
    fig, axes = plt.subplots(n, 2, figsize=(8.0, 3.9 * n + 0.5), squeeze=False)
    top = vmax if vmax is not None else max(float(np.percentile(m, 99)) for m in maps.values()) or 1.0
    order_front = np.argsort(v[:, 2])        # draw back to front
    order_side = np.argsort(v[:, 0])         # viewed from the subject's left (+x)
    sc = None
    for i, (name, m) in enumerate(maps.items()):
        m = np.asarray(m)
        ax = axes[i, 0]
        sc = ax.scatter(v[order_front, 0], v[order_front, 1], c=m[order_front], s=2, cmap="viridis",
                        vmin=0, vmax=top, linewidths=0)
        ax.set_title(f"{name}\nfront view", fontsize=9)
        ax.set_xlabel("x (mm, + = subject's left)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
        ax = axes[i, 1]
        ax.scatter(v[order_side, 2], v[order_side, 1], c=m[order_side], s=2, cmap="viridis",
                   vmin=0, vmax=top, linewidths=0)
        ax.set_title(f"{name}\nseen from the subject's left", fontsize=9)
        ax.set_xlabel("z (mm, + = forward)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
        ax.invert_xaxis()  # a viewer at +x looking at the head sees the face on their left
    fig.suptitle(title)
    fig.tight_layout()
    largest = max(float(np.max(m)) for m in maps.values())
    clipped = largest > top
    label = f"mm (colours capped at {top:.2f}; largest value {largest:.2f})" if clipped else "mm"
    fig.colorbar(sc, ax=axes.ravel().tolist(), label=label, shrink=0.8, extend="max" if clipped else "neither")
    _savefig(fig, path)


def _label(name: str) -> str:
    return MODEL_LABELS.get(name, name)


# ----------------------------------------------------------------------------- the evaluation
def _fmt(x: float, nd: int = 3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _fmt_p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return "< 1e-16" if p < 1e-16 else f"{p:.3g}"


def _crossing(t: NDArray, fa: NDArray, fb: NDArray) -> float | None:
    """First threshold (mm) after which curve b is above curve a for good, or None."""
    diff = np.asarray(fb) - np.asarray(fa)
    if not np.any(diff > 0):
        return None
    above = diff > 0
    last_below = np.flatnonzero(~above)
    if last_below.size == 0:
        return float(t[0])
    i = int(last_below[-1])
    return None if i + 1 >= len(t) else float(t[i + 1])


def evaluate_result(result: Any, settings: EvaluationSettings | None = None, labels: NDArray | None = None,
                    label_names: Sequence[str] = (), region: NDArray | None = None,
                    region_names: Sequence[str] = (), progress: Progress | None = None,
                    experiments: Sequence[str] | None = None, cancel: Cancel | None = None) -> tuple[dict, dict]:
    """Run the experiments of §6 on a built pipeline.

    Parameters
    ----------
    result : PipelineResult
        With the baselines (``gpa``, ``gpa_pca``, ``sgpa_pca``) built.
    settings : EvaluationSettings
    labels : (K,) int, optional
        Age group of each subject, for the classification of §6.5.
    label_names : names of the label values
    region : (N,) int, optional
        Vertex regions (``ict_head``: 0 face, 1 head and neck) for region indices and the
        completion of a missing region.
    region_names : names of the region ids
    progress : callable(done, total, text=""), optional
        One monotone count over every stage run (:data:`STAGE_UNITS` units per stage; the
        leave-one-out stages report inside their share), ``text`` the stage name
        (:data:`STAGE_NAMES`); see :mod:`symfactor_core.progress`.
    experiments : subset of {"spectra", "generalisation", "specificity", "fitting", "completion",
        "classification", "asymmetry"}; default all.
    cancel : callable() -> bool, optional
        Polled between stages and inside the leave-one-out and specificity loops; True raises
        :class:`~symfactor_core.errors.Cancelled`.

    Returns
    -------
    metrics : dict
        JSON-ready numbers of every experiment.
    arrays : dict
        What the plots need (curves, CDFs, maps).

    Raises
    ------
    FittingError
        Too few subjects, labels that do not match the subjects, missing baselines.
    Cancelled
        When ``cancel()`` returned True.
    """
    s = settings or EvaluationSettings()
    todo = set(experiments or ("spectra", "generalisation", "specificity", "fitting", "completion",
                               "classification", "asymmetry"))
    if result.gpa is None or result.gpa_pca is None or result.sgpa_pca is None:
        raise FittingError("the evaluation compares against GPA + PCA and SGPA + PCA; build with baselines=True")
    topo = result.topology
    K = result.n_subjects
    if K < 4:
        raise FittingError(f"the evaluation needs at least 4 subjects (leave-one-out and a train/test split), got {K}")
    if labels is not None and len(labels) != K:
        raise FittingError(f"{len(labels)} labels were given for {K} subjects; give one label per subject")
    dtype = np.float32 if s.dtype == "float32" else np.float64
    data = {"gpa_pca": result.gpa.aligned, "sgpa_pca": result.aligned, "symmetry_factored": result.aligned}
    metrics: dict = {"n_subjects": K, "n_vertices": topo.n_vertices, "settings": asdict(s),
                     "pipeline": result.config.as_dict()}
    arrays: dict = {}

    stages = [st for st in STAGES if st[0] in todo and (st[0] != "classification" or labels is not None)]
    total = STAGE_UNITS * len(stages)

    def bar(stage: str) -> Progress | None:
        """Progress of one stage, mapped onto its share of the whole run (cancel polled first)."""
        check_cancel(cancel, "the evaluation")
        i = [st[1] for st in stages].index(stage)
        return sub_progress(progress, STAGE_UNITS * i, STAGE_UNITS * (i + 1), total, stage)

    def finished(stage: str) -> None:
        sub = bar(stage)
        if sub is not None:
            sub(1, 1, stage)

    sf = result.model
    # -------- spectra and compactness (§6.3, Fig. 4-5)
    if "spectra" in todo:
        ks = sf.n_sym_
        var_s = sf.variance_full_[:ks]
        var_a = sf.variance_full_[ks:]
        spectra = {"gpa_pca": result.gpa_pca.explained_variance_, "sgpa_pca": result.sgpa_pca.explained_variance_,
                   "symmetric": var_s, "asymmetric": var_a}
        comp = {"gpa_pca": ev.compactness(result.gpa_pca.explained_variance_),
                "sgpa_pca": ev.compactness(result.sgpa_pca.explained_variance_),
                "symmetry_factored": ev.compactness_symmetry_factored(var_s, var_a)}
        arrays["spectra"], arrays["compactness"] = spectra, comp
        metrics["spectra_mm2"] = {k: np.asarray(v)[:200] for k, v in spectra.items()}
        metrics["compactness"] = {k: np.asarray(v)[:200] for k, v in comp.items()}
        metrics["asymmetric_share_of_variance"] = float(var_a.sum() / (var_s.sum() + var_a.sum()))
        finished("spectra")

    if s.n_components is None:
        gen_ms: Any = min(100, K - 2)
    elif np.ndim(s.n_components) == 0:
        gen_ms = int(s.n_components)
    else:
        gen_ms = sorted({int(m) for m in s.n_components if 1 <= int(m) <= K - 2})
    mmax = gen_ms if isinstance(gen_ms, int) else max(gen_ms)
    # -------- generalisation (§6.3, Fig. 6)
    if "generalisation" in todo:
        gen = {
            "gpa_pca": ev.generalisation(data["gpa_pca"], gen_ms, s.n_folds, s.seed, dtype,
                                         progress=bar("LOO GPA+PCA"), cancel=cancel),
            "sgpa_pca": ev.generalisation(data["sgpa_pca"], gen_ms, s.n_folds, s.seed, dtype,
                                          progress=bar("LOO SGPA+PCA"), cancel=cancel),
            "symmetry_factored": ev.generalisation_symmetry_factored(
                result.aligned, result.symmetrised, topo, gen_ms, s.n_folds, s.seed, dtype,
                progress=bar("LOO sym-fact"), cancel=cancel),
        }
        arrays["generalisation"] = gen
        metrics["generalisation"] = {k: v.as_dict() for k, v in gen.items()}

    # -------- specificity
    if "specificity" in todo:
        sc = s.specificity_components
        if sc is None:
            sc = sorted({m for m in (1, 2, 5, 10, 20, 50, 100, mmax) if m <= mmax})
        ks_max = min(sf.n_sym_, sf.n_asym_)
        sc = [m for m in sc if m <= min(result.gpa_pca.n_components_, 2 * ks_max)]
        check_cancel(cancel, "the evaluation")
        spec = {
            "gpa_pca": ev.specificity(lambda m: fit.pca_basis(result.gpa_pca, m), data["gpa_pca"], sc,
                                      s.specificity_samples, s.seed, cancel=cancel),
            "sgpa_pca": ev.specificity(lambda m: fit.pca_basis(result.sgpa_pca, m), data["sgpa_pca"], sc,
                                       s.specificity_samples, s.seed, cancel=cancel),
            "symmetry_factored": ev.specificity(
                lambda m: fit.symmetry_factored_basis(sf, *ev.split_components(m)), result.aligned, sc,
                s.specificity_samples, s.seed, cancel=cancel),
        }
        arrays["specificity"] = spec
        metrics["specificity"] = {k: v.as_dict() for k, v in spec.items()}
        finished("specificity")

    # -------- train / test split for fitting and completion
    perm = np.random.default_rng(s.seed).permutation(K)
    train, test = np.sort(perm[: K // 2]), np.sort(perm[K // 2:])
    n_train = train.size
    nfit = min(200, 2 * (n_train - 2)) if s.fit_components is None else int(s.fit_components)
    nfit = max(2, min(nfit, 2 * (n_train - 2)))
    ns, na = ev.split_components(nfit)
    split_models = None
    if {"fitting", "completion"} & todo:
        check_cancel(cancel, "the evaluation")
        split_models = {
            "gpa_pca": PCAModel(nfit).fit(data["gpa_pca"][train]),
            "sgpa_pca": PCAModel(nfit).fit(data["sgpa_pca"][train]),
            "symmetry_factored": SymmetryFactoredModel(topo, ns, na).fit(result.aligned[train], result.symmetrised[train]),
        }
        metrics["split"] = {"n_train": int(n_train), "n_test": int(test.size), "pca_components": nfit,
                            "sym_components": ns, "asym_components": na}

    # -------- fitting held-out subjects (§6.2, Fig. 3)
    if "fitting" in todo:
        check_cancel(cancel, "the evaluation")
        errs = {}
        for name, model in split_models.items():
            basis = (fit.pca_basis(model) if name != "symmetry_factored"
                     else fit.symmetry_factored_basis(model, model.n_sym_, model.n_asym_))
            fitted = fit.fit_shapes(basis, data[name][test])
            errs[name] = ev.per_vertex_error(fitted, data[name][test])
        top = max(float(np.percentile(e, 99.5)) for e in errs.values())
        t = np.linspace(0, top, 300)
        cdfs = {k: ev.error_cdf(e, t) for k, e in errs.items()}
        arrays["fitting_cdf"] = cdfs
        metrics["fitting"] = {k: {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)),
                                  "p95_mm": float(np.percentile(e, 95))} for k, e in errs.items()}
        metrics["fitting"]["crossing_mm_sf_vs_gpa_pca"] = _crossing(t, cdfs["gpa_pca"][1], cdfs["symmetry_factored"][1])
        metrics["fitting"]["cdf_thresholds_mm"] = t
        metrics["fitting"]["cdf"] = {k: v[1] for k, v in cdfs.items()}
        finished("fitting")

    # -------- half-head and region completion (§6.4, Fig. 8)
    if "completion" in todo:
        check_cancel(cancel, "the evaluation")
        obs = fit.half_head_mask(topo, "left")
        target = result.aligned[test]
        sfb = fit.symmetry_factored_basis(split_models["symmetry_factored"], ns, na)
        comp_sh = {
            "mirroring": fit.complete_by_mirroring(target, topo, "left"),
            "sgpa_pca": fit.complete_partial(fit.pca_basis(split_models["sgpa_pca"]), target, obs),
            "symmetry_factored": fit.complete_two_step(sfb, target, obs),
        }
        # not in the paper: all symmetric and asymmetric coefficients at once (eq. 12 on the
        # observed vertices); skipped, with the reason kept, when the half does not determine them
        joint_note = None
        try:
            comp_sh["symmetry_factored_joint"] = fit.complete_partial(sfb, target, obs)
        except FittingError as exc:
            joint_note = str(exc)
        # posterior means (Gaussian model + noise at the model's unexplained training variance)
        pcb = fit.pca_basis(split_models["sgpa_pca"])
        noise = {"sgpa_pca": fit.unexplained_variance(pcb, result.aligned[train]),
                 "symmetry_factored": fit.unexplained_variance(sfb, result.aligned[train])}
        comp_sh["sgpa_pca_posterior"] = fit.complete_posterior(pcb, target, obs, noise["sgpa_pca"])
        comp_sh["symmetry_factored_posterior"] = fit.complete_posterior(sfb, target, obs, noise["symmetry_factored"])
        errs = {k: ev.per_vertex_error(v, target)[:, ~obs] for k, v in comp_sh.items()}
        top = max(float(np.percentile(e, 99.5)) for e in errs.values())
        t = np.linspace(0, top, 300)
        cdfs = {k: ev.error_cdf(e, t) for k, e in errs.items()}
        arrays["completion_cdf"] = cdfs
        metrics["completion"] = {"observed": "left half + midline", "error_on": "the completed (right) vertices",
                                 **{k: {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)),
                                        "p95_mm": float(np.percentile(e, 95))} for k, e in errs.items()},
                                 "cdf_thresholds_mm": t, "cdf": {k: v[1] for k, v in cdfs.items()}}
        metrics["completion"]["posterior_noise_variance_mm2"] = noise
        if joint_note is not None:
            metrics["completion"]["symmetry_factored_joint_skipped"] = joint_note
        if region is not None:
            names = list(region_names) or [str(i) for i in np.unique(region)]
            face = ev.region_mask(region, names, names[0], topo.n_vertices)
            comp_r = {
                "sgpa_pca": fit.complete_partial(fit.pca_basis(split_models["sgpa_pca"]), target, face),
                "symmetry_factored": fit.complete_two_step(sfb, target, face),
            }
            try:
                comp_r["symmetry_factored_joint"] = fit.complete_partial(sfb, target, face)
            except FittingError:
                pass
            errs_r = {k: ev.per_vertex_error(v, target)[:, ~face] for k, v in comp_r.items()}
            top = max(float(np.percentile(e, 99.5)) for e in errs_r.values())
            tr = np.linspace(0, top, 300)
            cdfs_r = {k: ev.error_cdf(e, tr) for k, e in errs_r.items()}
            arrays["region_completion_cdf"] = cdfs_r
            metrics["region_completion"] = {
                "observed": names[0], "completed": ", ".join(names[1:]),
                **{k: {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)),
                       "p95_mm": float(np.percentile(e, 95))} for k, e in errs_r.items()},
                "cdf_thresholds_mm": tr, "cdf": {k: v[1] for k, v in cdfs_r.items()}}
        finished("completion")

    # -------- age classification (§6.5, Table 1)
    if "classification" in todo and labels is not None:
        check_cancel(cancel, "the evaluation")
        pca_scores = result.gpa_pca.transform(result.gpa.aligned)
        b_sym, b_asym = ev.symmetry_factored_scores(sf, result.aligned, result.symmetrised, topo)
        feats = {"PCA": pca_scores[:, :10], "Sym": b_sym[:, :10], "Asym": b_asym[:, :10],
                 "Sym+Asym": np.concatenate([b_sym[:, :5], b_asym[:, :5]], axis=1)}
        cls = {k: ev.classify(f, labels, s.classification_folds, s.seed).as_dict() for k, f in feats.items()}
        metrics["classification"] = {"label_names": list(label_names), "counts": np.bincount(np.asarray(labels)).tolist(),
                                     "features": {k: v.shape[1] for k, v in feats.items()}, "results": cls}
        finished("classification")

    # -------- clinical asymmetry
    if "asymmetry" in todo:
        check_cancel(cancel, "the evaluation")
        maps = asy.asymmetry_maps(result.aligned, topo, result.symmetrised)
        idx = [asy.asymmetry_indices(m, region, region_names) for m in maps]
        subj = int(min(max(s.asymmetry_subject, 0), K - 1))
        whole = np.array([d["whole"]["mean_mm"] for d in idx])
        metrics["asymmetry"] = {
            "subject": subj, "subject_name": result.names[subj] if result.names else str(subj),
            "subject_indices": idx[subj],
            "population_whole_mean_mm": {"mean": float(whole.mean()), "sd": float(whole.std(ddof=1)),
                                         "min": float(whole.min()), "max": float(whole.max())},
        }
        if region is not None:
            per_region = {}
            for name in idx[0]["regions"]:
                vals = np.array([d["regions"][name]["mean_mm"] for d in idx])
                per_region[name] = {"mean": float(vals.mean()), "sd": float(vals.std(ddof=1))}
            metrics["asymmetry"]["population_region_mean_mm"] = per_region
        osym = asy.object_symmetry(result.aligned, topo, scale=result.config.scale, tol=1e-8, max_iter=200)
        anova = asy.procrustes_anova(osym, topo)
        metrics["asymmetry"]["directional_fluctuating"] = osym.summary()
        metrics["asymmetry"]["procrustes_anova"] = anova.as_dict()
        arrays["asymmetry"] = {"map": maps[subj], "vertices": result.aligned[subj],
                               "mean": osym.mean, "da_map": osym.directional_map(), "fa_map": osym.fluctuating_map(),
                               "anova": anova}
        finished("asymmetry")
    return jsonable(metrics), arrays


# ----------------------------------------------------------------------------- writing
def write_report(out_dir: str | Path, metrics: dict, arrays: dict, title: str = "symfactor evaluation",
                 intro: str = "") -> list[Path]:
    """Write report.md, report.html, metrics.json and the PNG plots into ``out_dir``.

    Returns
    -------
    list of Path
        Every file written.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MeshInputError(f"cannot create the report folder ({exc.strerror})", out) from exc
    written: list[Path] = []
    rep = Report(title)
    K = metrics.get("n_subjects")
    rep.paragraph(intro or (f"{K} subjects, {metrics.get('n_vertices')} vertices. Errors are mean per-vertex "
                            "Euclidean distances in mm. Models: GPA + PCA, SGPA (symmetry-aware GPA) + PCA, and the "
                            "symmetry-factored model with the fair count of §6.3 (m components = ceil(m/2) symmetric "
                            "+ floor(m/2) asymmetric)."))

    def fig(name: str) -> Path:
        p = out / name
        written.append(p)
        return p

    if "spectra" in arrays:
        rep.heading("Eigenvalues and compactness (§6.3, Fig. 4-5)")
        plot_eigenvalues(arrays["spectra"], fig("eigenvalues.png"))
        rep.figure("eigenvalues.png", "Eigenvalue spectra (variance per mode, mm², full-space).")
        comp = arrays["compactness"]
        plot_curves({k: (np.arange(1, len(v[:100]) + 1), v[:100], None) for k, v in comp.items()},
                    fig("compactness.png"), "number of components (sym-fact: ceil(m/2) sym + floor(m/2) asym)",
                    "cumulative share of variance", "Compactness", ylim01=True)
        rep.figure("compactness.png", "Compactness: share of the total variance in the first m components.")
        rows = []
        for m in (1, 2, 5, 10, 20, 50, 100):
            if all(len(v) >= m for v in comp.values()):
                rows.append([m] + [_fmt(float(comp[k][m - 1]), 4) for k in comp])
        rep.table(["m"] + [_label(k) for k in comp], rows)
        rep.paragraph(f"Asymmetric share of the symmetry-factored model's variance: "
                      f"{100 * metrics['asymmetric_share_of_variance']:.2f} %.")

    if "generalisation" in arrays:
        gen = arrays["generalisation"]
        g0 = next(iter(gen.values()))
        rep.heading("Generalisation (§6.3, Fig. 6)")
        plot_curves({k: (v.n_components, v.mean_error, None) for k, v in gen.items()}, fig("generalisation.png"),
                    "number of components (sym-fact: ceil(m/2) sym + floor(m/2) asym)",
                    "mean per-vertex error (mm)",
                    f"Generalisation ({'leave-one-out' if g0.method == 'loo' else f'{g0.n_folds}-fold'})")
        rep.figure("generalisation.png", "Generalisation error: held-out reconstruction, mean per-vertex distance (mm); lower is better.")
        ms = [m for m in (1, 2, 5, 10, 20, 50, 100) if m in set(g0.n_components.tolist())]
        pos = {int(m): i for i, m in enumerate(g0.n_components)}
        rep.table(["m"] + [_label(k) + " (mm)" for k in gen],
                  [[m] + [_fmt(float(v.mean_error[pos[m]])) for v in gen.values()] for m in ms])

    if "specificity" in arrays:
        spec = arrays["specificity"]
        rep.heading("Specificity")
        plot_curves({k: (v.n_components, v.mean_error, v.std_error) for k, v in spec.items()}, fig("specificity.png"),
                    "number of components", "distance to nearest training shape (mm)",
                    f"Specificity ({next(iter(spec.values())).n_samples} samples per point)")
        rep.figure("specificity.png", "Specificity: mean per-vertex distance of random samples to the nearest training shape (mm); lower is better; band = 1 SD.")
        s0 = next(iter(spec.values()))
        rep.table(["m"] + [_label(k) + " (mm)" for k in spec],
                  [[int(m)] + [_fmt(float(v.mean_error[i])) for v in spec.values()] for i, m in enumerate(s0.n_components)])

    if "fitting_cdf" in arrays:
        sp = metrics["split"]
        rep.heading("Fitting held-out subjects (§6.2, Fig. 3)")
        cd = arrays["fitting_cdf"]
        plot_curves({k: (v[0], v[1], None) for k, v in cd.items()}, fig("fitting_cdf.png"), "per-vertex error (mm)",
                    "share of vertices with error ≤ x", "Fitting error CDF (higher is better)", ylim01=True)
        rep.figure("fitting_cdf.png", f"Cumulative distribution of per-vertex fitting error on {sp['n_test']} held-out "
                   f"subjects; models trained on {sp['n_train']} with {sp['pca_components']} PCA components against "
                   f"{sp['sym_components']} + {sp['asym_components']}.")
        f = metrics["fitting"]
        rep.table(["model", "mean (mm)", "median (mm)", "95th pct (mm)"],
                  [[_label(k), _fmt(f[k]["mean_mm"]), _fmt(f[k]["median_mm"]), _fmt(f[k]["p95_mm"])]
                   for k in MODEL_LABELS if k in f])
        cross = f.get("crossing_mm_sf_vs_gpa_pca")
        rep.paragraph("The symmetry-factored curve is above GPA + PCA for every error above "
                      f"{_fmt(cross)} mm." if cross is not None else
                      "The symmetry-factored curve is not above the GPA + PCA curve at the larger errors.")

    if "completion_cdf" in arrays:
        rep.heading("Half-head completion (§6.4, Fig. 8)")
        cd = dict(arrays["completion_cdf"])
        curves = {k: (v[0], v[1], None) for k, v in cd.items()}
        plot_curves(curves, fig("completion_cdf.png"), "per-vertex error on the completed half (mm)",
                    "share of vertices with error ≤ x", "Half-head completion CDF (higher is better)", ylim01=True,
                    labels=COMPLETION_LABELS)
        rep.figure("completion_cdf.png", "Completion of the right half from the left half + midline: mirroring, "
                   "SGPA + PCA least-squares fit, the paper's two-step symmetry-factored fit, a joint "
                   "least-squares fit of all symmetric and asymmetric coefficients, and the posterior means of "
                   "both models (noise variance = each model's unexplained variance on its training set).")
        c = metrics["completion"]
        rep.table(["method", "mean (mm)", "median (mm)", "95th pct (mm)"],
                  [[COMPLETION_LABELS[k], _fmt(c[k]["mean_mm"]), _fmt(c[k]["median_mm"]), _fmt(c[k]["p95_mm"])]
                   for k in COMPLETION_LABELS if k in c])
        if "symmetry_factored_joint_skipped" in c:
            rep.paragraph("Joint symmetry-factored fit not run: " + c["symmetry_factored_joint_skipped"])
        if "region_completion_cdf" in arrays:
            rc = metrics["region_completion"]
            cd = arrays["region_completion_cdf"]
            plot_curves({k: (v[0], v[1], None) for k, v in cd.items()}, fig("region_completion_cdf.png"),
                        "per-vertex error on the completed region (mm)", "share of vertices with error ≤ x",
                        f"Completing '{rc['completed']}' from '{rc['observed']}'", ylim01=True,
                        labels=COMPLETION_LABELS)
            rep.figure("region_completion_cdf.png", f"Completion of the region '{rc['completed']}' from '{rc['observed']}'.")
            rep.table(["method", "mean (mm)", "median (mm)", "95th pct (mm)"],
                      [[COMPLETION_LABELS[k], _fmt(rc[k]["mean_mm"]), _fmt(rc[k]["median_mm"]), _fmt(rc[k]["p95_mm"])]
                       for k in ("sgpa_pca", "symmetry_factored", "symmetry_factored_joint") if k in rc])

    rep.heading("Age classification (§6.5, Table 1)")
    if "classification" in metrics:
        cl = metrics["classification"]
        header = ["features", "precision", "recall", "F-score", "accuracy"]
        rows = [[k, _fmt(v["precision"]), _fmt(v["recall"]), _fmt(v["f_score"]), _fmt(v["accuracy"])]
                for k, v in cl["results"].items()]
        rep.table(header, rows)
        plot_table(header, rows, fig("classification.png"), "Age classification, linear SVM, "
                   f"{next(iter(cl['results'].values()))['n_folds']}-fold CV (macro averages)")
        rep.figure("classification.png", "Age classification table (macro-averaged over the age groups "
                   + ", ".join(cl["label_names"]) + f"; subjects per group {cl['counts']}).")
    else:
        rep.paragraph("Not run: this data has no age labels (use the makehuman_head population).")
        plot_table(["features", "precision", "recall", "F-score"], [["not run: no age labels", "-", "-", "-"]],
                   fig("classification.png"), "Age classification")

    if "asymmetry" in arrays:
        a = metrics["asymmetry"]
        ar = arrays["asymmetry"]
        rep.heading("Asymmetry")
        plot_vertex_maps(ar["vertices"], {str(a["subject_name"]): ar["map"]}, fig("asymmetry_map.png"),
                         "Asymmetry map: distance to the symmetrised mesh (mm)")
        rep.figure("asymmetry_map.png", f"Asymmetry map of {a['subject_name']}: per-vertex distance (mm) "
                   "from the mesh to its symmetrised version, in the x = 0 frame.")
        w = a["subject_indices"]["whole"]
        rows = [["whole head", _fmt(w["mean_mm"]), _fmt(w["rms_mm"]), _fmt(w["p95_mm"]), _fmt(w["max_mm"])]]
        for name, r in a["subject_indices"]["regions"].items():
            rows.append([name, _fmt(r["mean_mm"]), _fmt(r["rms_mm"]), _fmt(r["p95_mm"]), _fmt(r["max_mm"])])
        rep.table(["region", "mean (mm)", "rms (mm)", "95th pct (mm)", "max (mm)"], rows)
        p = a["population_whole_mean_mm"]
        rep.paragraph(f"Whole-head asymmetry index (mean of the map) over the population: {p['mean']:.3f} ± "
                      f"{p['sd']:.3f} mm (range {p['min']:.3f} to {p['max']:.3f} mm).")
        da = a["directional_fluctuating"]
        vmax = float(max(np.percentile(ar["da_map"], 99), np.percentile(ar["fa_map"], 99)))
        plot_vertex_maps(ar["mean"], {"directional asymmetry |DA|": ar["da_map"],
                                      "fluctuating asymmetry (rms |FA|)": ar["fa_map"]},
                         fig("directional_fluctuating.png"), "Directional and fluctuating asymmetry (mm)", vmax=vmax)
        rep.figure("directional_fluctuating.png", "Per-vertex directional asymmetry (length of the mean asymmetric "
                   "component) and fluctuating asymmetry (rms over subjects), on the Procrustes mean, one colour scale.")
        rep.paragraph(f"DA: {da['directional_norm_mm']:.3f} mm over the mesh (root sum of squares), "
                      f"{da['directional_vertex_mean_mm']:.4f} mm per vertex on average; FA: "
                      f"{da['fluctuating_norm_mean_mm']:.3f} mm per subject, {da['fluctuating_vertex_rms_mean_mm']:.4f} mm "
                      f"per vertex; DA carries {100 * da['directional_share_of_asymmetry']:.1f} % of the asymmetric sum of squares.")
        an = a["procrustes_anova"]
        header = ["effect", "SS (mm²)", "df", "MS (mm²)", "F", "p"]
        rows = [[k, f"{v['SS']:.4g}", v["df"], f"{v['MS']:.4g}", _fmt(v["F"]), _fmt_p(v["p"])]
                for k, v in an.items()]
        rep.table(header, rows)
        plot_table(header, rows, fig("anova.png"), "Procrustes ANOVA (object symmetry, one replicate)")
        rep.figure("anova.png", "Procrustes ANOVA: individual and side tested against individual x side (Morpho definitions).")

    mpath = out / "metrics.json"
    _write_text(mpath, json.dumps(jsonable(metrics), indent=1), "metrics file")
    _write_text(out / "report.html", rep.html(), "report")
    _write_text(out / "report.md", rep.markdown(), "report")  # last: its presence marks a complete report
    return [out / "report.md", out / "report.html", mpath] + written
