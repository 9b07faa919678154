"""ClinicalState -> what to draw: the head coloured by the chosen map, the chosen region outlined.

The scene layer of the Clinical view (plain numpy, no VTK), beside :mod:`symfactor_app.scene`.
Diverging maps (signed, z, change) use a diverging colour map over a symmetric range; the
unsigned map the viewer's distance colour map from 0.
"""

from __future__ import annotations

import numpy as np

from .clinical import MAP_LABELS, ClinicalState
from .scene import DISTANCE_CMAP, Camera, LinesItem, MeshItem, Scene, front_camera, lifted
from .state import range_text

__all__ = ["clinical_scene", "region_camera", "DIVERGING_CMAP", "REGION_COLOR"]

DIVERGING_CMAP = "RdBu_r"  # red: stands out beyond the mirror image / grew; blue: flatter / shrank
REGION_COLOR = (0.05, 0.05, 0.05)


def region_camera(points: np.ndarray, mask: np.ndarray) -> Camera:
    """A camera looking at the region ``mask`` of a head from outside, at the front camera's distance,
    +y up (or +z up when the region faces up or down)."""
    front = front_camera(points)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    c = points[mask].mean(axis=0)
    d = c - centre
    d = d / (np.linalg.norm(d) + 1e-12)
    dist = float(np.linalg.norm(np.asarray(front.position) - np.asarray(front.focal_point)))
    up = (0.0, 1.0, 0.0) if abs(d[1]) < 0.8 else (0.0, 0.0, 1.0 if d[1] > 0 else -1.0)
    pos = centre + dist * d
    return Camera(tuple(float(x) for x in pos), tuple(float(x) for x in centre), up, front.half_width)


def clinical_scene(state: ClinicalState) -> Scene:
    """The Clinical view of ``state`` (an empty scene with a hint when nothing is assessed)."""
    v = state.view
    if v is None:
        sc = Scene(view="clinical")
        sc.texts.append((0, "No assessment yet: Clinical panel > Assess scan… or Open assessment…"))
        return sc
    kind = state.map_kind
    pts = np.asarray(v.vertices, dtype=np.float64)
    sc = Scene(view="clinical", camera=front_camera(pts), frame="subject")
    if state.region is not None:  # look at the chosen region from outside the head
        sc.camera = region_camera(pts, state.view.regions.label == state.view.regions.names.index(state.region))
    lo, hi = v.clim(kind)
    sc.meshes.append(MeshItem("clinical", pts, v.faces, scalars=v.drawn(kind), clim=(lo, hi),
                              cmap=DISTANCE_CMAP if kind == "unsigned" else DIVERGING_CMAP,
                              scalar_title=f"{MAP_LABELS[kind]}, {range_text((lo, hi))}",
                              culling=v.culling))  # the inside of the head not drawn
    if state.region is not None:
        sc.lines.append(LinesItem("region", lifted(pts, v.faces, 0.6), v.region_outline(state.region),
                                  REGION_COLOR, 5.0))
    title = f"{v.name}: {MAP_LABELS[kind]}"
    if state.region is not None:
        title += f"\nregion: {state.region}"
    sc.texts.append((0, title))
    return sc
