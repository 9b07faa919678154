"""Benchmark: does the morphed template measure a head's asymmetry without bias (issue 16)?

Test heads come from a draw of generated ICT subjects (seed ``--seed``, default 4242) that is
not the draw of the shape prior's model (200 subjects, seed 777). Each test head gets a smooth
shape change *no model contains*: Gaussian bumps along the normals
(:func:`symfactor_core.perturb.normal_bump_field`, area-weighted RMS 0, 2, 5 or 10 mm; not made
of the ICT identity modes the prior is built from, nor of the Laplacian eigenfields of the
long-tail residual), or a planted 10 mm one-sided occipital flattening
(:func:`symfactor_core.perturb.occipital_flattening`). It is then scanned
(:func:`symfactor_core.synthetic.make_raw_scan`: remeshed to about 60k vertices, 0.2 mm noise
along the normals, 3 holes, a random pose, 68 landmarks clicked with 1.5 mm SD noise per axis).
Every method gets the same scan and the same landmarks.

Per scan (means over the scans of a condition are printed), in mm:

- correspondence error ``|x - x_true|``: median, p95; its component along the true surface
  normal and its sideways (tangential) part, medians;
- surface distance of the morphed template to the scan, median;
- asymmetry: ``a = asymmetry_map(x)`` (distance to the symmetrised self, each mesh aligned to
  its own symmetry plane) against the same map of the true head: per-vertex ``|a - a_true|``
  median and p95, and the *mean asymmetry bias* ``mean(a) - mean(a_true)`` (and in % of the
  true mean);
- on the flattened heads, the planted displacement recovered: over the template vertices where
  the planted depth exceeds 2 mm, the depth of the morphed template below the *unflattened*
  head's surface (to its closest point, so sliding along the dent does not count), summed,
  divided by the same sum for the true vertices; and the asymmetry map there (the patch and
  its mirror image), morphed over true.

Usage::

    python bench/bench_asymmetry.py [--scans 3] [--levels 0,2,5,10] [--no-flattening]
                                    [--methods template,template-plain,prior] [--trimesh 1]
                                    [--jobs 2] [--json out.json]
    python bench/bench_asymmetry.py --oracle [--scans 3]   # two parameterisations of one surface
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from symfactor_core.alignment import align_to_symmetry_plane  # noqa: E402
from symfactor_core.asymmetry import asymmetry_map  # noqa: E402
from symfactor_core.correspondence import ShapePrior, morph_template, surface_distance  # noqa: E402
from symfactor_core.correspondence.surface import SurfaceQuery  # noqa: E402
from symfactor_core.datasets import load_dataset  # noqa: E402
from symfactor_core.geometry import face_normals, similarity_fit, vertex_normals  # noqa: E402
from symfactor_core.perturb import normal_bump_field, occipital_flattening  # noqa: E402
from symfactor_core.synthetic import generate_ict_population, make_raw_scan  # noqa: E402
from symfactor_core.topology import REFLECT  # noqa: E402

PRIOR_SEED = 777
PRIOR_SUBJECTS = 200
LANDMARK_NOISE_MM = 1.5
FLATTENING_MM = 10.0

#: method name -> morph_template keywords ("prior" True: with the shape prior)
#: the defaults before issue 16: antisymmetric stiffness 3 and ridge 0.02, no off-model field;
#: with a prior, 20 iterations of its fit, then the template's schedule and landmark weights
BEFORE = dict(asym_stiffness=3.0, asym_ridge=0.02, prior_field_stiffness=0.0)
PRIOR_BEFORE = dict(BEFORE, prior_iterations=20, prior_stiffness=None)
METHODS: dict[str, dict] = {
    "template": {},
    "template-before": BEFORE,
    "template-plain": dict(symmetric=False),
    "prior": dict(prior=True),
    "prior-before": dict(prior=True, **PRIOR_BEFORE),
    "prior-no-field": dict(prior=True, prior_field_stiffness=0.0),
    # the free off-model field of the joint solve without the floor's test (the default before it)
    "prior-free-field": dict(prior=True, prior_field_floor_mm=0.0),
    # the NICP after the prior's fit in one step, at 0.5 (the default is 0.5, 0.2)
    "prior-one-step": dict(prior=True, prior_stiffness=(0.5,)),
}

_STATE: dict = {}


def _prior() -> ShapePrior:
    from symfactor_core.pipeline import build_model

    if "prior" not in _STATE:
        head = load_dataset("ict_head")
        train = generate_ict_population(PRIOR_SUBJECTS, seed=PRIOR_SEED)
        model = build_model(train.vertices, head.topology, faces=head.faces).model
        _STATE["prior"] = ShapePrior.from_model(model)
    return _STATE["prior"]


def make_case(condition: str, k: int, seed: int, max_edge: float) -> dict:
    """The test head ``k`` of a condition ("0", "2", "5", "10" mm off the model or "flat")."""
    head = load_dataset("ict_head")
    pop = generate_ict_population(k + 1, seed=seed, pose=False)
    base = pop.vertices[k].astype(np.float64)
    rng = np.random.default_rng([seed, k, 16])
    flat = None
    if condition == "flat":
        flat = occipital_flattening(base, head.faces, FLATTENING_MM, side="right")
        true = base + flat
    else:
        true = base + normal_bump_field(base, head.faces, float(condition), rng)
    scan = make_raw_scan(true, head.faces, seed=rng, max_edge_mm=max_edge, noise_mm=0.2,
                         landmarks=head.landmarks, landmark_noise_mm=LANDMARK_NOISE_MM)
    return dict(condition=condition, k=k, base=base, flat=flat, scan=scan)


def depth_below(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed depth of points below a surface, (P,) mm: positive inside (against the normal).

    Measured to the closest point of the surface, so a vertex that slid along the dent still
    reports how deep the dent is where it lies.
    """
    cp, _, face = SurfaceQuery(vertices, faces).closest(points)
    n = face_normals(vertices, faces)[face]
    return -np.sum((points - cp) * n, axis=1)


