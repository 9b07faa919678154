"""The one pyvista rendering path: a :class:`~symfactor_app.scene.Scene` onto a plotter.

:class:`SceneRenderer` draws a scene on any pyvista plotter made with ``shape=(1, 2)`` — the
offscreen ``pv.Plotter`` used by ``symfactor render`` and the screenshot tests, or the viewer's
Qt interactor (:func:`symfactor_app.qt.interactor.create_interactor`) — and updates points and scalars
*in place* when only they changed (slider drags). Offscreen rendering uses EGL (no display, no
Qt); multisampling is off, the camera is fixed per view, so renders are deterministic pixel for
pixel on one machine.

Over 500 lines: the renderer (about 300) and the PNG files it writes and ``compare-images``
reads (encoding, the atomic write, the safe header check and decoding, about 150): the one
module that touches VTK images. It is the obvious split (``render`` + ``images``) if either grows.
"""

from __future__ import annotations

import io
import os
import struct
import warnings
import zlib
from pathlib import Path
from typing import Any

# before VTK is imported: offscreen plotters render with EGL (no display); the Qt interactor
# asks for its own X window (symfactor_app.qt.interactor)
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np
import pyvista as pv
from numpy.typing import ArrayLike
from PIL import Image
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy

from symfactor_core.commands.arguments import DEFAULT_PLANE
from symfactor_core.errors import MeshInputError, SymfactorError
from symfactor_core.files import atomic_write, os_error_text, read_input_bytes

from .demo import demo_model, demo_pose, demo_subject, template_topology
from .loading import is_model_file, load_subject, load_view_model
from .lod import DEFAULT_PROXY_VERTICES, ProxyMesh
from .overlays import Caption, ColourBar, ViewportOverlays, text_boxes
from .scene import Camera, LinesItem, MeshItem, PointsItem, Scene, compare_scene, contour_scene, mode_scene, vertex_normals
from .subjects import Subject, analyse_subject, fit_plane
from .viewmodel import ViewModel, parse_mode_spec

__all__ = [
    "SceneRenderer", "offscreen_plotter", "render_scene", "render_standard_views", "standard_scenes",
    "render_view", "view_scene", "name_plane_fit",
    "compare_image_files", "read_png", "png_header", "parse_size", "DEFAULT_SIZE", "BACKGROUND",
    "decimated_proxy", "DRAG_HEADLIGHT_INTENSITY",
]

DEFAULT_SIZE = (800, 600)
BACKGROUND = "white"
VIEW_ANGLE = 30.0


def pyvista_module():
    """pyvista, configured for deterministic rendering (no multisampling, no smoothing)."""
    pv.global_theme.multi_samples = 0
    pv.global_theme.smooth_shading = False
    pv.global_theme.anti_aliasing = None
    pv.global_theme.font.color = "black"
    return pv


#: The headlight's intensity while a slider is dragged (the kit's other four lights are off).
DRAG_HEADLIGHT_INTENSITY = 1.0


def _faces_vtk(faces: np.ndarray) -> np.ndarray:
    f = np.asarray(faces, dtype=np.int64)
    return np.hstack([np.full((len(f), 1), f.shape[1], dtype=np.int64), f]).ravel()


