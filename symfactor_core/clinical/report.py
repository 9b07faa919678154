"""The files of one assessment: tables, JSON, meshes, ``report.html`` and an A4 ``report.pdf`` (issue 11).

:func:`write_assessment` writes a complete assessment folder at once: everything goes into a
hidden ``.<name>.partial`` folder next to it, which is renamed to ``<name>`` only when every file
is written, so a killed run leaves no half-written assessment (the partial folder is removed by
the next run) and an existing assessment folder is never written over.

The views of the head (front, back, top, left, right, each labelled with the subject's left and
right and an orientation marker) are PNG files made by a renderer passed in (the app's offscreen
VTK renderer, :func:`symfactor_app.clinical_views.render_clinical_views`, when the app is
installed); without one the report says that it has no views. matplotlib (Agg, imported when the
report is made) lays out the PDF.
"""

from __future__ import annotations

import csv
import html
import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._json import jsonable
from ..errors import MeshInputError
from .assessment import MORPH_FAILED_MM, Assessment
from .indices import cephalic_class, cvai_class

__all__ = ["write_assessment", "ASSESSMENT_FILES", "VIEWS", "DEFAULT_RANGE_MM", "cohort_row", "write_cohort_csv",
           "summary_lines", "clip_extend", "clip_note"]

#: The standard views of the report, in order.
VIEWS = ("front", "back", "top", "left", "right")
#: The files every assessment folder holds (the view PNGs too when a renderer is available).
ASSESSMENT_FILES = ("head.ply", "signed_asymmetry.npy", "unsigned_asymmetry.npy", "zmap.npy", "covered.npy", "indices.csv",
                    "regions.csv", "assessment.json", "report.html", "report.pdf")

Renderer = Callable[..., dict]


#: The reports' fixed colour range of the signed and change maps, mm (the same for every report, so
#: that two visits or two patients can be compared by eye; values beyond it show the end colour).
DEFAULT_RANGE_MM = 6.0


def _pct(p: float | None) -> str:
    """A percentile as "percentile 21" (no ordinal suffixes to get wrong)."""
    v = _pct_value(p)
    return v if v == "-" else f"percentile {v}"


def _pct_value(p: float | None) -> str:
    """A percentile's digits: whole numbers, one decimal below 1 and above 99 (99.67 is not 100,
    the top of the reference)."""
    if p is None or not math.isfinite(p):
        return "-"
    if 1 <= p <= 99 or p >= 100:
        return f"{p:.0f}"
    return _fmt(float(np.floor(p * 10) / 10) if p > 99 else float(p), 1)


def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if not math.isfinite(x):
            return "-"
        text = f"{x:.{digits}f}"
        return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # no "-0.0"
    return str(x)


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in r.items()})


def cohort_row(a: Assessment) -> dict:
    """One row of the cohort CSV: the name, every index value and the whole-head figures."""
    row: dict[str, Any] = {"scan": a.name}
    row.update({k: ix.value for k, ix in a.indices.items()})
    # the classes, so that a cohort sheet sorts by them without re-deriving them (the CVA's class is
    # its flatter side alone)
    cvai, ci, cva = (a.indices.get(n) for n in ("cvai_pct", "cephalic_index", "cva_mm"))
    row["cvai_class"] = cvai_class(cvai.value)[1] if cvai is not None and cvai.value is not None else None
    row["cephalic_class"] = cephalic_class(ci.value) if ci is not None and ci.value is not None else None
    row["flatter_side"] = cva.category if cva is not None and cva.value is not None else None
    row["asymmetry_mean_mm"] = a.measures.whole.get("unsigned_mean_mm")
    mah = a.normative.get("mahalanobis", {})
    row["asymmetry_shape_percentile"] = mah.get("shape_percentile")
    row["local_asymmetry_percentile"] = a.normative.get("local", {}).get("percentile")
    top = a.ranked_regions()
    row["most_unusual_region"] = top[0]["region"] if top else None
    row["reference_population"] = a.normative.get("reference", "none")
    return row


