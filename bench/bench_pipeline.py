"""Paper-scale benchmark of the whole build: align -> symmetrise -> SGPA -> models.

Run from the repository root::

    python3 bench/bench_pipeline.py                       # 1212 subjects, every method
    python3 bench/bench_pipeline.py --subjects 300 --methods euclidean

Prints the time of each stage and the peak memory of the build (numpy allocations traced by
tracemalloc, and the process's peak resident set size) for each symmetrisation method.
The population (1212 ict_head subjects of 11,248 vertices, random pose) is generated before
the clock starts.
"""

from __future__ import annotations

import argparse
import gc
import platform
import resource
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from symfactor_core.pipeline import STAGES, build_model  # noqa: E402
from symfactor_core.synthetic import generate_ict_population  # noqa: E402

VARIANTS = {
    "euclidean": dict(symmetrisation="euclidean"),
    "laplacian": dict(symmetrisation="laplacian", laplacian="per_mesh"),
    "laplacian-template": dict(symmetrisation="laplacian", laplacian="template"),
    "regularised": dict(symmetrisation="regularised", laplacian="per_mesh"),
    "regularised-template": dict(symmetrisation="regularised", laplacian="template"),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--subjects", type=int, default=1212)
    ap.add_argument("--methods", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--no-baselines", action="store_true", help="skip GPA+PCA and SGPA+PCA")
    args = ap.parse_args()

    print(f"command: python3 {' '.join(sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    t0 = time.perf_counter()
    pop = generate_ict_population(args.subjects, seed=0)
    print(f"population: {args.subjects} x {pop.topology.n_vertices} vertices "
          f"generated in {time.perf_counter() - t0:.1f} s (not counted)")
    meshes, top, faces = pop.vertices, pop.topology, pop.faces
    del pop
    gc.collect()
    stages = STAGES
    print()
    print("| method | " + " | ".join(f"{s} (s)" for s in stages)
          + " | total core (s) | traced peak (GB) | process peak RSS (GB) |")
    print("|---|" + "---:|" * (len(stages) + 3))
    for name in args.methods:
        gc.collect()
        tracemalloc.start()
        t0 = time.perf_counter()
        result = build_model(meshes, top, faces=faces, baselines=not args.no_baselines, **VARIANTS[name])
        wall = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
        t = result.timings
        core = sum(t[s] for s in ("align", "symmetrise", "sgpa", "model"))
        cells = " | ".join(f"{t.get(s, float('nan')):.2f}" for s in stages)
        print(f"| {name} | {cells} | {core:.2f} | {peak / 1e9:.2f} | {rss:.2f} |", flush=True)
        del result
    print()
    print("total core = align + symmetrise + SGPA + symmetric and asymmetric PCA (the targets); "
          f"wall time of the last build including baselines: {wall:.1f} s")


if __name__ == "__main__":
    main()
