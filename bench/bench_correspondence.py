"""Benchmark: template morphing onto ~100k-vertex ground-truth raw scans of ict_head.

For each generated subject a raw scan is made (symfactor_core.scans.make_raw_scan: remeshed to
~100k vertices, 0.1 mm noise, 3 holes, pose up to 30 degrees / 50 mm), the shipped symmetric
template (11,248 vertices) is morphed onto it, and the per-vertex correspondence error against
the known subject (mm), the surface distance to the scan (mm) and the wall time are printed.
Methods: ours with and without the symmetry-aware option, with landmarks (default weights
5,2,0.5,0,... and stronger early weights 20,10,2,0,...) and without, and
trimesh.registration.nricp_amberg (from the same landmark similarity initialisation, its
default steps) on the first ``--trimesh`` scans.

Usage::

    python bench/bench_correspondence.py [--scans 3] [--max-edge 2.3] [--trimesh 1] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from symfactor_core.correspondence import morph_template, similarity_from_points, surface_distance  # noqa: E402
from symfactor_core.datasets import generate_ict_population, load_dataset  # noqa: E402
from symfactor_core.scans import make_raw_scan  # noqa: E402


def metrics(x: np.ndarray, scan, head, seconds: float) -> dict:
    err = np.linalg.norm(x - scan.true_vertices, axis=1)
    face = head.region == 0
    e = x - scan.true_vertices
    # mirror drift of the correspondence: antisymmetric part of the error field (pose removed)
    e_c = e @ scan.rotation
    drift = np.linalg.norm(e_c - head.topology.reflect(e_c), axis=1) / 2
    sd = surface_distance(x, scan.vertices, scan.faces)
    return {
        "s": seconds, "med": np.median(err), "p95": np.percentile(err, 95),
        "face_med": np.median(err[face]), "face_p95": np.percentile(err[face], 95),
        "mid_med": np.median(err[head.topology.midline]), "drift_p95": np.percentile(drift, 95),
        "surf_med": np.median(sd), "surf_p95": np.percentile(sd, 95),
    }


def run_trimesh(template, head, scan, lm_points) -> tuple[np.ndarray, float]:
    import trimesh
    from trimesh.registration import nricp_amberg

    t0 = time.perf_counter()
    s, r, t = similarity_from_points(template[head.landmarks], lm_points)
    src = trimesh.Trimesh(s * template @ r.T + t, head.faces, process=False)
    tgt = trimesh.Trimesh(scan.vertices, scan.faces, process=False)
    out = nricp_amberg(src, tgt, source_landmarks=head.landmarks, target_positions=lm_points)
    return np.asarray(out), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=3)
    ap.add_argument("--max-edge", type=float, default=2.3, help="mm; 2.3 gives ~100k scan vertices")
    ap.add_argument("--trimesh", type=int, default=1, help="scans to also fit with trimesh's nricp_amberg")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    pop = generate_ict_population(args.scans, seed=args.seed, pose=False)
    rows = []
    for k in range(args.scans):
        scan = make_raw_scan(pop.vertices[k], head.faces, seed=args.seed * 1000 + k,
                             max_edge_mm=args.max_edge, landmarks=head.landmarks)
        print(f"scan {k}: {scan.n_vertices} vertices, {len(scan.faces)} triangles", flush=True)
        runs = [
            ("ours, symmetric, landmarks", dict(template_landmarks=head.landmarks, scan_landmarks=scan.landmarks)),
            ("ours, plain, landmarks", dict(template_landmarks=head.landmarks, scan_landmarks=scan.landmarks,
                                            symmetric=False)),
            ("ours, symmetric, landmarks 20,10,2", dict(template_landmarks=head.landmarks,
                                                       scan_landmarks=scan.landmarks,
                                                       landmark_weights=(20, 10, 2, 0, 0, 0, 0, 0))),
            ("ours, symmetric, no landmarks", dict()),
        ]
        for name, kw in runs:
            t0 = time.perf_counter()
            res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces, **kw)
            m = metrics(res.vertices, scan, head, time.perf_counter() - t0)
            rows.append((k, name, m))
            print(f"  {name:36s} " + "  ".join(f"{a} {v:.3f}" for a, v in m.items()), flush=True)
        if k < args.trimesh:
            x, secs = run_trimesh(template, head, scan, scan.landmarks)
            m = metrics(x, scan, head, secs)
            rows.append((k, "trimesh nricp_amberg, landmarks", m))
            print(f"  {'trimesh nricp_amberg, landmarks':36s} " + "  ".join(f"{a} {v:.3f}" for a, v in m.items()),
                  flush=True)

    print("\nmedian over scans (mm, s):")
    print(f"| method | scans | time s | corr. err median | p95 | face median | face p95 | midline median "
          f"| mirror drift p95 | surface dist. median | p95 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in dict.fromkeys(r[1] for r in rows):
        ms = [r[2] for r in rows if r[1] == name]
        agg = {a: float(np.median([m[a] for m in ms])) for a in ms[0]}
        print(f"| {name} | {len(ms)} | {agg['s']:.1f} | {agg['med']:.2f} | {agg['p95']:.2f} | {agg['face_med']:.2f} "
              f"| {agg['face_p95']:.2f} | {agg['mid_med']:.2f} | {agg['drift_p95']:.2f} | {agg['surf_med']:.3f} "
              f"| {agg['surf_p95']:.3f} |")
    print("\ncommand: python bench/bench_correspondence.py " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
