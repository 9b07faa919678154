"""Qt widgets of the viewer (PySide6 + pyvistaqt). They only bind to :class:`app.state.ViewerState`."""
