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

from collections.abc import Callable
from importlib.metadata import EntryPoint, distributions
from types import ModuleType
from typing import Any

__all__ = ["GROUP", "extensions", "extension_function"]

#: The entry-point group.
GROUP = "symfactor.extensions"


def _entry_points() -> list[EntryPoint]:
    """Every ``symfactor.extensions`` entry point of every distribution on the path.

    Not :func:`importlib.metadata.entry_points`, which keeps only the first metadata of each
    distribution name: a stale ``symfactor.egg-info`` left in a checkout by a wheel build would
    hide the installed entry points whenever a command runs from the checkout's root.
    """
    seen: dict[tuple[str, str], EntryPoint] = {}
    for dist in distributions():
        for ep in dist.entry_points:
            if ep.group == GROUP:
                seen.setdefault((ep.name, ep.value), ep)
    return sorted(seen.values(), key=lambda e: (e.name, e.value))


def extensions() -> list[ModuleType]:
    """The extension modules that load, in entry-point name order (each module once)."""
    found: list[ModuleType] = []
    for ep in _entry_points():
        try:
            module = ep.load()
        except ModuleNotFoundError:  # an optional dependency of that extension is not installed
            continue
        if module not in found:
            found.append(module)
    return found


def extension_function(name: str) -> Callable[..., Any] | None:
    """The first extension's function ``name``, or None when no installed extension has one."""
    for module in extensions():
        fn = getattr(module, name, None)
        if callable(fn):
            return fn
    return None
