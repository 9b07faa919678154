"""``symfactor evaluate``: the experiments of §6 as a report (Markdown, HTML, PNG, JSON).

The evaluation modules (experiments and report, evaluation with scikit-learn, pipeline,
synthetic with trimesh, modelfile) are imported inside :func:`run` and the functions it calls, not at the top: ``symfactor``
imports every command module to build its parser, and these imports would add about 3 s to every
command (measured: building the parser 0.9 s, importing them afterwards another 2.9 s).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ..datasets import DATASETS, load_dataset
from ..errors import MeshInputError
from ..files import os_error_text
from ._common import StageBars, add_template_arguments, expand_inputs, load_scans
from ._outputs import prepare_outputs, run_marker

if TYPE_CHECKING:  # deferred at run time (module docstring)
    from ..model import PCAModel, SymmetryFactoredModel

#: Subjects generated for a shipped dataset when --n-subjects is not given.
DEFAULT_SUBJECTS = 100
QUICK_SUBJECTS = 24
#: Why a report has no age classification (§6.5): printed, and in metrics.json as ``classification_not_run``.
MODEL_NO_CLASSIFICATION = ("a model file holds no training meshes or age labels; evaluate its training data "
                           "(a folder of meshes, or a dataset with age labels such as makehuman_head)")
NO_LABELS_NO_CLASSIFICATION = "this data has no age labels (the makehuman_head population has them)"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate the models of a dataset, scan folder or model file (paper §6) and write a report",
        description=(
            "Build GPA + PCA, SGPA + PCA and the symmetry-factored model, then compute eigenvalue "
            "spectra, compactness, leave-one-out generalisation, specificity, held-out fitting "
            "errors, half-head and region completion, age classification (when the data has age "
            "labels) and asymmetry measures (asymmetry maps, directional / fluctuating asymmetry, "
            "Procrustes ANOVA). Writes REPORT_DIR/report.md, report.html, metrics.json and PNG plots. "
            "The source is a shipped dataset name (ict_head, makehuman_head: a seeded population is "
            "generated; meshmonk_faces: its 45 faces), a folder of meshes in correspondence, or a "
            "model file (then only the spectra and compactness can be reported)."
        ),
    )
    p.add_argument("source", metavar="DATASET|FOLDER|MODEL", help="what to evaluate")
    p.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="folder to write the report into")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing report files in REPORT_DIR (never the inputs); without it a "
                   "re-run after a killed run still completes that run's own files")
    p.add_argument("--quick", action="store_true",
                   help=f"small fast run: {QUICK_SUBJECTS} subjects of a shipped dataset (a folder or store keeps "
                   "all of its meshes), at most 10 components, few samples")
    p.add_argument("--n-subjects", type=int, default=None, metavar="N",
                   help=f"subjects to generate for a shipped dataset (default {DEFAULT_SUBJECTS}; "
                   f"{QUICK_SUBJECTS} with --quick)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the population, splits and samples")
    p.add_argument("--components", type=int, default=None, metavar="M",
                   help="largest component count of the generalisation curves (default min(100, K-2))")
    p.add_argument("--folds", type=int, default=None, metavar="K",
                   help="k-fold instead of leave-one-out generalisation")
    p.add_argument("--samples", type=int, default=None, help="specificity samples per point (default 200)")
    p.add_argument("--float32", action="store_true", help="float32 mesh-space products in leave-one-out (faster)")
    add_template_arguments(p)
    p.set_defaults(func=run)


def _source(args: argparse.Namespace, bars: StageBars) -> dict:
    """Meshes, topology, faces and labels for the source argument."""
    from ..synthetic import generate_ict_population, generate_makehuman_population  # deferred: start-up time

    src = args.source
    n = args.n_subjects or (QUICK_SUBJECTS if args.quick else DEFAULT_SUBJECTS)
    if n < 4:
        raise MeshInputError(f"--n-subjects {n}: the evaluation needs at least 4 subjects")
    if src in DATASETS:
        head = load_dataset(src)
        out: dict[str, Any] = {"kind": "dataset", "topology": head.topology, "faces": head.faces, "region": head.region,
               "region_names": head.region_names, "labels": None, "label_names": (), "names": None}
        if src == "ict_head":
            pop = generate_ict_population(n, seed=args.seed)
            out["meshes"] = pop.vertices
            out["what"] = f"{n} subjects generated from ict_head's 100 identity modes (seed {args.seed}), random pose"
        elif src == "makehuman_head":
            pop = generate_makehuman_population(n, seed=args.seed)
            out["meshes"] = pop.vertices
            out["labels"], out["label_names"] = pop.labels, pop.label_names
            out["what"] = f"{n} subjects generated from makehuman_head's morph targets with age groups (seed {args.seed})"
        else:
            faces = head.extra.get("faces_vertices")
            if faces is None:
                raise MeshInputError("the meshmonk_faces dataset has no faces_vertices array")
            out["meshes"] = np.asarray(faces, dtype=float)[: min(n, len(faces))]
            out["what"] = f"{len(out['meshes'])} simulated MeshMonk faces"
        return out
    path = Path(src)
    if path.is_dir():
        # reads the meshes, resolves the template and checks every mesh against it (vertex
        # count, triangles; STL meshes are put back into the template's vertex order)
        meshes, tpl = load_scans([str(path)], args.template, args.pairs)
        return {"kind": "folder", "meshes": meshes, "topology": tpl.topology, "faces": tpl.faces, "region": None,
                "region_names": (), "labels": None, "label_names": (), "names": None,
                "what": f"{len(meshes)} meshes from {path}"}
    if path.is_file():
        return {"kind": "model", "path": path}
    raise MeshInputError("is neither a shipped dataset name ("
                         + ", ".join(DATASETS) + "), a folder of meshes nor a model file", path)


def _model_report(path: Path, out: Path, model: PCAModel | SymmetryFactoredModel,
                  not_run: str = "") -> list[Path]:
    """Spectra and compactness of a model file (no training data to do more)."""
    from .. import evaluation as ev  # deferred: start-up time (module docstring)
    from ..report import write_report

    if hasattr(model, "variance_full_"):
        sf = cast("SymmetryFactoredModel", model)  # only the factored model has variance_full_
        ks = sf.n_sym_
        spectra = {"symmetric": sf.variance_full_[:ks], "asymmetric": sf.variance_full_[ks:]}
        comp = {"symmetry_factored": ev.compactness_symmetry_factored(spectra["symmetric"], spectra["asymmetric"])}
        share = float(spectra["asymmetric"].sum() / sf.variance_full_.sum())
    else:
        spectra = {"pca": model.explained_variance_}
        comp = {"pca": ev.compactness(model.explained_variance_)}
        share = float("nan")
    metrics = {"n_subjects": int(getattr(model, "n_samples_", 0)), "n_vertices": int(model.mean_.size // 3),
               "model_file": str(path), "spectra_mm2": spectra, "compactness": comp,
               "asymmetric_share_of_variance": share, "classification_not_run": not_run or None}
    intro = (f"Model file `{path}`: only the spectra and the compactness can be computed from a model; "
             "evaluate its training data (a folder or dataset) for generalisation, specificity, fitting, "
             "completion, classification and asymmetry.")
    return write_report(out, metrics, {"spectra": spectra, "compactness": comp}, intro=intro)


def _input_files(args: argparse.Namespace) -> list[Path]:
    """Every file the evaluation reads (the meshes of a folder, a model file, template, pairs)."""
    src = Path(args.source)
    files = expand_inputs([src]) if src.is_dir() else [src] if src.is_file() else []
    return files + [Path(x) for x in (args.template, args.pairs) if x is not None and Path(x).is_file()]


@contextmanager
def _report_run(out: Path, outputs: list[Path], overwrite: bool = False) -> Iterator:
    """Make the report folder and record the run's files while they are written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MeshInputError(f"cannot create the report folder ({os_error_text(exc)})", out) from None
    with run_marker(out, "report", outputs, overwrite=overwrite) as record:
        yield record


