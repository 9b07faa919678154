"""The symfactor desktop viewer (Qt, pyvista) and the shared offscreen rendering path.

``app.state``, ``app.scene``, ``app.landmarking`` (raw scan landmarks and morphing) and
``app.demo`` import neither Qt nor VTK; ``app.render`` imports pyvista when
used; ``app.qt`` holds the widgets. Importing ``app`` or ``app.commands`` imports neither.
"""
