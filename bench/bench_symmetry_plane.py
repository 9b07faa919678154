"""Symmetry-plane error against the true plane: midpoints, eq3, robust (issue 13, item 2).

Heads: ICT, generated symmetric shape + a shared directional asymmetry (one draw of the
generator's antisymmetric weights) + fluctuating asymmetry per head (another draw per head) +
a 10 mm one-sided occipital flattening, in random poses (up to 30 degrees about each axis,
50 mm). Five populations (five DA draws) of 20 heads. The true plane is the canonical x = 0.

    python3 bench/bench_symmetry_plane.py                 # the three fits, and the raw scans
    python3 bench/bench_symmetry_plane.py --variants      # robust weightings, on 3 x 100 heads
    python3 bench/bench_symmetry_plane.py --rigid-free    # what the error is made of: the truth itself
    python3 bench/bench_symmetry_plane.py --pyclarcs      # against pyclarcs (pip install pyclarcs)

``--rigid-free``: the same three populations of 100, read against a truth every estimator can be
held to. The generator's asymmetric parts (DA and FA) contain a rigid part of their own (a turn
of the whole head against its mirror image, e.g. the head-neck tilt), so no fit of the head's
shape can say that x = 0 is the plane; the rigid part (translation along x, rotations about y
and z, fitted by least squares over the vertices of the head's symmetric part) is removed from
the asymmetry, and the flattening is planted after, so x = 0 is then the plane about which the
head's own asymmetry has no rigid part, with the deformity on top. Printed for each fit: that
error, the error on the generator's heads (as the main table), the error with DA alone (no FA,
no flattening: the DA draw's own rigid part), and on symmetric heads with only a 10 and a 20 mm
flattening (the deformity's own pull).

Measured (2026-12-18): midpoints median 0.801 max 2.359 degrees; eq3 0.576 / 1.872; robust
(Welsch c = 1.5, lever exponent 0.25, the default since 2026-12-18) 0.296 / 0.646; about 1, 1
and 10 ms per head (one head per call; 1212 heads at once: BENCHMARKS.md). The robust fit before
(Tukey c = 3, no lever factor) gave 0.304 / 0.690 here. ``--variants`` also evaluates two other
populations of 100 heads (DA seeds 2100-2104 and 2200-2204, not used to choose the default on
the second): Welsch 1.5 + lever 0.25 gives 0.376 / 1.131 and 0.337 / 0.917 there against
0.386 / 1.165 and 0.358 / 0.969 for Tukey c = 3, so the 0.3 degree median of issue 13 is met on
this population and not on the two others by any weighting tried (BENCHMARKS.md, "Symmetry
plane").

Raw scans (``scan_plane.fit_scan_symmetry_plane``, no correspondence): three ~100k-vertex scans
(``make_raw_scan``, 2.3 mm edges, 0.2 mm noise, 3 holes, random pose) of symmetric heads with a
10 mm one-sided flattening: error 0.0015-0.012 degrees, 1.0-1.3 s per scan (2026-12-18: nine
starting planes instead of three, a Tukey-weighted refinement after the trim, the KD-tree queried
on both cores; 0.84 s quiet with three starts and the trim alone).
On heads with the generator's fluctuating asymmetry (20k-vertex scans) the scan plane is
0.3-2.4 degrees from x = 0, but has a lower trimmed mirror residual there than x = 0 itself
(e.g. 0.64 against 1.37 mm): the generated asymmetry (which includes a head-neck tilt) makes the
surface's own best mirror plane differ from the canonical one, so x = 0 is not a truth a
correspondence-free method can be held to on those heads. ``--pyclarcs``: BENCHMARKS.md.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from symfactor_core.alignment import fit_symmetry_plane, robust_plane
from symfactor_core.datasets import load_dataset
from symfactor_core.perturb import occipital_flattening
from symfactor_core.scan_plane import fit_scan_symmetry_plane
from symfactor_core.synthetic import generate_ict_population, make_raw_scan, random_rotations

METHODS = ("midpoints", "eq3", "robust")


def heads(n: int, seeds: tuple[int, int, int], deform_mm: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """(n, N, 3) posed heads and their true plane normals (n, 3)."""
    head = load_dataset("ict_head")
    pop = generate_ict_population(n, seed=seeds[0], pose=False)
    da = generate_ict_population(1, seed=seeds[1], sym_scale=0.0, pose=False).asymmetric[0]
    rng = np.random.default_rng(seeds[2])
    rots = random_rotations(n, rng, 30.0)
    out = []
    for k in range(n):
        c = pop.symmetric[k] + pop.asymmetric[k] + da
        c = c + occipital_flattening(c, head.faces, deform_mm, side="right")
        out.append(c @ rots[k].T + rng.uniform(-50, 50, 3))
    return np.array(out), rots[:, :, 0]


#: robust weightings of --variants: (rho, c, lever exponent)
VARIANTS = [("tukey", 3.0, 0.0), ("tukey", 2.5, 0.0), ("tukey", 3.5, 0.0), ("tukey", 3.0, 0.25),
            ("welsch", 1.25, 0.0), ("welsch", 1.5, 0.0), ("welsch", 1.75, 0.0), ("welsch", 1.5, 0.25),
            ("welsch", 1.5, 0.5)]


def variants() -> None:
    """Median / max error of each robust weighting on three populations of 100 heads."""
    topo = load_dataset("ict_head").topology
    sets = {"bench": 1000, "other": 1100, "third": 1200}
    data = {name: [heads(20, (s + j, s + 1000 + j, s + 2000 + j)) for j in range(5)] for name, s in sets.items()}
    print("| rho | c | lever | " + " | ".join(f"{n} median / max (deg)" for n in sets) + " |")
    print("|---|---:|---:|" + "---:|" * len(sets))
    for rho, c, lever in VARIANTS:
        cells = []
        for name in sets:
            e = np.array([np.degrees(np.arccos(min(1.0, abs(robust_plane(h, topo, c=c, rho=rho, lever=lever)[0] @ t))))
                          for hs, normals in data[name] for h, t in zip(hs, normals)])
            cells.append(f"{np.median(e):.3f} / {e.max():.3f}")
        print(f"| {rho} | {c:g} | {lever:g} | " + " | ".join(cells) + " |", flush=True)


def without_rigid_part(a: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Antisymmetric displacement ``a`` (N, 3) minus its least-squares rigid part on ``sym`` (N, 3):
    the translation along x and the rotations about y and z (the motions that move the plane)."""
    c = sym - sym.mean(axis=0)
    zero = np.zeros(len(c))
    motions = np.stack([np.stack([np.ones(len(c)), zero, zero], 1),
                        np.stack([c[:, 2], zero, -c[:, 0]], 1),      # about y
                        np.stack([-c[:, 1], c[:, 0], zero], 1)])     # about z
    coef = np.linalg.lstsq(motions.reshape(3, -1).T, a.reshape(-1), rcond=None)[0]
    return a - np.tensordot(coef, motions, 1)