class SceneRenderer:
    """Draw :class:`Scene` objects on a pyvista plotter with two renderers (``shape=(1, 2)``).

    Parameters
    ----------
    plotter : pyvista.Plotter, symfactor_app.qt.interactor's NativeInteractor or pyvistaqt.QtInteractor
        Made with ``shape=(1, 2)``; the two renderers share one camera (linked views).
    """

    def __init__(self, plotter: Any) -> None:
        self.plotter = plotter
        self._pv = pyvista_module()
        self._items: dict[str, tuple[Any, Any]] = {}
        self._tubes: dict[str, Any] = {}
        self._drawn_points: dict[str, Any] = {}
        self._drawn_scalars: dict[str, Any] = {}
        self._texts: dict[int, Caption] = {}
        self._overlays = [ViewportOverlays(), ViewportOverlays()]
        self._bars: dict[str, ColourBar] = {}
        self._signature: tuple | None = None
        self._interactive = False
        self._still_headlight: dict[int, float] = {}  # renderer -> its headlight's intensity before a drag
        self._n_viewports = 0
        self.n_rebuilds = 0
        self.n_updates = 0
        plotter.set_background(BACKGROUND)
        r0, r1 = plotter.renderers[0], plotter.renderers[1]
        r1.SetActiveCamera(r0.GetActiveCamera())
        r0.GetActiveCamera().SetViewAngle(VIEW_ANGLE)
        self._set_viewports(1)
        self._frame: str | None = None
        self._orientation_actors: list[list[Any]] = []
        # every frame (the user's camera moves too, the window is resized); set_camera updates
        # the marker at once as well
        r0.AddObserver("StartEvent", self._before_frame)

    # -------------------------------------------------------------- layout
    def _set_viewports(self, n: int) -> None:
        if n == self._n_viewports:
            return
        r0, r1 = self.plotter.renderers[0], self.plotter.renderers[1]
        if n == 1:
            r0.SetViewport(0.0, 0.0, 1.0, 1.0)
            r1.SetViewport(0.0, 0.0, 0.0, 0.0)
            r1.SetDraw(False)
        else:
            r0.SetViewport(0.0, 0.0, 0.5, 1.0)
            r1.SetViewport(0.5, 0.0, 1.0, 1.0)
            r1.SetDraw(True)
        self._n_viewports = n

    def set_camera(self, camera: Camera) -> None:
        """Put the shared camera where ``camera`` says; farther back if a narrow viewport would
        crop ``camera.half_width`` (the view angle is vertical, so the width that fits shrinks
        with the viewport's aspect ratio)."""
        r0 = self.plotter.renderers[0]
        cam = r0.GetActiveCamera()
        pos = np.asarray(camera.position, dtype=float)
        focal = np.asarray(camera.focal_point, dtype=float)
        w, h = r0.GetSize()
        if camera.half_width is not None and w > 0 and h > 0:
            d0 = float(np.linalg.norm(pos - focal))
            need = camera.half_width / ((w / h) * np.tan(np.radians(VIEW_ANGLE / 2.0)))
            if d0 > 0 and need > d0:
                pos = focal + (pos - focal) * (need / d0)
        cam.SetPosition(*pos)
        cam.SetFocalPoint(*camera.focal_point)
        cam.SetViewUp(*camera.up)
        cam.SetViewAngle(VIEW_ANGLE)
        for r in self.plotter.renderers:
            r.camera_set = True  # stop pyvista resetting to its default view on first render
            r.ResetCameraClippingRange()
        self._update_orientation()

    # -------------------------------------------------------------- drawing
    def show(self, scene: Scene, reset_camera: bool | None = None) -> str:
        """Draw ``scene``; returns ``"update"`` (in place) or ``"rebuild"`` (actors re-added).

        The camera is set from ``scene.camera`` on a rebuild (or when ``reset_camera``), and
        kept otherwise, so sliders do not move the view.
        """
        sig = scene.signature()
        if sig == self._signature:
            self._update(scene)
            self.n_updates += 1
            kind = "update"
            if reset_camera and scene.camera is not None:
                self.set_camera(scene.camera)
        else:
            self._rebuild(scene)
            self._signature = sig
            self.n_rebuilds += 1
            kind = "rebuild"
            if scene.camera is not None and reset_camera is not False:
                self.set_camera(scene.camera)
        for r in self.plotter.renderers:
            r.ResetCameraClippingRange()
        return kind

    def _rebuild(self, scene: Scene) -> None:
        p = self.plotter
        for r in p.renderers:
            r.clear_actors() if hasattr(r, "clear_actors") else r.RemoveAllViewProps()
        try:
            p.scalar_bars.clear()
        except Exception:  # older pyvista
            for title in list(getattr(p, "scalar_bars", {}).keys()):
                p.remove_scalar_bar(title)
        self._items.clear()
        self._drawn_points.clear()
        self._drawn_scalars.clear()
        self._tubes.clear()
        self._texts.clear()
        self._bars.clear()
        for ren, ov in zip(p.renderers, self._overlays, strict=False):
            for a in ov.actors:
                ren.RemoveViewProp(a)
        self._overlays = [ViewportOverlays(), ViewportOverlays()]
        self._set_viewports(scene.n_viewports)
        for m in scene.meshes:
            self._add_mesh(m)
        for ln in scene.lines:
            self._add_lines(ln)
        for pt in scene.points:
            self._add_points(pt)
        for key, (_, actor) in self._items.items():
            if actor is not None:
                actor.SetPickable(key in ("scan", "clinical"))  # landmark clicks; region clicks
        for vp, text in scene.texts:
            cap = Caption(text)
            self._texts[vp] = cap
            self._overlays[vp].caption = cap
            p.renderers[vp].AddViewProp(cap.actor)
        self._add_orientation(scene)
        p.subplot(0, 0)

    def _add_orientation(self, scene: Scene) -> None:
        """In each viewport, an orientation marker in the bottom right corner (which way the screen's
        right and up point: the subject's L / R, S / I, A / P in the subject's frame, else +x ... -z)
        and, in the subject's frame, the subject's R and L on the sides of the image. Both follow
        the camera (:meth:`_update_orientation`)."""
        self._frame = scene.frame
        self._orientation_actors = []
        if not scene.meshes:
            return
        for vp in range(scene.n_viewports):
            ren = self.plotter.renderers[vp]
            actors = self._overlays[vp].add_sides_and_marker()
            for t in actors:
                ren.AddViewProp(t)
            self._orientation_actors.append(actors)
        self._update_orientation()

    @property
    def interactive(self) -> bool:
        """Whether frames are drawn in the cheaper interactive mode (:meth:`set_interactive`)."""
        return self._interactive

    def set_interactive(self, on: bool) -> None:
        """The coarser, faster frames of a drag (issue 12 defect 10): only the first light of
        each renderer's light kit is on (pyvista's kit has five; in software OpenGL each costs
        per pixel: 65-80 ms a frame of the 576 x 854 model explorer with five, 39 ms with one,
        at load 7). That first light is the kit's headlight, at a quarter of the kit's key light,
        which alone left the head nearly black; during a drag it is raised to
        :data:`DRAG_HEADLIGHT_INTENSITY`, about what the kit's key, fill and headlight add up to
        from the front. Off again: the full lighting of every still frame and export."""
        on = bool(on)
        if on == self._interactive:
            return
        self._interactive = on
        for ren in self.plotter.renderers:
            lights = ren.GetLights()
            if lights.GetNumberOfItems() == 0:
                continue
            head = lights.GetItemAsObject(0)
            if on:
                self._still_headlight[id(ren)] = head.GetIntensity()
                head.SetIntensity(DRAG_HEADLIGHT_INTENSITY)
            else:
                head.SetIntensity(self._still_headlight.pop(id(ren), head.GetIntensity()))
            for i in range(1, lights.GetNumberOfItems()):
                light = lights.GetItemAsObject(i)
                light.SetSwitch(not on)

    def _before_frame(self, *_: Any) -> None:
        """Before each frame: the orientation marker from the camera, and every 2D item placed
        for the viewports' current pixel sizes (:func:`symfactor_app.overlays.layout`)."""
        self._update_orientation()
        self.layout_overlays()

    def layout_overlays(self) -> None:
        """Place captions, colour bars, side labels and markers for the viewports' pixel sizes."""
        for ren, ov in zip(self.plotter.renderers, self._overlays, strict=False):
            w, h = ren.GetSize()
            ov.layout(int(w), int(h))

    def text_boxes(self) -> list[tuple[int, str, tuple[float, float, float, float], int]]:
        """(viewport, text, (x0, x1, y0, y1) window pixels, font px) of every 2D text drawn now."""
        self.layout_overlays()
        out = []
        for vp in range(self._n_viewports):
            ren = self.plotter.renderers[vp]
            out += [(vp, *box) for box in text_boxes(ren, self._overlays[vp].actors)]
        return out

    def colour_bar_titles(self) -> list[str]:
        """The titles of the colour bars drawn now, in the order of the scene's meshes."""
        return [str(b.title.GetInput()) for b in self._bars.values()]

    def _update_orientation(self, *_: Any) -> None:
        """Set the side labels and the orientation marker from the shared camera."""
        if not self._orientation_actors:
            return
        cam = self.plotter.renderers[0].GetActiveCamera()
        pos, focal, up = (np.asarray(v, dtype=float) for v in (cam.GetPosition(), cam.GetFocalPoint(), cam.GetViewUp()))
        subject = self._frame == "subject"
        sides = side_labels(pos, focal, up) if subject else None
        marker = orientation_text(pos, focal, up, subject)
        for ov, (left, right, corner) in zip(self._overlays, self._orientation_actors, strict=False):
            left.SetInput("" if sides is None else sides[0])
            right.SetInput("" if sides is None else sides[1])
            if marker != ov.marker_text:
                ov.marker_text = marker
                corner.SetInput(marker)

    def _add_mesh(self, m: MeshItem) -> None:
        self._drawn_points[m.key] = m.points
        self._drawn_scalars[m.key] = m.scalars
        pv = self._pv
        p = self.plotter
        poly = pv.PolyData(np.array(m.points, dtype=np.float64), _faces_vtk(m.faces))
        if m.style == "surface" and len(m.faces) > 2:
            poly.point_data.set_array(m.normals if m.normals is not None else vertex_normals(m.points, m.faces),
                                      "Normals")
            poly.point_data.active_normals_name = "Normals"
        kw: dict[str, Any] = {}
        if m.scalars is not None:
            poly.point_data.set_array(np.asarray(m.scalars, dtype=np.float64), "scalars")
            kw = dict(scalars="scalars", clim=m.clim, cmap=m.cmap, show_scalar_bar=False)
        else:
            kw = dict(color=m.color)
        if m.culling is not None:
            kw["culling"] = m.culling
        p.subplot(0, m.viewport)
        actor = p.add_mesh(poly, opacity=m.opacity, style=m.style, name=m.key, lighting=True,
                           show_edges=False, reset_camera=False, line_width=1, render=False, **kw)
        if m.style == "surface":
            actor.prop.interpolation = "gouraud"
        actor.mapper.SetResolveCoincidentTopologyToPolygonOffset()
        self._items[m.key] = (poly, actor)
        if m.scalars is not None and m.scalar_title is not None:
            bar = ColourBar(actor.mapper.lookup_table, m.clim, m.scalar_title, m.scalars)
            self._bars[m.key] = bar
            self._overlays[m.viewport].bars.append(bar)
            for a in bar.actors:
                p.renderers[m.viewport].AddViewProp(a)

    def _add_lines(self, ln: LinesItem) -> None:
        """Lines are drawn as tubes of ``ln.width / 4`` mm radius: real geometry, because GL line
        widths differ between OpenGL contexts (EGL alone vs next to Qt's) and would break the
        pixel-for-pixel match between the app and ``symfactor render``."""
        pv = self._pv
        p = self.plotter
        seg = np.asarray(ln.segments, dtype=np.int64)
        poly = pv.PolyData(np.array(ln.points, dtype=np.float64),
                           lines=np.hstack([np.full((len(seg), 1), 2), seg]).ravel() if len(seg) else None)
        p.subplot(0, ln.viewport)
        key = f"{ln.key}@{ln.viewport}"
        if ln.tube:
            tube = self._tube(poly, ln)
            actor = p.add_mesh(tube, color=ln.color, name=key, lighting=True, ambient=0.5, diffuse=0.6,
                               specular=0.0, reset_camera=False, smooth_shading=False, render=False)
            self._tubes[key] = tube
        else:  # GL lines: nothing to rebuild when the points move
            actor = p.add_mesh(poly, color=ln.color, name=key, lighting=False, line_width=ln.width / 2.0,
                               reset_camera=False, render=False)
        self._items[key] = (poly, actor)
        self._drawn_points[key] = ln.points

    def _add_points(self, pt: PointsItem) -> None:
        """Points as sphere glyphs of ``pt.radius`` mm (real geometry, like the tubes)."""
        key = f"{pt.key}@{pt.viewport}"
        if len(pt.points) == 0:
            self._items[key] = (None, None)
            return
        glyphs = self._glyphs(pt)
        self.plotter.subplot(0, pt.viewport)
        actor = self.plotter.add_mesh(glyphs, color=pt.color, name=key, lighting=True,
                                      reset_camera=False, smooth_shading=False, render=False)
        self._items[key] = (glyphs, actor)
        self._drawn_points[key] = pt.points

    _SPHERE_RES = 12

    def _n_glyph_points(self, pt: PointsItem) -> int:
        n_sphere = self._SPHERE_RES * (self._SPHERE_RES - 2) + 2  # pv.Sphere(12, 12) has 122 points
        return len(pt.points) * n_sphere

    def _glyphs(self, pt: PointsItem) -> Any:
        pv = self._pv
        sphere = pv.Sphere(radius=pt.radius, theta_resolution=self._SPHERE_RES, phi_resolution=self._SPHERE_RES)
        return pv.PolyData(np.array(pt.points, dtype=np.float64)).glyph(geom=sphere, scale=False, orient=False)

    @staticmethod
    def _tube(poly: Any, ln: LinesItem) -> Any:
        if poly.n_lines == 0:
            return poly.copy()
        return poly.tube(radius=ln.width / 4.0, n_sides=8, capping=False)

    def _update(self, scene: Scene) -> None:
        """Update the drawn items in place. Items whose arrays are the very ones drawn last
        (the scene layer hands back the same array for what did not change, e.g. the raw scan,
        the morph result and its contours while landmarks are selected) are not touched, so a
        landmark selection recomputes only the selected sphere (issue 12 defect 4)."""
        for m in scene.meshes:
            poly, actor = self._items[m.key]
            if m.points is self._drawn_points.get(m.key) and (
                    m.scalars is None or (m.scalars is self._drawn_scalars.get(m.key)
                                          and tuple(actor.mapper.scalar_range) == tuple(m.clim))):
                continue  # the very same (unchanged) arrays
            self._drawn_points[m.key] = m.points
            self._drawn_scalars[m.key] = m.scalars
            poly.points[:] = m.points
            if "Normals" in poly.point_data:
                poly.point_data["Normals"][:] = m.normals if m.normals is not None else vertex_normals(m.points, m.faces)
            if m.scalars is not None:
                poly.point_data["scalars"][:] = m.scalars
                actor.mapper.scalar_range = m.clim
                if m.key in self._bars:
                    self._bars[m.key].set_range(m.clim, m.scalars)
            poly.Modified()
        for ln in scene.lines:
            key = f"{ln.key}@{ln.viewport}"
            if ln.points is self._drawn_points.get(key):
                continue
            self._drawn_points[key] = ln.points
            poly, _ = self._items[key]
            poly.points[:] = ln.points
            poly.Modified()
            if ln.tube:
                self._tubes[key].copy_from(self._tube(poly, ln))
        for pt in scene.points:
            key = f"{pt.key}@{pt.viewport}"
            glyphs, actor = self._items.get(key, (None, None))
            if len(pt.points) == 0:  # nothing to show: hide the actor, keep it for later
                if actor is not None:
                    actor.SetVisibility(False)
                continue
            if glyphs is not None and glyphs.n_points == self._n_glyph_points(pt):
                old = self._drawn_points.get(key)
                if old is None or not np.array_equal(old, pt.points):
                    glyphs.copy_from(self._glyphs(pt))
                    self._drawn_points[key] = pt.points
                actor.SetVisibility(True)
                continue
            if actor is not None:  # the number of points changed: re-add this actor only
                self.plotter.subplot(0, pt.viewport)
                self.plotter.remove_actor(actor, reset_camera=False, render=False)
            self._add_points(pt)
            actor = self._items[key][1]
            if actor is not None:
                actor.SetPickable(False)
        self.plotter.subplot(0, 0)
        for vp, text in scene.texts:
            t = self._texts.get(vp)
            if t is not None:
                t.set_text(text)  # wrapped to the viewport before the next frame

    def text(self, viewport: int) -> str:
        """The corner text drawn in ``viewport`` now ('' when there is none): what the user reads."""
        t = self._texts.get(viewport)
        return "" if t is None else t.text

    def render(self) -> None:
        """Render now (offscreen plotters too: pyvista skips renders before the first show)."""
        if getattr(self.plotter, "off_screen", False):
            self.plotter.ren_win.Render()
        else:
            self.plotter.render()

    def screenshot(self, path: str | Path | None = None, overwrite: bool = True) -> np.ndarray:
        """Render and return the (H, W, 3) uint8 image (also written to ``path`` if given).

        The PNG is written atomically (:func:`_save_png`); an existing file is replaced
        only with ``overwrite``.
        """
        self.plotter.render()
        img = self.plotter.screenshot(None, return_img=True)
        if path is not None:
            _write_png(path, img, overwrite)
        return img


