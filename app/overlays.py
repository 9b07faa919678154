"""The 2D text of the 3D views at fixed, legible pixel sizes (issue 12 defect 8).

Corner captions, colour bars (the bar, its tick labels and its title), the subject's side
labels and the orientation marker are plain ``vtkTextActor`` / ``vtkScalarBarActor`` objects
placed in *viewport pixels* by :func:`layout` before every frame, so their size does not shrink
with the viewport (``vtkCornerAnnotation`` scaled the corner text to 7-9 px, 5 px for a long
title) and nothing overlaps:

- a caption is wrapped (at word boundaries) to the width of its viewport, so the two captions
  of a side-by-side view never run into each other when the viewport narrows;
- a colour bar's tick labels sit under the bar and its title above it (``vtkScalarBarActor``
  drew its own title over the labels at the viewer's sizes); the stack moves up above the
  orientation marker when the viewport is too narrow for both side by side.

:func:`text_boxes` gives each actor's box in window pixels (what the tests check).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
from vtkmodules.vtkRenderingCore import vtkTextActor, vtkTextRenderer

__all__ = ["CAPTION_PX", "LABEL_PX", "TITLE_PX", "SIDE_PX", "MARKER_PX", "MARGIN_PX", "ColourBar",
           "Caption", "ViewportOverlays", "wrap_to_width", "text_boxes"]

#: Font sizes in pixels (VTK's points at its 72 dpi): corner captions, colour-bar tick labels
#: and titles, the subject's R / L on the sides, the orientation marker.
CAPTION_PX = 15
LABEL_PX = 13
TITLE_PX = 14
SIDE_PX = 20
MARKER_PX = 13
#: Gap between the viewport's edge and the text, and between stacked items, pixels.
MARGIN_PX = 8
GAP_PX = 4
BAR_HEIGHT_PX = 12
TEXT_COLOR = (0.1, 0.1, 0.1)
#: Opacity of the white box behind each text (0: none).
TEXT_BACKGROUND_OPACITY = 0.6


def _text_actor(size: int, bold: bool = False) -> vtkTextActor:
    t = vtkTextActor()
    t.SetTextScaleModeToNone()  # the font size is in pixels, whatever the viewport's size
    t.GetPositionCoordinate().SetCoordinateSystemToViewport()
    tp = t.GetTextProperty()
    tp.SetFontSize(size)
    tp.SetFontFamilyToArial()
    tp.SetColor(*TEXT_COLOR)
    tp.SetBold(bold)
    tp.SetShadow(False)
    # a light box behind the text keeps it legible where it lies over a dark mesh
    tp.SetBackgroundColor(1.0, 1.0, 1.0)
    tp.SetBackgroundOpacity(TEXT_BACKGROUND_OPACITY)
    return t


def _text_width(actor: vtkTextActor, text: str) -> int:
    """Width in pixels of ``text`` (one line) in ``actor``'s text property."""
    if not text:
        return 0
    bbox = [0, 0, 0, 0]
    vtkTextRenderer.GetInstance().GetBoundingBox(actor.GetTextProperty(), text, bbox, 72)
    return int(bbox[1] - bbox[0] + 1)


def wrap_to_width(text: str, fits) -> str:  # noqa: ANN001 - fits: str -> bool
    """``text`` with each line broken at spaces so that ``fits(line)`` holds (a single word too
    long stays on its own line)."""
    out: list[str] = []
    for para in text.split("\n"):
        words = para.split(" ")
        line = ""
        for w in words:
            cand = w if not line else f"{line} {w}"
            if line and not fits(cand):
                out.append(line)
                line = w
            else:
                line = cand
        out.append(line)
    return "\n".join(out)


@dataclass
class Caption:
    """The corner caption of one viewport: top left, wrapped to the viewport's width."""

    text: str
    actor: vtkTextActor = field(default_factory=lambda: _text_actor(CAPTION_PX))
    _laid_out: tuple = ()

    def __post_init__(self) -> None:
        tp = self.actor.GetTextProperty()
        tp.SetJustificationToLeft()
        tp.SetVerticalJustificationToTop()
        self.actor.SetInput(self.text)

    def set_text(self, text: str) -> None:
        if text != self.text:
            self.text = text
            self._laid_out = ()

    def layout(self, w: int, h: int) -> None:
        if self._laid_out == (w, h, self.text):
            return
        room = max(w - 2 * MARGIN_PX, 40)
        self.actor.SetInput(wrap_to_width(self.text, lambda s: _text_width(self.actor, s) <= room))
        self.actor.SetPosition(MARGIN_PX, h - MARGIN_PX)
        self._laid_out = (w, h, self.text)


