"""Qt widgets of the viewer (PySide6; the 3D view from :mod:`symfactor_app.qt.interactor`: VTK's own Qt
widget on a native X window, or pyvistaqt's QtInteractor). They only bind to
:class:`symfactor_app.state.ViewerState` and call :mod:`symfactor_app.actions`."""
