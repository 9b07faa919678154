"""Paper-scale timings of GPA, SGPA, PCA and the symmetry-factored model (1212 x 11,248).

Data: ICT neutral head + its 100 identity modes with N(0, 1) weights (74 symmetric, 25
antisymmetric, 1 mixed; asymmetry about 3% of the variance), plus 0.2 mm noise, posed with
random rotations up to 30 degrees about each axis and shifts up to 50 mm for GPA, and with
rotations about x up to 30 degrees and y, z shifts for SGPA.

Usage (from the repository root)::

    PYTHONPATH=. python bench/bench_model.py            # paper scale, K = 1212
    PYTHONPATH=. python bench/bench_model.py --k 300    # quicker

Prints one line per step with wall and CPU time, and the command line that produced them.
Numbers vary up to 2x between runs on shared machines (compare the CPU column there). On a
busy 2-core machine OpenBLAS threads can make the Gram products several times slower;
``OPENBLAS_NUM_THREADS=1`` then helps.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from symfactor_core.fitting import half_head_mask  # noqa: E402
from symfactor_core.model import PCAModel, SymmetryFactoredModel  # noqa: E402
from symfactor_core.modelfile import load_model, save_model  # noqa: E402
from symfactor_core.procrustes import (  # noqa: E402
    generalized_procrustes,
    rotation_about_x,
    symmetric_procrustes,
)
from symfactor_core.topology import SymmetricTopology  # noqa: E402


def make_population(k: int, seed: int) -> tuple[np.ndarray, SymmetricTopology, np.ndarray]:
    with np.load(ROOT / "resources" / "data" / "ict_head.npz", allow_pickle=False) as d:
        neutral = d["vertices"].astype(np.float64)
        modes = d["identity_modes"].astype(np.float64).reshape(100, -1)
        topo = SymmetricTopology.from_pairs(d["pairs"], len(neutral), d["midline"])
        faces = d["triangles"].astype(np.int64)
    rng = np.random.default_rng(seed)
    x = neutral.reshape(1, -1) + rng.normal(size=(k, 100)) @ modes
    x = x.reshape(k, -1, 3)
    x += rng.normal(0, 0.2, size=x.shape)
    return x, topo, faces


def timed(label: str, func, *args, **kwargs):
    """Run once; print wall time and this process's CPU time (user + sys, all threads).

    On a shared machine the wall time includes waiting for a core; CPU time does not.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    out = func(*args, **kwargs)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    print(f"{label:<48s} {dt:8.2f} s wall {dc:8.2f} s cpu", flush=True)
    return out, dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=1212, help="number of heads (default 1212)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    env = " ".join(f"{v}={os.environ[v]}" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS") if v in os.environ)
    print("command:", (env + " " if env else "") + "PYTHONPATH=. python", " ".join(["bench/bench_model.py"] + sys.argv[1:]))
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f} at start")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}")
    x, topo, faces = make_population(args.k, args.seed)
    k, n, _ = x.shape
    print(f"data: {k} heads x {n} vertices ({x.nbytes / 1e6:.0f} MB float64)")
    rng = np.random.default_rng(args.seed + 1)

    # GPA on fully posed heads
    ang = np.radians(rng.uniform(-30, 30, size=(k, 3)))
    rot = rotation_about_x(ang[:, 0])
    cy, sy = np.cos(ang[:, 1]), np.sin(ang[:, 1])
    ry = np.zeros((k, 3, 3))
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1], ry[:, 2, 0], ry[:, 2, 2] = cy, sy, 1, -sy, cy
    rot = ry @ rot
    posed = x @ rot.transpose(0, 2, 1) + rng.uniform(-50, 50, size=(k, 1, 3))
    res, _ = timed("generalized_procrustes (rotation+translation)", generalized_procrustes, posed)
    print(f"    n_iter={res.n_iter} converged={res.converged}")
    res, _ = timed("generalized_procrustes (scale=True)", generalized_procrustes, posed, scale=True)
    print(f"    n_iter={res.n_iter} converged={res.converged}")
    del posed, res

    # SGPA on heads already on x = 0
    theta = np.radians(rng.uniform(-30, 30, size=k))
    shift = np.zeros((k, 1, 3))
    shift[:, 0, 1:] = rng.uniform(-50, 50, size=(k, 2))
    on_plane = x @ rotation_about_x(theta).transpose(0, 2, 1) + shift
    res, _ = timed("symmetric_procrustes (SGPA)", symmetric_procrustes, on_plane)
    print(f"    n_iter={res.n_iter} converged={res.converged}")
    res, _ = timed("symmetric_procrustes (SGPA, scale=True)", symmetric_procrustes, on_plane, scale=True)
    print(f"    n_iter={res.n_iter} converged={res.converged}")
    aligned = res.aligned
    del on_plane, res

    pca, _ = timed("PCAModel().fit (all components)", PCAModel().fit, aligned, faces=faces)
    print(f"    n_components_={pca.n_components_}")
    timed("PCAModel(200).fit", PCAModel(200).fit, aligned)
    sfm, _ = timed("SymmetryFactoredModel.fit (all modes)", SymmetryFactoredModel(topo).fit, aligned, faces=faces)
    print(f"    n_sym_={sfm.n_sym_} n_asym_={sfm.n_asym_}")
    sfm100, _ = timed("SymmetryFactoredModel(100, 100).fit", SymmetryFactoredModel(topo, 100, 100).fit, aligned)
    timed("  .components_ (combined basis, first access)", lambda: sfm100.components_)
    timed("  .fit_shape of 10 heads (joint, 200 modes)", sfm100.fit_shape, aligned[:10])
    mask = half_head_mask(topo)
    timed("  .fit_partial, 1 half head (two-step)", sfm100.fit_partial, aligned[0], mask)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.npz"
        timed("save_model (100 + 100 modes)", save_model, path, sfm100)
        print(f"    file size {path.stat().st_size / 1e6:.0f} MB")
        timed("load_model", load_model, path)


if __name__ == "__main__":
    main()
