"""The ``symfactor`` command.

Each subcommand lives in a module of :mod:`symfactor_core.commands` with an
``add_parser(subparsers)`` function that sets ``func`` on its parser. The viewer and rendering
commands come from the app, found through the ``symfactor.extensions`` entry points
(:mod:`symfactor_core.extensions`): the core never imports the app.
Errors of our own type end the command with exit status 2 and a one-line reason on stderr.

The command modules are imported when the parser is made (:func:`make_parser`), and only the
ones it needs: the whole set for ``--help`` and the core's commands, none of them for a command
an extension adds (``view``, ``render``, ``compare-images``). Importing them all (the clinical
package, scipy.stats, trimesh, the pipeline) took 1.55 s of the viewer's start-up, against 0.23 s
for what ``symfactor view`` needs of the core (``python -c "import symfactor_core.cli"``, median
of 3, load below 1; issue 12's start-up target is a window within 1.5 s).
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence
from contextlib import AbstractContextManager

from . import __version__
from ._workers import signal_handler
from .errors import Cancelled, SymfactorError
from .extensions import extensions
from .files import os_error_text

#: The core's commands (modules of :mod:`symfactor_core.commands`), in --help order.
CORE_COMMANDS = ("build", "symmetrise", "demo", "info", "evaluate", "correspond", "assess", "anova", "dataset")


def make_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``symfactor`` parser; with ``command`` the name of a command that is not the core's
    (an extension's, such as ``view``), the core's command modules are left unimported."""
    parser = argparse.ArgumentParser(
        prog="symfactor",
        description=(
            "Symmetry-factored statistical modelling of 3D head shape: symmetry-plane "
            "alignment, symmetrisation, symmetry-aware GPA, symmetric + asymmetric PCA models, "
            "their evaluation and a viewer."
        ),
    )
    parser.add_argument("--version", action="version", version=f"symfactor {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    if command is None or command in CORE_COMMANDS:
        for name in CORE_COMMANDS:
            importlib.import_module(f"{__package__}.commands.{name}").add_parser(sub)
    for extension in extensions():  # viewer, render, compare-images when the app is installed
        if callable(getattr(extension, "register", None)):
            extension.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``symfactor`` console script; returns the exit status."""
    words = list(sys.argv[1:] if argv is None else argv)
    first = next((w for w in words if not w.startswith("-")), None)
    parser = make_parser(first) if first is not None and first not in CORE_COMMANDS else make_parser()
    if first is not None and first not in CORE_COMMANDS and first not in _commands_of(parser):
        parser = make_parser()  # not an extension's command either: the full parser says so
    args = parser.parse_args(words)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    with _sigterm_unwinds():
        return _run(args)


def _sigterm_unwinds() -> AbstractContextManager[None]:
    """While a command runs, SIGTERM ends it as Ctrl-C does (exit status 143): the stack unwinds,
    so a file being written is removed and worker pools are shut down (killed by default, a run
    left its pool's semaphores to the resource tracker's "leaked semaphore" warning). The handler
    before is put back after (the command may run inside another program, e.g. the tests)."""

    def terminate(signum: int, frame: object) -> None:
        raise _Terminated()

    return signal_handler(signal.SIGTERM, terminate)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread (a KeyboardInterrupt, so that every cleanup that runs for
    Ctrl-C runs for it too)."""


def _run(args: argparse.Namespace) -> int:
    try:
        return int(args.func(args) or 0)
    except _Terminated:
        print("symfactor: terminated", file=sys.stderr)
        return 143
    except Cancelled as exc:
        print(f"symfactor: cancelled: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("symfactor: interrupted", file=sys.stderr)
        return 130
    except SymfactorError as exc:
        print(f"symfactor: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output went away (``symfactor info m.npz | head``)
        _silence_stdout()
        return 1
    except OSError as exc:  # a file problem no command turned into its own error
        print(f"symfactor: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print("symfactor: error: out of memory; the inputs are too large for the memory available "
              "(try fewer or smaller inputs, or a machine with more memory)", file=sys.stderr)
        return 2


def _commands_of(parser: argparse.ArgumentParser) -> set[str]:
    """The subcommand names of a parser."""
    return {name for action in parser._actions if isinstance(action, argparse._SubParsersAction)
            for name in action.choices}


def _one_line(text: str) -> str:
    """``text`` on one line (a message must never spill over several)."""
    return " ".join(text.split())


def os_error_line(exc: OSError) -> str:
    """``<file>: <reason>`` for an OSError, e.g. ``out/report.md: no space left on device``."""
    reason = os_error_text(exc)
    names = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    if not names:
        return reason
    if len(names) == 2:
        return f"{names[0]} -> {names[1]}: {reason}"
    return f"{names[0]}: {reason}"


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that Python's exit flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
