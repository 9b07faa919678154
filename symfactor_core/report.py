"""The report of a §6 evaluation: ``report.md``, ``report.html``, PNG plots and ``metrics.json`` (every number).

:func:`write_report` writes the files from the metrics and arrays of
:func:`symfactor_core.experiments.evaluate_result` (which runs the experiments). Plots use
matplotlib's Agg backend (no display). matplotlib is imported when the first plot is made
(:func:`_plt`), not with this module: it costs about 2 s, and choosing the Agg backend at import
would change the backend of any process that imports this module (the app, a notebook).

Most of its lines are :func:`write_report`, which lays out one section per
experiment in the paper's order (its captions are the report's text).
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ._json import jsonable
from .errors import MeshInputError
from .files import atomic_write

if TYPE_CHECKING:  # matplotlib is imported lazily (start-up time)
    from matplotlib.figure import Figure

__all__ = [
    "Report",
    "write_report",
    "REPORT_FILES",
    "plot_eigenvalues",
    "plot_curves",
    "plot_table",
    "plot_vertex_maps",
]

#: Names of the PNG plots a full report writes (some are skipped when the data lacks labels or
#: regions; the report says so).
REPORT_FILES = (
    "report.md", "report.html", "metrics.json", "eigenvalues.png", "compactness.png",
    "generalisation.png", "specificity.png", "fitting_cdf.png", "completion_cdf.png",
    "classification.png", "anova.png", "asymmetry_map.png", "directional_fluctuating.png",
)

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
    t = html.escape(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", t)


# ----------------------------------------------------------------------------- plots
def _plt():
    # deferred: start-up time (about 2 s) and the global backend choice (module docstring)
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Figure, path: Path) -> None:
    fig.tight_layout()
    _savefig(fig, path)


def _savefig(fig: Figure, path: Path) -> None:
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


# ----------------------------------------------------------------------------- number formats
def _fmt(x: float, nd: int = 3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _fmt_p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return "n/a"
    return "< 1e-16" if p < 1e-16 else f"{p:.3g}"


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
        curves: dict[str, tuple[NDArray, NDArray, NDArray | None]] = {k: (v[0], v[1], None) for k, v in cd.items()}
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
    else:  # said in words; no figure that only says "not run"
        why = metrics.get("classification_not_run") or "this data has no age labels (use the makehuman_head population)"
        rep.paragraph(f"Not run: {why}.")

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