#: Orientation marker labels of the subject's frame: +x, +y, +z.
ANATOMICAL_AXES = ("L", "S", "A")


def side_labels(position: np.ndarray, focal: np.ndarray, up: np.ndarray) -> tuple[str, str] | None:
    """(image-left, image-right) names of the subject's sides for a camera in the subject's frame
    (+x = left): ``("R", "L")`` from the front, ``("L", "R")`` from behind, None when +x points
    at or away from the camera (a side view)."""
    d = np.asarray(focal, dtype=float) - np.asarray(position, dtype=float)
    right = np.cross(d, np.asarray(up, dtype=float))
    n = float(np.linalg.norm(right))
    if n == 0 or abs(right[0]) / n < 0.5:
        return None
    return ("R", "L") if right[0] > 0 else ("L", "R")


_AXIS_NAMES = {True: (("L", "R"), ("S", "I"), ("A", "P")), False: (("+x", "-x"), ("+y", "-y"), ("+z", "-z"))}


def orientation_text(position: np.ndarray, focal: np.ndarray, up: np.ndarray, subject: bool) -> str:
    """The orientation marker: which way the screen's right and up point, e.g. ``"right: L   up: S"``
    for a front view in the subject's frame (L/R, S/I, A/P: the subject's left/right, superior/
    inferior, anterior/posterior), or ``"right: +x   up: +y  (mesh axes)"`` in an arbitrary frame."""
    d = np.asarray(focal, dtype=float) - np.asarray(position, dtype=float)
    u = np.asarray(up, dtype=float)
    r = np.cross(d, u)
    names = _AXIS_NAMES[bool(subject)]
    out = []
    for label, v in (("right", r), ("up", u - d * (u @ d) / max(float(d @ d), 1e-300))):
        n = float(np.linalg.norm(v))
        if n == 0:
            continue
        v = v / n
        k = int(np.argmax(np.abs(v)))
        out.append(f"{label}: {names[k][0] if v[k] > 0 else names[k][1]}")
    return "   ".join(out) + ("" if subject else "  (mesh axes)")