def asymmetry_parts(x: np.ndarray, truth: np.ndarray, faces: np.ndarray, top) -> dict:
    """The asymmetry's part along the surface normal and its tangential part, fit against truth.

    Each head is put in its own symmetry frame; the asymmetry vector of vertex i is
    ``(x_i - x*_i) / 2`` (its length is ``asymmetry_map``). Its component along the true head's
    normal is what the surface shows; the tangential part is where the vertex lies along the
    surface, which the surface does not pin. Returns the mean of each (mm, fit and truth) and the
    fit's bias in % of the truth's.
    """
    def parts(v: np.ndarray) -> np.ndarray:
        al = align_to_symmetry_plane(v, top)[0]
        return al, 0.5 * (al - al[top.mirror] * REFLECT)

    ta, at = parts(truth)
    _, ax = parts(x)
    n = vertex_normals(ta, faces)
    out = {}
    for name, a in (("fit", ax), ("true", at)):
        an = np.sum(a * n, axis=1)
        out[f"normal_{name}"] = float(np.mean(np.abs(an)))
        out[f"tangent_{name}"] = float(np.mean(np.linalg.norm(a - an[:, None] * n, axis=1)))
    for part in ("normal", "tangent"):
        out[f"{part}_bias_pct"] = float(100 * (out[f"{part}_fit"] / out[f"{part}_true"] - 1))
    return out


def metrics(x: np.ndarray, case: dict, seconds: float) -> dict:
    head = load_dataset("ict_head")
    top, scan = head.topology, case["scan"]
    truth = scan.true_vertices
    e = x - truth
    n = vertex_normals(truth, head.faces)
    en = np.sum(e * n, axis=1)
    et = np.linalg.norm(e - en[:, None] * n, axis=1)
    err = np.linalg.norm(e, axis=1)
    a_fit = asymmetry_map(x, top)
    a_true = asymmetry_map(truth, top)
    out = {
        "s": seconds, "med": float(np.median(err)), "p95": float(np.percentile(err, 95)),
        "normal_med": float(np.median(np.abs(en))), "tangent_med": float(np.median(et)),
        "surf_med": float(np.median(surface_distance(x, scan.vertices, scan.faces))),
        "asym_err_med": float(np.median(np.abs(a_fit - a_true))),
        "asym_err_p95": float(np.percentile(np.abs(a_fit - a_true), 95)),
        "asym_true": float(a_true.mean()), "asym_fit": float(a_fit.mean()),
        "bias": float(a_fit.mean() - a_true.mean()),
        "bias_pct": float(100 * (a_fit.mean() - a_true.mean()) / a_true.mean()),
    }
    out.update(asymmetry_parts(x, truth, head.faces, top))
    if case["flat"] is not None:
        depth = np.linalg.norm(case["flat"], axis=1)
        patch = depth > 2.0
        base = case["base"]
        x_c = (x - scan.translation) @ scan.rotation  # back to the head's own frame
        t_c = (truth - scan.translation) @ scan.rotation
        out["recovered_pct"] = float(100 * depth_below(x_c[patch], base, head.faces).sum()
                                     / depth_below(t_c[patch], base, head.faces).sum())
        both = patch | patch[top.mirror]
        out["patch_map_pct"] = float(100 * a_fit[both].mean() / a_true[both].mean())
    return out


