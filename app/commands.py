"""``symfactor view``, ``symfactor render`` and ``symfactor compare-images``.

:func:`register` is called by ``symfactor_core.cli``; importing this module imports neither Qt
nor VTK: the handlers import :mod:`symfactor_app.qt` / :mod:`symfactor_app.render` when they
run (function-level imports kept so that every other ``symfactor`` command starts without
loading Qt and VTK), and ``resource`` is imported where used (POSIX only).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

from symfactor_core.commands.arguments import add_plane_argument, non_negative_number
from symfactor_core.errors import MeshInputError, SymfactorError
from symfactor_core.files import refuse_inputs, remove_stale_temporaries
from symfactor_core.methods import DEFAULT_METHOD, METHODS

from .viewmodel import parse_mode_spec

__all__ = ["register", "demo_view", "has_display", "cmd_view", "cmd_render", "cmd_compare_images",
           "render_clinical_views"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the viewer and rendering subcommands to the ``symfactor`` parser."""
    p = subparsers.add_parser("view", help="open the desktop viewer (scans and/or a model file)",
                              description="Open the symfactor viewer on mesh files and/or a model file.")
    p.add_argument("files", nargs="*", metavar="FILE",
                   help="mesh files (OBJ/PLY/STL/OFF/VTK/VTP), a model .npz or a session .symfactor")
    p.add_argument("--demo", action="store_true", help="also load the demo model and subject")
    p.add_argument("--exit-after-first-frame", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_view)

    p = subparsers.add_parser(
        "render", help="render a standard view offscreen to a PNG (no display needed)",
        description="Render a model or mesh offscreen (EGL) with the viewer's fixed camera; "
                    "deterministic pixel for pixel on one machine.")
    p.add_argument("source", metavar="MODEL|MESH", help="a model .npz, a mesh file, or 'demo'")
    p.add_argument("--view", choices=("contour", "compare", "mode"), default="mode",
                   help="contour: the symmetry plane and midline; compare: the mesh and its symmetrised self "
                        "with the distance map; mode (default): the model at --mode's scores coloured by its "
                        "displacement from the mean along the normal (red out, blue in)")
    p.add_argument("--mode", dest="mode_spec", default=None, metavar="SPEC",
                   help="mode scores in SD, e.g. sym:0=+3,asym:1=-2")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help="symmetrisation method of the compare view")
    add_plane_argument(p, "for the contour and compare views, as by symmetrise and build (the caption names it)")
    p.add_argument("--size", default="800x600", metavar="WxH")
    p.add_argument("-o", "--output", default="shot.png", metavar="PNG")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--sweep", default=None, metavar="MODES",
                   help="batch export along modes, e.g. sym:0,asym:1: a mesh and a PNG per mode and k "
                        "(coloured as --view mode, over the --range) and an animation per mode, into the "
                        "folder -o DIR")
    p.add_argument("--range", dest="sweep_range", default="shared", metavar="shared|per-mode|MM",
                   help="with --sweep: the colour range, symmetric about 0: 'shared' (default) one for every "
                        "frame, to the largest displacement of the sweep; 'per-mode' one for each mode's "
                        "frames; a number, +-that many mm for all")
    p.add_argument("--k", dest="k_list", default="-3,-1.5,0,1.5,3", metavar="LIST",
                   help="with --sweep: the scores in SD (default -3,-1.5,0,1.5,3)")
    p.add_argument("--animation", choices=("gif", "mp4", "none"), default="gif",
                   help="with --sweep: one animation per mode (mp4 needs imageio and imageio-ffmpeg)")
    p.add_argument("--no-meshes", action="store_true", help="with --sweep: PNGs only")
    p.set_defaults(func=cmd_render)
    # `--k -3,-1.5,0` : argparse takes a word starting with '-' for an option unless it looks
    # like one negative number; a comma list of numbers is a value too (`--k=-3,...` always works)
    if hasattr(p, "_negative_number_matcher"):
        p._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-[0-9.]+(,[-+]?[0-9.]+)+$")

    p = subparsers.add_parser(
        "compare-images", help="compare two PNG renders; non-zero exit when they differ",
        description="Print the pyvista.compare_images error between two images; exit 1 when it "
                    "exceeds the tolerance, 2 when an image cannot be read.")
    p.add_argument("a", metavar="A.png")
    p.add_argument("b", metavar="B.png")
    p.add_argument("--tolerance", type=tolerance_value, default=500.0,
                   help="largest allowed error (default 500; 0 = identical)")
    p.set_defaults(func=cmd_compare_images)


def tolerance_value(text: str) -> float:
    """``--tolerance``: a finite number >= 0 (NaN or inf would let any two images match)."""
    return non_negative_number(text)


def has_display() -> bool:
    """True when a Qt window can be shown: a Wayland display is set, or the X display of
    ``DISPLAY`` answers (a stale ``DISPLAY`` made Qt abort the process with SIGABRT)."""
    if sys.platform in ("win32", "darwin"):
        return True
    if os.environ.get("WAYLAND_DISPLAY"):
        return True
    name = os.environ.get("DISPLAY")
    return bool(name) and x_display_answers(name)


