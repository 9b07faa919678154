"""``symfactor anova``: the Procrustes ANOVA of object symmetry, with replicates, as CSV or JSON.

Meshes in correspondence (repeated scans of a person are separate meshes); ``--replicates
CSV`` (``subject,individual,replicate``) or ``--individuals ID...`` say which meshes show the
same person. The table (SS, df, MS, F, parametric p and the permutation p, with the number of
permutations) is printed and written once in each convention: ours (``exact``, mm^2),
Morpho's (``procAOVsym``) and geomorph's (``bilat.symmetry``); see ``docs/anova.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from .. import __version__
from .._json import jsonable
from ..anova import COLUMNS, AnovaTable, ReplicateDesign, anova_table, design_for_meshes, read_replicate_table, replicate_design
from ..errors import MeshInputError
from ..store import DatasetStore
from ._common import add_template_arguments, expand_inputs, load_scans, single_store
from ._outputs import prepare_outputs, run_marker

#: Output formats, by the extension of ``-o``.
FORMATS = (".csv", ".json")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "anova",
        help="Procrustes ANOVA of object symmetry (individual, side, individual x side, measurement error)",
        description=(
            "Split the shape variation of meshes in correspondence into individual, side "
            "(directional asymmetry), individual x side (fluctuating asymmetry) and, with "
            "replicates, measurement error (Morpho procAOVsym / geomorph bilat.symmetry). Each "
            "row is reported with our degrees of freedom ('exact', mm^2) and in Morpho's and "
            "geomorph's conventions, with parametric p-values and permutation p-values by "
            "residual randomisation. Replicates: scan or digitise each person more than once and "
            "say which meshes belong together with --replicates or --individuals."
        ),
    )
    p.add_argument("meshes", nargs="+", metavar="MESH", help="mesh files or folders of mesh files")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--replicates", metavar="CSV",
                     help="CSV with a header 'subject,individual,replicate' and one line per mesh "
                     "(subject = the mesh's file name, with or without extension)")
    who.add_argument("--individuals", nargs="+", metavar="ID",
                     help="one individual id per mesh, in the order the meshes are read (folders: by file name)")
    p.add_argument("--scale", action="store_true",
                   help="remove scale in the GPA (Morpho's and geomorph's default); without it the analysis is in mm")
    p.add_argument("--tangent", choices=("none", "orp"), default="none",
                   help="'orp': project onto the tangent space at the mean (Morpho's orp=TRUE; needs --scale)")
    p.add_argument("--scaling", choices=("full", "partial"), default="full",
                   help="with --scale: full Procrustes (Morpho) or partial, every mesh at one size (geomorph)")
    p.add_argument("--permutations", type=int, default=999, metavar="B",
                   help="permutations for the residual-randomisation p-values (default 999, as geomorph; 0: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the permutations (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv|OUT.json", help="table to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output (never an input)")
    # no --symmetrisation / --weight: the ANOVA splits the meshes as they are, it symmetrises nothing
    add_template_arguments(p, symmetrisation=False,
                           quiet_help="accepted as by the other commands; the ANOVA draws no progress bars and "
                           "always prints its table")
    p.set_defaults(func=run)


def _format(v: object) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return f"{v:.6g}"
    return str(v)


def write_csv(path: str | Path, table: AnovaTable) -> None:
    """The rows of ``table`` as CSV (columns :data:`symfactor_core.anova.COLUMNS`, full precision)."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in table.rows():
            w.writerow(["" if isinstance(r[c], float) and math.isnan(r[c]) else repr(r[c])
                        if isinstance(r[c], float) else r[c] for c in COLUMNS])


def table_json(table: AnovaTable, names: list[str], individuals: list[str], replicates: list[str]) -> str:
    """The table, its settings and the design as JSON text (NaN written as null)."""
    doc = {"command": "symfactor anova", "version": __version__, "settings": table.settings,
           "design": [{"mesh": n, "individual": i, "replicate": r} for n, i, r in zip(names, individuals, replicates)],
           "rows": table.rows()}
    return json.dumps(jsonable(doc), indent=2, allow_nan=False)


