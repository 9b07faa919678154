"""Long work off the UI thread: a function run in a QThread with progress and cancel."""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QThread, Signal, Slot

from symfactor_core.errors import Cancelled, SymfactorError

__all__ = ["Worker", "start_worker"]


class Worker(QObject):
    """Runs ``fn(progress, cancel)`` in a thread.

    ``progress(done, total, text="")`` emits :attr:`progressed`; ``cancel()`` returns True once
    :meth:`request_cancel` was called (the function should then raise
    ``symfactor_core.errors.Cancelled``). Exactly one of :attr:`finished` (result),
    :attr:`failed` (message) or :attr:`cancelled` is emitted, then :attr:`done`.
    """

    progressed = Signal(int, int, str)
    finished = Signal(object)
    failed = Signal(str)
    cancelled = Signal()
    done = Signal()

    def __init__(self, fn: Callable[[Callable[..., None], Callable[[], bool]], Any], name: str = "work") -> None:
        super().__init__()
        self.fn = fn
        self.name = name
        self._cancel = threading.Event()

    def request_cancel(self) -> None:
        self._cancel.set()

    def is_cancelled(self) -> bool:
        return self._cancel.is_set()

    @Slot()
    def run(self) -> None:
        def progress(done: int, total: int, text: str = "") -> None:
            self.progressed.emit(int(done), int(total), str(text))

        try:
            result = self.fn(progress, self.is_cancelled)
        except Cancelled:
            self.cancelled.emit()
        except SymfactorError as exc:
            self.failed.emit(str(exc))
        except Exception as exc:  # a bug: still report it, never kill the window
            self.failed.emit(f"{self.name} failed unexpectedly: {type(exc).__name__}: {exc}\n\n"
                             + traceback.format_exc(limit=3))
        else:
            if self._cancel.is_set():
                self.cancelled.emit()
            else:
                self.finished.emit(result)
        self.done.emit()


def start_worker(parent: QObject, worker: Worker) -> QThread:
    """Move ``worker`` to a new QThread (child of ``parent``) and start it."""
    thread = QThread(parent)
    worker.moveToThread(thread)
    thread.started.connect(worker.run)
    worker.done.connect(thread.quit)
    thread.finished.connect(worker.deleteLater)
    thread.start()
    return thread