def run(args: argparse.Namespace) -> int:
    from ..experiments import EvaluationSettings, evaluate_result
    from ..modelfile import load_model  # deferred: start-up time (module docstring)
    from ..pipeline import build_model
    from ..report import REPORT_FILES, write_report

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise MeshInputError("is a file; give a folder to write the report into", out)
    outputs = [out / name for name in REPORT_FILES]
    prepare_outputs(outputs, _input_files(args), getattr(args, "overwrite", False), marker=(out, "report"))
    bars = StageBars(getattr(args, "quiet", False))
    src = _source(args, bars)
    not_run: str | None = None
    if src["kind"] == "model":
        model = load_model(src["path"])
        not_run = MODEL_NO_CLASSIFICATION
        with _report_run(out, outputs, getattr(args, "overwrite", False)) as record:
            written = record.write_folder(lambda stage: _model_report(src["path"], stage, model, not_run or ""))
    else:
        result = build_model(src["meshes"], src["topology"], faces=src["faces"], progress=bars,
                             symmetrisation=args.symmetrisation, weight=args.weight, baselines=True, names=src["names"])
        K = result.n_subjects
        settings = EvaluationSettings(seed=args.seed, dtype="float32" if args.float32 else "float64")
        settings.n_components = args.components
        settings.n_folds = args.folds
        if args.quick:
            settings.n_components = min(args.components or 10, 10, K - 2)
            settings.specificity_samples = 20
            settings.specificity_components = [1, 2, 5, 10]
            settings.fit_components = min(20, 2 * (K // 2 - 2))
        if args.samples:
            settings.specificity_samples = args.samples
        labels = src["labels"]
        if labels is not None:
            counts = np.bincount(np.asarray(labels))
            counts = counts[counts > 0]
            settings.classification_folds = int(max(2, min(10, counts.min())))
        metrics, arrays = evaluate_result(result, settings, labels=labels, label_names=src["label_names"],
                                          region=src["region"], region_names=src["region_names"],
                                          progress=bars)
        metrics["source"] = {"argument": args.source, "description": src["what"], "seed": args.seed}
        if "classification" not in metrics:
            not_run = metrics["classification_not_run"] = NO_LABELS_NO_CLASSIFICATION
        intro = (f"Source: {src['what']}. {K} subjects, {result.topology.n_vertices} vertices; "
                 f"symmetrisation: {result.config.symmetrisation}. Errors are mean per-vertex Euclidean "
                 "distances in mm. Models: GPA + PCA, SGPA (symmetry-aware GPA) + PCA, and the symmetry-factored "
                 "model with the fair count of §6.3 (m components = ceil(m/2) symmetric + floor(m/2) asymmetric)."
                 + (" Quick run: reduced sizes." if args.quick else ""))
        with _report_run(out, outputs, getattr(args, "overwrite", False)) as record:
            written = record.write_folder(lambda stage: write_report(stage, metrics, arrays, intro=intro))
    bars.close()
    if not_run is not None and getattr(args, "overwrite", False):
        (out / "classification.png").unlink(missing_ok=True)  # an earlier run's, which this report contradicts
    for p in written:
        print(p)
    if not_run is not None:
        print(f"classification not run: {not_run}")
    return 0
