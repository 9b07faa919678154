"""``symfactor info``: what a model file holds."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="summarise a model file (modes, variances, build settings)",
                       description="Print the kind, size, explained variance and build settings of a model file.")
    p.add_argument("model", metavar="MODEL.npz")
    p.add_argument("--modes", type=int, default=10, help="how many modes to list (default 10)")
    p.set_defaults(func=run)


def _table(title: str, variance, n: int) -> list[str]:
    import numpy as np

    v = np.asarray(variance, dtype=float)
    if v.size == 0:
        return [f"{title}: none"]
    cum = np.cumsum(v) / v.sum()
    rows = [f"{title}: {v.size} modes", "  mode   SD (mm)   variance %   cumulative %"]
    for i in range(min(n, v.size)):
        rows.append(f"  {i:4d} {np.sqrt(v[i]):9.3f} {100 * v[i] / v.sum():11.2f} {100 * cum[i]:13.2f}")
    return rows


def run(args: argparse.Namespace) -> int:
    import json

    from ..modelfile import load_model

    model = load_model(args.model)
    lines = [f"{args.model}: {type(model).__name__}"]
    if hasattr(model, "variance_sym_"):
        top = model.topology
        lines.append(f"vertices: {top.n_vertices} ({top.n_pairs} pairs + {top.n_midline} midline)")
        lines += _table("symmetric", model.variance_sym_, args.modes)
        lines += _table("asymmetric", model.variance_asym_, args.modes)
    else:
        lines.append(f"vertices: {model.mean_.size // 3}")
        lines += _table("PCA", model.explained_variance_, args.modes)
    meta = getattr(model, "metadata_", None)
    if meta:
        shown = {k: v for k, v in meta.items() if k != "subjects"}
        lines.append("build settings: " + json.dumps(shown, default=str))
    print("\n".join(lines))
    return 0
