"""``symfactor correspond``: morph the symmetric template onto raw scans (§5.1).

Each scan (a mesh file of any topology, or every mesh file in a folder) gets the template
morphed onto it with optimal-step NICP (:func:`symfactor_core.correspondence.morph_template`).
For ``OUT_DIR/<scan name>`` three files are written, each through a temporary file so that
nothing half-written is left: ``.ply`` the morphed template (the template's topology, in the
scan's frame, mm), ``_residual.npy`` the per-vertex distance to the scan (mm) and ``.json``
the fit report. Scans of the same name in different folders (``a/scan.ply``, ``b/scan.ply``)
are written as ``a_scan.*`` and ``b_scan.*`` (as many parent folders in front as it takes), so
the names are the same on every run with the same scans. A scan that cannot be read or fitted
is reported and skipped; the batch goes on, and outputs already written are kept (a scan whose
three outputs exist is skipped unless ``--overwrite``). No output may be one of the inputs,
even with ``--overwrite``. A run record (``.<name>.sf-run.json``) is kept while a scan's files
are written, so that a re-run refits a scan a killed run left half-written, but never replaces
files it did not write. ``--jobs N`` runs N scans at once in a process pool whose workers end
with the command, even when it is killed.

The module is over 500 lines because the command's argument parsing (each NICP
setting with its own checked type), resume checks (which earlier outputs are stale) and the
process pool's error handling belong to this one command; the morphing itself is in
:mod:`symfactor_core.correspondence` and the worker start-up in ``_workers.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from functools import lru_cache, partial
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._json import jsonable
from .._workers import children_ignore_ctrl_c, die_with_parent, worker_start
from ..correspondence import (
    DEFAULT_LANDMARK_WEIGHTS,
    DEFAULT_PRIOR_NOISE_MM,
    DEFAULT_PRIOR_STIFFNESS,
    DEFAULT_STIFFNESS,
    DEFAULT_TEMPLATE,
    MorphResult,
    MorphSettings,
    ShapePrior,
    Template,
    default_landmark_weights,
    morph_template,
    resolve_template,
)
from ..errors import FittingError, LandmarkError, MeshInputError, SymfactorError
from ..files import atomic_write, os_error_text
from ..io import Mesh, mesh_files_in, read_mesh, write_mesh
from ..landmarks import LANDMARK_SUFFIXES, match_landmarks, read_landmarks
from ..modelfile import load_model
from ._outputs import (
    claimed_outputs,
    fatal_write_reason,
    list_names,
    marker_path,
    prepare_output_folder,
    prepare_outputs,
    probe_writable,
    run_marker,
    unique_inputs,
    unique_names,
)
from .arguments import non_negative_number

__all__ = ["add_parser", "run", "correspond_one", "find_scans", "find_landmark_file"]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "correspond",
        help="morph the symmetric template onto raw scans (NICP), one output per scan",
        description=(
            "Put the symmetric template onto raw scans of any topology (§5.1): similarity "
            "initialisation from landmarks (or principal axes without them), then optimal-step "
            "non-rigid ICP. Writes OUT_DIR/<scan>.ply (morphed template), <scan>_residual.npy "
            "and <scan>.json (fit report). A bad scan is reported and skipped."
        ),
    )
    p.add_argument("scans", nargs="+", metavar="SCAN", help="scan mesh files or folders of them")
    p.add_argument(
        "--landmarks", nargs="+", metavar="FILE|DIR",
        help="landmark files (.csv name,x,y,z / MeshLab .pp / Slicer .fcsv): one per scan in "
        "the same order, or a folder holding <scan name>.csv|.pp|.fcsv. Default: such a file "
        "next to each scan; scans without one are initialised from their principal axes",
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="scans fitted at once (processes)")
    p.add_argument("--scheduler", metavar="local[:N]|tcp://HOST:PORT", default=None,
                   help="fit the scans on a Dask cluster instead (one task per scan): a local one of N worker "
                   "processes, or a running dask-scheduler whose workers see the same files; same outputs, "
                   "resume and skip-on-error as --jobs; a scan whose worker dies is retried once, then reported")
    p.add_argument("--store", metavar="STORE.zarr", default=None,
                   help="also put every fitted mesh into this dataset store (created when missing; see "
                   "symfactor dataset), chunk by chunk as the fits finish")
    p.add_argument(
        "--template", default=DEFAULT_TEMPLATE, metavar="NAME|FILE",
        help=f"shipped template (ict_head, makehuman_head, meshmonk_faces; default {DEFAULT_TEMPLATE}) or "
        "a mesh file with symmetric topology (then --pairs is needed)",
    )
    p.add_argument("--pairs", metavar="FILE",
                   help="symmetric pairs of a template FILE (or, for a shipped template, pairs replacing its own)")
    p.add_argument(
        "--template-landmarks", metavar="FILE",
        help="landmarks on a template FILE (each snapped to its nearest template vertex)",
    )
    p.add_argument("--no-symmetric", action="store_true",
                   help="plain NICP: do not keep symmetric partners mirror-consistent")
    p.add_argument("--stiffness", type=_stiffness, default=None, metavar="A,B,...",
                   help=f"NICP stiffness schedule (default {_csv(DEFAULT_STIFFNESS)}; with --model the "
                   f"schedule after the model's fit, default {_csv(DEFAULT_PRIOR_STIFFNESS)}, with no landmark term)")
    p.add_argument("--landmark-weights", type=_weights, default=None, metavar="A,B,...",
                   help=f"landmark weight per stiffness step (default {_csv(DEFAULT_LANDMARK_WEIGHTS)}; not with "
                   "--model, whose fit holds the landmarks)")
    p.add_argument(
        "--model", metavar="MODEL.npz",
        help="a symfactor model file in the template's correspondence, used as a shape prior: it "
        "is fitted to each scan first and the NICP starts from that fit, so points on smooth "
        "regions (the cranium) go where the model puts them instead of sliding",
    )
    p.add_argument("--model-modes", type=_ints, default=None, metavar="S,A",
                   help="use only the first S symmetric and A asymmetric modes of --model (default all)")
    p.add_argument("--prior-noise", type=_positive_mm, default=None, metavar="MM",
                   help="SD of a scan's deviation from --model, mm (default 1): smaller trusts the model more")
    p.add_argument("--off-model-stiffness", type=non_negative_number, default=None, metavar="A",
                   help="stiffness of the smooth off-model field fitted with --model (default 2; 0 turns it "
                   "off): it takes up shape the model cannot express, so a deformity is not pulled back "
                   "towards the population")
    p.add_argument("--overwrite", action="store_true", help="refit scans whose outputs exist")
    p.add_argument("-q", "--quiet", action="store_true", help="only the summary line")
    p.set_defaults(func=run)


def _csv(values: tuple[float, ...]) -> str:
    """A schedule as ``--stiffness`` takes it, e.g. ``50,20,5,2,0.8,0.5,0.35,0.2``."""
    return ",".join(f"{v:g}" for v in values)


def _floats(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def _stiffness(text: str) -> tuple[float, ...]:
    """``--stiffness``: finite numbers > 0 (0 or NaN make the NICP system singular)."""
    vals = _floats(text)
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise argparse.ArgumentTypeError(f"every stiffness must be a finite number > 0, got {text!r}")
    return vals


def _weights(text: str) -> tuple[float, ...]:
    """``--landmark-weights``: finite numbers >= 0."""
    vals = _floats(text)
    if not all(math.isfinite(v) and v >= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"every landmark weight must be a finite number >= 0, got {text!r}")
    return vals


def _positive_mm(text: str) -> float:
    """``--prior-noise``: a finite number of mm > 0."""
    try:
        val = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of mm, got {text!r}") from None
    if not (math.isfinite(val) and val > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of mm > 0, got {text!r}")
    return val


def _ints(text: str) -> tuple[int, int]:
    try:
        vals = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two whole numbers S,A, got {text!r}") from None
    if len(vals) != 2 or min(vals) < 0:
        raise argparse.ArgumentTypeError(f"expected two non-negative whole numbers S,A, got {text!r}")
    if sum(vals) == 0:
        raise argparse.ArgumentTypeError("0,0 leaves no modes; give at least one symmetric or asymmetric mode")
    return vals


# ---------------------------------------------------------------------- inputs
def find_scans(paths: list[str]) -> list[Path]:
    """Mesh files named on the command line, folders expanded (sorted by name)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(mesh_files_in(p))
        else:
            out.append(p)
    return out


