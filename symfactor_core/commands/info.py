"""``symfactor info``: what a model file holds."""

from __future__ import annotations

import argparse
import json

import numpy as np
from numpy.typing import ArrayLike

from ..model import PCAModel, SymmetryFactoredModel
from ..modelfile import load_model


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a model file (modes, variances, build settings)",
                       description="Print the kind, size, explained variance and build settings of a model file.")
    p.add_argument("model", metavar="MODEL.npz")
    p.add_argument("--modes", type=_positive, default=10, help="how many modes to list (default 10)")
    p.set_defaults(func=run)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _table(title: str, variance: ArrayLike, n_vertices: int, n: int) -> list[str]:
    """Rows of a mode table: SD as RMS per vertex (mm) and as the norm over the mesh (mm)."""
    v = np.asarray(variance, dtype=float)
    if v.size == 0:
        return [f"{title}: none"]
    cum = np.cumsum(v) / v.sum()
    rows = [f"{title}: {v.size} modes",
            "  mode   1 SD, RMS per vertex (mm)   1 SD, whole mesh (mm)   variance %   cumulative %"]
    for i in range(min(max(n, 0), v.size)):
        rows.append(f"  {i:4d} {np.sqrt(v[i] / n_vertices):27.3f} {np.sqrt(v[i]):23.2f}"
                    f" {100 * v[i] / v.sum():12.2f} {100 * cum[i]:14.2f}")
    return rows


def _settings_lines(model: PCAModel | SymmetryFactoredModel) -> list[str]:
    """The file's own settings (training meshes, software, mode caps) and the build settings it records."""
    settings = getattr(model, "settings_", {}) or {}
    lines = [f"training meshes: {model.n_samples_}; written by {settings.get('software', 'symfactor')} "
             f"{settings.get('software_version', '?')} on {settings.get('created', '?')}"]
    caps = ("n_components",) if not hasattr(model, "variance_sym_") else ("n_sym", "n_asym")
    lines.append("model settings: " + json.dumps({k: settings.get(k) for k in caps})
                 + " (null: every mode the training meshes give)")
    meta = getattr(model, "metadata_", None)
    if meta:
        shown = {k: v for k, v in meta.items() if k != "subjects"}
        lines.append("build settings: " + json.dumps(shown, default=str))
    return lines


def run(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    lines = [f"{args.model}: {type(model).__name__}"]
    if isinstance(model, SymmetryFactoredModel):
        top = model.topology
        lines.append(f"vertices: {top.n_vertices} ({top.n_pairs} pairs + {top.n_midline} midline)")
        ks = model.n_sym_
        lines += _table("symmetric", model.variance_full_[:ks], top.n_vertices, args.modes)
        lines += _table("asymmetric (uncentred: mode 0 carries the mean, directional, asymmetry)",
                        model.variance_full_[ks:], top.n_vertices, args.modes)
    else:
        lines.append(f"vertices: {model.mean_.size // 3}")
        lines += _table("PCA", model.explained_variance_, model.mean_.size // 3, args.modes)
    lines += _settings_lines(model)
    print("\n".join(lines))
    return 0