def write_cohort_csv(path: Path, rows: list[dict]) -> None:
    """The cohort CSV (one row per scan), written atomically; an existing file is kept and a new name used."""
    from ..files import atomic_write

    target = path
    k = 1
    while target.exists():
        target = path.with_name(f"{path.stem}-{k}{path.suffix}")
        k += 1
    atomic_write(target, lambda tmp: _write_csv(Path(tmp), rows), overwrite=False, what="cohort table")


def _index_table(a: Assessment) -> list[list[str]]:
    out = []
    for r in a.index_rows():
        unit = f" {r['unit']}" if r["unit"] else ""
        val = f"{_fmt(r['value'])}{unit}" if r["value"] is not None else f"not computable: {r['reason']}"
        rng = r.get("reference_range")
        ref = f"{_fmt(rng[0])} to {_fmt(rng[1])}" if rng else "-"
        row = [r["label"], val, r["category"] or "-", r.get("normal") or "-", ref, _pct_value(r.get("percentile")),
               _fmt(r.get("z"), 1)]
        if a.followup:
            row += [_fmt(r.get("previous")), _fmt(r.get("change"))]
        out.append(row)
    return out


def _table_notes(a: Assessment) -> list[str]:
    """The notes the index table needs: the clinical scales, and the placed landmarks' error if it has their rows."""
    notes = [SCALES_NOTE] + ([CHANGE_NOTE] if a.followup else [])
    if any(r["name"].endswith("_placed") and r["value"] is not None for r in a.index_rows()):
        notes.append(PLACED_NOTE)
    return notes


def _peak_text(r: dict) -> str:
    """A region's peak |signed asymmetry| and the side that is flatter there ("7.29, R flatter")."""
    side = {"left": "L", "right": "R"}.get(str(r.get("peak_flatter_side")), "")
    return f"{_fmt(abs(r['signed_max_abs_mm']))}, {side} flatter" if side else _fmt(abs(r["signed_max_abs_mm"]))


def _region_head(a: Assessment) -> list[str]:
    return _REGION_HEAD + (["L - R previous", "L - R change"] if a.followup else [])


def _region_table(a: Assessment) -> list[list[str]]:
    out = []
    for r in a.region_rows():  # with a previous visit the rows carry its values and the change
        if not r["computable"]:
            row = [r["region"], f"not computable ({100 * r['coverage']:.0f} % covered)"] + ["-"] * 7
        else:
            row = [r["region"], _fmt(r["signed_left_mm"]), _fmt(r["signed_right_mm"]),
                   _fmt(r["left_minus_right_mm"]), _pct_value(r.get("lr_percentile")), _fmt(r.get("peak_z"), 1),
                   _fmt(r["unsigned_mean_mm"]), _peak_text(r), _fmt(r["area_cm2"], 0)]
        if a.followup:
            row += [_fmt(r.get("left_minus_right_previous_mm")),
                    _fmt(r.get("left_minus_right_change_mm")) if r["computable"] else "-"]
        out.append(row)
    return out


_INDEX_HEAD = ["index", "value", "class", "clinical normal", "reference 95 % range", "percentile", "z"]
_FOLLOWUP_HEAD = ["previous", "change"]
#: What the signed map can and cannot say about which side is deformed.
ANTISYMMETRY_NOTE = ("The map compares each side with the other, so it is antisymmetric: where one side is d mm flatter "
                     "than its mirror image it reads -d (blue) there and +d (red) at the same place on the other side. "
                     "A flat right occiput and a bossed left one look alike; which side is deformed is for the "
                     "clinician to judge (the region table names the flatter side at each region's peak).")
#: The clinical scales the index table's classes come from, and how they differ from the reference columns.
SCALES_NOTE = ("Classes: CVAI levels of the Children's Healthcare of Atlanta plagiocephaly scale, made for infants "
               "(1 normal < 3.5 %, 2 mild 3.5-6.25, 3 moderate 6.25-8.75, 4 severe 8.75-11, 5 very severe > 11); "
               "cephalic index classes of Martin & Saller (dolichocephalic < 75, mesocephalic 75-80, brachycephalic "
               "80-85, hyperbrachycephalic >= 85). The reference 95 % range, percentile and z compare with the "
               "reference population named above, not with these scales: a value normal on a clinical scale can be "
               "unusual in the reference, and the reference's head sizes (adults) say nothing about an infant's.")