def rigid_free() -> None:
    """Errors against x = 0 with and without the rigid part of the generated asymmetry."""
    head = load_dataset("ict_head")
    topo = head.topology

    def err(c: np.ndarray, m: str) -> float:
        n = fit_symmetry_plane(c, topo, method=m).normal
        return float(np.degrees(np.arccos(min(1.0, abs(n[0]) / np.linalg.norm(n)))))

    rows = ("rigid part removed (DA + FA + 10 mm flattening)", "generator's heads (DA + FA + 10 mm flattening)",
            "DA alone", "symmetric + 10 mm flattening", "symmetric + 20 mm flattening")
    print("| heads | population | " + " | ".join(f"{m} median / max (deg)" for m in METHODS) + " |")
    print("|---|---|" + "---:|" * len(METHODS))
    for name, s in {"bench": 1000, "other": 1100, "third": 1200}.items():
        errs: dict[tuple[str, str], list[float]] = {(r, m): [] for r in rows for m in METHODS}
        for j in range(5):
            pop = generate_ict_population(20, seed=s + j, pose=False)
            da = generate_ict_population(1, seed=s + 1000 + j, sym_scale=0.0, pose=False).asymmetric[0]
            for k in range(20):
                sym = pop.symmetric[k]
                a = pop.asymmetric[k] + da
                heads_k = {rows[0]: sym + without_rigid_part(a, sym), rows[1]: sym + a, rows[2]: sym + da,
                           rows[3]: sym, rows[4]: sym}
                for r, c in heads_k.items():
                    if r != rows[2]:
                        c = c + occipital_flattening(c, head.faces, 20.0 if r == rows[4] else 10.0, side="right")
                    for m in METHODS:
                        errs[(r, m)].append(err(c, m))
        for r in rows:
            cells = " | ".join(f"{np.median(errs[(r, m)]):.3f} / {np.max(errs[(r, m)]):.3f}" for m in METHODS)
            print(f"| {r} | {name} | {cells} |", flush=True)


