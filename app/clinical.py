"""Headless state of the viewer's Clinical panel: one assessment as drawn (no Qt, no VTK).

The panel shows what ``symfactor assess`` writes, computed by the same core function
(:func:`symfactor_core.clinical.assessment.assess`): a :class:`ClinicalView` is made either from
a core :class:`~symfactor_core.clinical.assessment.Assessment` (:meth:`ClinicalView.from_assessment`,
after "Assess scan…" in the viewer) or from an assessment folder written by the command
(:meth:`ClinicalView.from_folder`). :class:`ClinicalState` holds it with the chosen map and
region, and emits an event per field; the Qt panel only binds to it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from symfactor_core.errors import MeshInputError
from symfactor_core.io import read_mesh

from .events import Events

if TYPE_CHECKING:  # imported where used: the clinical package is not needed at the viewer's start-up
    from symfactor_core.clinical.regions import Regions

__all__ = ["ClinicalView", "ClinicalState", "MAPS", "MAP_LABELS", "INDEX_COLUMNS", "index_table_rows"]

#: The maps the panel can show, in menu order.
MAPS = ("signed", "unsigned", "z", "change")
MAP_LABELS = {
    "signed": "signed asymmetry (mm; red: stands out, blue: flatter)",
    "unsigned": "unsigned asymmetry (mm)",
    "z": "z against the reference (SD)",
    "change": "change since the previous visit (mm, + = outward)",
}

#: The columns of the panel's index table, the numbers first; "change" only with a previous visit.
INDEX_COLUMNS = ("index", "value", "class", "clinical normal", "change", "percentile", "z", "reference 95 % range")


def _number(x: object, fmt: str) -> str:
    """``x`` formatted, or "" when it is missing or not finite."""
    if x is None:
        return ""
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return ""
    return format(v, fmt) if np.isfinite(v) else ""


def index_table_rows(rows: list[dict], followup: bool | None = None) -> list[tuple[str, ...]]:
    """The text of each cell of the index table, one tuple per index in :data:`INDEX_COLUMNS` order.

    Parameters
    ----------
    rows : list of dict
        Index rows as in ``indices.csv`` / ``Assessment.index_rows()`` (``label``, ``value``,
        ``unit``, ``category``, ``reason``, ``reference_range``, ``percentile``, ``z``, ``change``).
    followup : bool, optional
        Whether to give the change column (default: when any row has a change).

    Returns
    -------
    list of tuple of str
        index, value (with unit, or "not computable"), the class (or the reason it is not
        computable), the clinical normal range, the change when ``followup``, percentile (0-100), z,
        and the reference range (with unit).
    """
    if followup is None:
        followup = any(r.get("change") is not None for r in rows)
    out = []
    for r in rows:
        unit = f" {r['unit']}" if r.get("unit") else ""
        computable = r.get("value") is not None
        val = f"{r['value']:.2f}{unit}" if computable else "not computable"
        ref = r.get("reference_range") or ()
        lo, hi = (_number(x, ".2f") for x in ref) if len(ref) == 2 else ("", "")
        cells = [str(r.get("label", r.get("name", ""))), val,
                 str(r.get("category") or "") if computable else str(r.get("reason", "")),
                 str(r.get("normal") or "")]
        if followup:
            cells.append(_number(r.get("change"), "+.2f"))
        cells += [_number(r.get("percentile"), ".0f") if computable else "",
                  _number(r.get("z"), "+.1f") if computable else "",
                  f"{lo} to {hi}{unit}" if lo and hi else ""]
        out.append(tuple(cells))
    return out


@dataclass(eq=False)
class ClinicalView:
    """An assessment as the viewer draws it.

    Attributes
    ----------
    name : str
    vertices : (N, 3) float, mm
        The head in its symmetry frame (+x = the subject's left, +y up, +z forward).
    faces : (F, 3) int
    maps : dict of str -> (N,) float
        Some of :data:`MAPS` (``z`` needs a reference, ``change`` a previous visit).
    regions : Regions
    index_rows, region_rows : list of dict
        As in ``indices.csv`` / ``regions.csv``.
    summary : list of str
        The report's summary lines.
    reference : str
        The reference population.
    folder : Path or None
        The assessment folder, when there is one.
    """

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    maps: dict[str, NDArray[np.float64]]
    regions: Regions
    index_rows: list[dict] = field(default_factory=list)
    region_rows: list[dict] = field(default_factory=list)
    summary: list[str] = field(default_factory=list)
    reference: str = ""
    folder: Path | None = None
    assessment: Any = None  # the core Assessment, when computed in this session
    #: ± range (mm) of the signed and change maps: the report's fixed one (None: its default)
    colour_range_mm: float | None = None
    #: (N,) bool, the template vertices the scan covers (None: all); the others are drawn grey
    covered: NDArray[np.bool_] | None = None
    _drawn: dict[str, NDArray[np.float64]] = field(default_factory=dict, init=False, repr=False)

    @classmethod
    def from_assessment(cls, a: Any, folder: Path | None = None) -> ClinicalView:
        """From a core ``Assessment``."""
        from symfactor_core.clinical.report import summary_lines

        maps = {"signed": a.measures.signed, "unsigned": a.measures.unsigned}
        if a.zmap is not None:
            maps["z"] = a.zmap
        if a.change is not None:
            maps["change"] = a.change
        from symfactor_core.clinical.regions import load_regions  # scipy.stats & co: not at start-up

        return cls(a.name, a.vertices, a.faces, maps, load_regions(), a.index_rows(), a.region_rows(),
                   summary_lines(a), str(a.normative.get("reference", "")), folder, a,
                   covered=np.asarray(a.supported, dtype=bool))

    @classmethod
    def from_folder(cls, folder: str | Path) -> ClinicalView:
        """From an assessment folder written by ``symfactor assess``.

        Raises
        ------
        MeshInputError
            When the folder is not an assessment folder.
        """
        f = Path(folder)
        doc_path = f / "assessment.json"
        if not doc_path.is_file():
            raise MeshInputError("not an assessment folder (no assessment.json); run symfactor assess first", f)
        try:
            doc = json.loads(doc_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise MeshInputError(f"cannot read assessment.json ({exc})", doc_path) from exc
        mesh = read_mesh(f / "head.ply")
        maps = {}
        for kind, name in (("signed", "signed_asymmetry"), ("unsigned", "unsigned_asymmetry"), ("z", "zmap"),
                           ("change", "change")):
            p = f / f"{name}.npy"
            if p.is_file():
                arr = np.load(p, allow_pickle=False)
                if arr.shape == (mesh.n_vertices,) and np.all(np.isfinite(arr)):
                    maps[kind] = arr.astype(float)
        if "signed" not in maps:
            raise MeshInputError("the assessment folder has no usable signed_asymmetry.npy", f)
        from symfactor_core.clinical.regions import load_regions

        regions = load_regions()
        if regions.n_vertices != mesh.n_vertices:
            raise MeshInputError("the assessment is not on the ict_head template", f)
        summary = [str(t) for t in doc.get("summary", [])]  # the report's summary, warnings and all
        loc = doc.get("normative", {}).get("local")
        if not summary and loc and loc.get("region"):  # a folder written before it was stored
            summary.append(f"Most unusual region: {loc['region']} (peak |z| {loc['peak_z']:.1f}), "
                           f"percentile {loc['percentile']:.1f} of the reference's most unusual regions")
        rng = doc.get("colour_range_mm")
        covered = None
        if (f / "covered.npy").is_file():  # older folders have none: everything drawn
            c = np.load(f / "covered.npy", allow_pickle=False)
            covered = c.astype(bool) if c.shape == (mesh.n_vertices,) else None
        return cls(str(doc.get("name", f.name)), mesh.vertices, mesh.faces, maps, regions, doc.get("indices", []),
                   doc.get("regions", []), summary, str(doc.get("normative", {}).get("reference", "")), f,
                   colour_range_mm=float(rng[1]) if isinstance(rng, list) and len(rng) == 2 else None,
                   covered=covered)

    @cached_property
    def culling(self) -> str:
        """The faces not drawn, "back" or "front" (whichever side faces into the head): through the
        eye openings the inside showed the far side's colours, read as an orbital asymmetry."""
        from symfactor_core.geometry import points_outward, vertex_normals

        return "back" if points_outward(self.vertices, vertex_normals(self.vertices, self.faces)) else "front"

    def drawn(self, kind: str) -> NDArray[np.float64]:
        """The map ``kind`` as drawn: NaN (grey) where the scan does not cover the template. The same
        array on every call, so a redraw that changes nothing else (a region picked) re-uploads nothing."""
        if kind not in self._drawn:
            v = np.asarray(self.maps[kind], dtype=float)
            self._drawn[kind] = v if self.covered is None or self.covered.all() else np.where(self.covered, v, np.nan)
        return self._drawn[kind]

    def clim(self, kind: str) -> tuple[float, float]:
        """Colour range of a map, as the report draws it: the fixed ±range (mm) for signed and
        change (the same for every visit, so that two can be compared by eye), ±4 SD for z,
        0..p99 for unsigned."""
        v = self.maps[kind]
        if kind == "unsigned":
            return 0.0, max(1.0, float(np.ceil(np.percentile(v, 99) * 2) / 2))
        if kind == "z":
            return -4.0, 4.0
        r = self.colour_range_mm
        if r is None:
            from symfactor_core.clinical.report import DEFAULT_RANGE_MM  # not at start-up

            r = DEFAULT_RANGE_MM
        return -float(r), float(r)

    def region_of_vertex(self, index: int) -> str:
        """The region name of template vertex ``index``."""
        return self.regions.names[int(self.regions.label[int(index)])]

    def region_text(self, name: str) -> str:
        """The numbers of one region, as the panel shows them."""
        row = next((r for r in self.region_rows if r["region"] == name), None)
        if row is None:
            return f"{name}: no numbers"
        if not row.get("computable", True):
            return f"{name}: not computable ({100 * row.get('coverage', 0):.0f} % covered by the scan)"
        parts = [f"{name} ({row['area_cm2']:.0f} cm²)",
                 f"signed mean: left {row['signed_left_mm']:+.2f} mm, right {row['signed_right_mm']:+.2f} mm, "
                 f"L - R {row['left_minus_right_mm']:+.2f} mm"
                 + (f" (percentile {row['lr_percentile']:.0f}, z {row['lr_z']:+.1f})"
                    if _number(row.get("lr_percentile"), ".0f") and _number(row.get("lr_z"), ".1f") else ""),
                 f"unsigned (half the distance to the mirror image) mean {row['unsigned_mean_mm']:.2f} mm, "
                 f"max {row['unsigned_max_mm']:.2f} mm; "
                 f"peak |signed| {abs(row['signed_max_abs_mm']):.2f} mm"
                 + (f", {row['peak_flatter_side']} side flatter there"
                    if row.get("peak_flatter_side") in ("left", "right") else "")]
        if row.get("unsigned_percentile") is not None and np.isfinite(row.get("unsigned_percentile", np.nan)):
            parts.append(f"percentile {row['unsigned_percentile']:.0f} (unsigned mean), peak |z| "
                         f"{row.get('peak_z', float('nan')):.1f}")
        if row.get("left_minus_right_change_mm") is not None:
            parts.append(f"since the previous visit: L - R {row['left_minus_right_previous_mm']:+.2f} -> "
                         f"{row['left_minus_right_mm']:+.2f} mm (change {row['left_minus_right_change_mm']:+.2f})")
        return "\n".join(parts)

    def region_outline(self, name: str) -> NDArray[np.int64]:
        """(E, 2) vertex pairs of the edges on the boundary of region ``name`` (both halves)."""
        inside = self.regions.label == self.regions.names.index(name)
        f = self.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        k = inside[f].sum(axis=1)
        partial = np.tile((k > 0) & (k < 3), 3)  # e is three blocks of F edges
        cand = e[partial]
        return cand[inside[cand[:, 0]] & inside[cand[:, 1]]]


class ClinicalState:
    """What the Clinical panel shows, with an event per field.

    Events: ``view`` (ClinicalView or None), ``map_kind``, ``region`` (name or None), ``error``.
    """

    def __init__(self) -> None:
        self.events = Events("view", "map_kind", "region", "error")
        self._view: ClinicalView | None = None
        self._map = "signed"
        self._region: str | None = None

    @property
    def view(self) -> ClinicalView | None:
        return self._view

    def set_view(self, view: ClinicalView | None) -> None:
        self._view = view
        self._region = None
        if view is not None and self._map not in view.maps:
            self._map = "signed"
        self.events.view.emit(view)
        self.events.map_kind.emit(self._map)
        self.events.region.emit(None)

    @property
    def map_kind(self) -> str:
        return self._map

    @map_kind.setter
    def map_kind(self, kind: str) -> None:
        if kind not in MAPS:
            raise MeshInputError(f"unknown map {kind!r}; choose one of {', '.join(MAPS)}")
        if self._view is not None and kind not in self._view.maps:
            why = "no reference population" if kind == "z" else "no previous visit"
            self.events.error.emit(f"this assessment has no {kind} map ({why})")
            return
        if kind != self._map:
            self._map = kind
            self.events.map_kind.emit(kind)

    def available_maps(self) -> list[str]:
        return [] if self._view is None else [k for k in MAPS if k in self._view.maps]

    @property
    def region(self) -> str | None:
        return self._region

    @region.setter
    def region(self, name: str | None) -> None:
        if name is not None and (self._view is None or name not in self._view.regions.names):
            raise MeshInputError(f"unknown region {name!r}")
        if name != self._region:
            self._region = name
            self.events.region.emit(name)

    def pick_vertex(self, index: int) -> str | None:
        """Select the region of a picked vertex (a click on the head); returns its name."""
        if self._view is None:
            return None
        name = self._view.region_of_vertex(index)
        self.region = name
        return name