def find_landmark_file(scan: Path, folder: Path | None = None) -> Path | None:
    """``<folder or scan's folder>/<scan stem>.csv|.pp|.fcsv`` if one exists."""
    base = folder if folder is not None else scan.parent
    for suf in LANDMARK_SUFFIXES:
        for cand in (base / f"{scan.stem}{suf}", base / f"{scan.stem}_landmarks{suf}"):
            if cand.is_file():
                return cand
    return None


@lru_cache(maxsize=2)
def _template(name: str, pairs: str | None, landmarks: str | None) -> Template:
    """The template (:func:`~symfactor_core.correspondence.resolve_template`), a shipped one made
    exactly symmetric; cached per process (every scan of a batch uses it)."""
    return resolve_template(name, pairs, landmarks=landmarks, exact_symmetry=True)


@lru_cache(maxsize=2)
def _prior(model: str | None, modes: tuple[int, int] | None, n_vertices: int) -> ShapePrior | None:
    """The :class:`ShapePrior` of a model file (or None), checked against the template."""
    if model is None:
        return None
    m = load_model(model)
    try:
        prior = ShapePrior.from_model(m, *(modes or (None, None)))
    except MeshInputError as exc:
        raise MeshInputError(f"--model / --model-modes: {exc}", model) from None
    if prior.n_vertices != n_vertices:
        raise MeshInputError(
            f"the model has {prior.n_vertices} vertices but the template has {n_vertices}; "
            "--model must be built from meshes in the template's correspondence", model,
        )
    return prior