def x_display_answers(name: str) -> bool:
    """Whether an X server answers on display ``name`` (``XOpenDisplay`` through libX11; True
    when libX11 cannot be loaded, so that Qt decides)."""
    import ctypes
    import ctypes.util

    try:
        lib = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
    except OSError:
        return True
    lib.XOpenDisplay.restype = ctypes.c_void_p
    lib.XOpenDisplay.argtypes = [ctypes.c_char_p]
    lib.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = lib.XOpenDisplay(name.encode())
    if not handle:
        return False
    lib.XCloseDisplay(handle)
    return True


def cmd_view(args: argparse.Namespace) -> int:
    if not has_display() and not os.environ.get("QT_QPA_PLATFORM"):
        name = os.environ.get("DISPLAY")
        raise SymfactorError(
            (f"no display: DISPLAY is {name!r} but no X server answers there; " if name else
             "no display: the viewer needs an X or Wayland display (DISPLAY is not set); ")
            + "use 'symfactor render' for PNG views without one, or run under xvfb-run"
        )
    from .qt.launch import launch  # a window at once, then the heavy imports

    return launch(list(args.files), demo=bool(getattr(args, "demo", False)),
                  exit_after_first_frame=bool(getattr(args, "exit_after_first_frame", False)))


#: Largest mode score ``--mode`` accepts, in SD (beyond it a shape means nothing).
MAX_MODE_SD = 1000.0


def cmd_render(args: argparse.Namespace) -> int:
    from .render import parse_size, render_view

    size = parse_size(args.size)
    check_render_memory(size)
    if getattr(args, "sweep", None):
        return cmd_render_sweep(args, size)
    check_mode_spec(args.mode_spec)
    out = Path(args.output)
    check_png_output(out, args.overwrite, [] if str(args.source) == "demo" else [args.source])
    path = render_view(args.source, args.view, args.mode_spec, size, out, args.method,
                       overwrite=args.overwrite, plane_method=args.plane)
    print(path)
    if args.view in ("contour", "compare"):
        print(f"symmetry plane: {args.plane} fit (--plane)")
    return 0


def cmd_render_sweep(args: argparse.Namespace, size: tuple[int, int]) -> int:
    """``symfactor render MODEL --sweep sym:0,asym:1 --k -3,0,3 -o DIR``."""
    from .demo import demo_model
    from .loading import is_model_file, load_view_model
    from .sweep import export_sweep, parse_k_list, parse_sweep

    modes, ks = parse_sweep(args.sweep), parse_k_list(args.k_list)
    out = Path(args.output)
    if out.suffix.lower() == ".png":
        raise SymfactorError(f"--sweep writes a folder of files; give -o DIR, not the PNG name {out}")
    if str(args.source) == "demo":
        model = demo_model()
    elif is_model_file(args.source):
        refuse_inputs([out], [args.source], MeshInputError)
        model = load_view_model(args.source)
    else:
        raise SymfactorError(f"{args.source}: --sweep needs a model file (.npz) or 'demo', not a mesh")
    clim, per_mode = _sweep_range_arg(args.sweep_range)
    res = export_sweep(model, modes, ks, out, size, clim=clim, animation=args.animation,
                       meshes=not args.no_meshes, overwrite=args.overwrite, per_mode=per_mode)
    print(f"wrote {len(res.images)} PNGs, {len(res.meshes)} meshes and {len(res.animations)} animation(s) "
          f"to {out} ({res.ranges_text()}; index {res.index.name})")
    for note in res.notes:
        print(f"note: {note}")
    return 0


def _sweep_range_arg(text: str) -> tuple[tuple[float, float] | None, bool]:
    """``--range`` of a sweep: ``"shared"`` -> (None, False), ``"per-mode"`` -> (None, True), a
    positive number r (mm) -> ((-r, r), False)."""
    if text in ("shared", "per-mode"):
        return None, text == "per-mode"
    try:
        r = float(text)
    except ValueError:
        r = float("nan")
    if not (r > 0 and r < float("inf")):
        raise SymfactorError(f"--range must be 'shared', 'per-mode' or a number of mm above 0, got {text!r}")
    return (-r, r), False


#: Memory an offscreen render takes per pixel (colour, depth and the copies VTK, Mesa and the
#: PNG path make): measured 48 bytes (address space and resident, 256x256 against 4096x4096).
RENDER_BYTES_PER_PIXEL = 48
#: Address space the EGL/Mesa and VTK libraries add once loaded (measured 1.3 GB) and the resident
#: memory of a small render (measured 0.45 GB), rounded up.
RENDER_BASE_VIRTUAL = 1_400_000_000
RENDER_BASE_RESIDENT = 500_000_000