def _write_png(path: str | Path, img: np.ndarray, overwrite: bool = True) -> None:
    """Write ``img`` as a PNG file, creating its folder if needed."""
    parent = Path(path).parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise MeshInputError("cannot be written: a part of its folder is a file, not a folder", path) from None
    except OSError as exc:
        raise MeshInputError(f"cannot create its folder ({os_error_text(exc)})", path) from None
    _save_png(path, img, overwrite)


def png_bytes(img: np.ndarray) -> bytes:
    """An (H, W, 3|4) uint8 image encoded as PNG (Pillow, zlib level 3, PNG's row filters).

    Against VTK's ``vtkPNGWriter`` (level 5), measured on the report's and the demo's renders
    (700 x 700 and 800 x 600): 22-33 ms against 36-87 ms, files 6-12 % larger; the pixels are
    the same.
    """
    a = np.ascontiguousarray(img, dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG", compress_level=3)  # RGB or RGBA from the shape
    return buf.getvalue()


def _save_png(path: str | Path, img: np.ndarray, overwrite: bool = True) -> None:
    """Write ``img`` to ``path`` as PNG through a temporary file moved into place.

    The image is encoded in memory and written by Python, so a full disk is an error
    ("no space left on device") and never a truncated file under the final name.
    """
    payload = png_bytes(img)

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(payload)

    atomic_write(path, write, overwrite=overwrite, error=MeshInputError, what="PNG image")


def offscreen_plotter(size: tuple[int, int] = DEFAULT_SIZE):
    """An offscreen (EGL) pyvista plotter with the two linked renderers the renderer expects."""
    pv = pyvista_module()
    return pv.Plotter(off_screen=True, window_size=list(size), shape=(1, 2), border=False)


def render_scene(scene: Scene, size: tuple[int, int] = DEFAULT_SIZE, path: str | Path | None = None,
                 overwrite: bool = True) -> np.ndarray:
    """Render one scene offscreen; returns the (H, W, 3) uint8 image, written to ``path`` if given
    (atomically; an existing file is replaced only with ``overwrite``)."""
    p = offscreen_plotter(size)
    try:
        r = SceneRenderer(p)
        r.show(scene)
        return r.screenshot(path, overwrite)
    finally:
        p.close()


def parse_size(text: str) -> tuple[int, int]:
    """``"800x600"`` -> (800, 600)."""
    try:
        w, h = (int(t) for t in text.lower().split("x"))
    except ValueError:
        raise SymfactorError(f"size {text!r} is not WIDTHxHEIGHT, e.g. 800x600") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise SymfactorError(f"size {text!r} is out of range (16..8192 pixels a side)")
    return w, h


# ---------------------------------------------------------------------------- standard views
def _sample_subject(model: ViewModel, seed: int = 0) -> Subject:
    """A seeded posed sample of the model (for the contour / compare views of a model)."""
    rng = np.random.default_rng(seed)
    scores = {g: np.clip(rng.standard_normal(m.n_modes) * (1.0 if g != "asym" else 2.0), -3, 3)
              for g, m in model.groups.items()}
    r, t = demo_pose()
    v = model.shape(scores) @ r.T + t
    return Subject(name=f"{model.name} sample {seed}", vertices=v, faces=model.faces, topology=model.topology)


def _resolve_model(model_or_path: ViewModel | str | Path | None) -> tuple[ViewModel, Subject | None]:
    if model_or_path is None or (isinstance(model_or_path, str) and model_or_path == "demo"):
        return demo_model(), demo_subject()
    if isinstance(model_or_path, ViewModel):
        return model_or_path, None
    vm = load_view_model(model_or_path)
    return vm, _template_subject_for(vm)


def _template_subject_for(vm: ViewModel) -> Subject | None:
    """The demo head for a model on the ``ict_head`` template (e.g. ``symfactor demo``'s)."""
    try:
        topo = template_topology()
    except SymfactorError:
        return None
    if vm.n_vertices != topo.n_vertices or vm.topology is None or vm.topology.n_pairs != topo.n_pairs:
        return None
    return demo_subject()


def standard_scenes(model_or_path: ViewModel | str | Path | None = None,
                    subject: Subject | None = None, k_sd: float = 3.0,
                    method: str = "euclidean") -> dict[str, Scene]:
    """The standard views: name -> scene.

    ``contour`` and ``compare`` show ``subject`` (default: the demo subject for the demo model,
    else a seeded posed sample of the model); ``sym0_plus3``, ``sym0_minus3``, ``asym0_plus3``,
    ``asym0_minus3`` show the first mode of each group at +-k SD (``pca0_...`` for a PCA model).
    """
    model, default_subject = _resolve_model(model_or_path)
    subj = subject or default_subject or _sample_subject(model)
    out: dict[str, Scene] = {}
    if subj.topology is not None:
        out["contour"] = contour_scene(subj.vertices, subj.faces, subj.topology,
                                       fit_plane(subj.vertices, subj.topology), title=subj.name)
        out["compare"] = compare_scene(analyse_subject(subj, method), subj.faces,
                                       topology=subj.topology, title=subj.name)
    ktxt = f"{k_sd:g}".replace(".", "p")
    for g in model.groups:
        for sign, word in ((1, "plus"), (-1, "minus")):
            s = {name: np.zeros(grp.n_modes) for name, grp in model.groups.items()}
            s[g][0] = sign * k_sd
            out[f"{g}0_{word}{ktxt}"] = mode_scene(model, s)
    return out


def render_standard_views(model_or_path: ViewModel | str | Path | None, out_dir: str | Path,
                          size: tuple[int, int] = DEFAULT_SIZE, subject: Subject | None = None) -> list[Path]:
    """Write the standard views as PNG files into ``out_dir``; returns their paths.

    Parameters
    ----------
    model_or_path : ViewModel, path of a model file, or None / ``"demo"`` for the demo model
    out_dir : directory, created if needed
    size : (width, height) pixels
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenes = standard_scenes(model_or_path, subject)
    p = offscreen_plotter(size)
    paths = []
    try:
        r = SceneRenderer(p)
        for name, sc in scenes.items():
            r.show(sc, reset_camera=True)
            path = out / f"{name}.png"
            r.screenshot(path)
            paths.append(path)
    finally:
        p.close()
    return paths


def render_view(source: str | Path | None, view: str, mode_spec: str | None = None,
                size: tuple[int, int] = DEFAULT_SIZE, out: str | Path = "shot.png",
                method: str = "euclidean", overwrite: bool = True, plane_method: str = DEFAULT_PLANE) -> Path:
    """``symfactor render``: one view of a model file or a mesh file (or the demo) to a PNG.

    A mesh must have the ``ict_head`` template's vertex count to get its symmetric topology.
    ``plane_method`` is the symmetry-plane fit of the contour and compare views (default the
    commands' :data:`~symfactor_core.commands.arguments.DEFAULT_PLANE`, as ``symmetrise`` and
    ``build``); their caption names it.
    """
    scene = view_scene(source, view, mode_spec, method, plane_method)
    out = Path(out)
    render_scene(scene, size, out, overwrite)
    return out


def view_scene(source: str | Path | None, view: str, mode_spec: str | None = None,
               method: str = "euclidean", plane_method: str = DEFAULT_PLANE) -> Scene:
    """The scene :func:`render_view` renders (see there)."""
    model: ViewModel | None = None
    subj: Subject | None = None
    if source is None or str(source) == "demo":
        model, subj = demo_model(), demo_subject()
    elif is_model_file(source):
        model = load_view_model(source)
    else:
        subj = load_subject(source, template_topology())
    if view == "mode":
        if model is None:
            raise SymfactorError(f"{source}: the mode view needs a model file, not a mesh")
        scores = {g: np.zeros(m.n_modes) for g, m in model.groups.items()}
        for g, vals in parse_mode_spec(mode_spec).items():
            if g not in scores:
                raise SymfactorError(f"the model has no {g!r} modes (it has {', '.join(scores)})")
            for i, v in vals.items():
                if not 0 <= i < scores[g].size:
                    raise SymfactorError(f"{g} mode {i} does not exist ({scores[g].size} modes)")
                scores[g][i] = v
        scene = mode_scene(model, scores)
    else:
        if subj is None:
            assert model is not None
            scores = {g: np.zeros(m.n_modes) for g, m in model.groups.items()}
            for g, vals in parse_mode_spec(mode_spec).items():
                for i, v in vals.items():
                    scores[g][i] = v
            subj = Subject(model.name, model.shape(scores), model.faces, topology=model.topology) \
                if mode_spec else _sample_subject(model)
        if subj.topology is None:
            raise SymfactorError(
                f"{source}: this mesh has {subj.n_vertices} vertices and is not in correspondence "
                "with the template, so it has no symmetry contour or symmetrisation")
        if view == "contour":
            scene = contour_scene(subj.vertices, subj.faces, subj.topology,
                                  fit_plane(subj.vertices, subj.topology, plane_method), title=subj.name)
        elif view == "compare":
            scene = compare_scene(analyse_subject(subj, method, plane_method), subj.faces, topology=subj.topology,
                                  title=subj.name)
        else:
            raise SymfactorError(f"unknown view {view!r}; use contour, compare or mode")
        name_plane_fit(scene, plane_method)
    return scene


def name_plane_fit(scene: Scene, plane_method: str) -> None:
    """Add the plane fit to the first caption of ``scene`` (``symmetry plane: robust fit``): the
    asymmetry a view shows depends on it."""
    line = f"symmetry plane: {plane_method} fit"
    for k, (vp, text) in enumerate(scene.texts):
        if vp == 0:
            scene.texts[k] = (vp, f"{text}\n{line}")
            return
    scene.texts.insert(0, (0, line))


#: Largest side and pixel count of an image ``compare-images`` reads (a render is at most 8192 x 8192).
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 2**27
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_header(data: bytes, path: str | Path) -> tuple[int, int]:
    """Width and height a PNG declares in its IHDR chunk, checked against the pixel cap.

    Raises
    ------
    MeshInputError
        Not a PNG, a damaged header, or more pixels than ``MAX_IMAGE_SIDE`` / ``MAX_IMAGE_PIXELS``.
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise MeshInputError("is not a PNG image (it does not start with the PNG signature)", path)
    if len(data) < 33 or data[12:16] != b"IHDR" or struct.unpack(">I", data[8:12])[0] != 13:
        raise MeshInputError("is a damaged PNG image (no complete IHDR header chunk)", path)
    if zlib.crc32(data[12:29]) != struct.unpack(">I", data[29:33])[0]:
        raise MeshInputError("is a damaged PNG image (the IHDR header chunk fails its checksum)", path)
    width, height = struct.unpack(">II", data[16:24])
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE) or width * height > MAX_IMAGE_PIXELS:
        raise MeshInputError(
            f"declares {width} x {height} pixels; compare-images reads images of 1 to {MAX_IMAGE_SIDE} "
            f"pixels a side and at most {MAX_IMAGE_PIXELS:,} pixels", path)
    return int(width), int(height)


