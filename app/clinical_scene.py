"""ClinicalState -> what to draw: the head coloured by the chosen map, the chosen region outlined.

The scene layer of the Clinical view (plain numpy, no VTK), beside :mod:`symfactor_app.scene`.
Diverging maps (signed, z, change) use a diverging colour map over a symmetric range; the
unsigned map the viewer's distance colour map from 0.
"""

from __future__ import annotations

import numpy as np

from .clinical import MAP_LABELS, ClinicalState
from .scene import DISTANCE_CMAP, LinesItem, MeshItem, Scene, front_camera, lifted

__all__ = ["clinical_scene", "DIVERGING_CMAP", "REGION_COLOR"]

DIVERGING_CMAP = "RdBu_r"  # red: stands out beyond the mirror image / grew; blue: flatter / shrank
REGION_COLOR = (0.05, 0.05, 0.05)


def clinical_scene(state: ClinicalState) -> Scene:
    """The Clinical view of ``state`` (an empty scene with a hint when nothing is assessed)."""
    v = state.view
    if v is None:
        sc = Scene(view="clinical")
        sc.texts.append((0, "No assessment yet: Clinical panel > Assess scan… or Open assessment…"))
        return sc
    kind = state.map_kind
    pts = np.asarray(v.vertices, dtype=np.float64)
    sc = Scene(view="clinical", camera=front_camera(pts))
    sc.meshes.append(MeshItem("clinical", pts, v.faces, scalars=v.maps[kind], clim=v.clim(kind),
                              cmap=DISTANCE_CMAP if kind == "unsigned" else DIVERGING_CMAP,
                              scalar_title=MAP_LABELS[kind]))
    if state.region is not None:
        sc.lines.append(LinesItem("region", lifted(pts, v.faces, 0.6), v.region_outline(state.region),
                                  REGION_COLOR, 5.0))
    title = f"{v.name}: {MAP_LABELS[kind]}"
    if state.region is not None:
        title += f"\nregion: {state.region}"
    sc.texts.append((0, title))
    return sc