def print_table(table: AnovaTable) -> None:
    """The table on stdout, one block per convention."""
    rows = table.rows()
    perms = table.settings.get("n_permutations", 0)
    print(f"Procrustes ANOVA of object symmetry: {table.n_meshes} meshes, "
          f"{table.settings['n_individuals']} individuals x {table.settings['n_replicates']} replicates; "
          f"GPA {'with' if table.scale else 'without'} scaling, tangent {table.tangent}; "
          + (f"p_perm from {perms} permutations (seed {table.settings['seed']})" if perms else "no permutations"))
    for conv in ("exact", "morpho", "geomorph"):
        sub = [r for r in rows if r["convention"] == conv]
        print(f"\n{conv} ({sub[0]['units']})")
        print(f"  {'effect':<18} {'SS':>12} {'df':>10} {'MS':>12} {'F':>10} {'p':>10} {'p_perm':>8}")
        for r in sub:
            print(f"  {r['effect']:<18} {_format(r['SS']):>12} {r['df']:>10} {_format(r['MS']):>12} "
                  f"{_format(r['F']):>10} {_format(r['p']):>10} {_format(r['p_perm']):>8}")


def store_design(paths: list[str], names: list[str]) -> ReplicateDesign | None:
    """The design recorded in a dataset store's metadata (columns ``individual`` and, optionally,
    ``replicate``, from ``symfactor dataset create --metadata CSV``), or None (one mesh per person).

    Only when ``paths`` is exactly one store; its subjects are read in row order, as ``names``.
    """
    store = single_store(paths)
    if store is None:
        return None
    meta = DatasetStore.open(store).metadata()
    if "individual" not in meta:
        if "replicate" in meta:
            raise MeshInputError("has a 'replicate' column but no 'individual' column; the ANOVA needs both to "
                                 "know which scans show the same person", store)
        return None
    def text(col: np.ndarray) -> list[str]:
        return [str(int(v)) if isinstance(v, float) and v.is_integer() else str(v) for v in col.tolist()]
    ind = text(meta["individual"])
    rep = text(meta["replicate"]) if "replicate" in meta else None
    if len(ind) != len(names):
        raise MeshInputError(f"metadata has {len(ind)} rows for {len(names)} subjects", store)
    return replicate_design(ind, rep)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.suffix.lower() not in FORMATS:
        raise MeshInputError("needs the extension .csv or .json (the format of the table)", out)
    if args.permutations < 0:
        raise MeshInputError(f"--permutations {args.permutations}: give 0 or more")
    if args.tangent == "orp" and not args.scale:  # the API's message names its arguments, not the flags
        raise MeshInputError("--tangent orp projects onto the shape sphere, which needs --scale (Morpho applies orp "
                             "only with CSinit=TRUE); add --scale, or use --tangent none for mm without scaling")
    extra = [Path(x) for x in (args.template, args.pairs, args.replicates) if x is not None and Path(x).is_file()]
    prepare_outputs([out], expand_inputs(args.meshes) + extra, args.overwrite, marker=(out.parent, out.name))
    meshes, template = load_scans(args.meshes, args.template, args.pairs)
    names = [m.path.name if m.path is not None else f"mesh_{k}" for k, m in enumerate(meshes)]
    design: ReplicateDesign | None
    if args.replicates is not None:
        design = design_for_meshes(read_replicate_table(args.replicates), names, args.replicates)
    elif args.individuals is not None:
        if len(args.individuals) != len(meshes):
            raise MeshInputError(f"--individuals gives {len(args.individuals)} ids for {len(meshes)} meshes; "
                                 "give one id per mesh, in the order the meshes are read")
        design = replicate_design(args.individuals)
    else:
        design = store_design(args.meshes, names)
    table = anova_table(np.stack([m.vertices for m in meshes]), template.topology, design, scale=args.scale,
                        tangent=args.tangent, scaling=args.scaling, permutations=args.permutations, seed=args.seed)
    individuals = list(design.individuals) if design is not None else names
    replicates = list(design.replicates) if design is not None else ["1"] * len(names)
    if out.suffix.lower() == ".json":
        text = table_json(table, names, individuals, replicates)

        def writer(p: Path) -> None:
            Path(p).write_text(text, encoding="utf-8")
    else:
        def writer(p: Path) -> None:
            write_csv(p, table)
    with run_marker(out.parent, out.name, [out], overwrite=args.overwrite) as record:
        record.write(out, writer)
    print_table(table)
    print(f"wrote {out}")
    return 0
