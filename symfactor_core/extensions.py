"""Commands that other installed packages add to ``symfactor``, found through entry points.

The core never imports the app (an import-linter contract in ``pyproject.toml`` checks it).
The viewer, ``render`` and ``compare-images`` commands, and the demo's rendered views, live in
``symfactor_app.commands``; the app announces that module in its package metadata::

    [project.entry-points."symfactor.extensions"]
    viewer = "symfactor_app.commands"

and the core finds it with :func:`importlib.metadata.entry_points` at run time. An extension
module may define ``register(subparsers)`` (add subcommands) and ``demo_view(model_path,
out_dir) -> int`` (what ``symfactor demo`` shows after building). An extension whose own
dependencies are missing (the app installed without PySide6 or pyvista) is skipped silently,
as the app commands always were.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from types import ModuleType

__all__ = ["GROUP", "extensions", "extension_function"]

#: The entry-point group.
GROUP = "symfactor.extensions"


def extensions() -> list[ModuleType]:
    """The extension modules that load, in entry-point name order."""
    found = []
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        try:
            found.append(ep.load())
        except ModuleNotFoundError:  # an optional dependency of that extension is not installed
            continue
    return found


def extension_function(name: str):
    """The first extension's function ``name``, or None when no installed extension has one."""
    for module in extensions():
        fn = getattr(module, name, None)
        if callable(fn):
            return fn
    return None
