"""``symfactor build``: scans in correspondence -> a symmetry-factored model file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import StageBars, add_template_arguments, load_scans


def add_parser(sub) -> None:
    p = sub.add_parser(
        "build",
        help="build a symmetry-factored model from meshes in correspondence",
        description=(
            "Align every mesh to its symmetry plane, symmetrise it, run symmetry-aware GPA and "
            "fit the symmetric and asymmetric PCA models (paper §5.2-§5.5). The meshes must "
            "share the template's vertex order."
        ),
    )
    p.add_argument("scans", nargs="+", metavar="SCAN", help="mesh files or folders of mesh files")
    add_template_arguments(p)
    p.add_argument("--laplacian", choices=("per_mesh", "template"), default="per_mesh",
                   help="Laplacian of each mesh (exact) or of the template once (faster)")
    p.add_argument("--scale", action="store_true", help="also remove scale in (S)GPA")
    p.add_argument("--n-sym", type=int, default=None, help="symmetric modes to keep (default all)")
    p.add_argument("--n-asym", type=int, default=None, help="asymmetric modes to keep (default all)")
    p.add_argument("--baselines", action="store_true",
                   help="also write the GPA+PCA and SGPA+PCA baseline models beside the output")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.npz", help="model file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import MeshInputError
    from ..modelfile import save_model
    from ..pipeline import build_model

    out = Path(args.output)
    if out.exists() and not args.overwrite:
        raise MeshInputError("the output file exists; pass --overwrite to replace it", out)
    bars = StageBars(args.quiet)
    meshes, template = load_scans(args.scans, args.template, args.pairs)
    result = build_model(
        meshes, template.topology, faces=template.faces, progress=bars,
        template=template.vertices if args.laplacian == "template" else None,
        symmetrisation=args.symmetrisation, laplacian=args.laplacian, weight=args.weight,
        scale=args.scale, n_sym=args.n_sym, n_asym=args.n_asym, baselines=args.baselines,
    )
    bars.close()
    meta = {"template": template.name, "subjects": result.names, **result.config.as_dict()}
    save_model(out, result.model, overwrite=args.overwrite, metadata=meta)
    written = [out]
    if args.baselines:
        for name in ("gpa_pca", "sgpa_pca"):
            path = out.with_name(f"{out.stem}.{name}{out.suffix or '.npz'}")
            save_model(path, getattr(result, name), overwrite=args.overwrite, metadata={**meta, "baseline": name})
            written.append(path)
    m = result.model
    print(
        f"built a symmetry-factored model from {result.n_subjects} meshes "
        f"({m.components_sym_.shape[0]} symmetric + {m.components_asym_.shape[0]} asymmetric modes, "
        f"{args.symmetrisation} symmetrisation) in {sum(result.timings.values()):.1f} s"
    )
    for flag, asked, got, what in (("--n-sym", args.n_sym, m.n_sym_, "symmetric"),
                                   ("--n-asym", args.n_asym, m.n_asym_, "asymmetric")):
        if asked is not None and asked > got:
            print(f"note: {flag} {asked} asks for more {what} modes than {result.n_subjects} meshes "
                  f"give; kept all {got}", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    return 0
