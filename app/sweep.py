"""Batch export along modes (issue 12, researcher exports): meshes and PNGs of the model at a
list of k (SD) for chosen modes, all with one shared colour range, and an animation per mode.

``symfactor render MODEL --sweep sym:0,asym:1 --k -3,-1.5,0,1.5,3 -o DIR`` and the viewer's
File > Export mode sweep… both call :func:`export_sweep`. Files written into ``DIR``:

``<group><i>_k<k>.ply`` / ``.png``
    The model with mode ``(group, i)`` at ``k`` SD (all other scores 0), vertex order of the
    model; the PNG is the model explorer's view (fixed camera) coloured by the displacement
    from the mean along the mean's outward normal (red out, blue in), over one range, symmetric
    about 0, shared by every frame of the sweep.
``<group><i>.gif`` (``.mp4``)
    The PNGs of that mode in the order of the k list, as an animated GIF (Pillow, always
    available) or an MP4 (needs the optional ``imageio`` and ``imageio-ffmpeg``).
``sweep.csv``
    One row per frame: group, mode, k (SD), the largest displacement from the mean (mm, its
    length), the mesh and PNG names, the shared range, and (since the fifth session, last so
    that readers by position keep working) the largest outward and inward displacement along the
    mean's normal (mm).

Every file is written atomically; an existing file is replaced only with ``overwrite``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from symfactor_core.errors import MeshInputError, SymfactorError
from symfactor_core.files import atomic_write
from symfactor_core.progress import Cancel, Progress, check_cancel, report

from .loading import save_mesh
from .render import DEFAULT_SIZE, SceneRenderer, _write_png, offscreen_plotter
from .scene import extremes, mode_scene, normal_displacement, signed_range
from .state import range_text
from .viewmodel import ViewModel

__all__ = ["parse_sweep", "parse_k_list", "sweep_range", "export_sweep", "SweepResult", "ANIMATIONS",
           "mp4_available"]

ANIMATIONS = ("none", "gif", "mp4")
#: Seconds each frame of an animation is shown.
FRAME_SECONDS = 0.5


def parse_sweep(text: str) -> list[tuple[str, int]]:
    """``"sym:0,asym:1"`` -> ``[("sym", 0), ("asym", 1)]`` (also ``pca:0`` for a PCA model)."""
    out = []
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        g, sep, i = part.partition(":")
        if not sep or not g.strip() or not i.strip().isdigit():
            raise SymfactorError(f"--sweep {text!r}: each mode is GROUP:INDEX, e.g. sym:0,asym:1")
        out.append((g.strip(), int(i)))
    if not out:
        raise SymfactorError("--sweep names no mode; e.g. --sweep sym:0,asym:1")
    return out


def parse_k_list(text: str) -> list[float]:
    """``"-3,-1.5,0,1.5,3"`` -> the k values in SD (finite, at most 1000 in size)."""
    try:
        ks = [float(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        raise SymfactorError(f"--k {text!r} is not a list of numbers, e.g. -3,-1.5,0,1.5,3") from None
    if not ks or not all(math.isfinite(k) and abs(k) <= 1000 for k in ks):
        raise SymfactorError(f"--k {text!r}: give finite scores in SD (|k| <= 1000), e.g. -3,-1.5,0,1.5,3")
    return ks


def mp4_available() -> bool:
    """Whether MP4 animations can be written (``imageio`` with its ffmpeg plugin)."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def _check_modes(model: ViewModel, modes: Sequence[tuple[str, int]]) -> None:
    for g, i in modes:
        if g not in model.groups:
            raise SymfactorError(f"the model has no {g!r} modes (it has {', '.join(model.groups)})")
        if not 0 <= i < model.groups[g].n_modes:
            raise SymfactorError(f"{g} mode {i} does not exist ({model.groups[g].n_modes} {g} modes)")


def _scores(model: ViewModel, g: str, i: int, k: float) -> dict[str, np.ndarray]:
    s = {name: np.zeros(grp.n_modes) for name, grp in model.groups.items()}
    s[g][i] = k
    return s


def sweep_range(model: ViewModel, modes: Sequence[tuple[str, int]], ks: Sequence[float]) -> tuple[float, float]:
    """The shared colour range, mm: ``(-r, r)``, r the largest displacement along the mean's
    normal (in or out) over every frame (:func:`symfactor_app.scene.normal_displacement`)."""
    _check_modes(model, modes)
    r = max(float(np.abs(normal_displacement(model, model.shape(_scores(model, g, i, k)))).max())
            for g, i in modes for k in ks)
    return signed_range(None, np.array([r]))


def _k_text(k: float) -> str:
    return f"{k:+.2f}".rstrip("0").rstrip(".") if k else "0"


@dataclass
class SweepResult:
    """What :func:`export_sweep` wrote: meshes, PNGs, animations (paths), the index CSV, each
    mode's colour range (mm; one shared by all unless ``per_mode``); ``notes`` says what was left
    out (an MP4 without imageio)."""

    meshes: list[Path] = field(default_factory=list)
    images: list[Path] = field(default_factory=list)
    animations: list[Path] = field(default_factory=list)
    index: Path | None = None
    clims: dict[tuple[str, int], tuple[float, float]] = field(default_factory=dict)
    per_mode: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def clim(self) -> tuple[float, float]:
        """The widest of the modes' ranges (the shared one unless ``per_mode``), mm."""
        return max(self.clims.values(), key=lambda c: c[1] - c[0], default=(-1.0, 1.0))

    def ranges_text(self) -> str:
        """``"one colour range, ±21.4 mm"``, or per mode ``"sym 0 ±29.8, asym 0 ±4.4 mm"``."""
        if self.per_mode:
            return ", ".join(f"{g} {i} {range_text(c)}" for (g, i), c in self.clims.items()) + " mm"
        return f"one colour range, {range_text(self.clim)} mm"