#: Shown under the index table of a follow-up.
CHANGE_NOTE = "Change: this visit minus the previous one, in the unit of the value."
#: Shown when the index table has rows from the placed landmarks.
PLACED_NOTE = ("Rows from placed landmarks read where the landmarks were placed on the scan and include their "
               "placement error: landmarks placed to 1.5 mm give the mouth cant an SD of about 2.4 degrees, to 0.5 mm "
               "about 0.8. Their reference columns are the members' same index at exact landmarks, so a large z there "
               "can be placement error alone; the same index read on the morphed template (its row without "
               "'placed landmarks', e.g. 'Cant of the mouth corners') has none.")
_REGION_HEAD = ["region", "signed L (mm)", "signed R (mm)", "L - R (mm)", "L - R percentile", "peak |z|",
                "unsigned mean (mm)", "peak |signed| (mm)", "area (cm²)"]


#: The report warns when the morph's off-model field (the shape the prior cannot express, RMS mm
#: over the template) is larger than this: 10 and 5 mm plagiocephalies planted on population heads
#: read 0.78 and 0.50 mm, a head scan with holes at the eyes 0.64, a sphere 9.1.
OFF_MODEL_WARNING_MM = 4.0


def summary_lines(a: Assessment) -> list[str]:
    """The report's summary: coverage, the most unusual region, the cranial vault, the shape as a whole."""
    lines = []
    cov = a.measures.whole.get("coverage", 1.0)
    if cov < 0.9:
        lines.append(f"WARNING: the scan covers {100 * cov:.0f} % of the head; whole-head figures include the "
                     "template's shape where there is no scan (indices and regions it does not cover are marked "
                     "not computable).")
    off = (a.source.get("morph") or {}).get("off_model_rms_mm")
    if off is not None and off > OFF_MODEL_WARNING_MM:
        lines.append(f"WARNING: the template's fit to this scan is poor: {off:.1f} mm RMS away from every head the "
                     f"shape model can express (a good fit is about 0.5-1.1 mm; above {MORPH_FAILED_MM:g} mm symfactor "
                     "assess refuses the scan unless --allow-poor-fit). Check that it is a whole head scan in mm, "
                     "with its landmarks, before reading the figures below.")
    mah = a.normative.get("mahalanobis")
    loc = a.normative.get("local")
    if loc and loc.get("region"):
        lines.append(f"Most unusual region: {loc['region']} (peak |z| {loc['peak_z']:.1f}), "
                     f"{_pct(loc['percentile'])} of the reference population's most unusual regions.")
    elif loc:
        lines.append("Most unusual region: none (the scan covers no region well enough to compare it).")
    cvai = a.indices.get("cvai_pct")
    if cvai is not None and cvai.value is not None:
        lines.append(f"Cranial vault: CVAI {cvai.value:.2f} % ({cvai.category}).")
    if mah:
        lines.append(f"Asymmetric shape as a whole: {_pct(mah['shape_percentile'])} "
                     f"(inside the reference's {mah['k']} modes: {_pct(mah['percentile'])}; outside them: "
                     f"{mah['off_model_rms_mm']:.2f} mm RMS, {_pct(mah['off_model_percentile'])}).")
    prev_cvai = ((a.followup or {}).get("indices") or {}).get("cvai_pct", {}).get("previous")
    if a.followup and cvai is not None and cvai.value is not None and prev_cvai is not None:
        lines.append(f"Since the previous visit ({a.followup['previous']}): CVAI {prev_cvai:.2f} -> {cvai.value:.2f} % "
                     f"(change {cvai.value - prev_cvai:+.2f}); the change map and both visits' values are below.")
    w = a.normative.get("whole")
    lines.append(f"Mean asymmetry over the head: {a.measures.whole['unsigned_mean_mm']:.2f} mm"
                 + (f" ({_pct(w['unsigned_percentile'])})." if w else "."))
    top = a.ranked_regions()[:3]
    if top and "unsigned_z" in top[0]:
        lines.append("Regions by peak |z|: " + ", ".join(
            f"{r['region']} (L - R {r['left_minus_right_mm']:+.1f} mm, peak |z| {r['score']:.1f})" for r in top) + ".")
    return lines


