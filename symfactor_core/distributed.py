"""Scale-out on Dask (issue 14): batch tasks on a cluster, and the out-of-core model build.

Two things run on a Dask cluster (``dask.distributed``; ``local[:N]`` starts a
:class:`~distributed.LocalCluster` of N single-threaded worker processes on this machine,
``tcp://HOST:PORT`` connects to a running ``dask-scheduler``):

* :func:`run_tasks`: one task per item (``symfactor correspond``: one scan), results in the
  order they finish (``as_completed``), a worker that dies while running a task has that task
  retried once on another worker (``distributed.scheduler.allowed-failures = 1`` on a local
  cluster) and then reported as failed, never the batch.
* :func:`build_out_of_core`: ``symfactor build STORE.zarr --scheduler ...``. The stages are the
  in-memory pipeline's own functions (:mod:`symfactor_core.pipeline` is the reference), run per
  chunk of subjects of the store:

  1. per chunk: :func:`~symfactor_core.alignment.align_many` (§5.2) and
     :meth:`~symfactor_core.symmetrise.Symmetriser.symmetrise_many` (§5.3), written to a
     float64 scratch store;
  2. SGPA (§5.4) by reductions: every iteration each chunk runs
     :func:`~symfactor_core.procrustes.procrustes_step` against the current mean (broadcast once
     per iteration) and returns its partial sum; the driver adds them up and normalises, as
     :func:`~symfactor_core.procrustes.symmetric_procrustes` does on the whole stack;
  3. per chunk: the SGPA pose, ``x_sym = reduce(symmetrised)`` and ``D_asym = x - T x_sym``
     (eq. 10) written to scratch, with the partial sums the energies and means need;
  4. the symmetric (centred) and asymmetric (uncentred) PCA by a randomised SVD of the chunked
     (N x R) and (N x 3V) matrices (:func:`dask.array.linalg.svd_compressed`: a sketch with
     ``n_oversamples`` extra columns, ``n_power_iter`` power iterations, the N x (k + p)
     range found by TSQR), signs and the rank cut as :func:`~symfactor_core.model.gram_pca`.

  Memory per worker is a few chunks of subjects (64 x 11,248 x 3 float64 = 17 MB each), whatever
  N is; the driver holds the N x 3 x 3 transforms and the k x 3V modes. The result is an ordinary
  :class:`~symfactor_core.model.SymmetryFactoredModel` (``from_arrays``), saved as any model file.

Below :data:`IN_MEMORY_LIMIT_BYTES` of float64 vertices ``build`` keeps the in-memory path
(exact Gram-matrix PCA, every mode) unless ``--scheduler`` is given.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .alignment import align_many
from .errors import FittingError, MeshInputError
from .geometry import transform_stack
from .model import SymmetryFactoredModel, fix_signs, rank_kept
from .pipeline import PipelineConfig
from .procrustes import _rms, centred_norms2, procrustes_step, sgpa_solve
from .progress import Progress, report
from .store import DatasetStore
from .symmetrise import DEFAULT_WEIGHT, Symmetriser
from .topology import SymmetricTopology

__all__ = ["parse_scheduler", "dask_client", "run_tasks", "build_out_of_core", "OutOfCoreInfo",
           "IN_MEMORY_LIMIT_BYTES", "OUT_OF_CORE_MODES", "TaskCrashed"]

#: ``build`` on a store without ``--scheduler`` stays in memory below this many bytes of float64
#: vertices (N x V x 3 x 8; 2 GB is 7,400 heads of 11,248 vertices; the in-memory build peaks at
#: about six such copies), and runs out of core on a local cluster above it.
IN_MEMORY_LIMIT_BYTES = 2_000_000_000

#: Modes kept by each out-of-core PCA when ``--n-sym`` / ``--n-asym`` are not given.
OUT_OF_CORE_MODES = 100


class TaskCrashed(Exception):
    """The worker running a task died twice (the task was retried once)."""


# ---------------------------------------------------------------------- the cluster
def parse_scheduler(text: str) -> tuple[str, int | None]:
    """``("local", n_workers or None)`` or ``(address, None)`` for a ``--scheduler`` value.

    Raises
    ------
    MeshInputError
        Anything but ``local``, ``local:N`` (N >= 1) or ``tcp://HOST:PORT``.
    """
    t = text.strip()
    if t == "local":
        return "local", None
    if t.startswith("local:"):
        try:
            n = int(t[6:])
        except ValueError:
            n = 0
        if n < 1:
            raise MeshInputError(f"--scheduler {text!r}: local:N needs a whole number of workers N >= 1")
        return "local", n
    if t.startswith(("tcp://", "tls://")) and ":" in t[6:]:
        return t, None
    raise MeshInputError(f"--scheduler {text!r}: give local, local:N or tcp://HOST:PORT (a running dask-scheduler)")


class _SetupPlugin:
    """Worker plugin of a local cluster: runs ``setup()`` in every worker process as it starts."""

    def __init__(self, setup: Callable[[], None]) -> None:
        self.run_setup = setup

    def setup(self, worker: Any) -> None:
        self.run_setup()


@contextlib.contextmanager
def dask_client(scheduler: str, memory_limit: str | None = None,
                worker_setup: Callable[[], None] | None = None) -> Iterator[Any]:
    """A :class:`distributed.Client` for a ``--scheduler`` value, closed (and a local cluster
    shut down) at the end.

    Parameters
    ----------
    scheduler : str
        ``local`` (one worker per core), ``local:N`` or ``tcp://HOST:PORT``.
    memory_limit : str, optional
        Per local worker, e.g. ``"2GB"`` (default: the machine's memory shared out).
    worker_setup : callable, optional
        Run in each local worker process as it starts (and restarts); the commands pass
        ``die_with_parent`` so that no worker outlives a killed command.
    """
    import dask
    from distributed import Client, LocalCluster

    where, n = parse_scheduler(scheduler)
    # allowed-failures 1: a task is retried once after its worker died, then reported (KilledWorker).
    # worker-saturation 1.0: a worker holds only the task it runs, so a worker's death is blamed on
    # that task alone, not on one queued behind it.
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        if where == "local":
            cluster = LocalCluster(n_workers=n or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                   memory_limit=memory_limit or "auto", dashboard_address=None,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
            if worker_setup is not None:
                client.register_plugin(_worker_plugin(worker_setup), name="symfactor-worker-setup")
        else:
            cluster = None
            try:
                client = Client(where, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise MeshInputError(f"cannot reach the Dask scheduler at {where} ({exc}); start it with "
                                     "'dask-scheduler' and its workers with 'dask-worker' (docs/scale-out.md)") from None
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def _worker_plugin(setup: Callable[[], None]) -> Any:
    """A :class:`distributed.WorkerPlugin` (made here: ``distributed`` is imported only when used)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class SetupPlugin(_SetupPlugin, WorkerPlugin):
        pass

    return SetupPlugin(setup)


def run_tasks(client: Any, fn: Callable[[Any], Any], items: Sequence[Any],
              on_result: Callable[[Any, Any], bool | None], label: Callable[[Any], str] = str) -> None:
    """Run ``fn(item)`` for every item on the cluster; call ``on_result(item, result)`` as each finishes.

    A task whose worker died is retried once (on a local cluster; a remote scheduler retries
    as its ``allowed-failures`` setting says); then ``on_result(item, TaskCrashed(...))``. An
    exception raised by ``fn`` is passed to ``on_result`` likewise. ``on_result`` returning
    True stops the batch (the other tasks are cancelled).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    futures = client.map(fn, list(items), pure=False, key=[f"symfactor-{i}-{os.getpid()}-{time.time_ns()}"
                                                             for i in range(len(items))])
    item_of = {f.key: it for f, it in zip(futures, items)}
    stop = False
    for fut in as_completed(futures):
        item = item_of[fut.key]
        try:
            res: Any = fut.result()
        except KilledWorker:
            res = TaskCrashed(f"{label(item)}: the worker process died while running this task (retried once)")
        except Exception as exc:  # the task raised: passed on, the batch goes on
            res = exc
        if on_result(item, res):
            stop = True
            break
    if stop:
        client.cancel(futures)


# ---------------------------------------------------------------------- out-of-core build
@dataclass(frozen=True)
class _Settings:
    """What a chunk task needs (sent once per task; small)."""

    store: str
    scratch: str
    chunk: int
    n_subjects: int
    plane_method: str
    symmetrisation: str
    laplacian: str
    weight: float


@dataclass
class OutOfCoreInfo:
    """How an out-of-core build went (what ``build`` prints and the benchmark records).

    Attributes
    ----------
    n_subjects, n_chunks : int
    sgpa_iterations : int
    sgpa_converged : bool
    timings : dict of str -> float, seconds per stage
    n_power_iter, n_oversamples : int
        Of the randomised SVD.
    """

    n_subjects: int
    n_chunks: int
    sgpa_iterations: int
    sgpa_converged: bool
    timings: dict
    n_power_iter: int
    n_oversamples: int


def _rows(s: _Settings, i: int) -> tuple[int, int]:
    return i * s.chunk, min((i + 1) * s.chunk, s.n_subjects)


def _scratch(s: _Settings, name: str) -> Any:
    import zarr

    return zarr.open_array(str(Path(s.scratch) / name), mode="r+")


def _stage1_chunk(i: int, s: _Settings, topology: SymmetricTopology, faces: NDArray, template: NDArray
                  ) -> tuple[NDArray, NDArray]:
    """Plane alignment and symmetrisation of chunk ``i`` (the pipeline's stage functions), written
    to scratch; returns the symmetrised meshes' SGPA centroids (x = 0) and centred squared norms."""
    a, b = _rows(s, i)
    raw = DatasetStore.open(s.store).vertices(a, b)
    aligned, _, _ = align_many(raw, topology, method=s.plane_method)
    sym = Symmetriser(topology, method=s.symmetrisation, faces=faces, laplacian=s.laplacian,  # type: ignore[arg-type]
                      template=template, weight=s.weight).symmetrise_many(aligned)
    _scratch(s, "aligned")[a:b] = aligned
    _scratch(s, "symmetrised")[a:b] = sym
    cent = sym.mean(axis=1)
    cent[:, 0] = 0.0
    return cent, centred_norms2(sym.reshape(b - a, -1), cent)


def _sgpa_chunk(i: int, s: _Settings, mean: NDArray, cent: NDArray, norms2: NDArray, scale: bool
                ) -> tuple[NDArray, NDArray, NDArray]:
    """One SGPA update of chunk ``i`` (:func:`procrustes_step` with SGPA's solver)."""
    a, b = _rows(s, i)
    x = np.asarray(_scratch(s, "symmetrised")[a:b])
    return procrustes_step(x.reshape(b - a, -1), cent, norms2, mean, sgpa_solve, scale)


def _model_chunk(i: int, s: _Settings, topology: SymmetricTopology, rot: NDArray, scl: NDArray, trans: NDArray
                 ) -> tuple[float, NDArray, NDArray, NDArray]:
    """Pose chunk ``i`` by its SGPA transforms, write ``x_sym`` and ``D_asym`` (eq. 10) to scratch;
    return the partial sums ``sum ||x||^2``, ``sum x``, ``sum x_sym``, ``sum D_asym``."""
    a, b = _rows(s, i)
    lin = rot * scl[:, None, None]
    aligned = transform_stack(np.asarray(_scratch(s, "aligned")[a:b]), lin, trans)
    sym = transform_stack(np.asarray(_scratch(s, "symmetrised")[a:b]), lin, trans)
    xs = topology.reduce(sym)
    flat = aligned.reshape(b - a, -1)
    d = flat - topology.expand(xs).reshape(flat.shape)
    _scratch(s, "x_sym")[a:b] = xs
    _scratch(s, "d_asym")[a:b] = d
    return float(np.einsum("ij,ij->", flat, flat)), flat.sum(axis=0), xs.sum(axis=0), d.sum(axis=0)


def _randomised_pca(x: Any, k: int, energy: float, n_max: int, n_power_iter: int, n_oversamples: int, seed: int
                    ) -> tuple[NDArray, NDArray]:
    """Leading ``k`` components (k, D) and eigenvalues ``s^2`` of a chunked (N, D) dask array."""
    import dask
    import dask.array as da

    if k <= 0:
        return np.zeros((0, x.shape[1])), np.zeros(0)
    kk = min(k, min(x.shape))
    extra = max(min(n_oversamples, min(x.shape) - kk), 0)  # a sketch as wide as the matrix is exact
    _, sv, vt = da.linalg.svd_compressed(x, kk, n_power_iter=n_power_iter, n_oversamples=extra, seed=seed,
                                         compute=False)
    sv, vt = dask.compute(sv, vt)
    w = np.asarray(sv, dtype=np.float64) ** 2
    keep = rank_kept(w, energy, n_max, k)
    return fix_signs(np.array(vt[:keep], dtype=np.float64)), w[:keep]


def build_out_of_core(
    store: str | os.PathLike[str],
    client: Any,
    config: PipelineConfig,
    topology: SymmetricTopology | None = None,
    faces: NDArray | None = None,
    template: NDArray | None = None,
    scratch: str | os.PathLike[str] | None = None,
    n_power_iter: int = 4,
    n_oversamples: int = 20,
    seed: int = 0,
    progress: Progress | None = None,
    keep_scratch: bool = False,
) -> tuple[SymmetryFactoredModel, OutOfCoreInfo]:
    """The symmetry-factored model of a dataset store, computed chunk by chunk on a Dask cluster.

    Parameters
    ----------
    store : path of a :class:`~symfactor_core.store.DatasetStore`
        At least two subjects.
    client : distributed.Client
        See :func:`dask_client`. Every worker must see ``store`` and ``scratch`` at the same
        path (a shared file system on a real cluster).
    config : PipelineConfig
        As for :func:`~symfactor_core.pipeline.build_model`; ``n_sym`` / ``n_asym`` None keep
        :data:`OUT_OF_CORE_MODES`; ``baselines`` is refused (GPA + PCA baselines are in-memory only).
    topology, faces : optional
        Default: the store's own.
    template : (V, 3) float, optional
        Mesh of the ``laplacian="template"`` operator (default: the left-right average of the
        first plane-aligned subject, as in memory).
    scratch : path, optional
        Folder for the float64 intermediates (about 3 x N x V x 3 x 8 bytes; removed at the
        end). Default: a hidden folder beside the store.
    n_power_iter, n_oversamples, seed : int
        Of the randomised SVD (:func:`dask.array.linalg.svd_compressed`).
    progress : callable, optional
        ``progress(done, total, stage)`` per chunk task.
    keep_scratch : bool
        Keep the scratch folder (``x_sym``, ``d_asym``: the matrices the PCA decomposed), e.g. to
        check the modes against them (bench/bench_scale.py); default removed.

    Returns
    -------
    (SymmetryFactoredModel, OutOfCoreInfo)

    Raises
    ------
    FittingError
        Fewer than two subjects, baselines asked for.
    """
    if config.baselines:
        raise FittingError("the GPA + PCA baselines are built in memory only; leave out --baselines with --scheduler")
    st = DatasetStore.open(store)
    k_subj = st.n_subjects
    if k_subj < 2:
        raise FittingError(f"a model needs at least two meshes, got {k_subj}", )
    topo = st.topology() if topology is None else topology
    f = st.faces() if faces is None else np.asarray(faces, dtype=np.int64)
    n_v = topo.n_vertices
    chunk = st.chunk_subjects
    n_chunks = math.ceil(k_subj / chunk)
    timings: dict[str, float] = {}
    scratch_dir = Path(scratch) if scratch is not None else Path(store).parent / f".{Path(store).name}.build-{os.getpid()}"
    s = _Settings(str(Path(store).resolve()), str(scratch_dir.resolve()), chunk, k_subj, config.plane_method,
                  str(config.symmetrisation), config.laplacian,
                  DEFAULT_WEIGHT if config.weight is None else float(config.weight))
    total = 3 * n_chunks + 2
    done = 0

    def tick(stage: str) -> None:
        nonlocal done
        done += 1
        report(progress, min(done, total), total, stage)

    try:
        _make_scratch(scratch_dir, k_subj, n_v, topo.n_reduced, chunk)
        t0 = time.perf_counter()
        if template is None:
            first, _, _ = align_many(st.vertices(0, 1), topo, method=config.plane_method)
            template = topo.symmetric_part(first[0])
        topo_f, faces_f, tmpl_f = client.scatter([topo, f, np.asarray(template, dtype=np.float64)], broadcast=True)
        futs = [client.submit(_stage1_chunk, i, s, topo_f, faces_f, tmpl_f, pure=False) for i in range(n_chunks)]
        parts = _gather_in_order(futs, lambda: tick("symmetrise"))
        cent = np.concatenate([p[0] for p in parts])
        norms2 = np.concatenate([p[1] for p in parts])
        timings["align+symmetrise"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        rot, scl, n_iter, converged = _sgpa(client, s, n_chunks, cent, norms2, config)
        tick("sgpa")
        trans = -scl[:, None] * np.einsum("kij,kj->ki", rot, cent)
        trans[:, 0] = 0.0
        timings["sgpa"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        futs = [client.submit(_model_chunk, i, s, topo_f, rot[slice(*_rows(s, i))], scl[slice(*_rows(s, i))],
                              trans[slice(*_rows(s, i))], pure=False) for i in range(n_chunks)]
        parts2 = _gather_in_order(futs, lambda: tick("model"))
        sq = float(sum(p[0] for p in parts2))
        col_sum = np.sum([p[1] for p in parts2], axis=0)
        mean_sym = np.sum([p[2] for p in parts2], axis=0) / k_subj
        d_mean = np.sum([p[3] for p in parts2], axis=0) / k_subj
        energy = max(sq - float(col_sum @ col_sum) / k_subj, 0.0)
        timings["pose+residuals"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        import dask.array as da

        xs = da.from_zarr(str(scratch_dir / "x_sym")) - mean_sym[None, :]
        d = da.from_zarr(str(scratch_dir / "d_asym"))
        n_sym = OUT_OF_CORE_MODES if config.n_sym is None else int(config.n_sym)
        n_asym = OUT_OF_CORE_MODES if config.n_asym is None else int(config.n_asym)
        comps_sym, w_sym = _randomised_pca(xs, min(n_sym, k_subj - 1), energy, k_subj - 1, n_power_iter, n_oversamples, seed)
        comps_asym, w_asym = _randomised_pca(d, min(n_asym, k_subj), energy, k_subj, n_power_iter, n_oversamples, seed + 1)
        tick("pca")
        timings["pca"] = time.perf_counter() - t0
    finally:
        if not keep_scratch:
            shutil.rmtree(scratch_dir, ignore_errors=True)
    mean_full = topo.expand(mean_sym).reshape(3 * n_v)
    total_var = max(sq - 2.0 * float(mean_full @ col_sum) + k_subj * float(mean_full @ mean_full), 0.0) / (k_subj - 1)
    model = SymmetryFactoredModel.from_arrays(
        topo, mean_sym, comps_sym, w_sym / (k_subj - 1), comps_asym, w_asym / (k_subj - 1), total_var, k_subj,
        faces=f, n_sym=config.n_sym, n_asym=config.n_asym, copy=False, mean_asym_scores=comps_asym @ d_mean,
    )
    tick("done")
    return model, OutOfCoreInfo(k_subj, n_chunks, n_iter, converged, timings, n_power_iter, n_oversamples)


def _make_scratch(folder: Path, k: int, n_v: int, r: int, chunk: int) -> None:
    import zarr

    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    for name, shape, chunks in (("aligned", (k, n_v, 3), (chunk, n_v, 3)), ("symmetrised", (k, n_v, 3), (chunk, n_v, 3)),
                                ("x_sym", (k, r), (chunk, r)), ("d_asym", (k, 3 * n_v), (chunk, 3 * n_v))):
        zarr.create_array(str(folder / name), shape=shape, chunks=chunks, dtype="float64", compressors=None)


def _gather_in_order(futures: list, tick: Callable[[], None]) -> list:
    """Results of ``futures`` in submission order, ``tick()`` as each completes; the first error is raised."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    for fut in as_completed(futures):
        try:
            fut.result()
        except KilledWorker:
            raise FittingError("a Dask worker died twice while building (out of memory? see the worker logs); "
                               "give the workers more memory or make the store's chunks smaller") from None
        tick()
    return [f.result() for f in futures]


def _sgpa(client: Any, s: _Settings, n_chunks: int, cent: NDArray, norms2: NDArray, config: PipelineConfig
          ) -> tuple[NDArray, NDArray, int, bool]:
    """:func:`~symfactor_core.procrustes.symmetric_procrustes`'s loop (``_iterate``), one reduction over the
    chunks per iteration; returns the rotations, scales, iterations and convergence."""
    import zarr

    k = s.n_subjects
    if np.any(norms2 <= 0):
        raise FittingError(f"mesh {int(np.flatnonzero(norms2 <= 0)[0])} has no extent; it cannot be aligned")
    first = np.asarray(zarr.open_array(str(Path(s.scratch) / "symmetrised"), mode="r")[0])
    mean = first - cent[0]
    target = float(np.mean(np.sqrt(np.maximum(norms2, 0.0))))
    if config.scale:
        mean = mean * (target / np.sqrt(np.einsum("ij,ij->", mean, mean)))
    converged, it = False, 0
    rot = np.zeros((k, 3, 3))
    scl = np.ones(k)
    for it in range(1, config.max_iter + 1):  # noqa: B007 (the count is returned)
        mean_f = client.scatter(mean, broadcast=True)
        futs = [client.submit(_sgpa_chunk, i, s, mean_f, cent[slice(*_rows(s, i))], norms2[slice(*_rows(s, i))],
                              config.scale, pure=False) for i in range(n_chunks)]
        parts = _gather_in_order(futs, lambda: None)
        rot = np.concatenate([p[0] for p in parts])
        scl = np.concatenate([p[1] for p in parts])
        new = np.sum([p[2] for p in parts], axis=0) / k
        if config.scale:
            fct = target / np.sqrt(np.einsum("ij,ij->", new, new))
            new *= fct
            scl = scl * fct
        change = _rms(new - mean)
        mean = new
        if change < config.tol:
            converged = True
            break
    return rot, scl, it, converged