def _write_animation(path: Path, frames: list[np.ndarray], kind: str, overwrite: bool) -> None:
    if kind == "gif":
        from PIL import Image

        ims = [Image.fromarray(f[..., :3]) for f in frames]
        buf = io.BytesIO()
        ims[0].save(buf, format="GIF", save_all=True, append_images=ims[1:],
                    duration=int(FRAME_SECONDS * 1000), loop=0)
        data = buf.getvalue()

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                fh.write(data)
    else:
        import tempfile

        import imageio.v2 as imageio

        with tempfile.TemporaryDirectory() as d:  # ffmpeg takes the format from the file name
            f = Path(d) / "anim.mp4"
            imageio.mimwrite(f, [x[..., :3] for x in frames], format="FFMPEG", fps=1.0 / FRAME_SECONDS,
                             macro_block_size=1)
            data = f.read_bytes()

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                fh.write(data)

    atomic_write(path, write, overwrite=overwrite, error=MeshInputError, what=f"{kind.upper()} animation")


def export_sweep(model: ViewModel, modes: Sequence[tuple[str, int]], ks: Sequence[float], out_dir: str | Path,
                 size: tuple[int, int] = DEFAULT_SIZE, clim: tuple[float, float] | None = None,
                 animation: str = "gif", meshes: bool = True, overwrite: bool = False,
                 progress: Progress | None = None, cancel: Cancel | None = None,
                 per_mode: bool = False) -> SweepResult:
    """Write the model along each of ``modes`` at each of ``ks`` SD into ``out_dir``.

    Parameters
    ----------
    model : ViewModel
    modes : list of (group, index)
    ks : list of float, SD
    out_dir : folder, created if needed
    size : (width, height) pixels of the PNGs
    clim : (lo, hi) mm, optional
        The colour range of every frame; default :func:`sweep_range` (one range for all).
    per_mode : bool
        Without ``clim``: each mode's frames share a range of their own (:func:`sweep_range` of
        that mode), so a mode of a few mm is not drawn pale beside one of 30 mm.
    animation : {"gif", "mp4", "none"}
        An MP4 without imageio is left out and said so in ``notes``.
    meshes : bool
        Also write each frame's mesh (PLY).

    Raises
    ------
    SymfactorError
        A mode the model does not have, a bad ``animation``.
    MeshInputError
        A file exists (without ``overwrite``) or cannot be written; ``out_dir`` is a file.
    """
    if animation not in ANIMATIONS:
        raise SymfactorError(f"animation must be one of {', '.join(ANIMATIONS)}, got {animation!r}")
    _check_modes(model, modes)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise MeshInputError("is a file; give a folder for the sweep, e.g. -o sweep/", out)
    out.mkdir(parents=True, exist_ok=True)
    if clim is not None:
        clims = {m: (float(clim[0]), float(clim[1])) for m in modes}
    elif per_mode:
        clims = {m: sweep_range(model, [m], ks) for m in modes}
    else:
        shared = sweep_range(model, modes, ks)
        clims = {m: shared for m in modes}
    res = SweepResult(clims=clims, per_mode=per_mode and clim is None)
    caption = "mode" if res.per_mode else "sweep"
    if animation == "mp4" and not mp4_available():
        res.notes.append("no MP4: it needs the optional packages imageio and imageio-ffmpeg "
                         "(pip install imageio imageio-ffmpeg); the PNGs are written")
        animation = "none"
    rows = []
    total, done = len(modes) * len(ks), 0
    p = offscreen_plotter(size)
    try:
        r = SceneRenderer(p)
        for g, i in modes:
            frames = []
            for k in ks:
                check_cancel(cancel, "mode sweep")
                report(progress, done, total, f"{g} {i} at {k:+g} SD")
                scores = _scores(model, g, i, k)
                lim = clims[(g, i)]
                sc = mode_scene(model, scores, lim)
                sc.meshes = [replace(m, scalar_title=f"{m.scalar_title}, {caption} {range_text(lim)}")
                             for m in sc.meshes]
                r.show(sc, reset_camera=True)
                stem = f"{g}{i}_k{_k_text(k)}"
                png = out / f"{stem}.png"
                img = r.screenshot()
                _write_png(png, img, overwrite)
                res.images.append(png)
                frames.append(img)
                pts = sc.meshes[0].points
                mesh = None
                if meshes:
                    mesh = save_mesh(out / f"{stem}.ply", pts, model.faces, overwrite=overwrite)
                    res.meshes.append(mesh)
                rows.append([g, i, k, float(np.linalg.norm(pts - model.mean, axis=1).max()),
                             "" if mesh is None else mesh.name, png.name, lim[0], lim[1],
                             *extremes(sc.meshes[0].scalars)])
                done += 1
            if animation != "none" and frames:
                anim = out / f"{g}{i}.{animation}"
                _write_animation(anim, frames, animation, overwrite)
                res.animations.append(anim)
    finally:
        p.close()
    report(progress, total, total, "")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["group", "mode", "k_sd", "max_displacement_mm", "mesh", "png", "range_lo_mm", "range_hi_mm",
                "max_outward_mm", "max_inward_mm"])
    w.writerows(rows)
    text = buf.getvalue()

    def write_index(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)

    res.index = atomic_write(out / "sweep.csv", write_index, overwrite=overwrite, error=MeshInputError,
                             what="sweep index")
    return res