def _settings(job: dict) -> dict:
    """What decides a fit's result, as stored in its report (to tell stale outputs)."""
    return {"template": str(job["template"]), "pairs": job.get("pairs"),
            "template_landmarks": job.get("template_landmarks"), "landmarks": job.get("landmarks"),
            "symmetric": bool(job.get("symmetric", True)), **_schedule(job),
            "model": job.get("model"), "model_modes": job.get("model_modes"),
            "prior_noise_mm": _prior_noise(job) if job.get("model") else None,
            "off_model_stiffness": _morph_settings(job).prior_field_stiffness if job.get("model") else None}


def _prior_noise(job: dict) -> float:
    noise = job.get("prior_noise")
    return DEFAULT_PRIOR_NOISE_MM if noise is None else float(noise)


def _stale(report_path: Path, job: dict) -> list[str]:
    """Settings that differ between an existing report and ``job`` (empty: the same)."""
    try:
        old = json.loads(report_path.read_text(encoding="utf-8")).get("settings")
    except (OSError, ValueError, AttributeError):
        return ["the report cannot be read"]
    if not isinstance(old, dict):
        return ["the report does not record them"]
    new = jsonable(_settings(job))
    return [k for k in new if old.get(k) != new[k]]


def _atomic_write(path: Path, write: Callable[[str], object]) -> None:
    atomic_write(path, write, overwrite=True, what="output file")


def _outputs(out_dir: Path, scan: Path, name: str | None = None) -> dict[str, Path]:
    """The three files of one scan, named ``name`` (default: the scan's stem)."""
    name = scan.stem if name is None else name
    return {
        "mesh": out_dir / f"{name}.ply",
        "residual": out_dir / f"{name}_residual.npy",
        "report": out_dir / f"{name}.json",
    }