def _html(a: Assessment, views: dict, rng: float, extra: dict | None = None) -> str:
    e = html.escape

    def table(head: list[str], rows: list[list[str]]) -> str:
        h = "".join(f"<th>{e(c)}</th>" for c in head)
        b = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows)
        return f"<table><tr>{h}</tr>{b}</table>"

    ihead = _INDEX_HEAD + (_FOLLOWUP_HEAD if a.followup else [])
    def fig(p: Any, n: str) -> str:  # a view, its full size one click away
        name = e(Path(p).name)
        return f'<figure><a href="{name}"><img src="{name}" alt="{e(n)} view"></a><figcaption>{e(n)}</figcaption></figure>'

    def bar(title: str | None) -> str:
        return f'<p><img class="bar" src="{_bar_name(title)}" alt="colour bar"></p>' if views else ""

    imgs = "".join(fig(p, n) for n, p in views.items())
    ref = a.normative.get("reference", "none given (no percentiles)")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>Asymmetry assessment: " + e(a.name) + "</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}figure{display:inline-block;margin:4px}"
        "img{width:260px}img.bar{width:400px}</style></head><body>",
        f"<h1>Asymmetry assessment: {e(a.name)}</h1>",
        f"<p><b>Reference population:</b> {e(str(ref))}</p>",
        "".join(f"<p>{e(s)}</p>" for s in summary_lines(a)),
        f"<h2>Signed asymmetry</h2><p>Red: this side stands out beyond its mirror image; blue: it is flatter "
        f"(mm, range ±{rng:g}). Views are labelled with the subject's left (L) and right (R). "
        f"{e(ANTISYMMETRY_NOTE)} "
        f"{e(clip_note(_signed_drawn(a), rng, 'mm'))} {'' if a.supported.all() else e(UNCOVERED_NOTE)}</p>",
        imgs or "<p>(no views: the renderer of the app is not installed)</p>", bar(None),
        "".join(f"<h2>{e(t)}</h2><p>Colour range ±{_extra(a, t, rng)[1]:g}. {e(clip_note(*_extra(a, t, rng)))}</p>"
                + "".join(fig(p, n) for n, p in d.items()) + bar(t) for t, d in (extra or {}).items()),
        "<h2>Clinical indices</h2>", table(ihead, _index_table(a)),
        "".join(f"<p>{e(t)}</p>" for t in _table_notes(a)),
        "<h2>Regions</h2>", table(_region_head(a), _region_table(a)),
        "<h2>How to read this report</h2>", "".join(f"<p>{e(t)}</p>" for t in _reading_notes(a)),
    ]
    if a.followup:
        cm = a.followup["change_map_mm"]
        parts.append(f"<h2>Follow-up</h2><p>Against {e(str(a.followup['previous']))}: mean |change| "
                     f"{cm['mean_abs_mm']:.2f} mm, largest outward {cm['max_outward_mm']:.2f} mm, inward "
                     f"{cm['max_inward_mm']:.2f} mm.</p>")
    parts.append("<p>Conventions: " + e("; ".join(f"{k}: {v}" for k, v in a.to_json()["conventions"].items()))
                 + "</p></body></html>")
    return "\n".join(parts)


