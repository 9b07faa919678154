"""The clinical report's views of a head: front, back, top, left and right, offscreen (issue 11).

:func:`render_clinical_views` is what ``symfactor assess`` passes to
:func:`symfactor_core.clinical.report.write_assessment` as its renderer (through the
``render_clinical_views`` extension function of :mod:`symfactor_app.commands`). Each view is a
shaded surface coloured by a signed map with a diverging colour map and a symmetric range,
labelled with the subject's left (L) and right (R) on the sides of the image where they are, and
an orientation marker (L = the subject's left, S = up, A = forward).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from symfactor_core.clinical.signed import outward_faces

from .render import _faces_vtk, _write_png, pyvista_module
from .render import side_labels as render_side_labels

__all__ = ["render_clinical_views", "VIEW_CAMERAS", "VIEW_MARGIN", "view_half_extent"]

#: view -> (direction from the head's centre to the camera, view-up), in the symmetry frame
#: (+x = the subject's left, +y up, +z forward).
VIEW_CAMERAS = {
    "front": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "back": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "top": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "left": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "right": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
}


def side_labels(direction: tuple[float, float, float], up: tuple[float, float, float]) -> tuple[str, str] | None:
    """The (image-left, image-right) labels of a view along ``-direction`` ("R", "L"), or None when x
    points at the camera: :func:`symfactor_app.render.side_labels` of a camera at ``direction``."""
    return render_side_labels(np.asarray(direction, dtype=float), np.zeros(3), np.asarray(up, dtype=float))


#: Image half-height over the head's half-extent in a view (the margin around the head).
VIEW_MARGIN = 1.08
#: Side of the orientation marker's square, as a share of the view (bottom left).
MARKER_VIEWPORT = 0.25
#: Zoom of the orientation marker in its square (1: VTK's default, a third of it).
MARKER_ZOOM = 1.5
#: Where the map has no value (NaN: the scan does not cover the template there).
NOT_COVERED_COLOUR = "#b4b4b4"
#: The orientation marker's letters, pixels.
MARKER_FONT_PX = 30


def view_half_extent(extent: np.ndarray, direction: tuple[float, float, float], up: tuple[float, float, float],
                     size: tuple[int, int]) -> float:
    """Half the height, in mm, an orthographic view along ``direction`` (up ``up``) of a box of
    ``extent`` (3,) mm must show for the whole box to fit an image of ``size`` (width, height)."""
    d, u = np.asarray(direction, dtype=float), np.asarray(up, dtype=float)
    r = np.cross(d, u)
    e = np.asarray(extent, dtype=float)
    height, width = float(np.abs(u) @ e), float(np.abs(r) @ e)
    return 0.5 * max(height, width * size[1] / size[0])


def render_clinical_views(vertices: np.ndarray, faces: np.ndarray, scalars: np.ndarray,
                          clim: tuple[float, float], folder: str | Path, size: tuple[int, int] = (700, 700),
                          prefix: str = "view",
                          views: tuple[str, ...] = tuple(VIEW_CAMERAS)) -> dict[str, Path]:
    """Render the five standard views of a head coloured by ``scalars``; returns {view: PNG path}.

    Parameters
    ----------
    vertices : (N, 3) float, mm, in the symmetry frame
    faces : (F, 3) int
    scalars : (N,) float
        NaN where there is no value (the scan does not cover the template): drawn grey.
    clim : (low, high)
    folder : path
        Where ``view_<name>.png`` files are written.
    size : (width, height) pixels
    prefix : str
        File names are ``<prefix>_<view>.png``.
    views : tuple of str
        Which of :data:`VIEW_CAMERAS` to render.
    """
    pv = pyvista_module()
    folder = Path(folder)
    v = np.asarray(vertices, dtype=float)
    f = outward_faces(v, np.asarray(faces))
    mesh = pv.PolyData(v, _faces_vtk(f))
    mesh["s"] = np.asarray(scalars, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(hi - lo))
    out: dict[str, Path] = {}
    for name in views:
        direction, up = VIEW_CAMERAS[name]
        p = pv.Plotter(off_screen=True, window_size=list(size))
        try:
            p.set_background("white")
            # no colour bar in the image: the report draws one bar per row, legible at print size;
            # back faces culled: through the eye and mouth openings one sees the background, not the
            # inside of the back of the head in its colours (which read as orbit asymmetry)
            p.add_mesh(mesh, scalars="s", cmap="RdBu_r", clim=list(clim), smooth_shading=True, show_scalar_bar=False,
                       culling="back", nan_color=NOT_COVERED_COLOUR)
            p.camera_position = [tuple(centre + 1.6 * radius * np.asarray(direction)), tuple(centre), up]
            # orthographic, the whole head in the frame with a margin (a perspective zoom cut off the top)
            p.enable_parallel_projection()
            p.camera.parallel_scale = VIEW_MARGIN * view_half_extent(hi - lo, direction, up, size)
            labels = side_labels(direction, up)
            if labels is not None:
                p.add_text(labels[0], position=(12, size[1] // 2), font_size=22, color="black")
                p.add_text(labels[1], position=(size[0] - 40, size[1] // 2), font_size=22, color="black")
            # no view name in the image: the report titles every view (it said it twice)
            # the marker large enough to read at print size (a quarter of the view, zoomed)
            axes = p.add_axes(xlabel="L", ylabel="S", zlabel="A", color="black", line_width=5,
                              viewport=(0.0, 0.0, MARKER_VIEWPORT, MARKER_VIEWPORT))
            for caption in (axes.GetXAxisCaptionActor2D(), axes.GetYAxisCaptionActor2D(),
                            axes.GetZAxisCaptionActor2D()):  # letters of a fixed size (VTK scales them to the box)
                caption.GetTextActor().SetTextScaleModeToNone()
                caption.GetCaptionTextProperty().SetFontSize(MARKER_FONT_PX)
                caption.GetCaptionTextProperty().BoldOn()
            marker = getattr(p.renderer, "axes_widget", None)
            if marker is not None and hasattr(marker, "SetZoom"):  # VTK >= 9.3: fill more of its square
                marker.SetZoom(MARKER_ZOOM)
            img = p.screenshot(return_img=True)
        finally:
            p.close()
        path = folder / f"{prefix}_{name}.png"
        _write_png(path, img, overwrite=True)
        out[name] = path
    return out
