"""Benchmark: template morphing onto ~100k-vertex ground-truth raw scans of ict_head.

For each generated subject a raw scan is made (symfactor_core.scans.make_raw_scan: remeshed to
~100k vertices, 0.1 mm noise, 3 holes, pose up to 30 degrees / 50 mm), the shipped symmetric
template (11,248 vertices) is morphed onto it, and the per-vertex correspondence error against
the known subject (mm; overall, on the face region and on the head-and-neck region, i.e.
cranium and neck), the surface distance to the scan (mm) and the wall time are printed.

Methods (the final comparison): ours with the default settings, with exact landmarks and
with landmarks clicked with 1.5 mm SD noise per axis, without landmarks, with the previous
defaults (menpo3d / LSFM schedule 50..0.2 and landmark weights 5, 2, 0.5, 0, ...; bending
weight 10; antisymmetric stiffness 10), and
trimesh.registration.nricp_amberg (from the same landmark similarity initialisation, its
default steps) on the first ``--trimesh`` scans.

With a shape prior (``morph_template(shape_prior=...)``, ``symfactor correspond --model``):
a symmetry-factored model built by the pipeline from ``--prior-subjects`` *other* generated
subjects (posed, seed 777; none of them is a test subject), all its modes, and one of only 30
subjects (seed 778); with exact and noisy landmarks; and on test subjects that carry a smooth
residual the model cannot express (``reproduce_paper.long_tail``: 300 Laplacian eigenfields
continuing the identity spectrum), to show what happens outside the model's span.
``--bootstrap N`` adds a prior made from the template-only fits of N other raw scans. ``--ablation`` adds the variants measured
while choosing the defaults (bending weight, landmark weights, schedules, distance
rejection, normal threshold, iterations).

Usage::

    python bench/bench_correspondence.py [--scans 4] [--max-edge 2.3] [--trimesh 1] [--seed 0]
                                         [--prior-subjects 200] [--no-prior] [--bootstrap N]
                                         [--ablation]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from symfactor_core.correspondence import ShapePrior, morph_template, surface_distance  # noqa: E402
from symfactor_core.datasets import load_dataset  # noqa: E402
from symfactor_core.geometry import similarity_fit  # noqa: E402
from symfactor_core.synthetic import (
    generate_ict_population,  # noqa: E402
    make_raw_scan,  # noqa: E402
)

MENPO_STIFF = (50, 20, 5, 2, 0.8, 0.5, 0.35, 0.2)
MENPO_LW = (5, 2, 0.5, 0, 0, 0, 0, 0)
#: the defaults before the issue-5 follow-up: menpo3d's schedule and weights, bending 10, asym 10
BEFORE = dict(stiffness=MENPO_STIFF, landmark_weights=MENPO_LW, bending_weight=10.0, asym_stiffness=10.0)
LANDMARK_NOISE_MM = 1.5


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
        "head_med": np.median(err[~face]), "head_p95": np.percentile(err[~face], 95),
        "drift_p95": np.percentile(drift, 95),
        "surf_med": np.median(sd), "surf_p95": np.percentile(sd, 95),
    }


def run_trimesh(template, head, scan, lm_points) -> tuple[np.ndarray, float]:
    import trimesh
    from trimesh.registration import nricp_amberg

    t0 = time.perf_counter()
    s, r, t = similarity_fit(template[head.landmarks], lm_points)
    src = trimesh.Trimesh(s * template @ r.T + t, head.faces, process=False)
    tgt = trimesh.Trimesh(scan.vertices, scan.faces, process=False)
    out = nricp_amberg(src, tgt, source_landmarks=head.landmarks, target_positions=lm_points)
    return np.asarray(out), time.perf_counter() - t0


def build_priors(n_subjects: int) -> dict[str, ShapePrior]:
    """Shape priors from pipeline models of other generated subjects (never the test ones)."""
    from symfactor_core.pipeline import build_model

    head = load_dataset("ict_head")
    out = {}
    for name, n, seed in (("model", n_subjects, 777), ("model30", 30, 778)):
        t0 = time.perf_counter()
        train = generate_ict_population(n, seed=seed)
        model = build_model(train.vertices, head.topology, faces=head.faces).model
        out[name] = ShapePrior.from_model(model)
        print(f"shape prior '{name}': pipeline model of {n} generated subjects (seed {seed}), "
              f"{model.n_sym_} + {model.n_asym_} modes, {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def bootstrap_prior(n_scans: int, max_edge: float) -> ShapePrior:
    """A model of template-only fits of ``n_scans`` other raw scans (seed 901): a bootstrap."""
    from symfactor_core.pipeline import build_model

    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    t0 = time.perf_counter()
    pop = generate_ict_population(n_scans, seed=901, pose=False)
    fits = []
    for k in range(n_scans):
        scan = make_raw_scan(pop.vertices[k], head.faces, seed=5000 + k, max_edge_mm=max_edge,
                             landmarks=head.landmarks)
        fits.append(morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                                   head.landmarks, scan.landmarks).vertices)
    model = build_model(np.array(fits), head.topology, faces=head.faces).model
    print(f"shape prior 'bootstrap': pipeline model of the template-only fits of {n_scans} other "
          f"raw scans, {model.n_sym_} + {model.n_asym_} modes, {time.perf_counter() - t0:.0f} s", flush=True)
    return ShapePrior.from_model(model)


def runs_for(ablation: bool, priors: dict[str, ShapePrior] | None = None) -> list[tuple]:
    """(name, noisy landmarks?, morph_template keywords, subjects, landmarks?).

    Keywords None means no landmarks and the defaults. ``subjects`` is "exact" (the generated
    subject) or "tail" (with the long-tail residual).
    """
    runs = [
        ("ours, defaults, landmarks", False, {}),
        ("ours, defaults, landmarks +1.5 mm noise", True, {}),
        ("ours, defaults, no landmarks", False, None),
        ("ours, previous defaults (menpo3d schedule)", False, BEFORE),
        ("ours, previous defaults, +1.5 mm noise", True, BEFORE),
    ]
    if priors:
        p, p30 = priors["model"], priors["model30"]
        runs += [
            ("ours + shape model, landmarks", False, dict(shape_prior=p)),
            ("ours + shape model, landmarks +1.5 mm noise", True, dict(shape_prior=p)),
            ("ours + shape model of 30 subjects, landmarks", False, dict(shape_prior=p30)),
            ("ours + shape model, no landmarks", False, dict(shape_prior=p), "exact", False),
            ("ours, defaults, landmarks; out-of-model subjects", False, {}, "tail"),
            ("ours + shape model, landmarks; out-of-model subjects", False, dict(shape_prior=p), "tail"),
        ]
        if "bootstrap" in priors:
            runs.append(("ours + bootstrapped model, landmarks", False, dict(shape_prior=priors["bootstrap"])))
    if ablation:
        lw_end = (20, 10, 5, 2, 1, 0.5, 0.5, 0.5)
        runs += [
            ("ablation: plain (symmetric=False)", False, dict(symmetric=False)),
            ("ablation: asym stiffness 10", False, dict(asym_stiffness=10.0)),
            ("ablation: bending weight 3", False, dict(bending_weight=3.0)),
            ("ablation: bending weight 10", False, dict(bending_weight=10.0)),
            ("ablation: bending weight 30", False, dict(bending_weight=30.0)),
            ("ablation: membrane regulariser", False, dict(regulariser="membrane")),
            ("ablation: menpo3d landmark weights 5,2,0.5", False, dict(landmark_weights=MENPO_LW)),
            ("ablation: menpo3d landmark weights, +1.5 mm noise", True, dict(landmark_weights=MENPO_LW)),
            ("ablation: landmarks kept to the end", False, dict(landmark_weights=lw_end)),
            ("ablation: landmarks kept to the end, +1.5 mm noise", True, dict(landmark_weights=lw_end)),
            ("ablation: stiffer start 200,100,50,...", False,
             dict(stiffness=(200, 100) + MENPO_STIFF, landmark_weights=(20, 20, 20, 10, 2, 0, 0, 0, 0, 0))),
            ("ablation: schedule on to 0.1, 0.05", False,
             dict(stiffness=MENPO_STIFF + (0.1, 0.05), landmark_weights=(20, 10, 2, 0, 0, 0, 0, 0, 0, 0))),
            ("ablation: reject matches > 5 mm", False, dict(max_match_distance_mm=5.0)),
            ("ablation: normal threshold 0.7", False, dict(normal_threshold=0.7)),
            ("ablation: 100 iterations a step, eps 1e-5", False, dict(max_iter=100, eps=1e-5)),
        ]
    out = []
    for r in runs:
        r = tuple(r) + (("exact",) if len(r) == 3 else ())
        out.append(r if len(r) == 5 else r + (r[2] is not None,))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=4)
    ap.add_argument("--max-edge", type=float, default=2.3, help="mm; 2.3 gives ~100k scan vertices")
    ap.add_argument("--trimesh", type=int, default=1, help="scans to also fit with trimesh's nricp_amberg")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ablation", action="store_true", help="also run the variants measured for the defaults")
    ap.add_argument("--prior-subjects", type=int, default=200,
                    help="other generated subjects in the shape-prior model (default 200)")
    ap.add_argument("--no-prior", action="store_true", help="skip the shape-prior runs")
    ap.add_argument("--bootstrap", type=int, default=0, metavar="N",
                    help="also use a model of the template-only fits of N other raw scans as the prior")
    args = ap.parse_args(argv)

    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    pop = generate_ict_population(args.scans, seed=args.seed, pose=False)
    priors = None if args.no_prior else build_priors(args.prior_subjects)
    if priors and args.bootstrap > 0:
        priors["bootstrap"] = bootstrap_prior(args.bootstrap, args.max_edge)
    tail = None
    if priors:
        from reproduce_paper import long_tail

        tail = long_tail(pop, noise_mm=0.0, seed=args.seed + 5)[0]
    rows = []
    for k in range(args.scans):
        scans = {"exact": make_raw_scan(pop.vertices[k], head.faces, seed=args.seed * 1000 + k,
                                        max_edge_mm=args.max_edge, landmarks=head.landmarks)}
        if tail is not None:
            scans["tail"] = make_raw_scan(tail[k], head.faces, seed=args.seed * 1000 + k,
                                          max_edge_mm=args.max_edge, landmarks=head.landmarks)
        scan = scans["exact"]
        noise = np.random.default_rng(100 + k).normal(0.0, LANDMARK_NOISE_MM, scan.landmarks.shape)
        print(f"scan {k}: {scan.n_vertices} vertices, {len(scan.faces)} triangles", flush=True)
        for name, use_noisy, kw, data, use_lm in runs_for(args.ablation, priors):
            scan = scans[data]
            lm = dict() if not use_lm else dict(template_landmarks=head.landmarks,
                                                 scan_landmarks=scan.landmarks + (noise if use_noisy else 0.0))
            t0 = time.perf_counter()
            res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces, **lm, **(kw or {}))
            m = metrics(res.vertices, scan, head, time.perf_counter() - t0)
            rows.append((k, name, m))
            print(f"  {name:44s} " + "  ".join(f"{a} {v:.3f}" for a, v in m.items()), flush=True)
        scan = scans["exact"]
        if k < args.trimesh:
            x, secs = run_trimesh(template, head, scan, scan.landmarks)
            m = metrics(x, scan, head, secs)
            rows.append((k, "trimesh nricp_amberg, landmarks", m))
            print(f"  {'trimesh nricp_amberg, landmarks':44s} " + "  ".join(f"{a} {v:.3f}" for a, v in m.items()),
                  flush=True)

    print("\nmedian over scans (errors in mm, time in s); targets: median <= 1, p95 <= 3, surface median <= 0.3, "
          "<= 20 s")
    print("| method | scans | time s | corr. err median | p95 | face median | face p95 | head+neck median "
          "| head+neck p95 | mirror drift p95 | surface dist. median | p95 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in dict.fromkeys(r[1] for r in rows):
        ms = [r[2] for r in rows if r[1] == name]
        agg = {a: float(np.median([m[a] for m in ms])) for a in ms[0]}
        print(f"| {name} | {len(ms)} | {agg['s']:.1f} | {agg['med']:.2f} | {agg['p95']:.2f} | {agg['face_med']:.2f} "
              f"| {agg['face_p95']:.2f} | {agg['head_med']:.2f} | {agg['head_p95']:.2f} | {agg['drift_p95']:.2f} "
              f"| {agg['surf_med']:.3f} | {agg['surf_p95']:.3f} |")
    print("\ncommand: python bench/bench_correspondence.py " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
