"""``python -m symfactor_app [FILE...]`` (``python -m app`` from a checkout): start the viewer.

The same as ``symfactor view``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    prog = "python -m app" if __package__ == "app" else "python -m symfactor_app"
    parser = argparse.ArgumentParser(prog=prog, description="The symfactor viewer (as 'symfactor view').")
    parser.add_argument("files", nargs="*", metavar="FILE")
    parser.add_argument("--demo", action="store_true", help="load the demo model and subject")
    args = parser.parse_args(argv)
    from .qt.main_window import run_viewer  # Qt is loaded only when the viewer starts (not for --help)

    return run_viewer(args.files, demo=args.demo)


if __name__ == "__main__":
    sys.exit(main())