def against_pyclarcs(per_draw: int = 2) -> None:
    """Ours against pyclarcs (Combes et al., no correspondence) on the three populations.

    pyclarcs is not a dependency (``pip install pyclarcs``; it needs numba); its full symmetry
    pipeline as its README gives it (principal-axis start, coarse search, EM-ICP, EM-ICP with
    symmetric correspondences) runs on each head's vertices. ``per_draw`` heads of each of the
    five DA draws of a population; with and without the 10 mm flattening.
    """
    from pyclarcs.coarse import coarse_symmetry  # type: ignore[import-not-found]
    from pyclarcs.fine import em_icp_sym, em_icp_sym_corres  # type: ignore[import-not-found]
    from pyclarcs.principal_axes import best_principal_axis_plane  # type: ignore[import-not-found]

    head = load_dataset("ict_head")
    topo = head.topology

    def angle(n: np.ndarray, t: np.ndarray) -> float:
        return float(np.degrees(np.arccos(min(1.0, abs(n @ t) / np.linalg.norm(n)))))

    fits = {
        "pyclarcs": lambda h: em_icp_sym_corres(h, em_icp_sym(h, coarse_symmetry(h, best_principal_axis_plane(h)))).n,
        "robust (pairs)": lambda h: fit_symmetry_plane(h, topo, method="robust").normal,
        "eq3 (pairs)": lambda h: fit_symmetry_plane(h, topo, method="eq3").normal,
        "scan plane (no pairs)": lambda h: fit_scan_symmetry_plane(h, head.faces).plane.normal,
    }
    print("| heads | population | " + " | ".join(f"{m} median / max (deg)" for m in fits) + " |")
    print("|---|---|" + "---:|" * len(fits))
    for deform in (10.0, 0.0):
        for name, s in {"bench": 1000, "other": 1100, "third": 1200}.items():
            errs: dict[str, list[float]] = {m: [] for m in fits}
            secs = dict.fromkeys(fits, 0.0)
            for j in range(5):
                hs, normals = heads(20, (s + j, s + 1000 + j, s + 2000 + j), deform_mm=deform)
                for h, t in list(zip(hs, normals))[:per_draw]:
                    for m, fit in fits.items():
                        t0 = time.perf_counter()
                        errs[m].append(angle(fit(h), t))
                        secs[m] += time.perf_counter() - t0
            label = "DA + FA + 10 mm flattening" if deform else "DA + FA"
            cells = " | ".join(f"{np.median(e):.3f} / {np.max(e):.3f} ({secs[m] / len(e):.2g} s)" for m, e in errs.items())
            print(f"| {label} | {name} | {cells} |", flush=True)


def main() -> None:
    if "--variants" in sys.argv[1:]:
        variants()
        return
    if "--pyclarcs" in sys.argv[1:]:
        against_pyclarcs()
        return
    if "--rigid-free" in sys.argv[1:]:
        rigid_free()
        return
    topo = load_dataset("ict_head").topology
    errors: dict[str, list[float]] = {m: [] for m in METHODS}
    times: dict[str, float] = {m: 0.0 for m in METHODS}
    for j in range(5):
        hs, normals = heads(20, (1000 + j, 2000 + j, 3000 + j))
        for m in METHODS:
            t0 = time.perf_counter()
            for h, t in zip(hs, normals):
                n = fit_symmetry_plane(h, topo, method=m).normal
                errors[m].append(float(np.degrees(np.arccos(min(1.0, abs(n @ t))))))
            times[m] += time.perf_counter() - t0
    for m in METHODS:
        e = np.array(errors[m])
        print(f"{m:10s} median {np.median(e):.3f} deg  max {e.max():.3f} deg  {1000 * times[m] / e.size:.0f} ms/head")
    scans()


def scans() -> None:
    """Three ~100k-vertex raw scans of symmetric heads with a 10 mm one-sided flattening."""
    head = load_dataset("ict_head")
    pop = generate_ict_population(3, seed=77, pose=False)
    for k in range(3):
        c = pop.symmetric[k] + occipital_flattening(pop.symmetric[k], head.faces, 10.0)
        scan = make_raw_scan(c, head.faces, seed=90 + k, max_edge_mm=2.3, noise_mm=0.2)
        t0 = time.perf_counter()
        fit = fit_scan_symmetry_plane(scan.vertices, scan.faces)
        dt = time.perf_counter() - t0
        err = float(np.degrees(np.arccos(min(1.0, abs(fit.plane.normal @ (scan.rotation @ [1.0, 0, 0]))))))
        print(f"scan {scan.n_vertices} vertices: error {err:.4f} deg, {dt:.2f} s, {fit.n_iter} iterations")


if __name__ == "__main__":
    main()
