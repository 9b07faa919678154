"""``symfactor assess``: a clinical asymmetry assessment of raw scans, one folder per scan (issue 11).

For each scan: the template is morphed onto it with the default shape prior (§5.1; a mesh with
the template's topology skips this), the head is moved into its symmetry frame (robust plane,
§5.2), measured (signed and unsigned asymmetry, regions, clinical indices) and compared with the
reference population; with ``--previous`` the previous visit is assessed the same way and the
change is given. ``OUT_DIR/<scan name>/`` gets ``report.pdf``, ``report.html``, the view PNGs,
``indices.csv``, ``regions.csv``, ``assessment.json`` and the meshes and maps; several scans also
give ``OUT_DIR/cohort.csv``. An existing assessment folder is never written over (the scan is
skipped and said so); a scan that fails is skipped with its reason and the others go on.
The stages are :mod:`symfactor_core.clinical.assessment`; this module reads files and writes
folders.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..clinical.assessment import (
    DEFAULT_PRIOR,
    MORPH_FAILED_MM,
    Assessment,
    assess,
    default_prior,
    morph_scan,
    placed_landmark_array,
    read_previous,
)
from ..clinical.normative import DEFAULT_REFERENCE, Reference, build_reference, default_reference, load_reference
from ..clinical.regions import load_regions
from ..clinical.report import cohort_row, write_assessment, write_cohort_csv
from ..clinical.signed import PLANE_METHODS
from ..correspondence import ShapePrior, Template, resolve_template
from ..errors import MeshInputError, SymfactorError
from ..extensions import extension_function
from ..io import read_mesh
from ..landmarks import match_landmarks, read_landmarks
from ..modelfile import load_model
from ._outputs import prepare_output_folder, unique_inputs, unique_names
from .correspond import find_landmark_file, find_scans

__all__ = ["add_parser", "run", "assess_file", "assess_visit"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "assess",
        help="clinical asymmetry assessment of raw scans: report.pdf, indices, regions, percentiles",
        description=(
            "From a raw scan (any topology and pose, holes, noise) to an assessment folder: template morph with a "
            "shape prior, symmetry frame, signed asymmetry map, anatomical regions, clinical indices (CVAI, "
            "cephalic index, ear offset, orbit and mouth cant, nasal tip and chin deviation), percentiles against "
            "a reference population, and with --previous the change since the last visit. Writes "
            "OUT_DIR/<scan>/report.pdf, report.html, indices.csv, regions.csv, assessment.json and the meshes."
        ),
    )
    p.add_argument("scans", nargs="+", metavar="SCAN", help="scan mesh files or folders of them")
    p.add_argument("--landmarks", nargs="+", metavar="FILE",
                   help="landmark files (name,x,y,z with the template's names lm00..lm67), one per scan in "
                   "order; default: <scan>.csv|.pp|.fcsv next to each scan")
    p.add_argument("--model", metavar="MODEL.npz",
                   help="shape prior of the morph (default: a model of "
                   f"{DEFAULT_PRIOR['subjects']} generated ict_head heads, built once and cached)")
    p.add_argument("--reference", metavar="REF.npz|MODEL.npz",
                   help="reference population: a reference file, or a model file (300 heads are sampled from it); "
                   f"default {DEFAULT_REFERENCE['subjects']} generated ict_head heads, built once and cached")
    p.add_argument("--previous", nargs="+", metavar="DIR|SCAN",
                   help="the previous visit of each scan (an assessment folder or a scan), in order")
    p.add_argument("--plane", choices=PLANE_METHODS, default="surface",
                   help="symmetry-plane fit (default surface: robust over the pairs, then refined on the surface "
                   "alone, so neither a one-sided deformity nor the morph's sliding tilts it)")
    p.add_argument("--allow-poor-fit", action="store_true",
                   help="assess a scan even when the template's fit failed (more than 5 mm RMS from every head the "
                   "shape model can express; the report then warns); by default such a scan is skipped with the reason")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def _say(args: argparse.Namespace, text: str) -> None:
    if not args.quiet:
        print(text, flush=True)


def _landmark_names() -> tuple[str, ...] | None:
    """The shipped template's landmark names (the order of an assessment's placed landmarks)."""
    from ..datasets import load_dataset

    return load_dataset("ict_head").landmark_names


def _missing_inputs(scans: list[Path], landmarks: list[str] | None,
                    previous: list[str] | None = None) -> dict[int, str]:
    """{scan index: reason} of the scans that are not there, or whose given landmark file or
    previous visit is not."""
    out = {}
    for k, scan in enumerate(scans):
        if not scan.exists():
            out[k] = f"{scan}: folder or mesh file not found"
        elif landmarks and not Path(landmarks[k]).is_file():
            out[k] = f"{landmarks[k]}: landmark file not found"
        elif previous:
            try:
                read_previous(previous[k])
            except MeshInputError as exc:
                out[k] = f"{scan}: {exc}"
    return out


def _error(text: str) -> None:
    """A scan's failure: on stderr, also with ``-q`` (a clinician must see it)."""
    print(f"symfactor assess: {text}", file=sys.stderr, flush=True)


