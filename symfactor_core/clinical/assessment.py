"""The clinical assessment of one head: the stages written out in one place (issue 11).

::

    raw scan (any topology, pose, holes)  --morph_template + shape prior (§5.1)-->  template's correspondence
      --symmetry_frame: plane fit (§5.2), pose in the plane from the template-->   symmetry frame
      --measure_head: signed / unsigned maps (§5.3 Euclidean), regions, indices--> HeadMeasures
      --Reference: percentiles, z-scores, z-map, Mahalanobis of the asymmetric part--> normative
      --previous visit (optional): the same table side by side, change map-->      follow-up

:func:`assess` does the last four for a mesh already in correspondence; :func:`morph_scan` the
first (a mesh with the template's topology skips it). The :class:`Assessment` is plain data; its
:meth:`Assessment.to_json` is what ``assessment.json`` holds, and :meth:`Assessment.index_rows` /
:meth:`Assessment.region_rows` the CSV tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..topology import SymmetricTopology
from .indices import Index
from .measure import PLACED_SUFFIX, HeadMeasures, measure_head
from .normative import Reference
from .regions import Regions
from .signed import outward_normals, symmetry_frame

__all__ = ["Assessment", "assess", "morph_scan", "default_prior", "placed_landmark_array", "SUPPORT_MM",
           "ASSESS_FIELD_FLOOR_MM", "DEFAULT_PRIOR", "MORPH_FAILED_MM"]

#: A template vertex is "covered" by the scan when it lies within this distance of it, mm.
SUPPORT_MM = 2.0
#: The default shape prior of the morph: a model built from generated ict_head heads.
DEFAULT_PRIOR: dict[str, Any] = {"template": "ict_head", "subjects": 200, "seed": 777}


@dataclass(eq=False)
class Assessment:
    """The assessment of one head.

    Attributes
    ----------
    name : str
    vertices : (N, 3) float, mm
        The head in its symmetry frame (template's correspondence).
    faces : (F, 3) int
    measures : HeadMeasures
    supported : (N,) bool
        Template vertices the scan covers.
    zmap : (N,) float or None
        z-score of the signed asymmetry per vertex against the reference.
    normative : dict
        ``reference`` (description), ``whole`` (percentile, z), ``mahalanobis``, ``regions``
        (name -> percentile, z of the unsigned mean and of the left-minus-right difference),
        ``indices`` (name -> percentile, z, normal range).
    followup : dict or None
        ``previous`` (name), ``indices`` / ``regions`` (both visits and the change), ``change_map_mm``
        summary; the per-vertex change is :attr:`change`.
    change : (N,) float or None, mm
        Signed change along the current outward normals, current minus previous (+ = grew outward).
    source : dict
        What was assessed and how (scan, morph report summary, frame).
    placed_landmarks : (L, 3) float or None, mm
        The landmarks placed on the scan, in the frame of :attr:`vertices` (the symmetry frame)
        and the template's landmark order, NaN rows where none was placed; written beside the
        head as ``head.csv``, so that a later visit's ``--previous`` of this folder reads them.
    """

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    measures: HeadMeasures
    supported: NDArray[np.bool_]
    zmap: NDArray[np.float64] | None = None
    normative: dict = field(default_factory=dict)
    followup: dict | None = None
    change: NDArray[np.float64] | None = None
    source: dict = field(default_factory=dict)
    placed_landmarks: NDArray[np.float64] | None = None

    @property
    def indices(self) -> dict[str, Index]:
        return self.measures.indices

    def ranked_regions(self) -> list[dict]:
        """Computable regions, most unusual first: by ``score`` = ``peak_z``, the 95th percentile of |z|
        of the z-map over the region (without a reference, the unsigned mean in mm)."""
        rows = [r for r in self.region_rows() if r["computable"]]
        for r in rows:
            r["score"] = r["peak_z"] if np.isfinite(r.get("peak_z", np.nan)) else r["unsigned_mean_mm"]
        return sorted(rows, key=lambda r: -r["score"])

    def region_rows(self) -> list[dict]:
        """One dict per region: the measures and, with a reference, percentiles and z-scores; with a
        previous visit, its values and the change (``*_previous_mm``, ``*_change_mm``)."""
        out = []
        follow = (self.followup or {}).get("regions", {})
        for r in self.measures.regions:
            row = dict(r)
            row.update(self.normative.get("regions", {}).get(r["region"], {}))
            row.update(follow.get(r["region"], {}))  # the previous visit's values and the change
            out.append(row)
        return out

    def index_rows(self) -> list[dict]:
        """One dict per index: value, unit, class, normal range, percentile and z (where known)."""
        out = []
        for name, ix in self.indices.items():
            row = ix.to_dict()
            row.update(self.normative.get("indices", {}).get(name, {}))
            if self.followup and name in self.followup.get("indices", {}):
                row.update(self.followup["indices"][name])
            out.append(row)
        return out

    def to_json(self) -> dict[str, Any]:
        """Everything but the per-vertex arrays (those are written as files)."""
        return {
            "name": self.name,
            "source": self.source,
            "cranial_level_mm": self.measures.level_mm,
            "whole_head": self.measures.whole,
            "indices": self.index_rows(),
            "regions": self.region_rows(),
            "normative": {k: v for k, v in self.normative.items() if k not in ("regions", "indices")},
            "followup": self.followup,
            "conventions": {
                "frame": "symmetry frame: symmetry plane x = 0, +x = the subject's left, +y up, +z forward (mm)",
                "signed_asymmetry": "distance along the normal from the surface to its mirror image, mm: + where this "
                                    "side stands out beyond its mirrored partner",
                "unsigned_asymmetry": "|x - x*| / 2, mm: distance to the symmetrised self",
                "left_minus_right": "area-weighted mean signed asymmetry of the left half minus the right half",
                "signed_max_abs_mm": "the signed asymmetry at the vertex of the region's largest |signed asymmetry| "
                                     "(either side: the map is antisymmetric, the mirror vertex reads its negative)",
                "peak_flatter_side": "the side that is flatter (negative) at that peak",
            },
        }


def _normative(meas: HeadMeasures, asym: NDArray[np.float64], ref: Reference,
               supported: NDArray[np.bool_]) -> tuple[dict, NDArray]:
    """Percentiles and z-scores against ``ref``; the regions' peak |z| and the most unusual region
    only over the ``supported`` vertices (N,) and the computable regions."""
    pw, zw = ref.compare(meas.whole["unsigned_mean_mm"], ref.whole_unsigned)
    zmap = ref.zmap(meas.signed)
    regions = {}
    for k, name in enumerate(ref.region_names):
        row = next((r for r in meas.regions if r["region"] == name), None)
        if row is None:
            continue
        pu, zu = ref.compare(row["unsigned_mean_mm"], ref.region_unsigned[:, k])
        plr, zlr = ref.compare(row["left_minus_right_mm"], ref.region_lr[:, k])
        m = (ref.region_label == k) & supported  # the reference's regions, as its members' statistic
        peak = float(np.percentile(np.abs(zmap[m]), 95)) if np.any(m) and row["computable"] else float("nan")
        regions[name] = {"unsigned_percentile": pu, "unsigned_z": zu, "lr_percentile": plr, "lr_z": zlr,
                         "peak_z": peak}
    indices = {}
    column = {n: j for j, n in enumerate(ref.index_names)}
    for name, ix in meas.indices.items():
        # an index from the placed landmarks is compared with the members' same index (exact landmarks)
        col = column.get(name.removesuffix(PLACED_SUFFIX))
        if col is None:
            continue
        lo, hi = ref.normal_range(ref.index_values[:, col])
        entry: dict[str, Any] = {"reference_range": [lo, hi]}
        if ix.value is not None:
            p, z = ref.compare(ix.value, ref.index_values[:, col])
            entry.update(percentile=p, z=z)
        indices[name] = entry
    # the most unusual region: the largest peak |z| of the regions above (covered, computable ones only)
    peaks = {name: r["peak_z"] for name, r in regions.items() if np.isfinite(r["peak_z"])}
    top = max(peaks, key=lambda n: peaks[n]) if peaks else None
    norm = {"reference": ref.description, "reference_subjects": ref.n_subjects,
            "whole": {"unsigned_percentile": pw, "unsigned_z": zw},
            "mahalanobis": ref.mahalanobis(asym), "local": ref.local(peaks[top] if top else float("nan"), top),
            "regions": regions, "indices": indices}
    return norm, zmap


def _followup(now: Assessment, prev: Assessment) -> tuple[dict, NDArray]:
    if prev.vertices.shape != now.vertices.shape:
        raise MeshInputError(f"the previous visit has {len(prev.vertices)} vertices, this one {len(now.vertices)}: "
                             "both must be in the same template's correspondence")
    n = outward_normals(now.vertices, now.faces)
    change = np.einsum("ij,ij->i", n, now.vertices - prev.vertices)
    ind = {}
    for name, ix in now.indices.items():
        old = prev.indices.get(name)
        a = None if old is None else old.value
        b = ix.value
        ind[name] = {"previous": a, "change": None if a is None or b is None else b - a}
    reg = {}
    prev_rows = {r["region"]: r for r in prev.measures.regions}
    for r in now.measures.regions:
        p = prev_rows.get(r["region"])
        if p is None:
            continue
        reg[r["region"]] = {
            "unsigned_mean_previous_mm": p["unsigned_mean_mm"],
            "unsigned_mean_change_mm": r["unsigned_mean_mm"] - p["unsigned_mean_mm"],
            "left_minus_right_previous_mm": p["left_minus_right_mm"],
            "left_minus_right_change_mm": r["left_minus_right_mm"] - p["left_minus_right_mm"],
        }
    w = now.measures.areas
    summary = {"mean_abs_mm": float(np.sum(np.abs(change) * w) / w.sum()), "max_outward_mm": float(change.max()),
               "max_inward_mm": float(change.min())}
    return {"previous": prev.name, "indices": ind, "regions": reg, "change_map_mm": summary}, change


def assess(vertices: ArrayLike, faces: ArrayLike, topology: SymmetricTopology, template: ArrayLike,
           regions: Regions, landmarks: ArrayLike, landmark_names: tuple[str, ...] | list[str], *,
           reference: Reference | None = None, supported: ArrayLike | None = None,
           previous: Assessment | None = None, name: str = "head", source: dict | None = None,
           plane_method: str = "surface", placed_landmarks: ArrayLike | None = None) -> Assessment:
    """Assess a head already in the template's correspondence.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The head (a morphed template, or a mesh with the template's topology), any pose.
    faces : (F, 3) int
    topology : SymmetricTopology
    template : (N, 3) float, mm
        The symmetric template; fixes the pose in the symmetry plane (+y up, +z forward).
    regions : Regions
    landmarks : (68,) int
    landmark_names : sequence of str
    reference : Reference, optional
        Without it no percentiles, z-scores or z-map.
    supported : (N,) bool, optional
        Template vertices the scan covers (default all).
    previous : Assessment, optional
        The previous visit (for the follow-up table and change map).
    name : str
    source : dict, optional
        Recorded in the assessment.
    plane_method : {"surface", "robust", "midpoints", "eq3"}
        The symmetry-plane fit (:func:`.signed.symmetry_frame`).
    placed_landmarks : (68, 3) float, mm, optional
        The landmarks placed on the scan, in the frame of ``vertices`` and the order of
        ``landmarks`` (NaN rows: not placed); see :func:`placed_landmark_array`. They are moved
        into the symmetry frame with the head and give the ``<index>_placed`` indices
        (:func:`.measure.measure_head`).

    Returns
    -------
    Assessment
    """
    f = np.asarray(faces, dtype=np.int64)
    fr = symmetry_frame(vertices, topology, template, plane_method=plane_method, faces=f)
    sup = np.ones(topology.n_vertices, dtype=bool) if supported is None else np.asarray(supported, dtype=bool)
    if sup.shape != (topology.n_vertices,):
        raise MeshInputError(f"the coverage mask has shape {sup.shape}, the mesh {topology.n_vertices} vertices")
    placed = None if placed_landmarks is None else fr.transform.apply(np.asarray(placed_landmarks, dtype=float))
    meas = measure_head(fr.vertices, f, topology, regions, landmarks, landmark_names, sup, placed_landmarks=placed)
    src = dict(source or {})
    src["frame"] = {"plane_method": plane_method, "to_symmetry_frame": fr.transform.as_matrix().tolist()}
    out = Assessment(name=name, vertices=fr.vertices, faces=f, measures=meas, supported=sup, source=src,
                     placed_landmarks=placed)
    if reference is not None:
        out.normative, out.zmap = _normative(meas, topology.asymmetric_part(fr.vertices), reference, sup)
    if previous is not None:
        out.followup, out.change = _followup(out, previous)
    return out


def placed_landmark_array(landmarks: ArrayLike, vertex: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """The placed landmarks in the order of the template's ``landmarks``, NaN where not placed.

    Parameters
    ----------
    landmarks : (L,) int
        Template vertex of each template landmark (e.g. the 68 of ``ict_head``).
    vertex : (K,) int
        Template vertex of each placed landmark (from :func:`symfactor_core.landmarks.match_landmarks`).
    points : (K, 3) float, mm
        The placed landmarks (NaN rows ignored).

    Returns
    -------
    (L, 3) float, mm
    """
    lm = np.asarray(landmarks, dtype=np.int64).reshape(-1)
    idx = np.asarray(vertex, dtype=np.int64).reshape(-1)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(idx) != len(pts):
        raise MeshInputError(f"{len(idx)} landmark vertices but {len(pts)} landmark points")
    out = np.full((len(lm), 3), np.nan)
    where = {int(v): k for k, v in enumerate(lm)}
    for v, p in zip(idx, pts):
        k = where.get(int(v))
        if k is not None:
            out[k] = p
    return out


def default_prior() -> Any:
    """The default shape prior (a ShapePrior of :data:`DEFAULT_PRIOR`), built once (about 3 s) and cached."""
    from ..correspondence import ShapePrior
    from ..datasets import load_dataset
    from ..modelfile import load_model, save_model
    from ..pipeline import build_model
    from ..synthetic import generate_ict_population
    from .normative import cache_dir

    path = cache_dir() / f"prior-{DEFAULT_PRIOR['template']}-{DEFAULT_PRIOR['subjects']}-{DEFAULT_PRIOR['seed']}.npz"
    model = None
    if path.is_file():
        try:
            model = load_model(path)
        except Exception:  # noqa: BLE001 - a damaged cache is rebuilt
            model = None
    if model is None:
        head = load_dataset(str(DEFAULT_PRIOR["template"]))
        pop = generate_ict_population(int(DEFAULT_PRIOR["subjects"]), seed=int(DEFAULT_PRIOR["seed"]))
        model = build_model(pop.vertices, head.topology, faces=head.faces).model
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            save_model(path, model, overwrite=True, metadata={"default_prior": DEFAULT_PRIOR})
        except (OSError, MeshInputError):
            pass
    return ShapePrior.from_model(model)


#: The off-model field's floor for the assessment's morph (``MorphSettings.prior_field_floor_mm``):
#: 0, the free field. The floor (the correspondence default since issue 16) holds field heights
#: below 0.5 mm at zero when the head passes its test, so the model's modes take that shape; on a
#: facial palsy (a droop along the surface) that moved the signed map the assessment reads:
#: ``bench/bench_assess.py --heads 3 --depths 6,10``, recovery of the planted map 0.62 / 0.95 /
#: 0.85 and 0.52 / 0.92 / 0.88 with the floor against 0.81 / 0.94 / 0.87 and 0.69 / 0.94 / 0.88
#: with the free field (and a head of a 1-head run 0.29, its sign wrong), with the top region
#: once the occiput (not planted). Plagiocephaly and hemifacial microsomia read the same with both
#: (recovery 0.97-1.01, every CVAI within 0.32 points).
ASSESS_FIELD_FLOOR_MM = 0.0


#: A morph whose off-model field (the shape the prior cannot express, RMS over the template's
#: vertices) is larger than this has failed, and the scan is refused (:func:`morph_scan`). Measured
#: (2026-12-18, 60k-vertex raw scans of population heads with an 8 mm plagiocephaly): whole heads
#: 0.62-0.79 mm with or without landmarks, the face alone (z > 40 mm) with the 68 landmarks 0.82-1.10
#: mm, the face alone without landmarks 7.3 and 11.2 mm (the principal axes of a face are not a
#: head's: the template landed 80-90 mm from the truth); 10 and 5 mm plagiocephalies 0.78 and 0.50,
#: a sphere 9.1.
MORPH_FAILED_MM = 5.0


def morph_scan(scan_vertices: ArrayLike, scan_faces: ArrayLike, template: Any, *,
               scan_landmarks: ArrayLike | None = None, template_landmarks: ArrayLike | None = None,
               prior: Any = None, allow_poor_fit: bool = False,
               ) -> tuple[NDArray[np.float64], NDArray[np.bool_], dict]:
    """Put the template onto a raw scan (§5.1, with a shape prior): vertices, coverage and a summary.

    The off-model field is free (:data:`ASSESS_FIELD_FLOOR_MM`). A fit whose off-model field is
    above :data:`MORPH_FAILED_MM` RMS has failed (a partial scan without landmarks, a scan not in
    mm, not a head) and is refused, unless ``allow_poor_fit``.

    Parameters
    ----------
    scan_vertices : (V, 3) float, mm
    scan_faces : (G, 3) int
    template : symfactor_core.correspondence.Template
    scan_landmarks : (L, 3) float, optional
        Landmarks on the scan (NaN rows ignored), matching ``template_landmarks``.
    template_landmarks : (L,) int, optional
    prior : ShapePrior, optional
        Default :func:`default_prior`.
    allow_poor_fit : bool
        Return a fit above :data:`MORPH_FAILED_MM` instead of refusing it (the report then warns).

    Returns
    -------
    vertices : (N, 3) float, mm, in the scan's frame
    supported : (N,) bool
        Template vertices within :data:`SUPPORT_MM` of the scan.
    summary : dict
        The morph report's main numbers.

    Raises
    ------
    MeshInputError
        If the fit diverged, or failed (above) and ``allow_poor_fit`` is False.
    """
    from ..correspondence import morph_template

    pri = default_prior() if prior is None else prior
    res = morph_template(template.vertices, template.faces, template.topology, scan_vertices, scan_faces,
                         template_landmarks=template_landmarks, scan_landmarks=scan_landmarks, shape_prior=pri,
                         prior_field_floor_mm=ASSESS_FIELD_FLOOR_MM)
    if not np.all(np.isfinite(res.vertices)):
        raise MeshInputError("the template could not be fitted to this scan (the fit diverged)")
    sup = res.residual <= SUPPORT_MM
    summary = {"morphed": True, "initialisation": res.report.initialisation,
               "residual_median_mm": float(np.median(res.residual)),
               "residual_p95_mm": float(np.percentile(res.residual, 95)),
               "coverage": float(np.mean(sup)),
               "off_model_field_floor_mm": float(res.report.settings.prior_field_floor_mm)}
    sp = res.report.shape_prior
    off: float | None = None if sp is None else getattr(sp, "off_model_rms_mm", None)
    if sp is not None:
        summary["off_model_rms_mm"] = off
    if off is not None and off > MORPH_FAILED_MM and not allow_poor_fit:
        hint = ("give the scan's landmarks (--landmarks, or <scan>.csv beside it): without them the template is "
                "placed by the scan's principal axes, which fails on a scan of part of the head"
                if res.report.initialisation != "landmarks" else "check that it is a head scan in mm")
        raise MeshInputError(
            f"the template could not be fitted to this scan: the fit is {off:.1f} mm RMS away from every head the "
            f"shape model can express (a good fit is about 0.5-1.1 mm; refused above {MORPH_FAILED_MM:g} mm); "
            f"{hint} (symfactor assess --allow-poor-fit assesses it anyway)")
    return res.vertices, sup, summary


def read_previous(path: str | Path) -> Path:
    """The mesh file of a previous visit: an assessment folder (its ``head.ply``) or a mesh file."""
    p = Path(path)
    if p.is_dir():
        cand = p / "head.ply"
        if not cand.is_file():
            raise MeshInputError("the previous-visit folder has no head.ply (is it an assessment folder?)", p)
        return cand
    if not p.is_file():
        raise MeshInputError("the previous visit does not exist", p)
    return p