def _png_pixels(data: bytes, path: str | Path) -> np.ndarray:
    """Decode PNG bytes with Pillow into a (height, width, channels) array, top row first."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with Image.open(io.BytesIO(data), formats=["PNG"]) as im:
                im.load()
                if im.mode == "P":
                    im = im.convert("RGBA" if "transparency" in im.info else "RGB")
                elif im.mode == "1":
                    im = im.convert("L")
                arr = np.asarray(im)
    except MemoryError:
        raise MeshInputError("is too large to decode in the memory available", path) from None
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError... for bad files
        raise MeshInputError(f"is a damaged PNG image ({' '.join(str(exc).split()) or type(exc).__name__})",
                             path) from None
    return arr.reshape(arr.shape[0], arr.shape[1], -1)


def read_png(path: str | Path):
    """A PNG file as the ``pyvista.ImageData`` VTK's PNG reader would give, read safely.

    The file is read with :func:`symfactor_core.files.read_input_bytes` (no FIFOs or devices),
    its declared size is checked (:func:`png_header`) and it is decoded by Pillow; no C++
    reader sees the file. Rows are stored bottom first, as ``vtkPNGReader`` does.
    """
    pv = pyvista_module()
    data = read_input_bytes(path, what="PNG image", error=MeshInputError)
    width, height = png_header(data, path)
    arr = _png_pixels(data, path)
    if arr.shape[:2] != (height, width):
        raise MeshInputError(f"is a damaged PNG image (decoded {arr.shape[1]} x {arr.shape[0]} pixels, "
                             f"its header says {width} x {height})", path)
    img = pv.ImageData(dimensions=(width, height, 1))
    flat = np.ascontiguousarray(arr[::-1]).reshape(width * height, arr.shape[2])
    img.point_data["PNGImage"] = flat[:, 0] if arr.shape[2] == 1 else flat  # VTK: one component is 1-D
    return img


def compare_image_files(a: str | Path, b: str | Path) -> float:
    """``pyvista.compare_images`` error between two PNG files (0 when identical).

    Raises
    ------
    MeshInputError
        A file is missing, not a regular file, not a readable PNG, too large, or the sizes differ.
    """
    pv = pyvista_module()
    ia, ib = read_png(a), read_png(b)
    if ia.dimensions != ib.dimensions:
        (wa, ha), (wb, hb) = ia.dimensions[:2], ib.dimensions[:2]
        raise MeshInputError(f"is {wa} x {ha} pixels but {b} is {wb} x {hb}; only images of one size "
                             "can be compared", a)
    return float(pv.compare_images(ia, ib))


def _exact_rows(rows: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(M,) index into ``table`` (N, 3) of each of ``rows`` (M, 3), which are rows of it bit for bit
    (a sort of the rows' bytes and a binary search: no k-d tree, so no scipy.spatial at start)."""
    key = np.dtype((np.void, 3 * table.itemsize))
    t = np.ascontiguousarray(table, dtype=np.float64).view(key).ravel()
    q = np.ascontiguousarray(rows, dtype=np.float64).view(key).ravel()
    order = np.argsort(t, kind="stable")
    pos = np.minimum(np.searchsorted(t[order], q), len(t) - 1)
    found = order[pos]
    if not np.array_equal(t[found], q):
        raise RuntimeError("a decimated vertex is not one of the mesh's vertices")
    return found


