"""State -> what to draw: meshes, scalars, colour ranges, line segments, plane quad, camera.

Plain numpy, no VTK: :mod:`symfactor_app.render` turns a :class:`Scene` into pyvista actors (offscreen or
in the Qt interactor). A scene built twice from the same state is equal array for array, which
with the fixed camera per view makes renders deterministic.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symfactor_core import geometry
from symfactor_core.topology import SymmetricTopology

from .landmarking import CorrespondenceState
from .lod import ProxyMesh
from .state import ViewerState, range_caption
from .subjects import SymmetryAnalysis, aligned_vertices, no_topology_error, tilt_degrees
from .viewmodel import ViewModel

__all__ = [
    "MeshItem", "LinesItem", "PointsItem", "Camera", "Scene", "correspondence_scene",
    "midline_segments", "contour_vertices", "pair_segments", "export_name", "lifted", "plane_quad", "front_camera",
    "vertex_normals",
    "contour_scene", "compare_scene", "mode_scene", "scores_title", "build_scene", "pending_compare_scene", "auto_range",
    "normal_displacement", "signed_range", "extremes", "extremes_text", "CONTOUR_COLOR", "SURFACE_COLOR", "SIGNED_CMAP",
]

CONTOUR_COLOR = (0.85, 0.05, 0.05)  # red, as in the paper's Fig. 1
PAIRS_COLOR = (0.1, 0.35, 0.95)
PLANE_COLOR = (0.2, 0.6, 1.0)
SURFACE_COLOR = (0.86, 0.84, 0.80)
LANDMARK_COLOR = (0.1, 0.35, 0.95)  # placed landmarks, blue
SELECTED_COLOR = (1.0, 0.75, 0.0)  # the landmark the next click places or moves, amber
RESIDUAL_CMAP = "PuBu"  # light = close to the scan; the red contour stays visible
DISTANCE_CMAP = "viridis"
#: The model explorer's map: displacement from the mean along the mean's outward normal, red
#: outward and blue inward (the clinical signed maps' colours), over a range symmetric about 0.
SIGNED_CMAP = "RdBu_r"
#: The midline contour over a red-blue map, where a red one would vanish in the red areas.
DARK_CONTOUR_COLOR = (0.05, 0.05, 0.05)
#: The model explorer's colour-bar title (a range caption is appended).
MODE_SCALAR_TITLE = "+ out / - in from the mean (mm)"
#: How the compare view's caption names each symmetrisation method.
METHOD_CAPTIONS = {
    "euclidean": "Euclidean (left-right average)",
    "laplacian": "Laplacian (bending only)",
    "regularised": "regularised (Laplacian + Euclidean)",
}


@dataclass(frozen=True, eq=False)
class MeshItem:
    """A triangle mesh to draw.

    Attributes
    ----------
    key : str
        Stable name; the renderer updates the actor of the same key in place.
    points : (N, 3) float, mm
    faces : (F, 3) int
    scalars : (N,) float or None
        Per-vertex values (mm) shown with ``cmap`` over ``clim``.
    viewport : int
        0 (left / only) or 1 (right, compare view).
    """

    key: str
    points: NDArray[np.float64]
    faces: NDArray[np.int64]
    scalars: NDArray[np.float64] | None = None
    clim: tuple[float, float] | None = None
    cmap: str = DISTANCE_CMAP
    color: tuple[float, float, float] = SURFACE_COLOR
    opacity: float = 1.0
    scalar_title: str | None = None
    viewport: int = 0
    style: str = "surface"
    normals: NDArray[np.float32] | None = None  # (N, 3) unit vertex normals, computed if None
    culling: str | None = None  # "back" or "front": those faces are not drawn (VTK face culling)


@dataclass(frozen=True, eq=False)
class LinesItem:
    """Line segments: ``points (P, 3)`` mm joined by ``segments (E, 2)`` indices.

    Drawn as tubes of ``width / 4`` mm radius (the same pixels in every OpenGL context), or with
    ``tube=False`` as OpenGL lines of ``width / 2`` pixels (a drag's frames: no tube to rebuild).
    """

    key: str
    points: NDArray[np.float64]
    segments: NDArray[np.int64]
    color: tuple[float, float, float] = CONTOUR_COLOR
    width: float = 4.0
    viewport: int = 0
    tube: bool = True


@dataclass(frozen=True, eq=False)
class PointsItem:
    """Points drawn as spheres of ``radius`` mm (landmarks): ``points (P, 3)`` mm."""

    key: str
    points: NDArray[np.float64]
    color: tuple[float, float, float] = LANDMARK_COLOR
    radius: float = 1.5
    viewport: int = 0


@dataclass(frozen=True)
class Camera:
    """A fixed perspective camera (mm), 30 degree view angle.

    ``half_width`` (mm, optional): half the width that must fit across a viewport at the focal
    point; the renderer moves the camera back when a narrow viewport would crop it (the
    cameras here ask for the object's width plus 10 %, so that in the viewer's narrow side by
    side panels ears and shoulders stay in view; wider viewports keep the height-fitted view).
    """

    position: tuple[float, float, float]
    focal_point: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    half_width: float | None = None


@dataclass(eq=False)
class Scene:
    """Everything one frame shows."""

    view: str
    n_viewports: int = 1
    meshes: list[MeshItem] = field(default_factory=list)
    lines: list[LinesItem] = field(default_factory=list)
    points: list[PointsItem] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    camera: Camera | None = None
    #: "subject": the meshes are in the subject's symmetry frame (+x = the subject's left, +y up,
    #: +z forward), so the renderer labels the subject's L and R on the sides of each view and
    #: the orientation marker L / S / A; None: an arbitrary frame (a posed or raw scan), the
    #: marker shows x / y / z and no sides are named.
    frame: str | None = None

    def signature(self) -> tuple:
        """What must match for an in-place update (same actors, same topology)."""
        return (
            self.view, self.n_viewports, self.frame,
            tuple((m.key, m.points.shape[0], id(m.faces), m.scalars is not None, m.viewport,
                   m.style, m.scalar_title, m.opacity, m.culling) for m in self.meshes),
            tuple((ln.key, ln.points.shape[0], ln.segments.shape[0], ln.viewport, ln.tube) for ln in self.lines),
            # points (landmarks) are not part of it: the renderer re-adds only their actor when
            # their number changes, so placing a landmark does not rebuild the scan
            tuple((pt.key, pt.viewport) for pt in self.points),
        )


# ---------------------------------------------------------------------------- geometry helpers
def midline_segments(faces: NDArray[np.int64], topology: SymmetricTopology) -> NDArray[np.int64]:
    """(E, 2) mesh edges whose two ends are both self-symmetric: the symmetry contour."""
    return _midline_segments_cached(_FacesKey(faces), topology.n_vertices, topology.midline.tobytes())


class _FacesKey:
    """Hashable by identity wrapper so a faces array can key an lru_cache."""

    def __init__(self, faces: NDArray) -> None:
        self.faces = faces

    def __hash__(self) -> int:
        return id(self.faces)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _FacesKey) and other.faces is self.faces


@lru_cache(maxsize=8)
def _midline_segments_cached(fk: _FacesKey, n: int, midline_bytes: bytes) -> NDArray[np.int64]:
    f = np.asarray(fk.faces, dtype=np.int64)
    mid = np.zeros(n, dtype=bool)
    mid[np.frombuffer(midline_bytes, dtype=np.int64)] = True
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = e[mid[e[:, 0]] & mid[e[:, 1]]]
    e = np.unique(np.sort(e, axis=1), axis=0)
    return e


def pair_segments(topology: SymmetricTopology, n: int = 60) -> NDArray[np.int64]:
    """(n, 2) an evenly spread sample of (left, right) pairs, deterministic."""
    if topology.n_pairs == 0:
        return np.zeros((0, 2), dtype=np.int64)
    idx = np.linspace(0, topology.n_pairs - 1, min(n, topology.n_pairs)).round().astype(np.int64)
    return topology.pairs[idx]


def plane_quad(normal: NDArray, point: NDArray, half_size: float) -> NDArray[np.float64]:
    """(4, 3) corners of a square of side ``2 half_size`` mm in the plane, centred at ``point``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    up = np.array([0.0, 1.0, 0.0])
    u = up - (up @ n) * n
    if np.linalg.norm(u) < 1e-6:
        u = np.array([0.0, 0.0, 1.0]) - n[2] * n
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    p = np.asarray(point, float)
    s = float(half_size)
    return np.array([p + s * (u + w), p + s * (u - w), p + s * (-u - w), p + s * (-u + w)])


def front_camera(points: NDArray, distance_factor: float = 1.5, drop: float = 0.05) -> Camera:
    """Camera looking at the face (-z direction, from +z), fitted to the points' bounds.

    ``drop`` lowers the focal point by that fraction of the height, lifting the object clear of
    the scalar bar at the bottom of the image.
    """
    p = np.asarray(points, float)
    lo, hi = p.min(axis=0), p.max(axis=0)
    c = 0.5 * (lo + hi)
    c[1] -= drop * float(hi[1] - lo[1])
    radius = 0.5 * float(np.max(hi - lo))
    d = distance_factor * radius / np.tan(np.radians(15.0))
    d = max(d, 1.0)
    return Camera(position=(float(c[0]), float(c[1]), float(c[2] + d)),
                  focal_point=(float(c[0]), float(c[1]), float(c[2])),
                  half_width=0.55 * float(hi[0] - lo[0]))


def vertex_normals(points: NDArray, faces: NDArray[np.int64]) -> NDArray[np.float32]:
    """(N, 3) unit area-weighted vertex normals as float32 (smooth shading of deformed meshes).

    :func:`symfactor_core.geometry.vertex_normals` cast for VTK (measured on the 11,248-vertex
    head: 8.3 ms a call against 6.9 ms for the former cached-incidence copy, bit-identical
    float32 normals, so no cache is kept).
    """
    return geometry.vertex_normals(points, faces).astype(np.float32)


def lifted(points: NDArray, faces: NDArray[np.int64], lift_mm: float = 0.4,
           normals: NDArray | None = None) -> NDArray[np.float64]:
    """Points moved ``lift_mm`` along their vertex normals (lines drawn on a surface stay visible)."""
    p = np.asarray(points, dtype=np.float64)
    return p + lift_mm * (vertex_normals(p, faces) if normals is None else normals)


def normal_displacement(model: ViewModel, points: NDArray) -> NDArray[np.float64]:
    """Displacement of a shape from the model's mean along the mean's outward normal.

    Positive where the shape stands out beyond the mean surface, negative where it lies inside,
    so +k SD and -k SD of a mode read with opposite signs (the length ``|points - mean|`` reads
    the same for both).

    Parameters
    ----------
    model : ViewModel
        Its mean's normals are computed once (:meth:`ViewModel.mean_normals`).
    points : (N, 3) float, mm
        A shape in the model's correspondence.

    Returns
    -------
    (N,) float64, mm
        ``(points - mean) . n`` per vertex.
    """
    return np.einsum("ij,ij->i", np.asarray(points, dtype=float) - model.mean, model.mean_normals())


def signed_range(color_range: tuple[float, float] | None, values: NDArray | None) -> tuple[float, float]:
    """A colour range symmetric about 0 for a signed map.

    Parameters
    ----------
    color_range : (lo, hi) float, mm, or None
        The app's range (:attr:`ViewerState.color_range`); None when each map scales itself.
    values : (N,) float, mm, or None
        The map's values, used when ``color_range`` is None.

    Returns
    -------
    (-r, r) : tuple of float, mm
        r the larger of ``|lo|`` and ``|hi|``, or the largest ``|values|``; 1 if that is 0.
    """
    if color_range is not None:
        r = max(abs(float(color_range[0])), abs(float(color_range[1])))
    else:
        r = float(np.max(np.abs(values))) if values is not None and np.size(values) else 0.0
    r = r if r > 0 else 1.0
    return -r, r


def auto_range(*values: NDArray | None) -> tuple[float, float]:
    """(0, max) over the given per-vertex values, mm; (0, 1) if all are empty or zero."""
    m = max((float(np.max(v)) for v in values if v is not None and np.size(v)), default=0.0)
    return (0.0, m if m > 0 else 1.0)


# ---------------------------------------------------------------------------- views
def contour_scene(vertices: NDArray, faces: NDArray[np.int64], topology: SymmetricTopology | None,
                  plane: tuple[NDArray, float, NDArray] | None = None, show_contour: bool = True,
                  show_plane: bool = True, show_pairs: bool = False, n_pairs: int = 60,
                  title: str = "") -> Scene:
    """The symmetry view of one mesh in its own frame.

    Parameters
    ----------
    vertices : (N, 3) float, mm
    faces : (F, 3) int
    topology : SymmetricTopology or None
        Without it only the surface is drawn.
    plane : (normal (3,), offset mm, point (3,)), optional
        The fitted symmetry plane, drawn as a translucent square.
    """
    v = np.asarray(vertices, dtype=np.float64)
    sc = Scene(view="contour", camera=front_camera(v))
    # translucent when pair lines are shown: they run through the head
    sc.meshes.append(MeshItem("surface", v, faces, opacity=0.45 if (show_pairs and topology is not None) else 1.0))
    if topology is not None and show_contour:
        sc.lines.append(LinesItem("contour", lifted(v, faces), midline_segments(faces, topology),
                                  CONTOUR_COLOR, 8.0))
    if topology is not None and show_pairs:
        sc.lines.append(LinesItem("pairs", v, pair_segments(topology, n_pairs), PAIRS_COLOR, 3.0))
    if plane is not None:
        normal, offset, point = plane
        if show_plane:
            half = 0.5 * float(np.max(v.max(axis=0) - v.min(axis=0))) * 0.9
            quad = plane_quad(normal, point, half)
            sc.meshes.append(MeshItem("plane", quad, _QUAD_FACES, color=PLANE_COLOR, opacity=0.3))
        tilt = tilt_degrees(normal)
        sc.texts.append((0, f"{title}\nplane n = ({normal[0]:+.3f}, {normal[1]:+.3f}, {normal[2]:+.3f}),"
                            f" d = {offset:+.1f} mm, tilt from x = {tilt:.1f} deg"))
    elif title:
        sc.texts.append((0, title))
    return sc


_QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
_QUAD_FACES.setflags(write=False)


def compare_scene(analysis: SymmetryAnalysis, faces: NDArray[np.int64],
                  color_range: tuple[float, float] | None = None, overlay: bool = False,
                  topology: SymmetricTopology | None = None, title: str = "") -> Scene:
    """Original (plane-aligned) and its symmetrised version with the distance map (mm).

    Side by side with one shared camera (two viewports); with ``overlay`` both in one viewport,
    the symmetrised mesh as a wireframe over the coloured original. Both use one colour range:
    ``color_range`` if given, else (0, max distance).
    """
    clim = color_range or auto_range(analysis.distance)
    d = analysis.distance
    title_bar = "distance (mm)"
    pts = np.concatenate([analysis.aligned, analysis.symmetrised])
    if overlay:
        sc = Scene(view="compare", n_viewports=1, camera=front_camera(pts), frame="subject")
        sc.meshes.append(MeshItem("original", analysis.aligned, faces, d, clim, scalar_title=title_bar))
        sc.meshes.append(MeshItem("symmetrised", analysis.symmetrised, faces, color=(0.1, 0.1, 0.1),
                                  opacity=0.35, style="wireframe"))
    else:
        sc = Scene(view="compare", n_viewports=2, camera=front_camera(pts), frame="subject")
        sc.meshes.append(MeshItem("original", analysis.aligned, faces, d, clim, scalar_title=title_bar))
        sc.meshes.append(MeshItem("symmetrised", analysis.symmetrised, faces, d, clim, viewport=1))
        if topology is not None:
            sc.lines.append(LinesItem("contour", lifted(analysis.aligned, faces),
                                      midline_segments(faces, topology), CONTOUR_COLOR, 8.0, 0))
            sc.lines.append(LinesItem("contour_sym", lifted(analysis.symmetrised, faces),
                                      midline_segments(faces, topology), CONTOUR_COLOR, 8.0, 1))
    method = METHOD_CAPTIONS.get(analysis.method, analysis.method)
    distance = f"distance: mean {analysis.mean_distance:.2f} mm, max {analysis.max_distance:.2f} mm"
    if overlay:
        sc.texts.append((0, f"{title}\noriginal (aligned to x = 0)\nsymmetrised: {method}\n{distance}"))
    else:  # each half names what it shows (short captions: the side-by-side viewports are narrow)
        sc.texts.append((0, f"{title}\noriginal (aligned to x = 0)\n{distance}"))
        sc.texts.append((1, f"symmetrised: {method}"))
    return sc


def mode_scene(model: ViewModel, scores: dict[str, NDArray] | None = None,
               color_range: tuple[float, float] | None = None, show_contour: bool = True,
               title: str | None = None, proxy: ProxyMesh | None = None) -> Scene:
    """The model explorer: the mesh at ``scores`` (SD) coloured by its displacement from the mean
    along the mean's outward normal (:func:`normal_displacement`; red out, blue in).

    The colour range is symmetric about 0 (:func:`signed_range`: the app's fixed range ``(lo,
    hi)`` is drawn as plus and minus its larger end). The camera is fitted to the mean, so it stays put while
    sliders move. With ``proxy`` (a slider drag's frames, :mod:`symfactor_app.lod`) the coarse
    mesh on the proxy's vertices is drawn (key ``model_draft``), with the same colours and colour
    range as the full mesh.
    """
    pts = model.fast_shape(scores)  # the slider path (see ViewModel.fast_shape)
    disp = normal_displacement(model, pts)
    clim = signed_range(color_range, disp)
    # the inside of the head is not drawn: through the eye and mouth openings its back faces
    # showed the far side's colours, which read as a change of the eyes
    cull = "back" if model.faces_point_outward() else "front"
    sc = Scene(view="mode", camera=_model_camera(model), frame="subject")
    contour = show_contour and model.topology is not None
    if proxy is not None:
        p = pts[proxy.keep]
        nrm = vertex_normals(p, proxy.faces)
        sc.meshes.append(MeshItem("model_draft", p, proxy.faces, disp[proxy.keep], clim,
                                  scalar_title=MODE_SCALAR_TITLE, cmap=SIGNED_CMAP, normals=nrm, culling=cull))
        if contour and len(proxy.segments):
            sc.lines.append(LinesItem("contour", lifted(p, proxy.faces, normals=nrm), proxy.segments,
                                      DARK_CONTOUR_COLOR, 8.0, tube=False))
    else:
        nrm = vertex_normals(pts, model.faces)
        sc.meshes.append(MeshItem("model", pts, model.faces, disp, clim,
                                  scalar_title=MODE_SCALAR_TITLE, cmap=SIGNED_CMAP, normals=nrm, culling=cull))
        if contour:
            ends, seg = contour_vertices(model.faces, model.topology)  # the tube's input: 2 x 99, not 11k
            sc.lines.append(LinesItem("contour", pts[ends] + 0.4 * nrm[ends], seg, DARK_CONTOUR_COLOR, 8.0))
    caption = title if title is not None else scores_title(scores)
    sc.texts.append((0, f"{caption}\n{extremes_text(disp)}"))
    return sc


def extremes(signed: NDArray) -> tuple[float, float]:
    """(largest outward, largest inward) of a signed map (N,), mm, both >= 0 (0.0, never -0.0)."""
    return max(float(np.max(signed)), 0.0) + 0.0, max(-float(np.min(signed)), 0.0) + 0.0


def extremes_text(signed: NDArray) -> str:
    """``"max out 23.8 / in 14.5 mm"``: a signed map's (N,) :func:`extremes`, so a map clipped by
    a fixed colour range still says how far the shape goes."""
    out, inw = extremes(signed)
    return f"max out {out:.1f} / in {inw:.1f} mm"


_CAMERA_CACHE: list[tuple[ViewModel, Camera]] = []


def _model_camera(model: ViewModel) -> Camera:
    """The model explorer's camera, fitted to the mean: made once per model (each slider frame
    used to recompute it from the 11k mean vertices, about 0.3 ms)."""
    if not _CAMERA_CACHE or _CAMERA_CACHE[0][0] is not model:
        _CAMERA_CACHE[:] = [(model, front_camera(model.mean, 1.6, 0.09))]
    return _CAMERA_CACHE[0][1]


def contour_vertices(faces: NDArray[np.int64], topology: SymmetricTopology) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The symmetry contour on its own vertices: ``(ends, segments)`` with ``ends`` (K,) the
    mesh vertices on :func:`midline_segments` and ``segments`` (E, 2) indices into ``ends``."""
    return _contour_vertices_cached(_FacesKey(midline_segments(faces, topology)))  # once per mesh, not per frame


@lru_cache(maxsize=8)
def _contour_vertices_cached(sk: _FacesKey) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    seg = sk.faces  # midline_segments' cached array, so its identity keys this cache too
    ends, local = np.unique(seg, return_inverse=True)
    return ends, local.reshape(seg.shape)


#: Most non-zero modes the model explorer's caption names one by one; more (a random sample
#: sets 10) are counted, their scores are in the side panel (issue 12 defect 8: the 10-mode
#: title was shrunk to 5 px).
MAX_TITLE_MODES = 4


def scores_title(scores: dict[str, NDArray] | None) -> str:
    """The model explorer's caption: :func:`describe_scores` for up to :data:`MAX_TITLE_MODES`
    non-zero modes, else how many modes are set per group and where their scores are."""
    n = {g: int(np.count_nonzero(np.asarray(s))) for g, s in (scores or {}).items()}
    if sum(n.values()) <= MAX_TITLE_MODES:
        return describe_scores(scores)
    groups = ", ".join(f"{k} {g}" for g, k in n.items() if k)
    return f"{sum(n.values())} modes set ({groups}); their scores are in the Model explorer panel"


def describe_scores(scores: dict[str, NDArray] | None) -> str:
    """``"sym 0 = +3.0 SD, asym 1 = -2.0 SD"`` for the non-zero scores ("mean" if none)."""
    parts = []
    for g, s in (scores or {}).items():
        for i in np.flatnonzero(np.asarray(s)):
            parts.append(f"{g} {i} = {float(s[i]):+.1f} SD")
    return ", ".join(parts) if parts else "mean"


def _oriented_camera(points: NDArray, rotation: NDArray, distance_factor: float = 1.5) -> Camera:
    """Like :func:`front_camera` but looking at the face of a head rotated by ``rotation``
    (template frame -> scan frame), so a posed scan is seen from the front."""
    p = np.asarray(points, float)
    r = np.asarray(rotation, float)
    local = p @ r  # into the template's axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    c_local = 0.5 * (lo + hi)
    radius = 0.5 * float(np.max(hi - lo))
    d = max(distance_factor * radius / np.tan(np.radians(15.0)), 1.0)
    c = r @ c_local
    pos = c + d * (r @ np.array([0.0, 0.0, 1.0]))
    up = r @ np.array([0.0, 1.0, 0.0])
    return Camera(tuple(float(x) for x in pos), tuple(float(x) for x in c), tuple(float(x) for x in up),
                  half_width=0.55 * float(hi[0] - lo[0]))


@dataclass(frozen=True, eq=False)
class _MorphGeometry:
    """What the raw scan view draws of one morph result, computed once per result."""

    result: Any  # kept so its id is not reused while cached
    template: Any
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    residual: NDArray[np.float64]
    normals: NDArray[np.float64]
    segments: NDArray[np.int64]
    contour_scan: NDArray[np.float64]
    contour_morphed: NDArray[np.float64]


_MORPH_CACHE: list[_MorphGeometry] = []


def _morph_geometry(result: Any, template: Any) -> _MorphGeometry:
    """The morph result's arrays, normals and lifted contours, the same arrays (by identity) for
    the same result and template, so re-building the raw scan view for a landmark selection
    recomputes none of them and the renderer updates none of them (issue 12 defect 4)."""
    if _MORPH_CACHE and _MORPH_CACHE[0].result is result and _MORPH_CACHE[0].template is template:
        return _MORPH_CACHE[0]
    tf = np.asarray(template.faces, dtype=np.int64)
    mv = np.asarray(result.vertices, dtype=np.float64)
    nrm = vertex_normals(mv, tf)
    g = _MorphGeometry(result, template, mv, tf, np.asarray(result.residual, dtype=np.float64), nrm,
                       midline_segments(tf, template.topology), lifted(mv, tf, 0.6, nrm), lifted(mv, tf, 0.4, nrm))
    _MORPH_CACHE[:] = [g]
    return g


def correspondence_scene(cs: CorrespondenceState, color_range: tuple[float, float] | None = None,
                         show_contour: bool = True) -> Scene:
    """The raw scan view: the scan with its landmarks and, after a morph, the morphed template.

    Parameters
    ----------
    cs : CorrespondenceState
    color_range : (lo, hi) mm, optional
        Of the residual map (default: 0 to the 99th percentile of the residual).

    Returns
    -------
    Scene
        Before a morph one viewport: the scan (grey), the placed landmarks (blue spheres) and
        the selected one (amber). After a morph two linked viewports: left the scan with the
        morphed symmetry contour (red) on it, right the morphed template coloured by its
        distance to the scan (mm, scalar bar) with its contour. Landmark spheres have a
        radius of 0.8 % of the scan's size.
    """
    scan = cs.scan
    if scan is None:
        return Scene(view="correspondence",
                     texts=[(0, "no raw scan loaded: open one in the Raw scan panel")])
    v = np.asarray(scan.vertices, dtype=np.float64)
    res = cs.result
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    radius = 0.008 * size
    cam = front_camera(v)
    if res is not None:
        rot = np.asarray(res.report.get("similarity", {}).get("rotation", np.eye(3)), float)
        cam = _oriented_camera(v, rot)
    sc = Scene(view="correspondence", n_viewports=1 if res is None else 2, camera=cam)
    sc.meshes.append(MeshItem("scan", v, scan.faces))
    lm = cs.landmarks
    sel = cs.selected_name
    # every placed landmark in one item, the selected one also as a larger amber sphere around
    # its blue one: a selection change alters the one-point "selected" item only
    placed = np.array(list(lm.values()), dtype=np.float64).reshape(-1, 3)
    sc.points.append(PointsItem("landmarks", placed, LANDMARK_COLOR, radius))
    chosen = lm[sel].reshape(1, 3) if sel is not None and sel in lm else np.zeros((0, 3))
    sc.points.append(PointsItem("selected", chosen, SELECTED_COLOR, 1.4 * radius))  # always there:
    # a fixed set of items keeps landmark edits in-place updates
    total = len(cs.names)
    nxt = f"; click places {sel}" if cs.mode == "place" and sel is not None else ""
    if cs.mode == "delete":
        nxt = "; click deletes the nearest landmark"
    sc.texts.append((0, f"{scan.name}: raw scan, {scan.n_vertices} vertices\n"
                        f"{sum(1 for n in lm if n in cs.names)} of {total} template landmarks placed{nxt}"))
    if res is not None:
        g = _morph_geometry(res, cs.template)
        mv, tf, r, nrm = g.vertices, g.faces, g.residual, g.normals
        clim = color_range or (0.0, max(float(np.percentile(r, 99)), 1e-3))
        sc.meshes.append(MeshItem("morphed", mv, tf, r, clim, cmap=RESIDUAL_CMAP,
                                  scalar_title="residual (mm)", viewport=1, normals=nrm))
        if show_contour:
            sc.lines.append(LinesItem("contour", g.contour_scan, g.segments, CONTOUR_COLOR, 6.0, 0))
            sc.lines.append(LinesItem("contour_morphed", g.contour_morphed, g.segments, CONTOUR_COLOR, 6.0, 1))
        sc.texts.append((1, f"morphed template ({len(mv)} v, symmetric)\nresidual median "
                            f"{np.median(r):.2f}, 95% {np.percentile(r, 95):.2f}, max {r.max():.1f} mm"))
    return sc


def pending_compare_scene(state: ViewerState) -> Scene:
    """The compare view while the selected subject's symmetrisation is not stored yet (view
    ``"compare-pending"``): the plane-aligned original in the layout and camera the result
    will have, with a "symmetrising…" caption, so the view does not jump when the result
    arrives (issue 12 defect 9)."""
    subj = state.subject
    assert subj is not None
    aligned = aligned_vertices(subj, state.plane_method)
    sc = Scene(view="compare-pending", n_viewports=1 if state.overlay else 2, camera=front_camera(aligned),
               frame="subject")
    sc.meshes.append(MeshItem("original", aligned, subj.faces))
    sc.texts.append((0, f"{subj.name}\nsymmetrising ({state.method})…"))
    if not state.overlay:
        sc.texts.append((1, "symmetrised: computing…"))
    return sc


def _file_stem(text: str) -> str:
    """``text`` as a file name stem: letters, digits and ``. + - _`` kept, runs of anything
    else one ``_``."""
    stem = re.sub(r"[^A-Za-z0-9.+\-]+", "_", text).strip("_.")
    return stem or "view"


def export_name(state: ViewerState, suffix: str = ".ply") -> str:
    """The default file name for exporting what the current view shows (issue 12 defect 9:
    the dialog said ``mesh.ply`` whatever was exported).

    Meshes (``.ply``, ...): the subject (``demo_head_0.ply``), its symmetrisation
    (``demo_head_0_symmetrised_euclidean.ply``), the model at the slider scores
    (``demo_model_sym_0_+3.0_SD.ply``, ``demo_model_mean.ply``), the raw scan or its morph
    (``raw_scan_morphed.ply``). Images (``.png``) also name the view of a subject
    (``demo_head_0_symmetry.png``) and of a raw scan without a morph (``raw_scan_landmarks.png``).

    Parameters
    ----------
    state : ViewerState
    suffix : str
        The file type, with its dot.
    """
    image = suffix.lower() == ".png"
    if state.view == "mode":
        m = state.model
        stem = "model" if m is None else f"{m.name} {describe_scores(state.scores)}"
    elif state.view == "correspondence":
        cs = state.correspondence
        name = cs.scan.name if cs.scan is not None else "scan"
        stem = f"{name} morphed" if cs.result is not None else (f"{name} landmarks" if image else name)
    else:
        subj = state.subject
        name = subj.name if subj is not None else "scan"
        if state.view == "compare" and state.analysis() is not None:
            stem = f"{name} symmetrised {state.method}"
        else:
            stem = f"{name} symmetry" if image else name
    return _file_stem(stem.replace("=", "").replace(",", "")) + suffix


def build_scene(state: ViewerState, proxy: ProxyMesh | None = None) -> Scene:
    """The scene for the state's current view (an empty scene when there is nothing to show).

    Reads only what the state stores and computes no analysis: the compare view of a subject
    whose symmetrisation is not stored yet is :func:`pending_compare_scene` (the actions layer
    computes it, :func:`symfactor_app.actions.analyse_selected`).

    Raises
    ------
    MeshInputError
        For the compare view of a mesh with no symmetric topology.

    With ``proxy`` (a slider drag) the model explorer draws the model's drag proxy
    (:func:`mode_scene`).
    """
    return _with_range_captions(_state_scene(state, proxy), state.range_mode)


def _with_range_captions(scene: Scene, mode: str) -> Scene:
    """Every colour bar's title says whether its range is the app-wide fixed one or the map's
    own, and the range (:func:`symfactor_app.state.range_caption`)."""
    scene.meshes = [replace(m, scalar_title=f"{m.scalar_title}, {range_caption(mode, m.clim)}")
                     if m.scalar_title is not None and m.clim is not None else m for m in scene.meshes]
    return scene


def _state_scene(state: ViewerState, proxy: ProxyMesh | None = None) -> Scene:
    if state.view == "correspondence":
        return correspondence_scene(state.correspondence, state.color_range, state.show_contour)
    if state.view == "mode":
        if state.model is None:
            return Scene(view="mode", texts=[(0, "no model loaded")])
        return mode_scene(state.model, state.scores, state.color_range, state.show_contour, proxy=proxy)
    subj = state.subject
    if subj is None:
        return Scene(view=state.view, texts=[(0, "no scan loaded")])
    if state.view == "contour":
        return contour_scene(subj.vertices, subj.faces, subj.topology, state.plane(), state.show_contour,
                             state.show_plane, state.show_pairs, state.n_pairs_shown, subj.name)
    if subj.topology is None:
        raise no_topology_error(subj)
    a = state.analysis()
    if a is None:
        return pending_compare_scene(state)
    return compare_scene(a, subj.faces, state.color_range, state.overlay, subj.topology, subj.name)
