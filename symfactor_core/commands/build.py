"""``symfactor build``: scans in correspondence -> a symmetry-factored model file."""

from __future__ import annotations

import argparse
import os
import sys
from functools import partial
from pathlib import Path

import numpy as np

from .._workers import die_with_parent
from ..distributed import IN_MEMORY_LIMIT_BYTES, OUT_OF_CORE_MODES, build_out_of_core, dask_client
from ..errors import MeshInputError
from ..files import pid_alive
from ..modelfile import save_model
from ..pipeline import LAPLACIANS, PipelineConfig, PipelineResult, build_model
from ..store import DatasetStore
from ..symmetrise import resolved_jobs
from ._common import (
    StageBars,
    add_skip_bad_argument,
    add_template_arguments,
    expand_inputs,
    load_scans,
    report_skipped,
    single_store,
    store_template,
)
from ._outputs import prepare_outputs, run_marker
from .arguments import add_plane_argument

#: The baseline models ``--baselines`` writes beside the output.
BASELINES = ("gpa_pca", "sgpa_pca")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "build",
        help="build a symmetry-factored model from meshes in correspondence",
        description=(
            "Align every mesh to its symmetry plane, symmetrise it, run symmetry-aware GPA and "
            "fit the symmetric and asymmetric PCA models (paper §5.2-§5.5). The meshes must "
            "share the template's vertex order."
        ),
    )
    p.add_argument("scans", nargs="+", metavar="SCAN", help="mesh files or folders of mesh files")
    add_template_arguments(p)
    p.add_argument("--laplacian", choices=LAPLACIANS, default="per_mesh",
                   help="Laplacian of each mesh (exact) or of the template once (faster)")
    p.add_argument("--scale", action="store_true", help="also remove scale in (S)GPA")
    add_plane_argument(p)
    p.add_argument("--n-sym", type=mode_count, default=None, metavar="N", help="symmetric modes to keep (default all)")
    p.add_argument("--n-asym", type=mode_count, default=None, metavar="N", help="asymmetric modes to keep (default all)")
    p.add_argument("--baselines", action="store_true",
                   help="also write the GPA+PCA and SGPA+PCA baseline models beside the output")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.npz", help="model file to write")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing output files (never the inputs); without it a re-run after a "
                   "killed run still completes that run's own files")
    add_skip_bad_argument(p)
    p.add_argument("--jobs", type=_jobs, default=-1, metavar="N",
                   help="processes for the exact per-mesh Laplacian symmetrisation, each mesh its own "
                   "factorisations (default -1: every core; 1: none). The model does not depend on it")
    add_scheduler_arguments(p)
    p.set_defaults(func=run)