def run_ours(case: dict, kw: dict) -> np.ndarray:
    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    kw = dict(kw)
    if kw.pop("prior", False):
        kw["shape_prior"] = _prior()
    scan = case["scan"]
    return morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                          head.landmarks, scan.landmarks, **kw).vertices


def run_trimesh(case: dict) -> np.ndarray:
    import trimesh
    from trimesh.registration import nricp_amberg

    head = load_dataset("ict_head")
    template = head.topology.symmetric_part(head.vertices)
    scan = case["scan"]
    s, r, t = similarity_fit(template[head.landmarks], scan.landmarks)
    src = trimesh.Trimesh(s * template @ r.T + t, head.faces, process=False)
    tgt = trimesh.Trimesh(scan.vertices, scan.faces, process=False)
    return np.asarray(nricp_amberg(src, tgt, source_landmarks=head.landmarks, target_positions=scan.landmarks))


def job(args: tuple) -> list[tuple]:
    condition, k, seed, max_edge, methods, trimesh_too = args
    case = make_case(condition, k, seed, max_edge)
    rows = []
    todo = [(m, METHODS[m]) for m in methods] + ([("trimesh", None)] if trimesh_too else [])
    for name, kw in todo:
        t0 = time.perf_counter()
        x = run_trimesh(case) if kw is None else run_ours(case, kw)
        m = metrics(x, case, time.perf_counter() - t0)
        rows.append((condition, k, name, m))
        print(f"  {condition:>4s} scan {k} {name:16s} " + " ".join(f"{a} {v:.3f}" for a, v in m.items()), flush=True)
    return rows


