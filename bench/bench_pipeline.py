"""Paper-scale benchmark of the whole build: align -> symmetrise -> SGPA -> models, against floors.

Run from the repository root::

    python3 bench/bench_pipeline.py --methods euclidean                 # 1212 subjects (issue 15)
    python3 bench/bench_pipeline.py --methods euclidean --plane robust  # the commands' plane fit
    python3 bench/bench_pipeline.py                                     # every method
    python3 bench/bench_pipeline.py --subjects 300 --methods euclidean
    python3 bench/bench_pipeline.py --methods laplacian --jobs 1 --no-baselines --no-memory  # one process

The population (1212 ict_head subjects of 11,248 vertices, random pose) is generated before the
clock starts. For each method the build runs twice: once timed (no tracing), once under
tracemalloc for the peak of numpy allocations beyond the input data. Right before each timed
build the floors are measured on the same data in the same process, so that the ratios, which
survive the load of a shared machine better than seconds, compare like with like:

* **pass**: one read-and-write pass over the (K, 3N) float64 data (``np.multiply(x, 1, out=y)``);
  the alignment and symmetrisation floors are stated in passes.
* **PCA floor**: one centred Gram matrix of the (K, 3N) data plus its ``eigh`` (on one BLAS
  thread, as the models do): ``xc = x - mean; g = xc @ xc.T; eigh(g)``.

Printed per build: seconds per stage, each stage over its floor, total core (align + symmetrise
+ SGPA + symmetric and asymmetric PCA) over the PCA floor, the baselines (GPA + PCA, SGPA + PCA),
the traced peak beyond the data and the process's peak RSS. ``uptime`` is printed first.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from symfactor_core._linalg import eigh  # noqa: E402
from symfactor_core.pipeline import STAGES, build_model  # noqa: E402
from symfactor_core.synthetic import generate_ict_population  # noqa: E402

VARIANTS = {
    "euclidean": dict(symmetrisation="euclidean"),
    "laplacian": dict(symmetrisation="laplacian", laplacian="per_mesh"),
    "laplacian-template": dict(symmetrisation="laplacian", laplacian="template"),
    "regularised": dict(symmetrisation="regularised", laplacian="per_mesh"),
    "regularised-template": dict(symmetrisation="regularised", laplacian="template"),
}


def _best(fn, repeat: int = 2) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def floors(meshes: np.ndarray) -> tuple[float, float]:
    """(one pass over the data, centred Gram + eigh) in seconds, best of two."""
    k = meshes.shape[0]
    flat = meshes.reshape(k, -1)
    buf = np.empty_like(flat)
    one_pass = _best(lambda: np.multiply(flat, 1.0, out=buf))

    def pca() -> None:
        xc = flat - flat.mean(axis=0)
        eigh(xc @ xc.T)

    return one_pass, _best(pca)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--subjects", type=int, default=1212)
    ap.add_argument("--methods", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--plane", default="midpoints", choices=("midpoints", "eq3", "robust"),
                    help="plane fit (the API's default midpoints; the commands use robust)")
    ap.add_argument("--no-baselines", action="store_true", help="skip GPA+PCA and SGPA+PCA")
    ap.add_argument("--jobs", type=int, default=-1,
                    help="worker processes of the per-mesh Laplacian symmetrisation (build_model's n_jobs; "
                    "default -1, every core, as `symfactor build`)")
    ap.add_argument("--no-memory", action="store_true", help="skip the traced second build")
    ap.add_argument("--repeat", type=int, default=1,
                    help="timed builds per method, one row each (the first is the process's first: on a "
                    "Firecracker VM its fresh memory costs 0.5-1 s more, see BENCHMARKS.md)")
    args = ap.parse_args()

    print(f"command: python3 {' '.join(sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"uptime: load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    t0 = time.perf_counter()
    pop = generate_ict_population(args.subjects, seed=0)
    print(f"population: {args.subjects} x {pop.topology.n_vertices} vertices "
          f"generated in {time.perf_counter() - t0:.1f} s (not counted); data {pop.vertices.nbytes / 1e9:.2f} GB")
    meshes, top, faces = pop.vertices, pop.topology, pop.faces
    del pop
    gc.collect()
    print()
    print("| method | pass (s) | PCA floor (s) | " + " | ".join(f"{s} (s)" for s in STAGES)
          + " | total core (s) | core / floor | align / pass | symmetrise / pass | sgpa / pass | model / floor "
          "| baselines / floor | traced peak beyond data (GB) | process peak RSS (GB) |")
    print("|---|" + "---:|" * (len(STAGES) + 11))
    for name, rep in ((n, r) for n in args.methods for r in range(max(1, args.repeat))):
        gc.collect()
        one_pass, pca_floor = floors(meshes)
        settings = dict(VARIANTS[name], plane_method=args.plane, baselines=not args.no_baselines)
        t0 = time.perf_counter()
        result = build_model(meshes, top, faces=faces, n_jobs=args.jobs, **settings)
        wall = time.perf_counter() - t0
        t = result.timings
        del result
        gc.collect()
        peak = float("nan")
        if not args.no_memory and rep == 0:
            tracemalloc.start()
            result = build_model(meshes, top, faces=faces, n_jobs=args.jobs, **settings)
            peak = tracemalloc.get_traced_memory()[1] / 1e9
            tracemalloc.stop()
            del result
            gc.collect()
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
        core = sum(t[s] for s in ("align", "symmetrise", "sgpa", "model"))
        cells = " | ".join(f"{t.get(s, float('nan')):.2f}" for s in STAGES)
        ratios = (f"{core / pca_floor:.2f} | {t['align'] / one_pass:.1f} | {t['symmetrise'] / one_pass:.1f} | "
                  f"{t['sgpa'] / one_pass:.1f} | {t['model'] / pca_floor:.2f} | "
                  f"{t.get('baselines', float('nan')) / pca_floor:.2f}")
        label = f"{name} ({args.plane}" + (f", {args.jobs} jobs" if name != "euclidean" else "") + ")"
        if args.repeat > 1:
            label += f" build {rep + 1}"
        print(f"| {label} | {one_pass:.3f} | {pca_floor:.2f} | {cells} | {core:.2f} | {ratios} | "
              f"{peak:.2f} | {rss:.2f} |", flush=True)
    print()
    print("total core = align + symmetrise + SGPA + symmetric and asymmetric PCA (the targets); "
          f"wall time of the last timed build including baselines: {wall:.1f} s; "
          f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
