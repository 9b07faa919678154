"""``python -m app [FILE...]``: start the symfactor viewer."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m app", description="The symfactor viewer.")
    parser.add_argument("files", nargs="*", metavar="FILE")
    parser.add_argument("--demo", action="store_true", help="load the demo model and subject")
    args = parser.parse_args(argv)
    from .qt.main_window import run_viewer

    return run_viewer(args.files, demo=args.demo)


if __name__ == "__main__":
    sys.exit(main())