def mode_count(text: str) -> int:
    """``--n-sym`` / ``--n-asym``: a whole number >= 0 (checked here, so that the message names the
    flag; the API's names its ``n_sym`` / ``n_asym`` arguments)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number of modes >= 0 (leave it out for all), got {text!r}")
    return value


def _jobs(text: str) -> int:
    """``--jobs``: a positive number of processes, or -1 for every core (checked by
    :func:`~symfactor_core.symmetrise.resolved_jobs`, the API's check)."""
    try:
        value = int(text)
        resolved_jobs(value)
    except (ValueError, MeshInputError):
        raise argparse.ArgumentTypeError(
            f"expected a positive number of processes or -1 (every core), got {text!r}") from None
    return value


def add_scheduler_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--worker-memory`` (issue 14: out-of-core build of a dataset store)."""
    p.add_argument("--scheduler", metavar="local[:N]|tcp://HOST:PORT", default=None,
                   help="build a dataset store (symfactor dataset create) out of core on a Dask cluster: a local one "
                   "of N worker processes, or a running dask-scheduler; memory per worker stays at a few chunks "
                   "whatever the number of subjects. Without it a store is built in memory below "
                   f"{IN_MEMORY_LIMIT_BYTES / 1e9:g} GB of float64 vertices and on a local cluster above. Keeps "
                   f"--n-sym/--n-asym modes (default {OUT_OF_CORE_MODES} each) by a randomised SVD; docs/scale-out.md")
    p.add_argument("--worker-memory", metavar="SIZE", default=None,
                   help="memory limit of each local Dask worker, e.g. 2GB (default: the machine's memory shared out)")


def output_paths(out: Path, baselines: bool) -> list[Path]:
    """The files a build writes: the baselines (when asked), then the model itself (last)."""
    names = BASELINES if baselines else ()
    return [out.with_name(f"{out.stem}.{n}{out.suffix or '.npz'}") for n in names] + [out]


def input_files(args: argparse.Namespace) -> list[Path]:
    """Every file a build reads (the meshes, a template file, a pairs file)."""
    extra = [Path(x) for x in (args.template, args.pairs) if x is not None and Path(x).is_file()]
    return expand_inputs(args.scans) + extra


def _check_output_folder(out: Path) -> None:
    if out.is_dir():
        raise MeshInputError("is a folder; give a model file name, e.g. model.npz", out)
    if not out.parent.is_dir():
        raise MeshInputError(f"cannot be written: the folder {out.parent} does not exist", out)


def build_metadata(result: PipelineResult, template_name: str) -> dict:
    """What a model file records of its build: the template, the subjects and every setting used."""
    return {"template": template_name, "subjects": list(result.names), **result.config.as_dict()}


def _out_of_core(store: Path, args: argparse.Namespace) -> bool:
    """Whether a build of this store goes out of core: ``--scheduler`` given, or the store too large."""
    st = DatasetStore.open(store)
    return args.scheduler is not None or st.n_subjects * st.n_vertices * 3 * 8 > IN_MEMORY_LIMIT_BYTES


def _remove_dead_scratch(out: Path) -> None:
    """Remove the scratch folders (``.<model>.scratch-<pid>``) of killed out-of-core builds of this output."""
    import shutil

    for d in out.parent.glob(f".{out.name}.scratch-*"):
        pid = d.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(d, ignore_errors=True)


def _run_out_of_core(args: argparse.Namespace, store: Path, out: Path, outputs: list[Path],
                     marker: tuple[Path, str], bars: StageBars) -> int:
    """``build STORE.zarr --scheduler ...`` (symfactor_core.distributed.build_out_of_core)."""
    if args.baselines:
        raise MeshInputError("--baselines (GPA + PCA, SGPA + PCA) are built in memory only; leave it out for an "
                             "out-of-core build")
    if args.template is not None or args.pairs is not None:
        raise MeshInputError("a dataset store carries its own template; --template and --pairs do not apply to it")
    template = store_template(store)
    _remove_dead_scratch(out)
    config = PipelineConfig(symmetrisation=args.symmetrisation, laplacian=args.laplacian, weight=args.weight,
                            scale=args.scale, n_sym=args.n_sym, n_asym=args.n_asym, baselines=False,
                            plane_method=args.plane)
    with dask_client(args.scheduler or "local", memory_limit=args.worker_memory,
                     worker_setup=partial(die_with_parent, os.getpid())) as client:
        model, info = build_out_of_core(
            store, client, config, topology=template.topology, faces=template.faces,
            template=template.vertices if args.laplacian == "template" else None,
            scratch=out.parent / f".{out.name}.scratch-{os.getpid()}", progress=bars)
    bars.close()
    meta = {"template": template.name, "subjects": DatasetStore.open(store).subject_ids(), **config.as_dict(),
            "out_of_core": {"store": str(store), "scheduler": args.scheduler or "local",
                            "randomised_svd": {"n_power_iter": info.n_power_iter, "n_oversamples": info.n_oversamples},
                            "sgpa_iterations": info.sgpa_iterations, "sgpa_converged": info.sgpa_converged}}
    with run_marker(*marker, outputs, overwrite=args.overwrite) as record:
        record.write(out, lambda p: save_model(p, model, overwrite=True, metadata=meta))
    print(f"built a symmetry-factored model out of core from {info.n_subjects} meshes in {info.n_chunks} chunks "
          f"({model.n_sym_} symmetric + {model.n_asym_} asymmetric modes, {config.symmetrisation} symmetrisation, "
          f"{info.sgpa_iterations} SGPA iterations) in {sum(info.timings.values()):.1f} s")
    print(f"wrote {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    _check_output_folder(out)
    outputs = output_paths(out, args.baselines)
    marker = (out.parent, out.name)
    prepare_outputs(outputs, input_files(args), args.overwrite, marker=marker)
    bars = StageBars(args.quiet)
    store = single_store(args.scans)
    if store is not None and _out_of_core(store, args):
        return _run_out_of_core(args, store, out, outputs, marker, bars)
    bad: list[str] = []
    meshes, template = load_scans(args.scans, args.template, args.pairs, skip_bad=args.skip_bad, bad=bad)
    result = build_model(
        meshes, template.topology, faces=template.faces, progress=bars,
        template=template.vertices if args.laplacian == "template" else None,
        symmetrisation=args.symmetrisation, laplacian=args.laplacian, weight=args.weight,
        scale=args.scale, n_sym=args.n_sym, n_asym=args.n_asym, baselines=args.baselines,
        plane_method=args.plane, n_jobs=args.jobs,
    )
    bars.close()
    meta = build_metadata(result, template.name)
    with run_marker(*marker, outputs, overwrite=args.overwrite) as record:
        for name, path in zip(BASELINES, outputs[:-1]):
            def save_baseline(p: Path, n: str = name) -> Path:
                return save_model(p, getattr(result, n), overwrite=True, metadata={**meta, "baseline": n})

            record.write(path, save_baseline)
        record.write(out, lambda p: save_model(p, result.model, overwrite=True, metadata=meta))
    written = outputs
    m = result.model
    print(
        f"built a symmetry-factored model from {result.n_subjects} meshes "
        f"({m.components_sym_.shape[0]} symmetric + {m.components_asym_.shape[0]} asymmetric modes, "
        f"{result.config.symmetrisation} symmetrisation) in {sum(result.timings.values()):.1f} s"
    )
    for flag, asked, got, what in (("--n-sym", args.n_sym, m.n_sym_, "symmetric"),
                                   ("--n-asym", args.n_asym, m.n_asym_, "asymmetric")):
        if asked is not None and asked > got:
            print(f"note: {flag} {asked} asks for more {what} modes than {result.n_subjects} meshes "
                  f"give; kept all {got}", file=sys.stderr)
    drift = symmetrisation_drift_mm(result)
    if drift > DRIFT_NOTE_MM:
        print(f"note: the {result.config.symmetrisation} symmetrisation moved the meshes {drift:.1f} mm RMS from their "
              "left-right average (the pure Laplacian drifts on open meshes: neck, eyes, mouth), and the asymmetric "
              "modes carry that drift; --symmetrisation regularised or euclidean keeps to the meshes", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    report_skipped(bad)
    return 1 if bad else 0


#: ``build`` notes a symmetrisation that moved the meshes more than this (RMS mm) from their
#: left-right average: 30 generated heads read 10.1 mm with the pure Laplacian, 0.32 regularised.
DRIFT_NOTE_MM = 2.0


def symmetrisation_drift_mm(result: PipelineResult) -> float:
    """RMS distance (mm, over every vertex of every mesh) between the symmetrised meshes and the
    left-right averages of the same aligned meshes (0 for the Euclidean symmetrisation)."""
    topo = result.topology
    d2, n = 0.0, 0
    for i0 in range(0, result.n_subjects, 64):
        a = result.aligned[i0:i0 + 64]
        diff = result.symmetrised[i0:i0 + 64] - topo.symmetric_part(a)
        d2 += float(np.vdot(diff, diff))
        n += diff.shape[0] * diff.shape[1]
    return float(np.sqrt(d2 / max(n, 1)))
