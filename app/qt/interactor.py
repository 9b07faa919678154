"""The viewer's 3D widget: a pyvista plotter that is also a Qt widget.

Two kinds, chosen by :func:`create_interactor` (environment variable
``SYMFACTOR_VIEWER_WIDGET=native|pyvistaqt``, default ``native``):

``native``
    ``NativeInteractor`` (:func:`native_interactor_class`): VTK's own
    ``QVTKRenderWindowInteractor`` on a plain ``QWidget`` with a native X window that VTK
    renders into directly (GLX, ``vtkXOpenGLRenderWindow``). Qt does not composite the 3D
    view, so a slider move costs the VTK render alone (with software OpenGL, the
    QOpenGLWidget's composition of the window was about a third of each frame).
    Only on X11 (the ``xcb`` Qt platform).
``pyvistaqt``
    ``pyvistaqt.QtInteractor``, a ``QOpenGLWidget`` rendering into a framebuffer object that Qt
    composites. Works on every Qt platform (also Wayland); the fallback when a native
    interactor cannot be made.

Both are full pyvista plotters (``renderers``, ``add_mesh``, ``render``, ``screenshot``,
``enable_surface_point_picking``, ``close``, ...), with ``.interactor`` the widget to lay out.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterator
from typing import Any

os.environ.setdefault("QT_API", "pyside6")

__all__ = ["create_interactor", "interactor_kind", "native_interactor_class", "NativeUnavailable",
           "ENV_VAR", "KINDS", "reclaim_gl_context"]

#: Environment variable choosing the widget: ``native`` (default) or ``pyvistaqt``.
ENV_VAR = "SYMFACTOR_VIEWER_WIDGET"
#: The widget kinds, the default first.
KINDS = ("native", "pyvistaqt")

_NATIVE_CLASS: type | None = None


class NativeUnavailable(RuntimeError):
    """A native-window interactor cannot be made here (not X11, or VTK without GLX)."""


def native_interactor_class() -> type:
    """The ``NativeInteractor`` class, built on first use.

    VTK's Qt module picks its base class when it is first imported, from
    ``vtkmodules.qt.QVTKRWIBase``; it has to be a plain ``QWidget`` with a native window.

    Raises
    ------
    NativeUnavailable
        If VTK's Qt module was already imported with another base class, or VTK has no X11
        OpenGL render window.
    """
    global _NATIVE_CLASS
    if _NATIVE_CLASS is not None:
        return _NATIVE_CLASS
    import PySide6.QtCore  # noqa: F401  (VTK's Qt module looks for an imported binding)
    import vtkmodules.qt

    vtkmodules.qt.PyQtImpl = "PySide6"
    vtkmodules.qt.QVTKRWIBase = "QWidget"
    from PySide6.QtWidgets import QWidget
    from vtkmodules.qt import QVTKRenderWindowInteractor as qvtk_module

    try:
        from vtkmodules.vtkRenderingOpenGL2 import vtkXOpenGLRenderWindow
    except ImportError as exc:
        raise NativeUnavailable(f"VTK has no X11 OpenGL render window ({exc})") from None
    base = qvtk_module.QVTKRenderWindowInteractor
    if base.__mro__[1] is not QWidget or qvtk_module.PyQtImpl != "PySide6":
        raise NativeUnavailable("vtkmodules.qt.QVTKRenderWindowInteractor was imported before with "
                                f"{qvtk_module.PyQtImpl} / {base.__mro__[1].__name__}, not PySide6 / QWidget")

    from pyvista.plotting import BasePlotter
    from pyvista.plotting.render_window_interactor import RenderWindowInteractor

    @contextlib.contextmanager
    def no_base_plotter_init() -> Iterator[None]:
        """PySide6 continues ``QWidget.__init__`` along the MRO into ``BasePlotter.__init__``
        (with no arguments); make that a no-op and call it properly afterwards (as pyvistaqt)."""
        init = BasePlotter.__init__
        BasePlotter.__init__ = lambda *a, **k: None
        try:
            yield
        finally:
            BasePlotter.__init__ = init

    class NativeInteractor(base, BasePlotter):  # type: ignore[misc, valid-type]
        """A pyvista plotter drawing into a native X window inside the Qt layout.

        A ``vtkmodules.qt.QVTKRenderWindowInteractor`` (``QWidget`` base) and a
        ``pyvista.BasePlotter`` in one object, like ``pyvistaqt.QtInteractor``; its render
        window is a ``vtkXOpenGLRenderWindow`` on the widget's X window, so ``render()`` draws
        straight to the screen.

        Parameters
        ----------
        parent : QWidget, optional
            Qt parent.
        **kwargs
            ``pyvista.BasePlotter`` arguments, e.g. ``shape=(1, 2), border=False``.
        """

        def __init__(self, parent: QWidget | None = None, **kwargs: Any) -> None:
            # Explicitly the X11 window: the VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow that
            # symfactor_app.render sets for the offscreen path must not apply to this on-screen window.
            render_window = vtkXOpenGLRenderWindow()
            with no_base_plotter_init():
                base.__init__(self, parent, rw=render_window)
            BasePlotter.__init__(self, **kwargs)
            self.interactor = self  # what to lay out (as pyvistaqt.QtInteractor)
            self.ren_win = render_window
            render_window.SetMultiSamples(0)
            for renderer in self.renderers:
                render_window.AddRenderer(renderer)
            self._off_screen = False
            # The widget's vtkGenericRenderWindowInteractor gets the Qt mouse and key events.
            self.iren = RenderWindowInteractor(self, interactor=render_window.GetInteractor())
            self.iren.interactor.RemoveObservers("MouseMoveEvent")
            self.iren.initialize()
            self.enable_trackball_style()
            self._observers: dict = {}
            self.iren.add_observer("KeyPressEvent", self.key_press_event)
            self.reset_key_events()
            self._first_time = False  # BasePlotter.render renders only after a "show"

        def render(self) -> None:  # QWidget.render would win in the MRO
            """Render now, synchronously (the Qt GUI thread only)."""
            if getattr(self, "_closed", False):
                return
            BasePlotter.render(self)

        def close(self) -> None:  # type: ignore[override]
            """Free the render window, then close the widget (returns None, as pyvistaqt).

            The render window is released here, not at interpreter exit: it owns an X display
            connection, and closing that after the X server is gone (pytest-xvfb stops Xvfb
            before the process exits) is a fatal Xlib I/O error, ``exit(1)``.
            """
            if getattr(self, "_closed", True):
                return
            render_window = self._RenderWindow
            BasePlotter.close(self)
            base.close(self)  # QWidget.close -> closeEvent -> Finalize
            render_window.Finalize()
            self._Iren.SetRenderWindow(None)
            self._RenderWindow = None  # the last reference: its X display closes now

        def resizeEvent(self, ev: Any) -> None:  # noqa: N802 (Qt name)
            if self._RenderWindow is not None:
                base.resizeEvent(self, ev)

        def closeEvent(self, ev: Any) -> None:  # noqa: N802
            if self._RenderWindow is not None:
                self._RenderWindow.Finalize()

    NativeInteractor.__name__ = NativeInteractor.__qualname__ = "NativeInteractor"
    _NATIVE_CLASS = NativeInteractor
    return _NATIVE_CLASS


def _default_kind() -> str:
    kind = os.environ.get(ENV_VAR, "").strip().lower() or KINDS[0]
    if kind not in KINDS:
        warnings.warn(f"{ENV_VAR}={kind!r} is not one of {', '.join(KINDS)}; using {KINDS[0]}",
                      stacklevel=3)
        kind = KINDS[0]
    return kind


_GLX_OK: bool | None = None


def _check_native_platform() -> None:
    """Raise :class:`NativeUnavailable` unless Qt runs on X11 with a working GLX.

    The GLX probe (VTK's ``SupportsOpenGL`` on a throwaway window, about 50 ms, once per
    process) turns a server without GLX into a fallback instead of a failed first render.
    """
    global _GLX_OK
    from PySide6.QtGui import QGuiApplication

    platform = QGuiApplication.platformName()
    if platform != "xcb":
        raise NativeUnavailable(f"the Qt platform is {platform!r}, not X11 ('xcb')")
    if _GLX_OK is None:
        from vtkmodules.vtkRenderingOpenGL2 import vtkXOpenGLRenderWindow

        probe = vtkXOpenGLRenderWindow()
        _GLX_OK = bool(probe.SupportsOpenGL())
        probe.Finalize()
        del probe  # its X display connection closes now
    if not _GLX_OK:
        raise NativeUnavailable("VTK found no usable OpenGL (GLX) on this X display")


def create_interactor(parent: Any = None, shape: tuple[int, int] = (1, 2), kind: str | None = None,
                      **kwargs: Any) -> Any:
    """The viewer's 3D widget: a pyvista plotter that is also a Qt widget.

    Parameters
    ----------
    parent : QWidget, optional
        Qt parent.
    shape : (int, int)
        Subplot grid (the viewer's :class:`~symfactor_app.render.SceneRenderer` wants ``(1, 2)``).
    kind : {"native", "pyvistaqt"}, optional
        Default: the ``SYMFACTOR_VIEWER_WIDGET`` environment variable, else ``"native"``.
        ``"native"`` falls back to ``"pyvistaqt"`` (with a warning) when it cannot be made.
    **kwargs
        More ``pyvista`` plotter arguments (``border=False`` by default).

    Returns
    -------
    NativeInteractor or pyvistaqt.QtInteractor
        ``interactor_kind(result)`` says which.
    """
    kind = _default_kind() if kind is None else kind
    if kind not in KINDS:
        raise ValueError(f"unknown interactor kind {kind!r}; use one of {', '.join(KINDS)}")
    kwargs.setdefault("border", False)
    if kind == "native":
        try:
            _check_native_platform()
            return native_interactor_class()(parent, shape=shape, **kwargs)
        except Exception as exc:  # any failure: the portable widget still works
            warnings.warn(f"native 3D view unavailable ({exc}); using pyvistaqt's QtInteractor",
                          stacklevel=2)
    from pyvistaqt import QtInteractor

    return QtInteractor(parent, shape=shape, auto_update=False, **kwargs)


def interactor_kind(plotter: Any) -> str:
    """``"native"`` or ``"pyvistaqt"``: which kind of widget ``plotter`` is."""
    return "native" if _NATIVE_CLASS is not None and isinstance(plotter, _NATIVE_CLASS) else "pyvistaqt"


def reclaim_gl_context(plotter: Any) -> None:
    """Make the live view's OpenGL context current again and re-read its GL state.

    An offscreen render (an export's EGL ``pv.Plotter``) makes its own context current and
    changes the GL viewport and scissor box. VTK's render window caches that state
    (``vtkOpenGLState``) instead of asking GL each frame, so the next live frame used the
    export's stale values: the left viewport (head, corner text, colour bar) was not drawn
    after a 1600x1200 export, and an 800x600 export left the view stretched and cropped until
    the window was resized (issue 12, defect 1). Call this after every offscreen render made
    while the window is open; it does not render.

    Parameters
    ----------
    plotter : NativeInteractor or pyvistaqt.QtInteractor
        The live 3D view (closed plotters are ignored).
    """
    ren_win = getattr(plotter, "ren_win", None)
    if ren_win is None or getattr(plotter, "_closed", False):
        return
    ren_win.MakeCurrent()  # pyvistaqt services this through its own WindowMakeCurrentEvent handler
    state = ren_win.GetState() if hasattr(ren_win, "GetState") else None
    if state is not None:
        state.Reset()  # drop the cached viewport / scissor / blend values; GL is asked again