def decimated_proxy(vertices: ArrayLike, faces: ArrayLike, n_target: int = DEFAULT_PROXY_VERTICES,
                    segments: ArrayLike | None = None) -> ProxyMesh:
    """The drag proxy of a mesh: VTK's ``vtkDecimatePro`` down to about ``n_target`` vertices.

    ``vtkDecimatePro`` removes vertices and re-triangulates the holes, so every vertex it keeps
    is one of the input's (matched back exactly); feature edges (eyes, lips, nostrils) keep more
    vertices than flat regions. Topology is preserved and boundaries are kept.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The shape the proxy is made on (a model's mean).
    faces : (F, 3) int
    n_target : int
        Wanted number of proxy vertices (within a few per cent); at least ``N`` gives the mesh.
    segments : (E, 2) int, optional
        Edges to keep whole (the symmetry contour, on x = 0), indices into ``vertices``: their
        vertices are all kept, so the proxy's contour is the mesh's.

    Returns
    -------
    ProxyMesh
    """
    from vtkmodules.util.numpy_support import numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkFiltersCore import vtkDecimatePro

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = v.shape[0]
    seg = np.zeros((0, 2), np.int64) if segments is None else np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    if n_target >= n or len(f) == 0:
        return ProxyMesh(np.arange(n, dtype=np.int64), f.copy(), seg.copy())
    # the contour's vertices are kept by cutting the mesh along it (faces with x < 0 get copies
    # of them), which makes them boundary vertices, and boundary vertices are not deleted
    ends = np.unique(seg)
    copy_of = np.full(n, -1, dtype=np.int64)
    copy_of[ends] = n + np.arange(ends.shape[0])
    fc = f.copy()
    if ends.size:
        right = v[f].mean(axis=1)[:, 0] < 0.0
        sub = fc[right]
        moved = copy_of[sub] >= 0
        sub[moved] = copy_of[sub][moved]
        fc[right] = sub
    vc = np.vstack([v, v[ends]])
    origin = np.r_[np.arange(n), ends]  # cut-mesh vertex -> mesh vertex
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(vc, deep=True))
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(fc) + 1, 3, dtype=np.int64), deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(fc.ravel()), deep=True))
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetPolys(cells)
    dec = vtkDecimatePro()
    dec.SetInputData(poly)
    dec.SetTargetReduction(1.0 - n_target / n)
    dec.PreserveTopologyOn()
    dec.SplittingOff()
    dec.BoundaryVertexDeletionOff()
    dec.Update()
    out = dec.GetOutput()
    out_pts = vtk_to_numpy(out.GetPoints().GetData()).astype(np.float64)
    conn = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).astype(np.int64).reshape(-1, 3)
    found = _exact_rows(out_pts, vc)  # the filter keeps input points, bit for bit
    pf = origin[found][conn]
    keep = np.unique(np.r_[pf.ravel(), ends])
    slot = np.full(n, -1, dtype=np.int64)
    slot[keep] = np.arange(keep.shape[0])
    return ProxyMesh(keep, np.ascontiguousarray(slot[pf]), np.ascontiguousarray(slot[seg]))