def table(rows: list[tuple]) -> str:
    lines = ["| off-model | method | scans | median | p95 | normal med | sideways med | surface med "
             "| asym err med / p95 | mean asym bias (true mean) | recovered | s/scan |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    conds = list(dict.fromkeys(r[0] for r in rows))
    for c in conds:
        for name in dict.fromkeys(r[2] for r in rows if r[0] == c):
            ms = [r[3] for r in rows if r[0] == c and r[2] == name]
            a = {key: float(np.mean([m[key] for m in ms])) for key in ms[0]}
            label = "10 mm flattening" if c == "flat" else f"{c} mm"
            rec = f"{a['recovered_pct']:.0f} % (map {a['patch_map_pct']:.0f} %)" if "recovered_pct" in a else ""
            lines.append(
                f"| {label} | {name} | {len(ms)} | {a['med']:.2f} | {a['p95']:.2f} | {a['normal_med']:.3f} "
                f"| {a['tangent_med']:.2f} | {a['surf_med']:.3f} | {a['asym_err_med']:.2f} / {a['asym_err_p95']:.2f} "
                f"| {a['bias']:+.3f} ({a['bias_pct']:+.1f} %; {a['asym_true']:.2f}) | {rec} | {a['s']:.1f} |")
    return "\n".join(lines)


def oracle(scans: int, seed: int, max_edge: float) -> None:
    """What the surface cannot say: the issue's measure on two parameterisations of one surface.

    For each true head, in its own symmetry frame, the tangential part of its asymmetry vectors
    on the cranial vault (parietal, occiput, temporal regions, with a 15 mm Gaussian fall-off
    outside them, none near a landmark; the landmarks do not move) is removed (-1) or doubled (+1), and
    every vertex is put back on the head's surface (its closest point). The scan of either head
    is the same surface (printed: how far the original vertices are from the new mesh's surface,
    p99 and max over the vault), with the same landmarks; the mean asymmetry, the issue's
    measure, is not. A method that sees only the scan returns one answer for both.
    """
    from symfactor_core.clinical.regions import load_regions

    head = load_dataset("ict_head")
    top, f = head.topology, head.faces
    reg = load_regions()
    vault = reg.mask("parietal") | reg.mask("occiput") | reg.mask("temporal")
    print("| off-model | scan | true mean (mm) | tangential part removed | doubled "
          "| surface moved on the vault p99 / max (mm) | slide median (mm) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for cond in ("0", "2", "5", "10"):
        for k in range(scans):
            scan = make_case(cond, k, seed, max_edge)["scan"]
            v = align_to_symmetry_plane((scan.true_vertices - scan.translation) @ scan.rotation, top)[0]
            n = vertex_normals(v, f)
            a = 0.5 * (v - v[top.mirror] * REFLECT)
            tangential = a - np.sum(a * n, axis=1)[:, None] * n
            w = np.exp(-0.5 * (cKDTree(v[vault]).query(v)[0] / 15.0) ** 2)
            # and nothing within about 15 mm of a landmark moves (the jaw-line landmarks reach the vault)
            w *= 1.0 - np.exp(-0.5 * (cKDTree(v[head.landmarks]).query(v)[0] / 10.0) ** 2)
            w[head.landmarks] = 0.0
            q = SurfaceQuery(v, f)
            mean0 = float(asymmetry_map(v, top).mean())
            cells, moved, slide = [], [], []
            for sign in (-1.0, 1.0):
                vp = q.closest(v + sign * tangential * w[:, None])[0]
                cells.append(f"{100 * (float(asymmetry_map(vp, top).mean()) / mean0 - 1):+.1f} %")
                sd = surface_distance(v[vault], vp, f)
                moved.append(f"{np.percentile(sd, 99):.2f} / {sd.max():.2f}")
                slide.append(float(np.median(np.linalg.norm(vp - v, axis=1)[vault])))
                assert np.abs(vp[head.landmarks] - v[head.landmarks]).max() < 1e-6  # the landmarks stay
            print(f"| {cond} mm | {k} | {mean0:.2f} | {cells[0]} | {cells[1]} | {'; '.join(moved)} | {np.mean(slide):.2f} |",
                  flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", type=int, default=3, help="scans per condition")
    ap.add_argument("--levels", default="0,2,5,10", help="mm off the model (area-weighted RMS of the bumps)")
    ap.add_argument("--no-flattening", action="store_true")
    ap.add_argument("--methods", default="template,template-before,prior,prior-before,prior-no-field")
    ap.add_argument("--trimesh", type=int, default=0, help="scans per condition also fitted by trimesh nricp_amberg")
    ap.add_argument("--seed", type=int, default=4242, help="draw of the test heads (the prior's is 777)")
    ap.add_argument("--max-edge", type=float, default=3.0, help="mm; 3.0 gives about 60k scan vertices")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", help="write the per-scan rows here")
    ap.add_argument("--oracle", action="store_true",
                    help="only the measure on two parameterisations of one surface (what a template alone cannot know)")
    args = ap.parse_args(argv)
    if args.oracle:
        oracle(args.scans, args.seed, args.max_edge)
        return 0
    methods = [m for m in args.methods.split(",") if m]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        ap.error(f"unknown methods {unknown}; choose from {sorted(METHODS)}")
    conds = [c for c in args.levels.split(",") if c] + ([] if args.no_flattening else ["flat"])
    jobs = [(c, k, args.seed, args.max_edge, methods, k < args.trimesh) for c in conds for k in range(args.scans)]
    t0 = time.perf_counter()
    rows: list[tuple] = []
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            for r in ex.map(job, jobs):
                rows += r
    else:
        for j in jobs:
            rows += job(j)
    print()
    print(table(rows))
    print(f"\n{time.perf_counter() - t0:.0f} s; command: python bench/bench_asymmetry.py "
          + " ".join(sys.argv[1:] if argv is None else argv))
    if args.json:
        Path(args.json).write_text(json.dumps([dict(condition=c, k=k, method=n, **m) for c, k, n, m in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
