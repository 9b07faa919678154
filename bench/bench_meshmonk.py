"""MeshMonk on the asymmetry benchmark's scans (issue 16): the peer the issue's table measured.

The test heads, scans, landmarks and metrics are those of ``bench/bench_asymmetry.py``
(:func:`make_case`, :func:`metrics`, :func:`table`); MeshMonk (PyPI ``meshmonk``, optional, not a
dependency of symfactor: ``pip install meshmonk``) gets the same start as every method there, the
symmetric template moved onto the scan by the similarity of the 68 landmarks, and then runs its
pyramid registration (``meshmonk.pyramid_register``) with its own defaults (90 iterations, 3
pyramid layers, symmetric correspondences, inlier weights), on positions and normals.

Usage::

    python bench/bench_meshmonk.py [--scans 3] [--levels 0,2,5,10] [--no-flattening] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_asymmetry import make_case, metrics, table  # noqa: E402

from symfactor_core.datasets import load_dataset  # noqa: E402
from symfactor_core.geometry import similarity_fit, vertex_normals  # noqa: E402


def run_meshmonk(case: dict) -> np.ndarray:
    """The symmetric template registered onto the case's scan by MeshMonk, (N, 3) mm."""
    import meshmonk

    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    scan = case["scan"]
    s, r, t = similarity_fit(template[head.landmarks], scan.landmarks)
    start = s * template @ r.T + t

    def features(v: np.ndarray, f: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.hstack([v, vertex_normals(v, f)]), dtype=np.float32)

    res = meshmonk.pyramid_register(
        floating_features=features(start, head.faces), target_features=features(scan.vertices, scan.faces),
        floating_faces=np.ascontiguousarray(head.faces, dtype=np.int32),
        target_faces=np.ascontiguousarray(scan.faces, dtype=np.int32),
        floating_flags=np.ones(len(start), np.float32), target_flags=np.ones(len(scan.vertices), np.float32))
    return np.asarray(res.aligned_vertices, dtype=np.float64)[:, :3]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=3, help="scans per condition")
    ap.add_argument("--levels", default="0,2,5,10", help="mm off the model")
    ap.add_argument("--no-flattening", action="store_true")
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--max-edge", type=float, default=3.0)
    ap.add_argument("--json", help="write the per-scan rows here")
    args = ap.parse_args(argv)
    try:
        import meshmonk
    except ImportError:
        print("meshmonk is not installed (pip install meshmonk); nothing to run")
        return 1
    print(f"command: python3 bench/bench_meshmonk.py {' '.join(sys.argv[1:] if argv is None else argv)}")
    from importlib.metadata import version

    print(f"meshmonk {version('meshmonk')} ({meshmonk.__file__})")
    conditions = [c.strip() for c in args.levels.split(",") if c.strip()] + ([] if args.no_flattening else ["flat"])
    rows = []
    for c in conditions:
        for k in range(args.scans):
            case = make_case(c, k, args.seed, args.max_edge)
            t0 = time.perf_counter()
            x = run_meshmonk(case)
            m = metrics(x, case, time.perf_counter() - t0)
            rows.append((c, k, "meshmonk", m))
            print(f"  {c:>4s} scan {k} meshmonk " + " ".join(f"{a} {v:.3f}" for a, v in m.items()), flush=True)
    print()
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps([dict(condition=c, k=k, method=n, **m) for c, k, n, m in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
