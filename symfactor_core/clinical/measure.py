"""Everything the assessment measures on one mesh in the template's correspondence (issue 11).

:func:`measure_head` is the one function that turns a mesh in its symmetry frame into the
numbers of the assessment: the signed and unsigned asymmetry maps, the per-region table and the
clinical indices. The patient's assessment and every member of the reference population go
through it, so they are measured the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..geometry import check_faces, vertex_areas
from ..topology import SymmetricTopology
from .indices import (
    Index,
    cephalic_class,
    cephalic_index,
    cranial_vault_asymmetry,
    cvai_class,
    face_yaw,
    facial_indices,
    landmark_facial_indices,
    transverse_section,
)
from .regions import Regions
from .signed import signed_asymmetry

__all__ = ["HeadMeasures", "measure_head", "INDEX_LABELS", "CRANIAL_OFFSET_MM", "MIN_COVERAGE", "PLACED",
           "CLINICAL_NORMAL", "PLACED_CATEGORY",
           "PLACED_SUFFIX", "EAR_FRAME_REGIONS"]

#: The cranial indices' transverse plane: this far (mm) above the mean height of the brow landmarks.
CRANIAL_OFFSET_MM = 10.0
#: Share of the vertices a measure needs that the scan must cover (within ``support_mm`` of it).
MIN_COVERAGE = 0.8
#: The regions whose own mirror plane fixes the ear offset's front-back direction (:func:`.indices.face_yaw`):
#: the face below the brows, which a plagiocephaly (back, forehead, ears) does not move.
EAR_FRAME_REGIONS = ("nose", "cheek", "upper lip", "lower lip", "chin", "mandible")

#: name -> (label, unit)
INDEX_LABELS = {
    "cvai_pct": ("Cranial vault asymmetry index (CVAI)", "%"),
    "cva_mm": ("Cranial vault asymmetry (CVA)", "mm"),
    "diagonal_left_front_mm": ("Diagonal front-left to back-right", "mm"),
    "diagonal_right_front_mm": ("Diagonal front-right to back-left", "mm"),
    "cephalic_index": ("Cephalic index", ""),
    "circumference_mm": ("Head circumference", "mm"),
    "width_mm": ("Maximum head width", "mm"),
    "length_mm": ("Maximum head length", "mm"),
    "ear_offset_ap_mm": ("Ear offset, antero-posterior (left - right)", "mm"),  # along the face: EAR_FRAME_REGIONS
    "ear_offset_vertical_mm": ("Ear offset, vertical (left - right)", "mm"),
    "orbit_level_difference_mm": ("Orbit level difference (left - right)", "mm"),
    "orbit_cant_deg": ("Orbital cant (+ = left higher)", "deg"),
    "mouth_cant_deg": ("Cant of the mouth corners (+ = left higher)", "deg"),
    "nasal_tip_deviation_mm": ("Nasal tip deviation (+ = to the left)", "mm"),
    "chin_deviation_mm": ("Chin deviation (+ = to the left)", "mm"),
}
#: The indices also computed from the landmarks placed on the scan (:func:`.indices.landmark_facial_indices`),
#: named ``<index>`` + :data:`PLACED_SUFFIX`; the reference compares them with the members' ``<index>``.
PLACED = ("orbit_level_difference_mm", "orbit_cant_deg", "mouth_cant_deg", "nasal_tip_deviation_mm",
          "chin_deviation_mm")
PLACED_SUFFIX = "_placed"
INDEX_LABELS.update({
    "orbit_level_difference_mm_placed": ("Orbit level difference, placed landmarks", "mm"),
    "orbit_cant_deg_placed": ("Orbital cant, placed landmarks", "deg"),
    "mouth_cant_deg_placed": ("Mouth cant, placed landmarks", "deg"),
    "nasal_tip_deviation_mm_placed": ("Nasal tip deviation, placed landmarks", "mm"),
    "chin_deviation_mm_placed": ("Chin deviation, placed landmarks", "mm"),
})
_CRANIAL = ("cvai_pct", "cva_mm", "diagonal_left_front_mm", "diagonal_right_front_mm", "cephalic_index",
            "circumference_mm", "width_mm", "length_mm")
_FACIAL = ("ear_offset_ap_mm", "ear_offset_vertical_mm", "orbit_level_difference_mm", "orbit_cant_deg",
           "mouth_cant_deg", "nasal_tip_deviation_mm", "chin_deviation_mm")


@dataclass(frozen=True, eq=False)
class HeadMeasures:
    """The measures of one head in its symmetry frame.

    Attributes
    ----------
    signed : (N,) float, mm
        Signed asymmetry (:func:`.signed.signed_asymmetry`).
    unsigned : (N,) float, mm
        Distance to the symmetrised self (``|x - x*| / 2``, the project's asymmetry map).
    areas : (N,) float, mm^2
        Lumped vertex areas.
    regions : list of dict
        Per region: ``region``, ``area_cm2``, ``signed_left_mm`` / ``signed_right_mm`` (area-weighted
        means), ``left_minus_right_mm``, ``unsigned_mean_mm``, ``unsigned_max_mm``,
        ``signed_max_abs_mm`` (largest |signed| with its sign), ``coverage``, ``computable``.
    indices : dict of str -> Index
    level_mm : float or None
        Height of the cranial plane (y, mm, symmetry frame).
    """

    signed: NDArray[np.float64]
    unsigned: NDArray[np.float64]
    areas: NDArray[np.float64]
    regions: list[dict]
    indices: dict[str, Index]
    level_mm: float | None = None
    whole: dict = field(default_factory=dict)


def _wmean(x: NDArray, w: NDArray) -> float:
    s = float(w.sum())
    return float((x * w).sum() / s) if s > 0 else float("nan")


def _region_table(signed: NDArray, unsigned: NDArray, areas: NDArray, regions: Regions,
                  supported: NDArray[np.bool_]) -> list[dict]:
    rows = []
    for k, name in enumerate(regions.names):
        m = regions.label == k
        if not np.any(m):
            continue
        left, right = m & (regions.side > 0), m & (regions.side < 0)
        cov = float(areas[m & supported].sum() / areas[m].sum())
        sl, sr = _wmean(signed[left], areas[left]), _wmean(signed[right], areas[right])
        i_abs = int(np.argmax(np.abs(signed[m])))
        # the map is antisymmetric: the peak reads -p on one side and +p on the other; name the side
        # that is flatter (inward) there
        at_side = int(regions.side[np.flatnonzero(m)[i_abs]])
        peak_side = at_side if signed[m][i_abs] < 0 else -at_side
        rows.append({
            "region": name,
            "area_cm2": float(areas[m].sum() / 100.0),
            "signed_left_mm": sl,
            "signed_right_mm": sr,
            "left_minus_right_mm": sl - sr,
            "unsigned_mean_mm": _wmean(unsigned[m], areas[m]),
            "unsigned_max_mm": float(unsigned[m].max()),
            "signed_max_abs_mm": float(signed[m][i_abs]),
            "peak_flatter_side": {1: "left", -1: "right"}.get(peak_side, "midline"),
            "coverage": cov,
            "computable": bool(cov >= MIN_COVERAGE),
        })
    return rows


def _not(name: str, reason: str) -> Index:
    label, unit = INDEX_LABELS[name]
    return Index(name, label, None, unit, reason=reason)


#: The published normal range of an index, where one exists (``Index.normal``; docs/clinical.md).
CLINICAL_NORMAL = {"cvai_pct": "< 3.5 % (CHOA)"}
#: ``Index.category`` of the indices from the placed landmarks.
PLACED_CATEGORY = "placed landmarks: their placement error is included"


def _value(name: str, value: float, category: str = "") -> Index:
    label, unit = INDEX_LABELS[name]
    cat = category
    if name == "cvai_pct":
        cat = cvai_class(value)[1]
    elif name == "cephalic_index":
        cat = cephalic_class(value)
    return Index(name, label, float(value), unit, category=cat, normal=CLINICAL_NORMAL.get(name, ""))


def _coverage(mask: NDArray[np.bool_], supported: NDArray[np.bool_]) -> float:
    n = int(mask.sum())
    return float(supported[mask].sum() / n) if n else 0.0


#: Smallest cranial vault asymmetry (mm) for which the CVA and CVAI rows name the flatter side:
#: below it the diagonals differ by about what a scan and a morph measure to (0.2-0.5 mm).
SIDE_MIN_CVA_MM = 1.0


def _cranial(v: NDArray, f: NDArray, level: float, supported: NDArray[np.bool_]) -> dict[str, Index]:
    band = np.abs(v[:, 1] - level) < 5.0
    cov = _coverage(band, supported)
    if cov < MIN_COVERAGE:
        why = (f"the scan covers only {100 * cov:.0f} % of the head's outline at the cranial level "
               f"(y = {level:.0f} mm); the cranial vault is not fully scanned")
        return {n: _not(n, why) for n in _CRANIAL}
    sec = transverse_section(v, f, level)
    if not sec.closed:
        why = "the head's outline at the cranial level is not closed (an open mesh)"
        return {n: _not(n, why) for n in _CRANIAL}
    vals = {**cranial_vault_asymmetry(sec), **cephalic_index(sec)}
    out = {n: _value(n, vals[n]) for n in _CRANIAL}
    side = vals["flattened_side"]
    if side == "none":
        flat = "no side flatter"
    elif vals["cva_mm"] < SIDE_MIN_CVA_MM:  # a side named for 0.1 mm would be naming noise
        flat = f"no side clearly flatter (CVA below {SIDE_MIN_CVA_MM:g} mm)"
    else:
        flat = f"{side} back flatter"
    for n in ("cvai_pct", "cva_mm"):  # say which side, not only how much
        ix = out[n]
        out[n] = Index(ix.name, ix.label, ix.value, ix.unit, category=f"{ix.category}; {flat}".lstrip("; "),
                       normal=ix.normal, reason=ix.reason)
    return out


def measure_head(vertices: ArrayLike, faces: ArrayLike, topology: SymmetricTopology, regions: Regions,
                 landmarks: ArrayLike, landmark_names: tuple[str, ...] | list[str],
                 supported: ArrayLike | None = None, placed_landmarks: ArrayLike | None = None) -> HeadMeasures:
    """Measure a head in its symmetry frame.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        In the template's correspondence and in its symmetry frame
        (:func:`.signed.symmetry_frame` with the template as reference).
    faces : (F, 3) int
    topology : SymmetricTopology
    regions : Regions
    landmarks : (68,) int
        Template vertex indices of the Multi-PIE 68 landmarks.
    landmark_names : sequence of str
    supported : (N,) bool, optional
        Vertices the scan covers (default: all). A measure whose vertices are covered less than
        :data:`MIN_COVERAGE` is reported as not computable.
    placed_landmarks : (68, 3) float, mm, optional
        The landmarks placed on the scan, in the same symmetry frame and in the order of
        ``landmarks`` (NaN rows: not placed). Then the indices of :data:`PLACED` are given a second
        time from them (named ``<index>_placed``), so that skin that slid along the surface, which
        the morph's correspondence does not follow, is measured where the clinician put it.

    Returns
    -------
    HeadMeasures
    """
    v = np.asarray(topology.check_vertices(vertices, "mesh"), dtype=float)
    f = check_faces(faces, len(v))
    if regions.n_vertices != len(v):
        raise MeshInputError(f"the regions have {regions.n_vertices} vertices, the mesh {len(v)}")
    sup = np.ones(len(v), dtype=bool) if supported is None else np.asarray(supported, dtype=bool)
    signed = signed_asymmetry(v, f, topology)
    unsigned = np.linalg.norm(v - topology.reflect(v), axis=1) / 2.0
    areas = vertex_areas(v, f)
    table = _region_table(signed, unsigned, areas, regions, sup)
    lm = np.asarray(landmarks, dtype=np.int64)
    names = list(landmark_names)
    brow = [lm[names.index(f"lm{k:02d}")] for k in range(17, 27)]
    level = float(v[brow, 1].mean() + CRANIAL_OFFSET_MM)
    indices = _cranial(v, f, level, sup)
    ear_l, ear_r = regions.mask("ear", 1), regions.mask("ear", -1)
    lower_face = np.zeros(len(v), dtype=bool)
    for n in EAR_FRAME_REGIONS:
        lower_face |= regions.mask(n)
    yaw = face_yaw(v, f, lower_face)
    face = facial_indices(v, lm, names, np.flatnonzero(ear_l), np.flatnonzero(ear_r), areas, ap_yaw_deg=yaw)
    need = {
        "ear_offset_ap_mm": ear_l | ear_r | lower_face, "ear_offset_vertical_mm": ear_l | ear_r,
        "orbit_level_difference_mm": regions.mask("orbit"), "orbit_cant_deg": regions.mask("orbit"),
        "mouth_cant_deg": regions.mask("upper lip") | regions.mask("lower lip"),
        "nasal_tip_deviation_mm": regions.mask("nose"), "chin_deviation_mm": regions.mask("chin"),
    }
    for name in _FACIAL:
        cov = _coverage(need[name], sup)
        if cov < MIN_COVERAGE:
            indices[name] = _not(name, f"the scan covers only {100 * cov:.0f} % of the region it needs")
        else:
            indices[name] = _value(name, face[name])
    if placed_landmarks is not None:
        pts = np.asarray(placed_landmarks, dtype=float)
        if pts.shape != (len(lm), 3):
            raise MeshInputError(f"the placed landmarks have shape {pts.shape}, expected ({len(lm)}, 3)")
        placed = landmark_facial_indices(pts, names)
        for name in PLACED:
            value = placed.get(name)
            indices[name + PLACED_SUFFIX] = (
                _not(name + PLACED_SUFFIX, "the landmarks it needs were not placed, or are on the wrong sides")
                if value is None else _value(name + PLACED_SUFFIX, value, category=PLACED_CATEGORY))
    whole = {"unsigned_mean_mm": _wmean(unsigned, areas), "unsigned_max_mm": float(unsigned.max()),
             "signed_abs_mean_mm": _wmean(np.abs(signed), areas), "coverage": float(areas[sup].sum() / areas.sum()),
             "face_yaw_deg": yaw}
    return HeadMeasures(signed, unsigned, areas, table, indices, level, whole)
