"""``symfactor demo``: build a model on the embedded data, write it with a summary, show it."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..alignment import align_to_symmetry_plane
from ..extensions import extension_function
from ..files import atomic_write, remove_stale_temporaries
from ..io import write_mesh
from ..modelfile import save_model
from ..pipeline import build_model
from ..symmetrise import DEFAULT_METHOD, METHOD_LABELS, METHODS
from ..synthetic import generate_ict_population
from ._common import StageBars
from ._outputs import prepare_output_folder
from .build import build_metadata


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="build a model on the embedded ict_head data and show or render it",
        description=(
            "Generate a seeded population from the shipped ICT-FaceKit head (random identity, "
            "asymmetry and pose, with known ground truth), run the whole pipeline, and write "
            "DIR/model.npz, DIR/summary.md and example meshes. Then open the viewer when a "
            "display exists, or write the standard views as PNG files."
        ),
    )
    p.add_argument("-o", "--output", default="symfactor-demo", metavar="DIR",
                   help="folder for the outputs (default ./symfactor-demo; its demo files are replaced)")
    p.add_argument("--subjects", type=int, default=200, help="population size (paper: 1212; default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--symmetrisation", choices=METHODS, default=DEFAULT_METHOD,
                   help="§5.3 operator: " + "; ".join(METHOD_LABELS[m] for m in METHODS))
    p.add_argument("--noise", type=float, default=0.0, metavar="MM", help="per-vertex noise SD, mm")
    p.add_argument("--no-view", action="store_true", help="do not open the viewer or render views")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    prepare_output_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    pop = generate_ict_population(args.subjects, seed=args.seed, noise_mm=args.noise)
    bars = StageBars(args.quiet)
    result = build_model(pop.vertices, pop.topology, faces=pop.faces, progress=bars,
                         symmetrisation=args.symmetrisation)
    bars.close()
    model = result.model
    meta = {"demo": True, "seed": args.seed, "noise_mm": args.noise, **build_metadata(result, "ict_head")}
    model_path = out / "model.npz"
    save_model(model_path, model, overwrite=True, metadata=meta)
    for name in ("gpa_pca", "sgpa_pca"):
        save_model(out / f"model.{name}.npz", getattr(result, name), overwrite=True,
                   metadata={**meta, "baseline": name})
    for k in range(min(3, result.n_subjects)):
        write_mesh(out / f"subject_{k:04d}.ply", pop.vertices[k], pop.faces, overwrite=True)
        write_mesh(out / f"subject_{k:04d}_sym.ply", result.symmetrised[k], pop.faces, overwrite=True)

    # Ground truth. The asymmetry map (per-vertex distance between a mesh and its
    # symmetrised self) does not depend on pose, so it can be compared with the generator's
    # directly: against the asymmetry relative to each subject's best-fit plane (§5.2, what
    # the pipeline recovers) and against the generator's own antisymmetric modes, part of
    # which (for example a sideways head-neck tilt) a plane fit takes as a tilt of the plane.
    est_map = np.linalg.norm(result.aligned - result.symmetrised, axis=2)
    plane_map = np.empty_like(est_map)
    for k in range(result.n_subjects):
        canon, _, _ = align_to_symmetry_plane(pop.canonical[k], pop.topology)
        plane_map[k] = np.linalg.norm(pop.topology.asymmetric_part(canon), axis=1)
    gen_map = np.linalg.norm(pop.asymmetric, axis=2)
    err_plane = np.abs(est_map - plane_map)
    err_gen = np.abs(est_map - gen_map)
    # full-space variances (mm^2 over the whole 3N-vector): variance_sym_ is in the reduced space,
    # where a pair's coordinates count once, not twice, which halved the symmetric share
    vs, va = model.variance_full_[:model.n_sym_], model.variance_full_[model.n_sym_:]
    tot = vs.sum() + va.sum()
    lines = [
        "# symfactor demo",
        "",
        f"- subjects: {result.n_subjects} generated from `ict_head` (seed {args.seed}, noise {args.noise} mm, "
        "random pose up to 30 deg / 50 mm)",
        f"- vertices: {pop.topology.n_vertices} ({pop.topology.n_pairs} pairs + {pop.topology.n_midline} midline)",
        f"- symmetrisation: {result.config.symmetrisation}; time per stage (s): "
        + ", ".join(f"{k} {v:.2f}" for k, v in result.timings.items()),
        f"- symmetric modes: {vs.size}, asymmetric modes: {va.size}",
        f"- share of variance that is asymmetric: {100 * va.sum() / tot:.1f} %",
        f"- asymmetry map (mm from each mesh to its symmetrised self): mean {est_map.mean():.3f} mm, "
        f"max {est_map.max():.3f} mm",
        f"- its error against the ground truth relative to the best-fit plane: mean {err_plane.mean():.2g} mm, "
        f"max {err_plane.max():.2g} mm; against the generator's antisymmetric modes: mean "
        f"{err_gen.mean():.3f} mm, max {err_gen.max():.3f} mm",
        "",
        "| mode | symmetric SD, whole mesh (mm) | symmetric % | asymmetric SD, whole mesh (mm) | asymmetric % |",
        "|---:|---:|---:|---:|---:|",
    ]
    for i in range(min(10, max(vs.size, va.size))):
        s = f"{np.sqrt(vs[i]):.3f} | {100 * vs[i] / vs.sum():.1f}" if i < vs.size else " | "
        a = f"{np.sqrt(va[i]):.3f} | {100 * va[i] / va.sum():.1f}" if i < va.size else " | "
        lines.append(f"| {i} | {s} | {a} |")
    n_v = pop.topology.n_vertices
    lines += ["", "SD is the square root of the mode's variance: the length of the whole 3N-vector of a 1 SD "
              f"displacement (mm); divide by sqrt(N) = {np.sqrt(n_v):.1f} for the RMS per vertex "
              "(symfactor info prints both).", ""]
    text = "\n".join(lines)
    atomic_write(out / "summary.md", lambda tmp: Path(tmp).write_text(text, encoding="utf-8"),
                 overwrite=True, what="summary")
    print("\n".join(lines[2:10]))
    print(f"wrote {model_path}, {out / 'summary.md'}, baseline models and example meshes in {out}/")
    if args.no_view:
        return 0
    demo_view = extension_function("demo_view")  # the app's, when installed (symfactor_core.extensions)
    if demo_view is None:
        print("the viewer is not installed (pip install -e '.[app]'); skipping the views")
        return 0
    return int(demo_view(model_path, out) or 0)
