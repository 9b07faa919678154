"""The one progress-and-cancel protocol of every long computation.

Every long function of the core (the pipeline, symmetrisation of many meshes, template morphing,
the evaluation loops) and the app's background workers take the same two optional callables:

``progress(done, total, text="")``
    Called as work is done: ``done`` of ``total`` units (integers, ``0 <= done <= total``) and a
    short text saying what is being done ("symmetrise", "morph: stiffness 3 of 6"). The GUI's
    workers, the CLI's tqdm bars and tests all accept this one signature.
``cancel() -> bool``
    Polled between units of work; once it returns True the function raises
    :class:`~symfactor_core.errors.Cancelled` and leaves its inputs untouched.

A function made of stages maps each stage onto a share of its own ``total`` with
:func:`sub_progress`, so a caller sees one monotone count whatever the stages are.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from .errors import Cancelled

__all__ = ["Progress", "Cancel", "report", "check_cancel", "sub_progress", "fraction_progress", "STEPS"]


class Progress(Protocol):
    """``progress(done, total, text="")``; see the module docstring."""

    def __call__(self, done: int, total: int, text: str = "") -> None: ...


#: ``cancel() -> bool``; True means stop.
Cancel = Callable[[], bool]

#: Units used by functions that only know a fraction of their work (template morphing).
STEPS = 1000


def report(progress: Progress | None, done: int, total: int, text: str = "") -> None:
    """Call ``progress`` if given, with ``done`` clipped to 0..total."""
    if progress is not None:
        total = max(int(total), 0)
        progress(min(max(int(done), 0), total), total, text)


def check_cancel(cancel: Cancel | None, what: str = "the work") -> None:
    """Raise :class:`Cancelled` ("{what} was cancelled") if ``cancel()`` returns True."""
    if cancel is not None and cancel():
        raise Cancelled(f"{what} was cancelled")


def sub_progress(progress: Progress | None, start: int, stop: int, total: int, text: str = "") -> Progress | None:
    """A progress callback for one stage that fills ``start..stop`` of the parent's ``total``.

    The stage reports ``(d, n, t)`` in its own units; the parent sees
    ``(start + (stop - start) * d / n, total, t or text)``.
    """
    if progress is None:
        return None

    parent_total = total
    parent_text = text

    # parameter names as in Progress (a caller may pass them by keyword)
    def stage(done: int, total: int, text: str = "") -> None:
        share = (done / total) if total > 0 else 1.0
        report(progress, start + round((stop - start) * min(max(share, 0.0), 1.0)), parent_total, text or parent_text)

    return stage


def fraction_progress(progress: Progress | None, fraction: float, text: str = "") -> None:
    """Report a fraction 0..1 of the work as ``round(fraction * STEPS)`` of :data:`STEPS`."""
    report(progress, round(min(max(float(fraction), 0.0), 1.0) * STEPS), STEPS, text)