def _reference(arg: str | None, template: Template) -> Reference:
    if arg is None:
        return default_reference(progress=True)
    path = Path(arg)
    try:
        return load_reference(path)[0]
    except MeshInputError:
        pass
    import hashlib

    from ..clinical.normative import REFERENCE_VERSION, cache_dir, save_reference
    from ..datasets import load_dataset

    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    cached = cache_dir() / f"reference-model-{digest}-v{REFERENCE_VERSION}.npz"
    if cached.is_file():
        try:
            return load_reference(cached)[0]
        except MeshInputError:
            pass  # rebuilt below
    model = load_model(path)
    head_n = template.n_vertices
    ds = load_dataset("ict_head")
    sample = np.asarray(model.sample(300, rng=0))
    if sample.size != 300 * head_n * 3:
        raise MeshInputError(f"the reference model is not in the template's correspondence ({head_n} vertices)", path)
    sample = sample.reshape(300, head_n, 3)
    assert ds.landmarks is not None and ds.landmark_names is not None
    print(f"building a reference population from {path} once (300 sampled heads); cached in {cached}", flush=True)
    ref = build_reference(sample, ds.faces, ds.topology, ds.vertices, load_regions("ict_head"), ds.landmarks,
                          ds.landmark_names, f"300 heads sampled from the model {path.resolve()} "
                          f"(sha256 {digest}...)")
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
        save_reference(cached, ref, {"model_sha256_16": digest})
    except OSError:
        pass
    return ref


def _prior(arg: str | None) -> ShapePrior:
    if arg is None:
        return default_prior()
    return ShapePrior.from_model(load_model(arg))


def assess_file(scan: Path, landmarks: Path | None, template: Template, prior: Any, reference: Reference,
                name: str, previous: Assessment | None = None, plane: str = "surface",
                allow_poor_fit: bool = False) -> Assessment:
    """Assess one scan file (morphing it unless it has the template's topology)."""
    from ..datasets import load_dataset

    ds = load_dataset("ict_head")
    mesh = read_mesh(scan)
    if mesh.n_faces == 0:
        raise MeshInputError("the scan has no triangles (a point cloud cannot be assessed)", scan)
    assert template.vertices is not None and template.faces is not None and template.landmarks is not None
    assert ds.landmarks is not None and ds.landmark_names is not None
    source: dict[str, Any] = {"scan": str(scan), "scan_vertices": mesh.n_vertices, "template": template.name}
    same = mesh.n_vertices == template.n_vertices and mesh.n_faces == len(template.faces) and np.array_equal(
        np.sort(np.sort(mesh.faces, axis=1), axis=0), np.sort(np.sort(template.faces, axis=1), axis=0))
    placed = lm_t = lm_s = None
    if landmarks is not None:  # the clinician's landmarks: for the morph, and for the indices from them
        assert template.landmark_names is not None
        lm_t, lm_s, _ = match_landmarks(template.landmark_names, template.landmarks, read_landmarks(landmarks))
        source["landmarks"] = str(landmarks)
        source["landmarks_matched"] = [int(len(lm_t)), int(len(template.landmarks))]
        placed = placed_landmark_array(ds.landmarks, lm_t, lm_s)
    if same:
        verts, sup = mesh.vertices, None
        source["morph"] = {"morphed": False, "why": "the mesh is in the template's correspondence"}
    else:
        verts, sup, summary = morph_scan(mesh.vertices, mesh.faces, template, scan_landmarks=lm_s,
                                         template_landmarks=lm_t, prior=prior, allow_poor_fit=allow_poor_fit)
        source["morph"] = summary
    return assess(verts, template.faces, template.topology, template.vertices, load_regions("ict_head"),
                  ds.landmarks, ds.landmark_names, reference=reference, supported=sup, previous=previous,
                  name=name, source=source, plane_method=plane, placed_landmarks=placed)