def _schedule(job: dict) -> dict:
    """The stiffness schedule and landmark weights of a job, defaults resolved.

    With a model (``--model``) the NICP after the model's fit runs ``prior_stiffness`` with no
    landmark term, so ``--stiffness`` sets that schedule there.
    """
    if job.get("model"):
        stiff = job.get("stiffness") or DEFAULT_PRIOR_STIFFNESS
        return {"prior_stiffness": tuple(stiff)}
    stiff = job.get("stiffness") or MorphSettings().stiffness
    lmw = job.get("landmark_weights")
    if lmw is None:
        lmw = default_landmark_weights(len(stiff))
    if len(lmw) != len(stiff):
        raise MeshInputError(
            f"--landmark-weights has {len(lmw)} values but --stiffness has {len(stiff)}; give one per step"
        )
    return {"stiffness": tuple(stiff), "landmark_weights": tuple(lmw)}


def _morph_settings(job: dict) -> MorphSettings:
    """The :class:`MorphSettings` of a job (``symmetric``, ``stiffness``, ``landmark_weights``,
    ``prior_noise``; everything else at its default)."""
    extra = {} if job.get("off_model_stiffness") is None else {"prior_field_stiffness": job["off_model_stiffness"]}
    return MorphSettings(symmetric=bool(job.get("symmetric", True)), prior_noise_mm=_prior_noise(job),
                         **_schedule(job), **extra)


# ---------------------------------------------------------------------- one scan
def correspond_one(job: dict) -> dict:
    """Fit one scan and write its outputs; never raises (a failure is returned).

    Parameters
    ----------
    job : dict
        ``scan`` (str), ``landmarks`` (str or None), ``out_dir`` (str), ``template``,
        ``pairs``, ``template_landmarks`` (str or None), ``symmetric`` (bool), ``overwrite``;
        optional ``stiffness``, ``landmark_weights``, ``model`` (model file used as a shape
        prior), ``model_modes`` ((S, A) or None), ``prior_noise`` (mm) and
        ``off_model_stiffness``.

    Returns
    -------
    dict
        ``scan``, ``ok`` (bool), ``skipped`` (bool, outputs existed), ``error`` (str or None),
        ``outputs``, ``median_residual_mm``, ``seconds``, ``initialisation``.
    """
    scan = Path(job["scan"])
    out_dir = Path(job["out_dir"])
    name = job.get("name") or scan.stem
    outs = _outputs(out_dir, scan, name)
    result = {"scan": str(scan), "ok": False, "skipped": False, "error": None,
              "outputs": {k: str(v) for k, v in outs.items()}}
    if not job.get("overwrite") and all(p.exists() for p in outs.values()):
        result.update(ok=True, skipped=True, stale=_stale(outs["report"], job))
        return result
    t0 = time.perf_counter()
    try:
        tmpl = _template(job["template"], job.get("pairs"), job.get("template_landmarks"))
        mesh = read_mesh(scan)
        if mesh.n_faces == 0:
            raise MeshInputError("the scan has no triangles (a point cloud cannot be fitted)", scan)
        lm_t = lm_s = None
        unknown: tuple[str, ...] = ()
        if job.get("landmarks"):
            if tmpl.landmark_names is None or tmpl.landmarks is None:
                raise LandmarkError(
                    "the template has no landmarks; give --template-landmarks FILE", job["landmarks"]
                )
            lms = read_landmarks(job["landmarks"])
            lm_t, lm_s, unknown = match_landmarks(tmpl.landmark_names, tmpl.landmarks, lms)
        prior = _prior(job.get("model"), job.get("model_modes"), tmpl.n_vertices)
        assert tmpl.vertices is not None and tmpl.faces is not None  # a named template has both
        res = morph_template(
            tmpl.vertices, tmpl.faces, tmpl.topology, mesh.vertices, mesh.faces, template_landmarks=lm_t,
            scan_landmarks=lm_s, settings=_morph_settings(job), shape_prior=prior,
        )
        if not np.all(np.isfinite(res.vertices)):
            raise FittingError(f"{scan}: the fit diverged (non-finite vertices)")
        try:
            _write_outputs(outs, out_dir, name, res, _report(job, scan, mesh, res, unknown), tmpl.faces,
                           overwrite=bool(job.get("overwrite")))
        except SymfactorError as exc:
            result["write_failed"] = fatal_write_reason(str(exc))
            raise
        result.update(ok=True, median_residual_mm=float(np.median(res.residual)),
                      initialisation=res.report.initialisation
                      + (" + shape model" if res.report.shape_prior is not None else ""))
    except SymfactorError as exc:
        result["error"] = str(exc)
    except MemoryError:
        result["error"] = f"{scan}: out of memory while fitting this scan"
    except Exception as exc:  # anything else must not stop the batch either
        result["error"] = f"{scan}: unexpected {type(exc).__name__}: {exc}"
    result["seconds"] = time.perf_counter() - t0
    return result


