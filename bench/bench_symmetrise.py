"""Benchmark of symmetrisation (§5.3) on ict_head at 11,248 vertices.

Prints its figures and the command that produced them. Sections (all by default except
``--literal`` and ``--lsqr``, which are slow):

``--timing``   per-mesh time of every method / Laplacian option / solver backend, and a
               breakdown of one exact per-mesh Laplacian solve.
``--factor``   factorisation options for the y, z normal matrix of one mesh.
``--weights``  drift and ||L d|| of the regularised method for several weights w.
``--literal N`` eq. (4)-(5) assembled literally (T of eq. 1 and Q of eq. 5 as sparse
               matrices, M = kron(L, I3)) and solved exactly (sparse LU of the augmented
               system [[I, Q], [Q^T, 0]]) on N subjects: speed ratio and max difference to
               ours after matching the translation convention.
``--lsqr K``   the literal system solved with scipy.sparse.linalg.lsqr, K iterations, on one
               subject: time and distance to the exact solution.

Subjects: neutral + sum_j c_j mode_j over the 100 identity modes, c ~ N(0, 1), seed 0
(the same recipe as synthetic.generate_ict_population without pose).

Usage: python bench/bench_symmetrise.py [--timing] [--factor] [--weights] [--literal 20] [--lsqr 2000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from symfactor_core import symmetrise as symmod  # noqa: E402
from symfactor_core.laplacian import cotangent_laplacian  # noqa: E402
from symfactor_core.symmetrise import Symmetriser  # noqa: E402
from symfactor_core.topology import SymmetricTopology  # noqa: E402


def load(n_subjects: int, seed: int = 0):
    with np.load(ROOT / "resources" / "data" / "ict_head.npz") as d:
        v0 = d["vertices"].astype(np.float64)
        faces = d["triangles"].astype(np.int64)
        top = SymmetricTopology.from_pairs(d["pairs"], len(v0), d["midline"])
        modes = d["identity_modes"].astype(np.float64)
    rng = np.random.default_rng(seed)
    coef = rng.standard_normal((n_subjects, modes.shape[0]))
    subjects = v0 + np.tensordot(coef, modes, 1)
    return subjects, faces, top


def best_of(fn, repeat: int = 3) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(d**2, axis=-1))))


def timing(k: int = 10) -> None:
    X, faces, top = load(k)
    print(f"\n## Per-mesh time, {k} meshes of {top.n_vertices} vertices (best of 3 runs of the stack)")
    print(f"{'method':<12} {'laplacian':<9} {'backend':<8} {'ms/mesh':>8} {'1212 meshes (s)':>16}")
    backends = ["cholmod", "scipy"] if symmod.HAVE_CHOLMOD else ["scipy"]
    rows = [("euclidean", "-", "-")]
    for method in ("laplacian", "regularised"):
        for lap in ("per_mesh", "template"):
            for b in backends:
                rows.append((method, lap, b))
    for method, lap, b in rows:
        kw = {} if method == "euclidean" else dict(faces=faces, laplacian=lap, template=X[0], backend=b)
        s = Symmetriser(top, method, **kw)
        t = best_of(lambda s=s: s.symmetrise_many(X)) / k
        print(f"{method:<12} {lap:<9} {b:<8} {1e3 * t:8.1f} {1212 * t:16.1f}")
    # breakdown of one exact per-mesh solve
    b = backends[0]
    s = Symmetriser(top, "laplacian", faces=faces, backend=b)
    v = X[1]
    t_l = best_of(lambda: s._mesh_L(v, "mesh"), 5)
    L = s._mesh_L(v, "mesh")
    t_f = best_of(lambda: s._factorise(L), 5)
    system = s._factorise(L)
    t_s = best_of(lambda: s._solve(system, L, v[None]), 5)
    t_e = best_of(lambda: top.expand(s._solve(system, L, v[None])[0]), 5) - t_s
    print(
        f"\nbreakdown (laplacian, per_mesh, {b}): cotangent L {1e3 * t_l:.1f} ms; normal matrices + "
        f"2 factorisations {1e3 * t_f:.1f} ms; right-hand sides + solves + null space "
        f"{1e3 * t_s:.1f} ms; expand {1e3 * max(t_e, 0):.1f} ms"
    )


def factor_options() -> None:
    X, faces, top = load(1)
    s = Symmetriser(top, "laplacian", faces=faces, backend="scipy")
    L = s._mesh_L(X[0], "mesh")
    By = (L @ s._Ty).tocsc()
    A = (By.T @ By).tocsc()
    keep = np.setdiff1d(np.arange(A.shape[0]), s._ground_y)
    Ag = A[keep][:, keep].tocsc()
    print(f"\n## Factorising the y, z normal matrix of one mesh ({Ag.shape[0]} unknowns, {Ag.nnz} non-zeros)")
    opts = {
        "scipy splu COLAMD (default)": lambda: spla.splu(Ag),
        "scipy splu MMD_AT_PLUS_A, symmetric mode": lambda: spla.splu(
            Ag, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
        ),
    }
    ones = sp.csc_matrix(np.ones((A.shape[0], 1)))
    bordered = sp.bmat([[A, ones], [ones.T, None]]).tocsc()
    opts["bordered [[A, 1], [1^T, 0]], splu COLAMD"] = lambda: spla.splu(bordered)
    if symmod.HAVE_CHOLMOD:
        from sksparse.cholmod import analyze, cholesky  # optional dependency (scikit-sparse)

        for mode in ("simplicial", "supernodal"):
            for order in ("amd", "metis"):
                opts[f"CHOLMOD {mode} {order}, analysis + numeric"] = (
                    lambda m=mode, o=order: cholesky(Ag, mode=m, ordering_method=o)
                )
                an = analyze(Ag, mode=mode, ordering_method=order)
                opts[f"CHOLMOD {mode} {order}, numeric only (analysis reused)"] = (
                    lambda an=an: an.cholesky(Ag)
                )
    for name, fn in opts.items():
        print(f"  {name:<58} {1e3 * best_of(fn, 3):8.1f} ms")


def weights(n: int = 3) -> None:
    X, faces, top = load(n)
    ws = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    names = ["0 (lapl.)"] + [f"{w:g}" for w in ws] + ["euclidean"]
    drift = np.zeros((n, len(names)))
    bend = np.zeros((n, len(names)))
    for i, v in enumerate(X):
        L = cotangent_laplacian(v, faces)
        outs = [Symmetriser(top, "laplacian", faces=faces).symmetrise(v)]
        outs += [Symmetriser(top, "regularised", faces=faces, weight=w).symmetrise(v) for w in ws]
        outs += [top.symmetric_part(v)]
        for j, out in enumerate(outs):
            drift[i, j] = rms(out - v)
            bend[i, j] = np.linalg.norm(L @ (out - v))
    gain = (bend[:, -1:] - bend) / (bend[:, -1:] - bend[:, :1])  # share of the Laplacian's gain
    print(f"\n## Regularised weight w, mean over subjects 0..{n - 1}")
    print(f"{'w':>10} {'drift rms (mm)':>15} {'||L d|| (mm)':>13} {'bending gain kept':>18}")
    for j, name in enumerate(names):
        print(f"{name:>10} {drift[:, j].mean():15.3f} {bend[:, j].mean():13.3f} {100 * gain[:, j].mean():17.0f}%")


def _literal_system(v, top, faces):
    order = top.order
    L = cotangent_laplacian(v, faces)
    Lp = L[order][:, order]
    M = symmod._paper_M(Lp)
    T = symmod._paper_T(top)
    m, s = top.n_pairs, top.n_midline
    mom = sp.hstack(
        [
            sp.kron(np.ones((1, m)), sp.csr_matrix(np.array([[0.0, 1, 0], [0, 0, 1]]))),
            sp.kron(np.ones((1, s)), sp.identity(2)),
        ]
    )
    Q = sp.vstack([M @ T, mom]).tocsc()
    rhs = np.r_[M @ v[order].reshape(-1), 0.0, 0.0]
    return Q, rhs, T, order


def _to_mesh(xs, T, order):
    full = (T @ xs).reshape(-1, 3)
    out = np.empty_like(full)
    out[order] = full
    return out


def literal(n: int) -> None:
    X, faces, top = load(n)
    # the printed index formula M_ij = L_{ceil(i/3),(j-1 mod N)+1} vs vec(LX) = M vec(X)
    L0 = cotangent_laplacian(X[0], faces)
    printed = symmod._paper_M(L0, literal_index_formula=True)
    err = np.abs(printed @ X[0].ravel() - (L0 @ X[0]).ravel()).max()
    print(f"\n## Literal eq. (4)-(5), {n} subjects")
    print(f"printed index formula for M: max |M vec(X) - vec(L X)| = {err:.3g} mm (it is not kron(L, I3));"
          " the literal solve uses M = kron(L, I3), which satisfies vec(LX) = M vec(X)")
    backends = ["cholmod", "scipy"] if symmod.HAVE_CHOLMOD else ["scipy"]
    sym = {b: Symmetriser(top, "laplacian", faces=faces, backend=b) for b in backends}
    t_lit, t_ours = 0.0, {b: 0.0 for b in backends}
    worst, worst_paper_conv = 0.0, 0.0
    for i in range(n):
        v = X[i]
        t = time.perf_counter()
        Q, rhs, T, order = _literal_system(v, top, faces)
        r, c = Q.shape
        K = sp.bmat([[sp.identity(r), Q], [Q.T, None]]).tocsc()
        sol = spla.splu(K).solve(np.r_[rhs, np.zeros(c)])
        lit = _to_mesh(sol[r:], T, order)
        t_lit += time.perf_counter() - t
        for b in backends:
            t = time.perf_counter()
            ours = sym[b].symmetrise(v)
            t_ours[b] += time.perf_counter() - t
        shift = (ours - lit).mean(0)  # the translation conventions differ by a y, z shift
        worst = max(worst, float(np.abs(ours - lit - shift).max()))
        worst_paper_conv = max(worst_paper_conv, abs(float(shift[0])))
    print(f"literal (augmented LU): {t_lit / n:.2f} s/mesh")
    for b in backends:
        print(f"ours ({b}): {1e3 * t_ours[b] / n:.1f} ms/mesh, speed ratio {t_lit / t_ours[b]:.0f}x")
    print(f"max |ours - literal| after matching the y, z translation: {worst:.3g} mm "
          f"(x shift {worst_paper_conv:.1e} mm)")


def lsqr(iters: int) -> None:
    X, faces, top = load(1)
    v = X[0]
    Q, rhs, T, order = _literal_system(v, top, faces)
    ours = Symmetriser(top, "laplacian", faces=faces).symmetrise(v)
    t = time.perf_counter()
    res = spla.lsqr(Q, rhs, atol=1e-12, btol=1e-12, iter_lim=iters)
    dt = time.perf_counter() - t
    lit = _to_mesh(res[0], T, order)
    d = ours - lit
    d -= d.mean(0)
    print(f"\n## LSQR on the literal system: {res[2]} iterations (stop reason {res[1]}), {dt:.1f} s; "
          f"distance to the exact solution: max {np.abs(d).max():.3g} mm, rms {rms(d):.3g} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timing", action="store_true")
    ap.add_argument("--factor", action="store_true")
    ap.add_argument("--weights", action="store_true")
    ap.add_argument("--literal", type=int, default=0, metavar="N")
    ap.add_argument("--lsqr", type=int, default=0, metavar="ITERS")
    args = ap.parse_args()
    if not (args.timing or args.factor or args.weights or args.literal or args.lsqr):
        args.timing = args.factor = args.weights = True
    print("command: python " + " ".join([str(Path(sys.argv[0]).relative_to(ROOT)
                                              if Path(sys.argv[0]).is_absolute() else sys.argv[0])]
                                         + sys.argv[1:]))
    print(f"scikit-sparse (CHOLMOD) available: {symmod.HAVE_CHOLMOD}")
    if args.timing:
        timing()
    if args.factor:
        factor_options()
    if args.weights:
        weights()
    if args.literal:
        literal(args.literal)
    if args.lsqr:
        lsqr(args.lsqr)


if __name__ == "__main__":
    main()