def assess_visit(scan: Path, landmarks: Path | None, previous: str | Path | None, template: Template, prior: Any,
                 reference: Reference, name: str, plane: str = "surface", allow_poor_fit: bool = False) -> Assessment:
    """Assess a scan, and with ``previous`` (an assessment folder or a scan) its previous visit first,
    so that the assessment carries the follow-up table and change map."""
    prev = None
    if previous is not None:
        pscan = read_previous(previous)
        plm = find_landmark_file(pscan)  # an assessment folder's head.csv: its placed landmarks
        prev = assess_file(pscan, plm, template, prior, reference, f"{name} (previous)", plane=plane,
                           allow_poor_fit=allow_poor_fit)
        prev.name = str(previous)
    return assess_file(scan, landmarks, template, prior, reference, name, previous=prev, plane=plane,
                       allow_poor_fit=allow_poor_fit)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    prepare_output_folder(out)
    scans = unique_inputs(find_scans(args.scans))
    if not scans:
        raise MeshInputError("no scan files (OBJ, PLY, STL, OFF, VTK, VTP) found in: " + ", ".join(args.scans))
    if args.landmarks and len(args.landmarks) != len(scans):
        raise MeshInputError(f"{len(args.landmarks)} landmark files for {len(scans)} scans: give one per scan")
    if args.previous and len(args.previous) != len(scans):
        raise MeshInputError(f"{len(args.previous)} previous visits for {len(scans)} scans: give one per scan")
    for s in scans:
        if out.resolve() == s.resolve().parent and (out / s.stem).resolve() == s.resolve():
            raise MeshInputError("an output would replace an input", s)
    names = unique_names(scans)
    # scans that are not there fail now, before the set-up (which builds the reference population
    # on a first run: minutes) and before the output folder is made
    unusable = _missing_inputs(scans, args.landmarks, args.previous)  # scan index -> reason
    failed = list(unusable.values())
    if len(unusable) == len(scans):
        for text in failed:
            _error(f"skipped: {text}")
        _error(f"{len(failed)} of {len(scans)} scans were skipped; nothing was assessed")
        return 1
    template = resolve_template("ict_head")
    t0 = time.perf_counter()
    reference = _reference(args.reference, template)
    prior = _prior(args.model)
    _say(args, f"reference population: {reference.description}")
    setup = time.perf_counter() - t0
    if setup > 5.0:
        _say(args, f"set-up {setup:.1f} s (the reference population and shape prior are built once, then cached)")
    renderer = extension_function("render_clinical_views")
    if renderer is None:
        _say(args, "the app is not installed (pip install -e '.[app]'): the reports have no views")
    rows: list[dict] = []
    for text in failed:
        _error(f"skipped: {text}")
    for k, (scan, name) in enumerate(zip(scans, names)):
        t = time.perf_counter()
        if k in unusable:
            continue  # reported above
        if (out / name).exists():
            _say(args, f"{scan}: {out / name} exists already, not written over (skipped)")
            continue
        try:
            lm = Path(args.landmarks[k]) if args.landmarks else find_landmark_file(scan)
            a = assess_visit(scan, lm, args.previous[k] if args.previous else None, template, prior, reference,
                             name, plane=args.plane, allow_poor_fit=args.allow_poor_fit)
            folder = write_assessment(out, a, renderer, landmark_names=_landmark_names())
            rows.append(cohort_row(a))
            _say(args, f"{scan}: {folder} ({time.perf_counter() - t:.1f} s)")
            off = (a.source.get("morph") or {}).get("off_model_rms_mm")
            if off is not None and off > MORPH_FAILED_MM:  # assessed only because of --allow-poor-fit
                _error(f"warning: {scan}: the template's fit is poor ({off:.1f} mm RMS from every head the model "
                       f"can express; refused above {MORPH_FAILED_MM:g} mm without --allow-poor-fit): read "
                       f"{folder} with care")
            got, of = a.source.get("landmarks_matched", (0, 0))
            if 0 < got < of:
                _say(args, f"  note: {a.source['landmarks']} names {got} of the template's {of} landmarks; "
                     "the indices from placed landmarks that need the others are not computable (indices.csv)")
        except SymfactorError as exc:
            text = str(exc) if str(scan) in str(exc) else f"{scan}: {exc}"
            failed.append(text)
            _error(f"skipped: {text}")
    if len(rows) > 1:
        write_cohort_csv(out / "cohort.csv", rows)
    if failed:  # each reason was printed once, as it happened
        _error(f"{len(failed)} of {len(scans)} scans were skipped (reasons above); {len(rows)} assessed")
    return 1 if failed else 0