def _report(job: dict, scan: Path, mesh: Mesh, res: MorphResult, unknown: tuple[str, ...]) -> dict:
    """The JSON fit report of one scan: the morph's report (``MorphReport.to_dict``) and the job's."""
    report = res.report.to_dict()
    report.update(_schedule_run(res))
    report.update(
        scan=str(scan), landmarks=job.get("landmarks"), unknown_landmarks=list(unknown),
        template=str(job["template"]), scan_vertices=mesh.n_vertices, model=job.get("model"),
        settings=_settings(job),
        residual_mm={"median": float(np.median(res.residual)),
                     "p95": float(np.percentile(res.residual, 95)),
                     "max": float(np.max(res.residual))},
    )
    return report


def _schedule_run(res: MorphResult) -> dict:
    """The NICP schedule this fit ran, for the report's top-level ``stiffness`` and ``landmark_weights``.

    After a shape model's fit the NICP runs ``prior_stiffness`` with no landmark term, not the
    template's schedule (which ``morph_settings`` still lists as a setting); ``schedule`` says which.
    """
    s = res.report.settings
    if res.report.shape_prior is not None and s.prior_stiffness is not None:
        return {"stiffness": list(s.prior_stiffness), "landmark_weights": [0.0] * len(s.prior_stiffness),
                "schedule": "prior_stiffness (after the shape model's fit, no landmark term)"}
    return {"schedule": "stiffness (the template's, with landmark_weights)"}