def _proc_kib(path: str, key: str) -> int | None:
    """A ``key: N kB`` value of a /proc file in bytes, or None."""
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def render_memory_needed(size: tuple[int, int]) -> tuple[int, int]:
    """(address space, resident memory) in bytes a render of ``size`` needs, 10 % margin included."""
    w, h = size
    pixels = w * h * RENDER_BYTES_PER_PIXEL
    vm_now = _proc_kib("/proc/self/status", "VmSize") or 0
    return int(1.1 * (vm_now + RENDER_BASE_VIRTUAL + pixels)), int(1.1 * (RENDER_BASE_RESIDENT + pixels))


def check_render_memory(size: tuple[int, int]) -> None:
    """Refuse, before rendering, a size whose buffers cannot fit in what the process may use.

    Compared: the address-space limit (``RLIMIT_AS``) and the available memory (``MemAvailable``
    of /proc/meminfo) with :func:`render_memory_needed`; where neither is known nothing is refused.
    """

    need_vm, need_rss = render_memory_needed(size)
    limits = []
    try:
        import resource  # POSIX only

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY and soft < need_vm:
            limits.append(f"the address-space limit (ulimit -v) is {soft / 2**30:.1f} GiB, "
                          f"the render needs about {need_vm / 2**30:.1f} GiB")
    except (ImportError, OSError, ValueError):
        pass
    avail = _proc_kib("/proc/meminfo", "MemAvailable")
    if avail is not None and avail + (_proc_kib("/proc/self/status", "VmRSS") or 0) < need_rss:
        limits.append(f"{avail / 2**30:.1f} GiB of memory is available, the render needs about "
                      f"{need_rss / 2**30:.1f} GiB")
    if limits:
        w, h = size
        raise SymfactorError(f"--size {w}x{h}: too large to render here ({'; '.join(limits)}); "
                             "use a smaller --size")


def check_mode_spec(spec: str | None) -> None:
    """Refuse ``--mode`` scores that are not finite or beyond ``MAX_MODE_SD`` (before rendering)."""

    for group, values in parse_mode_spec(spec).items():
        for index, k in values.items():
            if not math.isfinite(k):
                raise SymfactorError(f"--mode {group}:{index}={k}: the score must be a finite number of SD, e.g. +3")
            if abs(k) > MAX_MODE_SD:
                raise SymfactorError(f"--mode {group}:{index}={k:g}: scores beyond +-{MAX_MODE_SD:g} SD "
                                     "are not shapes the model describes; use a smaller score")


def check_png_output(out: Path, overwrite: bool, inputs: list) -> None:
    """Before rendering: ``out`` is a file name we may write (not an input, a folder or a file
    inside a file, and not an existing file without ``overwrite``)."""
    refuse_inputs([out], inputs, MeshInputError)
    if out.is_dir():
        raise MeshInputError("is a folder; give a PNG file name, e.g. -o view.png", out)
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise MeshInputError(f"cannot be written: {parent} is a file, not a folder", out)
            remove_stale_temporaries(parent)
            break
    if out.exists() and not overwrite:
        raise MeshInputError("the file exists; pass --overwrite or choose another name", out)


def cmd_compare_images(args: argparse.Namespace) -> int:

    from .render import compare_image_files

    tolerance = float(args.tolerance)
    if not (tolerance >= 0 and tolerance != float("inf")):  # also for callers that skip the parser
        raise SymfactorError(f"--tolerance must be a finite number >= 0, got {tolerance:g}")
    err = compare_image_files(args.a, args.b)
    if err > args.tolerance:
        print(f"images differ: error {err:.1f} > tolerance {args.tolerance:g}")
        return 1
    print(f"images match: error {err:.1f} <= tolerance {args.tolerance:g}")
    return 0


def demo_view(model_path: str | Path | None, out_dir: str | Path, *,
              exit_after_first_frame: bool = False) -> int:
    """``symfactor demo``: open the viewer on the model if a display exists, else write PNGs.

    Parameters
    ----------
    model_path : path of a saved model, or None for the built-in demo model (``symfactor_app.demo``)
    out_dir : where the standard views go when there is no display
    exit_after_first_frame : bool
        Close the viewer once it has drawn the model (tests, benchmarks).

    Returns
    -------
    int
        Exit status (0 on success).
    """
    if has_display():
        from .qt.main_window import run_viewer

        if model_path is None:
            return run_viewer([], demo=True, exit_after_first_frame=exit_after_first_frame)
        return run_viewer([str(model_path)], start_view="mode", exit_after_first_frame=exit_after_first_frame)
    from .render import render_standard_views

    paths = render_standard_views(model_path if model_path else "demo", out_dir)
    print(f"no display: wrote {len(paths)} standard views to {Path(out_dir).resolve()}:")
    for p in paths:
        print(f"  {p.resolve()}")
    return 0


def render_clinical_views(*args, **kwargs):  # noqa: ANN002, ANN003 - the extension hook of ``symfactor assess``
    """The clinical report's views (:func:`symfactor_app.clinical_views.render_clinical_views`)."""
    from .clinical_views import render_clinical_views as render

    return render(*args, **kwargs)
