"""Benchmark: exact fast leave-one-out generalisation against the naive method.

Run from the repository root::

    OPENBLAS_NUM_THREADS=1 python bench/bench_evaluation.py            # paper scale: 1212 x 11,248
    OPENBLAS_NUM_THREADS=1 python bench/bench_evaluation.py --quick    # 200 subjects

Prints, for ict_head populations (``generate_ict_population``):

1. the naive method (one PCA per held-out subject, ``PCAModel().fit`` of K - 1 meshes) on a few
   folds at full K, and its extrapolation to all K folds;
2. the fast exact method (:func:`symfactor_core.evaluation.generalisation`) for the whole curve
   1..100 components, on the generator's noise-free population (rank about 100) and with
   0.1 mm vertex noise (full rank, the worst case), PCA and symmetry-factored;
3. the largest difference between the two on a subset where the naive one is affordable.

One BLAS thread is faster than two on this shared 2-core machine (threads spin when the cores
are busy), hence ``OPENBLAS_NUM_THREADS=1``. Timings vary up to 2x with the machine's load;
the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from symfactor_core import evaluation as ev  # noqa: E402
from symfactor_core.model import PCAModel  # noqa: E402
from symfactor_core.synthetic import generate_ict_population  # noqa: E402


def naive_loo(x: np.ndarray, m: int, folds) -> np.ndarray:
    """Per-vertex mean LOO error for 1..m components of the given folds (one PCA per fold)."""
    out = np.empty((len(folds), m))
    for j, i in enumerate(folds):
        model = PCAModel(m).fit(np.delete(x, i, axis=0))
        d = x[i].ravel() - model.mean_
        b = model.components_ @ d
        rec = model.mean_ + np.cumsum(model.components_.T * b, axis=1).T   # (m, 3N)
        out[j] = np.linalg.norm((rec - x[i].ravel()).reshape(m, -1, 3), axis=2).mean(axis=1)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="200 subjects instead of 1212")
    p.add_argument("--subjects", type=int, default=None)
    p.add_argument("--components", type=int, default=100)
    p.add_argument("--naive-folds", type=int, default=2, help="naive folds timed at full size")
    p.add_argument("--skip-noisy", action="store_true", help="skip the full-rank (0.1 mm noise) case")
    a = p.parse_args()
    K = a.subjects or (200 if a.quick else 1212)
    m = a.components
    print(f"command: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')} "
          f"python {' '.join(sys.argv)}")
    print(f"load average at start: {os.getloadavg()}")

    # ---- exactness on a subset
    sub = generate_ict_population(60, seed=1, pose=False, noise_mm=0.1).vertices.astype(np.float64)
    t0 = time.perf_counter()
    fast = ev.generalisation(sub, 40)
    t_fast_sub = time.perf_counter() - t0
    t0 = time.perf_counter()
    slow = naive_loo(sub, 40, range(60))
    t_naive_sub = time.perf_counter() - t0
    print(f"subset 60 x 11248, 1..40 components: fast {t_fast_sub:.2f} s, naive {t_naive_sub:.2f} s "
          f"(ratio {t_naive_sub / t_fast_sub:.1f}x); max |fast - naive| = {np.abs(fast.per_subject - slow).max():.2e} mm")

    results = {}
    for noise in ((0.0,) if a.skip_noisy else (0.0, 0.1)):
        pop = generate_ict_population(K, seed=0, pose=False, noise_mm=noise)
        x = pop.vertices.astype(np.float64)
        label = f"noise {noise} mm"
        # naive: a few folds at full size
        t0 = time.perf_counter()
        naive_loo(x, m, range(a.naive_folds))
        t_fold = (time.perf_counter() - t0) / a.naive_folds
        print(f"[{label}] naive: {t_fold:.2f} s per fold at K = {K} -> {t_fold * K:.0f} s for all folds (extrapolated)")
        for dtype in (np.float32,):
            t0 = time.perf_counter()
            g = ev.generalisation(x, m, dtype=dtype)
            t = time.perf_counter() - t0
            print(f"[{label}] fast PCA LOO 1..{m} ({np.dtype(dtype).name}): {t:.1f} s; "
                  f"ratio to naive {t_fold * K / t:.0f}x; error at 1/10/{m}: "
                  f"{g.mean_error[0]:.3f} / {g.mean_error[9]:.3f} / {g.mean_error[-1]:.4f} mm")
            results[(noise, "pca")] = t
        xs = pop.topology.symmetric_part(x)
        t0 = time.perf_counter()
        g = ev.generalisation_symmetry_factored(x, xs, pop.topology, m, dtype=np.float32)
        t = time.perf_counter() - t0
        print(f"[{label}] fast symmetry-factored LOO 1..{m} (float32): {t:.1f} s; error at 1/10/{m}: "
              f"{g.mean_error[0]:.3f} / {g.mean_error[9]:.3f} / {g.mean_error[-1]:.4f} mm")
        results[(noise, "sf")] = t
    print(f"fallback eigen-decompositions: {ev.loo_fallbacks()}")
    print(f"load average at end: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