class ColourBar:
    """A horizontal colour bar: the bar (``vtkScalarBarActor`` without its own title and
    labels), three tick labels under it (lo, middle, hi, ``%.1f``) and the title above it."""

    def __init__(self, lookup_table: Any, clim: tuple[float, float], title: str, values: Any = None) -> None:
        bar = vtkScalarBarActor()
        bar.SetLookupTable(lookup_table)
        bar.SetOrientationToHorizontal()
        bar.SetDrawTickLabels(False)
        bar.SetTitle("")
        bar.SetBarRatio(1.0)
        bar.SetMaximumNumberOfColors(256)
        bar.SetDrawFrame(False)
        bar.SetDrawBackground(False)
        bar.GetPositionCoordinate().SetCoordinateSystemToViewport()
        bar.GetPosition2Coordinate().SetCoordinateSystemToViewport()
        self.bar = bar
        self.title = _text_actor(TITLE_PX)
        self.title.GetTextProperty().SetJustificationToCentered()
        self.title.GetTextProperty().SetVerticalJustificationToBottom()
        self.title.SetInput(title)
        self.title_text = title
        self.labels = [_text_actor(LABEL_PX) for _ in range(3)]
        for t, just in zip(self.labels, ("Left", "Centered", "Right"), strict=True):
            getattr(t.GetTextProperty(), f"SetJustificationTo{just}")()
            t.GetTextProperty().SetVerticalJustificationToBottom()
        self.set_range(clim, values)

    def set_range(self, clim: tuple[float, float], values: Any = None) -> None:
        """Label the bar with ``clim``; an end that the finite ``values`` pass reads "<lo" or ">hi"
        (those values are drawn in the end colour), as the report's bars show it with an arrow."""
        lo, hi = float(clim[0]), float(clim[1])
        texts = [f"{lo:.1f}", f"{0.5 * (lo + hi):.1f}", f"{hi:.1f}"]
        if values is not None:
            v = np.asarray(values, dtype=float)
            v = v[np.isfinite(v)]
            if v.size and v.min() < lo:
                texts[0] = "<" + texts[0]
            if v.size and v.max() > hi:
                texts[2] = ">" + texts[2]
        for t, text in zip(self.labels, texts, strict=True):
            t.SetInput(text)

    def set_title(self, title: str) -> None:
        self.title_text = title
        self.title.SetInput(title)

    def _fit_title(self, w: int) -> int:
        """Wrap the title to the viewport's width; returns its number of lines."""
        room = w - 2 * MARGIN_PX
        text = wrap_to_width(self.title_text, lambda t: _text_width(self.title, t) <= room)
        self.title.SetInput(text)
        return text.count("\n") + 1

    @property
    def actors(self) -> list[Any]:
        return [self.bar, self.title, *self.labels]

    def height(self) -> int:
        n = str(self.title.GetInput()).count("\n") + 1
        return LABEL_PX + GAP_PX + BAR_HEIGHT_PX + GAP_PX + (TITLE_PX + 3) * n + 4

    def layout(self, w: int, h: int, base: int) -> None:
        """Put the stack's bottom at ``base`` pixels above the viewport's bottom edge."""
        bar_w = self.width(w)
        x0 = int((w - bar_w) / 2)
        lab_y = base
        bar_y = lab_y + LABEL_PX + GAP_PX + 2
        self.bar.SetPosition(x0, bar_y)
        self.bar.SetPosition2(bar_w, BAR_HEIGHT_PX)
        for t, x in zip(self.labels, (x0, x0 + bar_w // 2, x0 + bar_w), strict=True):
            t.SetPosition(x, lab_y)
        self.title.SetPosition(x0 + bar_w // 2, bar_y + BAR_HEIGHT_PX + GAP_PX)

    def width(self, w: int) -> int:
        """The bar's width in a viewport ``w`` pixels wide (at least its title's, up to the
        viewport's width less the margins); wraps the title when it is wider."""
        self._fit_title(w)
        bar_w = int(min(max(0.4 * w, 120), 360, w - 2 * MARGIN_PX))
        title_w = max(_text_width(self.title, t) for t in str(self.title.GetInput()).split("\n"))
        return max(bar_w, min(title_w, w - 2 * MARGIN_PX))


class ViewportOverlays:
    """Everything 2D in one viewport: caption, colour bars, side labels, orientation marker."""

    def __init__(self) -> None:
        self.caption: Caption | None = None
        self.bars: list[ColourBar] = []
        self.sides: tuple[vtkTextActor, vtkTextActor] | None = None
        self.marker: vtkTextActor | None = None
        #: the orientation marker's text on one line (:func:`symfactor_app.render.orientation_text`)
        self.marker_text = ""

    def add_sides_and_marker(self) -> list[vtkTextActor]:
        left, right = _text_actor(SIDE_PX, bold=True), _text_actor(SIDE_PX, bold=True)
        left.GetTextProperty().SetVerticalJustificationToCentered()
        right.GetTextProperty().SetJustificationToRight()
        right.GetTextProperty().SetVerticalJustificationToCentered()
        marker = _text_actor(MARKER_PX)
        marker.GetTextProperty().SetJustificationToRight()
        marker.GetTextProperty().SetVerticalJustificationToBottom()
        self.sides, self.marker = (left, right), marker
        return [left, right, marker]

    @property
    def actors(self) -> list[Any]:
        out: list[Any] = [] if self.caption is None else [self.caption.actor]
        for b in self.bars:
            out += b.actors
        if self.sides is not None:
            out += list(self.sides)
        if self.marker is not None:
            out.append(self.marker)
        return out

    def layout(self, w: int, h: int) -> None:
        """Place every item for a viewport of ``w`` x ``h`` pixels."""
        if w <= 0 or h <= 0:
            return
        if self.caption is not None:
            self.caption.layout(w, h)
        if self.sides is not None:
            self.sides[0].SetPosition(MARGIN_PX, h // 2)
            self.sides[1].SetPosition(w - MARGIN_PX, h // 2)
        marker_w = 0
        if self.marker is not None:
            self.marker.SetPosition(w - MARGIN_PX, MARGIN_PX)
            # one line, or one line per axis ("right: L" / "up: S") when the viewport is narrow
            one = self.marker_text
            lines = one if _text_width(self.marker, one) <= w - 2 * MARGIN_PX - SIDE_PX else \
                "\n".join(x.strip() for x in one.replace("  (", "   (").split("   ") if x.strip())
            self.marker.SetInput(lines)
            marker_w = max(_text_width(self.marker, ln) for ln in lines.split("\n"))
            marker_h = (MARKER_PX + 3) * (lines.count("\n") + 1)
        base = MARGIN_PX
        for bar in self.bars:
            bw = bar.width(w)
            right_end = (w + bw) // 2 + _text_width(bar.labels[2], str(bar.labels[2].GetInput())) // 2
            if marker_w and right_end + 2 * GAP_PX > w - MARGIN_PX - marker_w:
                base = max(base, MARGIN_PX + marker_h + 2 * GAP_PX)  # above the marker's rows
            bar.layout(w, h, base)
            base += bar.height()


def text_boxes(renderer: Any, actors: list[Any]) -> list[tuple[str, tuple[float, float, float, float], int]]:
    """(text, (x0, x1, y0, y1) window pixels, font size px) of each visible non-empty text actor
    of ``renderer`` (its boxes moved from viewport to window pixels)."""
    out = []
    ox, oy = renderer.GetOrigin()
    for a in actors:
        if not isinstance(a, vtkTextActor) or not a.GetVisibility() or not str(a.GetInput() or ""):
            continue
        bb = [0.0] * 4
        a.GetBoundingBox(renderer, bb)  # relative to the actor's position (viewport pixels)
        px, py = a.GetPositionCoordinate().GetComputedViewportValue(renderer)
        x, y = ox + px, oy + py
        out.append((str(a.GetInput()), (bb[0] + x, bb[1] + x, bb[2] + y, bb[3] + y),
                    int(a.GetTextProperty().GetFontSize())))
    return out