def _pdf(path: Path, a: Assessment, views: dict, rng: float, extra: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure

    a4 = (8.27, 11.69)
    with PdfPages(path) as pdf:
        fig = Figure(figsize=a4)
        fig.text(0.06, 0.965, f"Asymmetry assessment: {a.name}", fontsize=15, weight="bold")
        ref = str(a.normative.get("reference", "no reference population given"))
        y = 0.945
        for line in [f"Reference: {ref}", *summary_lines(a)]:
            for chunk in _wrap(line, 120):
                fig.text(0.06, y, chunk, fontsize=7.5)
                y -= 0.013
        top = y - 0.01
        names = [n for n in VIEWS if n in views]
        for k, n in enumerate(names):
            ax = fig.add_axes((0.03 + (k % 3) * 0.32, top - 0.2 - (k // 3) * 0.2, 0.3, 0.19))
            ax.imshow(_read_png(views[n]))
            ax.set_title(n, fontsize=8, pad=2)
            ax.axis("off")
        if names:
            _colour_bar(fig, (0.70, top - 0.36, 0.25, 0.012), rng, "signed asymmetry, mm (red: stands out, blue: flatter)",
                        values=_signed_drawn(a))
            clipped = clip_note(_signed_drawn(a), rng, "mm") + ("" if a.supported.all() else " " + UNCOVERED_NOTE)
            if clipped:
                for i, chunk in enumerate(_wrap(clipped, 100)):  # under the bar's label, above the table
                    fig.text(0.97, top - 0.404 - 0.011 * i, chunk, fontsize=6.5, ha="right")
        else:
            fig.text(0.06, top - 0.05, "(no views: the renderer of the app is not installed)", fontsize=8)
        tab_top = top - 0.43
        y_note = 0.012
        for t in reversed(_table_notes(a)):
            for chunk in reversed(_wrap(t, 150)):
                y_note += 0.0105
                fig.text(0.04, y_note, chunk, fontsize=6)
            y_note += 0.003
        ax = fig.add_axes((0.03, y_note + 0.012, 0.94, tab_top - y_note - 0.012))
        ax.axis("off")
        ihead = _INDEX_HEAD + (_FOLLOWUP_HEAD if a.followup else [])
        rows, reasons = _noted(_index_table(a))
        _fit_table(ax.table(cellText=rows, colLabels=ihead, loc="upper center", cellLoc="left"), ihead, rows, 6.5)
        pdf.savefig(fig)
        fig2 = Figure(figsize=a4)
        fig2.text(0.06, 0.965, f"Regions: {a.name}", fontsize=13, weight="bold")
        ax = fig2.add_axes((0.03, 0.70, 0.94, 0.25))
        ax.axis("off")
        region_rows = _region_table(a)
        rhead = _region_head(a)
        _fit_table(ax.table(cellText=region_rows, colLabels=rhead, loc="upper center", cellLoc="left"),
                   rhead, region_rows, 7 if not a.followup else 6.5)
        row_top = 0.66
        for title, d in (extra or {}).items():
            fig2.text(0.06, row_top + 0.012, title, fontsize=8.5, weight="bold")
            for k, (n, p) in enumerate(d.items()):
                axi = fig2.add_axes((0.03 + k * 0.32, row_top - 0.195, 0.3, 0.185))
                axi.imshow(_read_png(p))
                axi.set_title(n, fontsize=7)
                axi.axis("off")
            # the unit left of the bar: below it, it ran into the next row's titles or the notes
            values, lim, unit = _extra(a, title, rng)
            _colour_bar(fig2, (0.70, row_top - 0.215, 0.25, 0.01), lim, unit, label_left=True, values=values)
            clipped = clip_note(values, lim, unit)
            if clipped:
                for i, chunk in enumerate(_wrap(clipped, 70)):
                    fig2.text(0.06, row_top - 0.21 - 0.011 * i, chunk, fontsize=6.5)
            row_top -= 0.25
        y = min(0.42, row_top)
        notes = _reading_notes(a)
        notes += [f"Note {i}: {label}: not computable: {why}" for i, (label, why) in enumerate(reasons, 1)]
        chunks = [c for line in notes for c in _wrap(line, 120)]
        step = min(0.014, (y - 0.015) / max(len(chunks), 1))  # closer lines (and smaller) rather than off the page
        for chunk in chunks:
            fig2.text(0.06, y, chunk, fontsize=7.5 * step / 0.014)
            y -= step
        pdf.savefig(fig2)


def _reading_notes(a: Assessment) -> list[str]:
    """How to read the maps and the region table (the PDF's page 2 and the HTML give them)."""
    notes = ["Signed asymmetry: the distance along the normal from the surface to its mirror image in the "
             "symmetry plane, mm; + where this side stands out beyond its mirrored partner. L - R: left half minus "
             "right half (area-weighted means). " + ANTISYMMETRY_NOTE,
             "peak |z|: the 95th percentile of |z| over the region (z: the signed asymmetry at a point in standard "
             "deviations of the reference population's at that point). Percentile: the share of the reference "
             "population with a smaller value. Asymmetric shape as a whole: how unusual the pattern of the whole "
             "head's asymmetry is, along the reference's main modes of asymmetry ('inside') and in what they "
             "cannot express ('outside', RMS mm).",
             "The neck ends at the template's cut edge: its colours are mostly how the head was held on the neck "
             "when scanned (the reference's neck varies by 3.8 mm SD there, the face by 0.4-0.8 mm).",
             f"Percentiles and z-scores are against the reference population: "
             f"{a.normative.get('reference', 'none given')}."]
    if a.followup:
        cm_ = a.followup["change_map_mm"]
        notes.append(f"Follow-up against {a.followup['previous']}: mean |change| {cm_['mean_abs_mm']:.2f} mm, "
                     f"largest outward {cm_['max_outward_mm']:.2f} mm, inward {cm_['max_inward_mm']:.2f} mm.")
        if any(r["name"].endswith("_placed") and r.get("change") is not None for r in a.index_rows()):
            notes.append("The indices from the placed landmarks change between visits by the landmarks' "
                         "placement error too (page 1).")
    return notes


def clip_extend(values: ArrayLike | None, lim: float) -> str:
    """Matplotlib's ``extend`` for a colour bar over ``-lim..lim``: which ends the finite ``values``
    pass ("neither", "min", "max" or "both"), so that a clipped map says so on its bar."""
    v = np.asarray([] if values is None else values, dtype=float)
    v = v[np.isfinite(v)]
    low, high = bool(v.size and v.min() < -lim), bool(v.size and v.max() > lim)
    return {(False, False): "neither", (True, False): "min", (False, True): "max", (True, True): "both"}[(low, high)]


def clip_note(values: ArrayLike | None, lim: float, unit: str) -> str:
    """A sentence saying that (and by how much) finite ``values`` pass the colour range ``±lim``, or ""."""
    v = np.asarray([] if values is None else values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size or clip_extend(v, lim) == "neither":
        return ""
    sp = " " if unit else ""
    return (f"Values beyond ±{lim:g}{sp}{unit} are drawn in the end colours (the arrow ends of the bar); "
            f"this map reads from {v.min():+.1f} to {v.max():+.1f}{sp}{unit}.")


def _bar_png(path: Path, lim: float, label: str, values: ArrayLike | None) -> Path:
    """A colour bar as a PNG for the HTML report (the same as the PDF's: -lim..lim, arrow ends where
    ``values`` pass the range)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0, 0.75))
    _colour_bar(fig, (0.06, 0.62, 0.88, 0.22), lim, label, values=values)
    fig.savefig(path, dpi=150)
    return path


def _drawn(a: Assessment, values: ArrayLike | None) -> NDArray[np.float64] | None:
    """A per-vertex map as the views draw it: NaN (grey) where the scan does not cover the template."""
    if values is None:
        return None
    v = np.asarray(values, dtype=float)
    return v if a.supported.all() else np.where(a.supported, v, np.nan)


def _signed_drawn(a: Assessment) -> NDArray[np.float64]:
    out = _drawn(a, a.measures.signed)
    assert out is not None
    return out


#: Said under the views when part of the template is not covered by the scan.
UNCOVERED_NOTE = "Grey: not covered by the scan (no measurement there)."


#: The report's extra rows of views (title -> the map's name, its ± range, None for the signed
#: map's, and its unit); the map's name is the assessment's attribute and names the files.
EXTRA_MAPS = {"z-map (signed asymmetry against the reference, SD)": ("zmap", 4.0, "SD"),
              "change since the previous visit (mm, + = outward)": ("change", None, "mm")}


def _extra(a: Assessment, title: str, rng: float) -> tuple[NDArray[np.float64] | None, float, str]:
    """An extra row's map as drawn (NaN where not covered), its ± colour range and its unit."""
    name, lim, unit = EXTRA_MAPS[title]
    return _drawn(a, getattr(a, name)), rng if lim is None else lim, unit


def _bar_name(title: str | None) -> str:
    """The HTML report's colour bar file of the signed map (``title`` None) or of an extra row."""
    return f"colourbar_{'signed' if title is None else EXTRA_MAPS[title][0]}.png"


def _colour_bar(fig: Any, rect: tuple[float, float, float, float], lim: float, label: str,
                label_left: bool = False, values: ArrayLike | None = None) -> None:
    """A horizontal RdBu_r colour bar over -lim..lim at ``rect`` (figure fractions), its label
    below it or (``label_left``) to its left; an arrow end where ``values`` pass the range."""
    import matplotlib.cm as cm
    from matplotlib.colors import Normalize

    cb = fig.colorbar(cm.ScalarMappable(Normalize(-lim, lim), "RdBu_r"), cax=fig.add_axes(rect),
                      orientation="horizontal", extend=clip_extend(values, lim))
    if label_left:
        fig.text(rect[0] - 0.012, rect[1] + rect[3] / 2, label, fontsize=7, ha="right", va="center")
    else:
        cb.set_label(label, fontsize=7)
    cb.ax.tick_params(labelsize=7)


def _noted(rows: list[list[str]]) -> tuple[list[list[str]], list[tuple[str, str]]]:
    """The index rows with each "not computable: <reason>" value shortened to "not computable
    (note i)", and the (label, reason) of each note: a reason is a sentence, wider than the page."""
    out, notes = [], []
    for r in rows:
        r = list(r)
        if r[1].startswith("not computable: "):
            notes.append((r[0], r[1][len("not computable: "):]))
            r[1] = f"not computable (note {len(notes)})"
        out.append(r)
    return out, notes


#: Mean width of a character of the report's font (DejaVu Sans; digits and capitals are wider), in em.
CHAR_WIDTH_EM = 0.6


def _fit_table(t: Any, head: list[str], rows: list[list[str]], fontsize: float) -> None:
    """Column widths of a matplotlib table in proportion to their longest text (at least 4
    characters), summing to the axes' width, so that the table never runs off the page."""
    t.auto_set_font_size(False)
    # + 3: the cell's padding, so that a column of short numbers ("190.91 mm") does not touch its border
    longest = [max(4, len(head[j]), *(len(r[j]) for r in rows)) + 3 for j in range(len(head))]
    total = float(sum(longest))
    ax = getattr(t, "axes", None)
    if ax is not None and ax.figure is not None:  # a smaller font where the text would not fit the width
        width_pt = ax.get_position().width * ax.figure.get_figwidth() * 72.0
        fontsize = min(fontsize, width_pt / (CHAR_WIDTH_EM * total))
    t.set_fontsize(fontsize)
    # rows no taller than the axes allow (cells are in axes units): a long table stays above the notes
    height = 1.0 / (len(rows) + 1)
    for (_, j), cell in t.get_celld().items():
        cell.set_width(longest[j] / total)
        cell.set_height(min(cell.get_height(), height))


def _wrap(s: str, n: int) -> list[str]:
    import textwrap

    return textwrap.wrap(s, n) or [""]


def _read_png(path: str | Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return mpimg.imread(str(path))


def _write_placed(path: Path, placed: np.ndarray, names: Sequence[str]) -> None:
    """The placed landmarks (rows that are not NaN) as a landmark CSV (name, x, y, z in mm)."""
    from ..landmarks import write_landmarks

    keep = np.all(np.isfinite(placed), axis=1)
    if keep.any():
        write_landmarks(path, [n for n, k in zip(names, keep) if k], placed[keep])


def write_assessment(out_dir: str | Path, a: Assessment, renderer: Renderer | None = None,
                     colour_range_mm: float = DEFAULT_RANGE_MM,
                     landmark_names: Sequence[str] | None = None) -> Path:
    """Write the assessment folder ``out_dir/<a.name>`` (never over an existing one).

    Parameters
    ----------
    out_dir : str or Path
        The parent folder (created if needed).
    a : Assessment
    renderer : callable, optional
        ``renderer(vertices (N, 3), faces (F, 3), scalars (N,), clim, folder, prefix=, views=) ->
        {view: png path}`` (NaN scalars: drawn grey).
    colour_range_mm : float
        The signed and change maps' colour range, ±mm (fixed, the same in every report).
    landmark_names : sequence of str, optional
        The template's landmark names, in the order of ``a.placed_landmarks``: with both, the
        placed landmarks are written as ``head.csv`` (in the frame of ``head.ply``).

    Returns
    -------
    Path
        The assessment folder.

    Raises
    ------
    MeshInputError
        When ``out_dir/<name>`` exists already.
    """
    from ..io import write_mesh

    parent = Path(out_dir)
    final = parent / a.name
    if final.exists():
        raise MeshInputError("an assessment of this name exists already and is never written over; "
                             "choose another output folder", final)
    parent.mkdir(parents=True, exist_ok=True)
    tmp = parent / f".{a.name}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        write_mesh(tmp / "head.ply", a.vertices, a.faces)
        if a.placed_landmarks is not None and landmark_names is not None:  # read back by a later --previous
            _write_placed(tmp / "head.csv", a.placed_landmarks, landmark_names)
        np.save(tmp / "signed_asymmetry.npy", a.measures.signed)
        np.save(tmp / "unsigned_asymmetry.npy", a.measures.unsigned)
        np.save(tmp / "zmap.npy", a.zmap if a.zmap is not None else np.full(len(a.vertices), np.nan))
        np.save(tmp / "covered.npy", np.asarray(a.supported, dtype=bool))  # the template vertices the scan covers
        if a.change is not None:
            np.save(tmp / "change.npy", a.change)
        ref = str(a.normative.get("reference", "none"))
        _write_csv(tmp / "indices.csv", [dict(r, reference_population=ref) for r in a.index_rows()])
        _write_csv(tmp / "regions.csv", [dict(r, reference_population=ref) for r in a.region_rows()])
        rng = colour_range_mm
        views: dict[str, Any] = {}
        extra: dict[str, dict[str, Any]] = {}
        if renderer is not None:
            views = dict(renderer(a.vertices, a.faces, _signed_drawn(a), (-rng, rng), tmp))
            for title, (name, _, _) in EXTRA_MAPS.items():  # the z-map and the change map, where they exist
                values, lim, _ = _extra(a, title, rng)
                if values is not None:
                    extra[title] = dict(renderer(a.vertices, a.faces, values, (-lim, lim), tmp, prefix=name,
                                                 views=("front", "back", "top")))
        if views:  # the HTML report's colour bars (the PDF draws its own)
            _bar_png(tmp / _bar_name(None), rng, "signed asymmetry, mm (red: stands out, blue: flatter)",
                     _signed_drawn(a))
            for title in extra:
                values, lim, unit = _extra(a, title, rng)
                _bar_png(tmp / _bar_name(title), lim, unit, values)
        doc = a.to_json()
        doc["summary"] = summary_lines(a)  # as the report gives it (the viewer shows a folder's)
        doc["colour_range_mm"] = [-rng, rng]
        doc["views"] = {k: Path(v).name for k, v in views.items()}
        doc["extra_views"] = {t: {k: Path(v).name for k, v in d.items()} for t, d in extra.items()}
        (tmp / "assessment.json").write_text(json.dumps(jsonable(doc), indent=1), encoding="utf-8")
        (tmp / "report.html").write_text(_html(a, views, rng, extra), encoding="utf-8")
        _pdf(tmp / "report.pdf", a, views, rng, extra)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
