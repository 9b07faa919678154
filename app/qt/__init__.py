"""Qt widgets of the viewer (PySide6; the 3D view from :mod:`app.qt.interactor`: VTK's own Qt
widget on a native X window, or pyvistaqt's QtInteractor). They only bind to
:class:`app.state.ViewerState`."""