def _write_outputs(outs: dict[str, Path], out_dir: Path, name: str, res: MorphResult, report: dict, faces: NDArray,
                   overwrite: bool = False) -> None:
    """Write one scan's mesh, residual and report (last), under a run record.

    Each file goes through a temporary file, so a failure never leaves a partial file; the run
    record lets a re-run replace the files of a run killed half-way through (and no others).
    """
    def save_residual(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.save(fh, res.residual)

    text = json.dumps(jsonable(report), indent=1)
    with run_marker(out_dir, name, list(outs.values()), overwrite=overwrite) as record:
        record.write(outs["mesh"], lambda p: write_mesh(p, res.vertices, faces, overwrite=True))
        record.write(outs["residual"], lambda p: _atomic_write(p, save_residual))
        record.write(outs["report"], lambda p: _atomic_write(p, lambda tmp: Path(tmp).write_text(text, encoding="utf-8")))


# ---------------------------------------------------------------------- the batch
def _check_outputs(out_dir: Path, scans: list[Path], names: list[str], landmarks: list[str | None],
                   args: argparse.Namespace) -> None:
    """Before any work: no output is an input; no file of another origin is replaced.

    A scan whose three outputs all exist is skipped later (unless ``--overwrite``); one with
    only some of them is refitted only when they are the leftovers of a killed run (its run
    record says so), else the files are named and the run stops.
    """
    per_scan = [list(_outputs(out_dir, s, n).values()) for s, n in zip(scans, names)]
    given = (args.template, args.pairs, args.template_landmarks, args.model)
    inputs = [*scans, *(Path(f) for f in landmarks if f), *(Path(x) for x in given if x and Path(x).is_file())]
    prepare_outputs([f for files in per_scan for f in files], inputs, overwrite=True)
    if not out_dir.is_dir():
        return
    foreign: list[Path] = []
    for name, files in zip(names, per_scan):
        there = [f for f in files if f.exists()]
        if not there:
            continue
        claimed = claimed_outputs(out_dir, name)
        if len(there) == len(files):
            if claimed:  # killed after its last file was in place: the record is done with
                marker_path(out_dir, name).unlink(missing_ok=True)
            continue
        if not args.overwrite:
            foreign += [f for f in there if f not in claimed]
    if foreign:
        raise MeshInputError(
            f"holds {list_names(foreign)}, which this run would write but which no killed correspond "
            "run left behind; pass --overwrite to replace them, or move them away", out_dir,
        )


def _landmark_assignment(scans: list[Path], given: list[str] | None) -> list[str | None]:
    if not given:
        return [None if (f := find_landmark_file(s)) is None else str(f) for s in scans]
    if len(given) == 1 and Path(given[0]).is_dir():
        folder = Path(given[0])
        return [None if (f := find_landmark_file(s, folder)) is None else str(f) for s in scans]
    if len(given) != len(scans):
        raise LandmarkError(
            f"{len(given)} landmark files for {len(scans)} scans; give one file per scan, in the "
            "same order, or one folder with <scan name>.csv|.pp|.fcsv"
        )
    return list(given)


def _report_line(k: int, n: int, res: dict, quiet: bool) -> None:
    if res["ok"] and res["skipped"] and res.get("stale"):
        msg = (f"[{k}/{n}] {res['scan']}: outputs exist but were made with other settings "
               f"({', '.join(res['stale'])}); kept them, use --overwrite to refit")
        print(msg, file=sys.stderr, flush=True)
        return
    if res["ok"] and res["skipped"]:
        msg = f"[{k}/{n}] {res['scan']}: outputs exist, skipped (use --overwrite to refit)"
    elif res["ok"]:
        msg = (f"[{k}/{n}] {res['scan']}: median residual {res['median_residual_mm']:.3f} mm, "
               f"{res['seconds']:.1f} s ({res['initialisation']}) -> {res['outputs']['mesh']}")
    else:
        msg = f"[{k}/{n}] skipped: {res['error']}"
    if not quiet or not res["ok"]:
        print(msg, file=sys.stdout if res["ok"] else sys.stderr, flush=True)


def _make_output_folder(out_dir: Path) -> None:
    """Create the output folder and check, with a small file, that it can be written."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MeshInputError(f"cannot create the output folder ({os_error_text(exc)})", out_dir) from None
    probe_writable(out_dir)


def _stop_on_write_failure(results: list[dict], n: int, out_dir: Path) -> None:
    """Stop the batch (one error line) when the last scan failed to write for a reason that
    fails every scan alike: a full disk, a read-only file system, no permission."""
    reason = results[-1].get("write_failed")
    if not reason:
        return
    done = sum(1 for r in results if r["ok"] and not r["skipped"])
    raise MeshInputError(
        f"cannot write the outputs of {Path(results[-1]['scan']).name} ({reason}); stopped the batch "
        f"after {len(results)} of {n} scans ({done} fitted, their outputs kept); free space or fix the "
        "folder and re-run to go on", out_dir)


def run(args: argparse.Namespace) -> int:
    """Fit every scan; return 0 when all succeeded, 1 when some were skipped for errors."""
    scans = unique_inputs(find_scans(args.scans))
    if not scans:
        raise MeshInputError("no scan mesh files were found in the paths given")
    if not any(s.exists() for s in scans):  # before the output folder is made
        raise MeshInputError("folder or mesh file not found", scans[0]) if len(scans) == 1 else MeshInputError(
            "none of the scans exist: " + ", ".join(map(str, scans)))
    names = unique_names(scans)
    landmarks = _landmark_assignment(scans, args.landmarks)
    out_dir = Path(args.output)
    if out_dir.exists() and not out_dir.is_dir():
        raise MeshInputError("the output must be a folder", out_dir)
    prepare_output_folder(out_dir)
    _check_outputs(out_dir, scans, names, landmarks, args)
    if args.jobs < 1:
        raise MeshInputError(f"--jobs must be at least 1, got {args.jobs}")
    # fail early (once) on a bad template, schedule or model, not once per scan, and before
    # the output folder is made
    n_template = _template(args.template, args.pairs, args.template_landmarks).n_vertices
    if args.model is not None and args.landmark_weights is not None:
        raise MeshInputError("--landmark-weights does not apply with --model: the model's fit holds the landmarks "
                             "and the NICP after it has no landmark term (--stiffness sets its schedule)")
    if args.model is None and (args.model_modes is not None or args.prior_noise is not None
                               or args.off_model_stiffness is not None):
        raise MeshInputError("--model-modes, --prior-noise and --off-model-stiffness need --model MODEL.npz "
                             "(the shape prior)")
    if args.prior_noise is not None and not (math.isfinite(args.prior_noise) and args.prior_noise > 0):
        raise MeshInputError(f"--prior-noise must be a positive number of mm, got {args.prior_noise:g}")
    _prior(args.model, args.model_modes, n_template)
    _schedule({"stiffness": args.stiffness, "landmark_weights": args.landmark_weights})
    _make_output_folder(out_dir)
    jobs = [
        {"scan": str(s), "name": name, "landmarks": lm, "out_dir": str(out_dir), "template": args.template,
         "pairs": args.pairs, "template_landmarks": args.template_landmarks,
         "symmetric": not args.no_symmetric, "overwrite": args.overwrite,
         "stiffness": args.stiffness, "landmark_weights": args.landmark_weights,
         "model": args.model, "model_modes": args.model_modes, "prior_noise": args.prior_noise,
         "off_model_stiffness": args.off_model_stiffness}
        for s, name, lm in zip(scans, names, landmarks)
    ]
    results: list[dict] = []
    n = len(jobs)
    sink = _StoreSink(Path(args.store), args) if args.store else None
    if args.scheduler is not None:
        if args.jobs != 1:
            raise MeshInputError("give --jobs N (processes on this machine) or --scheduler (a Dask cluster), not both")
        _run_on_cluster(jobs, args, results, out_dir, sink)
    elif args.jobs == 1 or n == 1:
        for job in jobs:
            results.append(correspond_one(job))
            _stop_on_write_failure(results, n, out_dir)
            _report_line(len(results), n, results[-1], args.quiet)
            _sink(sink, results[-1])
    else:
        pending = list(jobs)
        while pending:
            ctx = mp.get_context("spawn")
            retry: list[dict] = []
            with ProcessPoolExecutor(max_workers=min(args.jobs, len(pending)), mp_context=ctx,
                                     initializer=worker_start,
                                     initargs=(os.getpid(),)) as pool:
                with children_ignore_ctrl_c():  # the submits spawn the workers
                    futures = {pool.submit(correspond_one, job): job for job in pending}
                for fut in as_completed(futures):
                    job = futures[fut]
                    try:
                        res = fut.result()
                    except BrokenProcessPool:
                        if job.get("_crashed"):
                            res = {"scan": job["scan"], "ok": False, "skipped": False,
                                   "error": f"{job['scan']}: the worker process died while fitting this scan"}
                        else:  # maybe another scan killed the pool: try once more
                            retry.append({**job, "_crashed": True})
                            continue
                    except Exception as exc:  # pragma: no cover - pickling problems and the like
                        res = {"scan": job["scan"], "ok": False, "skipped": False,
                               "error": f"{job['scan']}: {type(exc).__name__}: {exc}"}
                    results.append(res)
                    if res.get("write_failed"):
                        pool.shutdown(wait=False, cancel_futures=True)
                    _stop_on_write_failure(results, n, out_dir)
                    _report_line(len(results), n, res, args.quiet)
                    _sink(sink, res)
            pending = retry
    if sink is not None:
        sink.flush()
    failed = [r for r in results if not r["ok"]]
    done = sum(1 for r in results if r["ok"] and not r["skipped"])
    skipped = sum(1 for r in results if r["skipped"])
    stale = sum(1 for r in results if r.get("stale"))
    print(f"correspond: {done} fitted, {skipped} already done"
          + (f" ({stale} with other settings)" if stale else "")
          + f", {len(failed)} failed; outputs in {out_dir}"
          + (f"; {sink.added} added to {args.store} (now {sink.n_subjects})" if sink is not None else ""))
    return 1 if failed else 0


# ---------------------------------------------------------------------- issue 14: Dask and the store
def _sink(sink: _StoreSink | None, res: dict) -> None:
    if sink is not None and res["ok"]:
        sink.add(res)


class _StoreSink:
    """Fitted meshes into a dataset store, committed a chunk of subjects at a time (resume: meshes
    already in the store, by id, are not added again)."""

    def __init__(self, path: Path, args: argparse.Namespace) -> None:
        from ..store import DatasetStore, is_store

        self.path = path
        if path.exists() and not is_store(path):
            raise MeshInputError("exists and is not a dataset store; --store must name a store or a new folder", path)
        tmpl = _template(args.template, args.pairs, args.template_landmarks)
        if not path.exists():
            assert tmpl.faces is not None
            DatasetStore.create(path, tmpl.topology, tmpl.faces, tmpl.name)
        self.store = DatasetStore.open(path, mode="r+")
        if self.store.n_vertices != tmpl.n_vertices:
            raise MeshInputError(f"holds meshes of {self.store.n_vertices} vertices; the template has {tmpl.n_vertices}", path)
        self.faces = tmpl.faces
        self.known = set(self.store.subject_ids())
        self.pending: list[tuple[str, Path]] = []
        self.added = 0

    @property
    def n_subjects(self) -> int:
        return self.store.n_subjects

    def add(self, res: dict) -> None:
        mesh = Path(res["outputs"]["mesh"])
        if mesh.stem in self.known:
            return
        self.pending.append((mesh.stem, mesh))
        self.known.add(mesh.stem)
        if len(self.pending) >= self.store.chunk_subjects:
            self.flush()

    def flush(self) -> None:
        """Commit the pending meshes, in name order: fits finish in any order on a cluster, and a
        batch of up to one chunk then gives the same store whatever the timing (larger batches:
        chunk by chunk as they fill, each in name order)."""
        if not self.pending:
            return
        self.pending.sort(key=lambda item: item[0])
        verts = np.stack([read_mesh(p).vertices for _, p in self.pending])
        self.store.append(verts, [name for name, _ in self.pending])
        self.added += len(self.pending)
        self.pending = []


def _run_on_cluster(jobs: list[dict], args: argparse.Namespace, results: list[dict], out_dir: Path,
                    sink: _StoreSink | None) -> None:
    """The batch on a Dask cluster (symfactor_core.distributed): one task per scan, results as they finish."""
    from tqdm import tqdm

    from ..distributed import TaskCrashed, dask_client, run_tasks

    n = len(jobs)
    bar = tqdm(total=n, desc="correspond", unit="scan", file=sys.stderr, disable=None if not args.quiet else True)

    def on_result(job: dict, res: object) -> bool:
        if isinstance(res, TaskCrashed):
            res = {"scan": job["scan"], "ok": False, "skipped": False, "error": str(res)}
        elif isinstance(res, BaseException):
            res = {"scan": job["scan"], "ok": False, "skipped": False, "error": f"{job['scan']}: {type(res).__name__}: {res}"}
        assert isinstance(res, dict)
        results.append(res)
        bar.update(1)
        if res.get("write_failed"):
            bar.close()
            _stop_on_write_failure(results, n, out_dir)
        _report_line(len(results), n, res, args.quiet)
        _sink(sink, res)
        return False

    try:
        with dask_client(args.scheduler, worker_setup=partial(die_with_parent, os.getpid())) as client:
            run_tasks(client, correspond_one, jobs, on_result, label=lambda job: str(job["scan"]))
    finally:
        bar.close()
