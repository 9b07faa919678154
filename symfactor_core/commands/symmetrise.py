"""``symfactor symmetrise``: align meshes to their symmetry plane and symmetrise them."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ._common import add_template_arguments, load_scans


def add_parser(sub) -> None:
    p = sub.add_parser(
        "symmetrise",
        help="write each mesh aligned to x = 0 and exactly symmetric",
        description=(
            "Find each mesh's symmetry plane (§5.2), move it onto x = 0 (+x = subject's left) "
            "and symmetrise it (§5.3). The output keeps the input's vertex order and faces. "
            "OUT is a file for one input and a folder for several."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="IN", help="mesh files or folders")
    add_template_arguments(p)
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output file or folder")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..alignment import align_to_symmetry_plane
    from ..errors import MeshInputError
    from ..io import MESH_EXTENSIONS, write_mesh
    from ..symmetrise import Symmetriser

    meshes, template = load_scans(args.inputs, args.template, args.pairs)
    out = Path(args.output)
    if len(meshes) == 1 and not out.is_dir():
        targets = [out]
    else:
        if out.exists() and not out.is_dir():
            raise MeshInputError(f"is a file, but {len(meshes)} inputs need an output folder", out)
        if out.suffix.lower() in MESH_EXTENSIONS:
            raise MeshInputError(
                f"looks like a mesh file name, but {len(meshes)} inputs need an output folder", out
            )
        out.mkdir(parents=True, exist_ok=True)
        suffix = lambda m: m.path.suffix if m.path is not None and m.path.suffix else ".ply"
        targets = [out / f"{(m.path.stem if m.path else f'mesh_{k:04d}')}_sym{suffix(m)}"
                   for k, m in enumerate(meshes)]
    inputs = {m.path.resolve() for m in meshes if m.path is not None}
    for t in targets:
        if t.resolve() in inputs:
            raise MeshInputError("refusing to overwrite an input file; choose another output", t)
        if t.exists() and not args.overwrite:
            raise MeshInputError("the output file exists; pass --overwrite to replace it", t)
    kw = {} if args.weight is None else {"weight": args.weight}
    symmetriser = Symmetriser(template.topology, method=args.symmetrisation, faces=template.faces, **kw)
    for mesh, target in tqdm(list(zip(meshes, targets)), desc="symmetrise", unit="mesh",
                             disable=args.quiet or len(meshes) == 1):
        aligned, plane, _ = align_to_symmetry_plane(mesh.vertices, template.topology)
        sym = symmetriser.symmetrise(aligned)
        faces = mesh.faces if mesh.faces is not None and len(mesh.faces) else template.faces
        write_mesh(target, sym, faces, overwrite=args.overwrite)
        d = np.linalg.norm(sym - aligned, axis=1)
        name = mesh.path.name if mesh.path is not None else "mesh"
        print(
            f"{name}: plane normal ({plane.normal[0]:+.4f}, {plane.normal[1]:+.4f}, "
            f"{plane.normal[2]:+.4f}), offset {plane.offset:+.2f} mm; change mean {d.mean():.3f} mm, "
            f"max {d.max():.3f} mm -> {target}"
        )
    return 0
