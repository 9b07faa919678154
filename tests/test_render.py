"""The one offscreen rendering path (EGL, no Qt): screenshot regression against committed
baselines, in-place updates, and the ``render`` / ``compare-images`` commands.

Baselines: tests/baselines/*.png, the standard views of the demo data at 400x300 (the demo
model = ``build_model`` on ``generate_ict_population(60, seed=0)``; the demo head = an unseen
head of the same generator with its asymmetry x3), plus the raw scan correspondence view, made
by ``SYMFACTOR_UPDATE_BASELINES=1 python -m pytest tests/test_render.py`` and inspected by eye.
Tolerance: ``pyvista.compare_images`` error <= 150 (0 on the machine that made them; a 1 %
stretch of the head gives about 100, a +3 SD vs -3 SD mode several thousand). Failing renders
are saved in tests/_failed_images/ and named in the assertion message.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from symfactor_app.render import (  # noqa: E402
    SceneRenderer,
    compare_image_files,
    offscreen_plotter,
    render_scene,
    render_standard_views,
)

pytestmark = pytest.mark.render

ROOT = Path(__file__).resolve().parents[1]
BASELINES = Path(__file__).resolve().parent / "baselines"
FAILED = Path(__file__).resolve().parent / "_failed_images"
SIZE = (400, 300)
TOLERANCE = 150.0
NAMES = ("contour", "compare", "sym0_plus3", "sym0_minus3", "asym0_plus3", "asym0_minus3")


@pytest.fixture(scope="module")
def standard_views(tmp_path_factory):
    out = tmp_path_factory.mktemp("views")
    paths = render_standard_views("demo", out, SIZE)
    return {p.stem: p for p in paths}


def check_against_baseline(path: Path, name: str) -> float:
    baseline = BASELINES / f"{name}.png"
    if os.environ.get("SYMFACTOR_UPDATE_BASELINES"):
        BASELINES.mkdir(exist_ok=True)
        shutil.copy(path, baseline)
    assert baseline.exists(), f"no baseline {baseline}; make it with SYMFACTOR_UPDATE_BASELINES=1"
    err = compare_image_files(path, baseline)
    if err > TOLERANCE:
        FAILED.mkdir(exist_ok=True)
        kept = FAILED / f"{name}.png"
        shutil.copy(path, kept)
        pytest.fail(f"{name}: render differs from {baseline} (error {err:.1f} > {TOLERANCE}); "
                    f"look at {kept}")
    return err


def test_standard_views_are_written(standard_views):
    assert set(standard_views) == set(NAMES)
    for p in standard_views.values():
        img = pv.read(str(p))
        assert img.dimensions[:2] == SIZE


@pytest.mark.parametrize("name", NAMES)
def test_standard_view_matches_baseline(standard_views, name):
    check_against_baseline(standard_views[name], name)


def test_the_comparison_can_fail(standard_views):
    """+3 SD and -3 SD of the first symmetric mode are far apart under the tolerance."""
    assert compare_image_files(standard_views["sym0_plus3"], BASELINES / "sym0_minus3.png") > 10 * TOLERANCE
    # an asymmetric mode's +3 SD and -3 SD are mirror images: the signed map (red out, blue in)
    # tells them apart as clearly as the symmetric pair (a map of |x - mean| scored 1.3x the tolerance)
    assert compare_image_files(standard_views["asym0_plus3"], BASELINES / "asym0_minus3.png") > 10 * TOLERANCE


def test_renders_are_deterministic(tmp_path):
    from symfactor_app.demo import demo_model
    from symfactor_app.scene import mode_scene

    m = demo_model()
    s = {"sym": np.r_[0, 2.0, np.zeros(m.groups["sym"].n_modes - 2)], "asym": np.zeros(m.groups["asym"].n_modes)}
    a = render_scene(mode_scene(m, s), SIZE)
    b = render_scene(mode_scene(m, s), SIZE)
    assert a.shape == (SIZE[1], SIZE[0], 3)
    np.testing.assert_array_equal(a, b)


def test_slider_change_updates_points_in_place():
    from symfactor_app.demo import demo_model
    from symfactor_app.scene import mode_scene

    m = demo_model()
    zero = {g: np.zeros(grp.n_modes) for g, grp in m.groups.items()}
    p = offscreen_plotter(SIZE)
    try:
        r = SceneRenderer(p)
        assert r.show(mode_scene(m, zero)) == "rebuild"
        img0 = r.screenshot()
        poly, actor = r._items["model"]
        s = {g: v.copy() for g, v in zero.items()}
        s["asym"][0] = 3.0
        assert r.show(mode_scene(m, s)) == "update"
        assert r._items["model"] == (poly, actor)  # same actor, same dataset
        drawn = m.fast_shape(s)  # the slider path; within 1e-5 mm of the core's inverse_transform
        np.testing.assert_allclose(poly.points, drawn)
        np.testing.assert_allclose(drawn, m.shape(s), atol=1e-5)
        from symfactor_app.scene import normal_displacement

        np.testing.assert_allclose(poly.point_data["scalars"], normal_displacement(m, drawn))
        img1 = r.screenshot()
        assert np.abs(img1.astype(int) - img0.astype(int)).sum() > 0
        assert r.n_rebuilds == 1 and r.n_updates == 1
    finally:
        p.close()


def test_render_command_shares_the_rendering_path(tmp_path):
    """One real ``symfactor render`` process; the other commands run in-process (faster)."""
    from symfactor_core.cli import main

    out = tmp_path / "shot.png"
    r = subprocess.run([sys.executable, "-m", "symfactor_core", "render", "demo", "--view", "mode",
                        "--mode", "sym:0=+3", "--size", "400x300", "-o", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert compare_image_files(out, BASELINES / "sym0_plus3.png") <= TOLERANCE
    assert main(["compare-images", str(out), str(BASELINES / "sym0_plus3.png"),
                 "--tolerance", str(TOLERANCE)]) == 0
    assert main(["compare-images", str(out), str(BASELINES / "sym0_minus3.png"),
                 "--tolerance", str(TOLERANCE)]) == 1


def test_render_command_errors(tmp_path, capsys):
    from symfactor_core.cli import main

    out = tmp_path / "x.png"
    out.write_bytes(b"")
    assert main(["render", "demo", "-o", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["render", "demo", "--mode", "sym:999=+1", "-o", str(tmp_path / "y.png")]) == 2
    assert "sym mode 999" in capsys.readouterr().err
    assert main(["compare-images", str(tmp_path / "nope.png"), str(out)]) == 2
    assert "nope.png" in capsys.readouterr().err
    mesh = tmp_path / "not_an_image.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not a png")
    for bad in (mesh, garbage):
        assert main(["compare-images", str(BASELINES / "sym0_plus3.png"), str(bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and bad.name in err[0]
    assert main(["render", str(tmp_path / "missing.ply"), "--view", "contour", "-o", str(tmp_path / "z.png")]) == 2
    assert "missing.ply" in capsys.readouterr().err


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, ict_npz, ict_topology, ict_faces):
    """A real SymmetryFactoredModel fitted to 12 seeded ICT heads, saved with save_model."""
    from symfactor_core import model as model_mod
    from symfactor_core import modelfile
    rng = np.random.default_rng(5)
    modes = ict_npz["identity_modes"][:30].astype(float)
    shapes = ict_npz["vertices"].astype(float) + np.tensordot(rng.standard_normal((12, 30)), modes, axes=1)
    m = model_mod.SymmetryFactoredModel(ict_topology, n_sym=4, n_asym=3).fit(shapes, faces=ict_faces)
    path = tmp_path_factory.mktemp("model") / "model.npz"
    modelfile.save_model(path, m)
    return path, m


def test_render_a_saved_model_file(model_file, tmp_path):
    from symfactor_app.loading import load_view_model
    from symfactor_app.render import render_view, standard_scenes

    path, m = model_file
    vm = load_view_model(path)
    assert vm.groups["sym"].n_modes == 4 and vm.groups["asym"].n_modes == 3 and vm.source is not None
    s = {g: np.zeros(grp.n_modes) for g, grp in vm.groups.items()}
    s["asym"][1] = -2.0
    np.testing.assert_allclose(vm.shape(s), m.mode_shape("asym", 1, -2.0), atol=1e-3)
    assert set(standard_scenes(vm)) == set(NAMES)
    a = render_view(path, "mode", "asym:1=-2", SIZE, tmp_path / "a.png")
    b = render_view(path, "mode", "asym:1=+2", SIZE, tmp_path / "b.png")
    assert compare_image_files(a, b) > TOLERANCE  # the asymmetric mode is visible


def test_a_damaged_model_file_is_named(tmp_path):
    from symfactor_app.loading import load_view_model
    from symfactor_core.errors import ModelFileError

    bad = tmp_path / "damaged.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ModelFileError, match="damaged.npz"):
        load_view_model(bad)


def test_demo_view_without_display_writes_pngs(model_file, tmp_path):
    """``symfactor demo`` with no display: a real process with DISPLAY unset writes the
    standard views of the saved model and prints their paths."""
    path, _ = model_file
    out = tmp_path / "views"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    code = "import sys; from symfactor_app.commands import demo_view; sys.exit(demo_view(sys.argv[1], sys.argv[2]))"
    r = subprocess.run([sys.executable, "-c", code, str(path), str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "no display" in r.stdout and str(out.resolve()) in r.stdout
    written = {p.stem for p in out.glob("*.png")}
    assert written == set(NAMES)
    for name in NAMES:
        assert str((out / f"{name}.png").resolve()) in r.stdout
    # the model's first symmetric mode at +3 SD differs from the demo model's baseline
    assert compare_image_files(out / "sym0_plus3.png", out / "sym0_minus3.png") > TOLERANCE


@pytest.fixture(scope="module")
def correspondence_state():
    """A raw scan of an unseen head with its 68 true landmarks and its true correspondence."""
    from symfactor_app.landmarking import QUICK_MORPH, CorrespondenceState
    from symfactor_app.subjects import Subject
    from symfactor_core.datasets import load_dataset
    from symfactor_core.synthetic import generate_ict_population, make_raw_scan

    head = load_dataset("ict_head")
    subject = generate_ict_population(1, seed=1003, asym_scale=3.0, pose=False).vertices[0]
    raw = make_raw_scan(subject, head.faces, seed=2, max_edge_mm=6.0, landmarks=head.landmarks,
                        max_rotation_deg=20.0)
    cs = CorrespondenceState(template=head, settings=QUICK_MORPH)
    cs.set_scan(Subject("raw scan (seed 2)", raw.vertices, raw.faces))
    for n, p in zip(cs.names, raw.landmarks):
        cs.place(p, n)
    cs.selected_name = "lm30"
    # the true correspondence as the "morph result" (so the baseline does not follow changes of
    # the morphing algorithm): template vertices where they lie on the scan, residual = distance
    # to the scan surface (noise 0.1 mm, holes)
    from symfactor_core.correspondence import MorphResult, surface_distance

    residual = surface_distance(raw.true_vertices, raw.vertices, raw.faces)
    cs.set_result(MorphResult(raw.true_vertices, residual, {"similarity": {"rotation": raw.rotation}}))
    return cs


def test_correspondence_view_matches_baseline(correspondence_state, tmp_path):
    """Scan with landmarks (nose tip selected) and the morphed contour | residual map (mm)."""
    from symfactor_app.scene import correspondence_scene

    path = tmp_path / "correspondence.png"
    render_scene(correspondence_scene(correspondence_state), SIZE, path)
    check_against_baseline(path, "correspondence")


def test_mode_sweep_writes_meshes_pngs_and_animations_with_one_colour_range(tmp_path, capsys):
    """Issue 12 researcher exports: ``symfactor render demo --sweep sym:0,asym:0 --k -2,0,2 -o DIR``
    writes a mesh and a PNG per mode and k, one GIF per mode, and an index, every frame drawn
    over one colour range (symmetric about 0: the largest displacement along the normal of the sweep)."""
    from PIL import Image

    from symfactor_app.demo import demo_model
    from symfactor_app.loading import load_subject
    from symfactor_app.sweep import sweep_range
    from symfactor_core.cli import main

    out = tmp_path / "sweep"
    assert main(["render", "demo", "--sweep", "sym:0,asym:0", "--k", "-2,0,2", "--size", "400x300",
                 "-o", str(out)]) == 0  # the baselines' size (they are compared pairwise)
    assert "6 PNGs, 6 meshes and 2 animation(s)" in capsys.readouterr().out
    m = demo_model()
    lo, hi = sweep_range(m, [("sym", 0), ("asym", 0)], [-2.0, 0.0, 2.0])
    from symfactor_core.geometry import outward_normals

    n = outward_normals(m.mean, m.faces)
    along = [np.abs(np.einsum("ij,ij->i", m.shape({g: np.eye(m.groups[g].n_modes)[0] * k,
                                                    h: np.zeros(m.groups[h].n_modes)}) - m.mean, n)).max()
             for g, h in (("sym", "asym"), ("asym", "sym")) for k in (-2.0, 2.0)]
    assert lo == -hi and hi == pytest.approx(max(along), rel=1e-9)  # symmetric: the largest in or out
    import csv

    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["group"], r["k_sd"]) for r in rows] == [("sym", "-2.0"), ("sym", "0.0"), ("sym", "2.0"),
                                                       ("asym", "-2.0"), ("asym", "0.0"), ("asym", "2.0")]
    assert {(float(r["range_lo_mm"]), float(r["range_hi_mm"])) for r in rows} == {(lo, hi)}  # one range
    assert max(max(float(r["max_outward_mm"]), float(r["max_inward_mm"])) for r in rows) == pytest.approx(hi, rel=1e-6)
    assert all(float(r["max_displacement_mm"]) >= max(float(r["max_outward_mm"]), float(r["max_inward_mm"])) - 1e-9
               for r in rows)
    s = load_subject(out / "asym0_k+2.ply")
    expect = m.shape({"sym": np.zeros(m.groups["sym"].n_modes), "asym": np.eye(m.groups["asym"].n_modes)[0] * 2})
    np.testing.assert_allclose(s.vertices, expect, atol=1e-3)  # vertex order kept (PLY float32)
    shutil.copy(out / "asym0_k+2.png", tmp_path / "sweep_asym0_k+2.png")
    check_against_baseline(tmp_path / "sweep_asym0_k+2.png", "sweep_asym0_k+2")  # a frame, shared range
    with Image.open(out / "sym0.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (400, 300)
    a, b = (np.asarray(Image.open(out / f"sym0_k{k}.png"), dtype=int) for k in ("-2", "+2"))
    assert np.abs(a - b).max() > 50  # -2 SD and +2 SD are different shapes
    # an existing sweep is not written over without --overwrite; a PNG name for -o is refused
    assert main(["render", "demo", "--sweep", "sym:0", "--k=-2,0,2", "--size", "400x300", "-o", str(out)]) == 2
    assert main(["render", "demo", "--sweep", "sym:0", "-o", str(tmp_path / "x.png")]) == 2
    assert main(["render", "demo", "--sweep", "sym:9999", "-o", str(tmp_path / "y")]) == 2


def test_mode_sweep_ranges_per_mode_or_given(tmp_path, capsys):
    """``--range per-mode``: each mode's frames share their own symmetric range (an asymmetric
    mode of a few mm is not drawn pale beside a symmetric one of 20-30 mm); ``--range 5``: +-5 mm
    for every frame; anything else is refused with a message."""
    import csv

    from symfactor_app.demo import demo_model
    from symfactor_app.sweep import sweep_range
    from symfactor_core.cli import main

    m = demo_model()
    out = tmp_path / "per"
    assert main(["render", "demo", "--sweep", "sym:0,asym:0", "--k=-2,0,2", "--size", "200x150", "--range",
                 "per-mode", "--animation", "none", "--no-meshes", "-o", str(out)]) == 0
    said = capsys.readouterr().out
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    got = {(r["group"], float(r["range_lo_mm"]), float(r["range_hi_mm"])) for r in rows}
    want = {(g, *sweep_range(m, [(g, 0)], [-2.0, 0.0, 2.0])) for g in ("sym", "asym")}
    assert len(got) == 2
    for g, lo, hi in got:
        (wl, wh), = [(a, b) for gg, a, b in want if gg == g]
        assert lo == pytest.approx(wl) and hi == pytest.approx(wh) and lo == -hi
    asym_hi = next(hi for g, lo, hi in got if g == "asym")
    sym_hi = next(hi for g, lo, hi in got if g == "sym")
    assert asym_hi < 0.5 * sym_hi  # the asymmetric mode gets its own, narrower range
    assert f"asym 0 ±{asym_hi:.1f}" in said
    fixed = tmp_path / "fixed"
    assert main(["render", "demo", "--sweep", "asym:0", "--k=2", "--size", "200x150", "--range", "5",
                 "--animation", "none", "--no-meshes", "-o", str(fixed)]) == 0
    with open(fixed / "sweep.csv", newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert (float(row["range_lo_mm"]), float(row["range_hi_mm"])) == (-5.0, 5.0)
    for bad in ("0", "-3", "wide", "nan"):
        assert main(["render", "demo", "--sweep", "asym:0", "--range", bad, "-o", str(tmp_path / f"b{bad}")]) == 2
        assert "--range must be" in capsys.readouterr().err


def test_mode_view_does_not_draw_the_inside_of_the_head():
    """The model explorer culls back faces (the demo model's faces point outward): through the eye
    and mouth openings the background shows, not the far side's colours (which read as a change
    of the eyes). Drawn without culling, those pixels are coloured."""
    from dataclasses import replace

    from symfactor_app.demo import demo_model
    from symfactor_app.scene import mode_scene

    m = demo_model()
    assert m.faces_point_outward()
    s = {"sym": np.r_[3.0, np.zeros(m.groups["sym"].n_modes - 1)], "asym": np.zeros(m.groups["asym"].n_modes)}
    sc = mode_scene(m, s)
    assert sc.meshes[0].culling == "back"
    culled = render_scene(sc, SIZE).astype(int)
    sc.meshes = [replace(mi, culling=None) for mi in sc.meshes]
    drawn = render_scene(sc, SIZE).astype(int)
    white = lambda img: np.all(img[..., :3] >= 250, axis=-1)  # noqa: E731
    changed = white(culled) & ~white(drawn)                   # background now, coloured before
    assert changed.sum() > 30, changed.sum()
    assert (white(drawn) & ~white(culled)).sum() == 0         # culling only ever removes


def test_colour_bar_labels_say_where_the_map_passes_its_range():
    """A map clipped at an end of its colour range reads "<lo" / ">hi" on that end's label."""
    from vtkmodules.vtkCommonCore import vtkLookupTable

    from symfactor_app.overlays import ColourBar

    def labels(values):
        return [str(t.GetInput()) for t in ColourBar(vtkLookupTable(), (-6.0, 6.0), "mm", values).labels]

    assert labels(None) == ["-6.0", "0.0", "6.0"]
    assert labels(np.array([-5.0, 6.0, np.nan])) == ["-6.0", "0.0", "6.0"]
    assert labels(np.array([-11.2, 2.0])) == ["<-6.0", "0.0", "6.0"]
    assert labels(np.array([-11.2, 6.5])) == ["<-6.0", "0.0", ">6.0"]
    bar = ColourBar(vtkLookupTable(), (-6.0, 6.0), "mm")
    bar.set_range((-12.0, 12.0), np.array([-11.2, 6.5]))
    assert [str(t.GetInput()) for t in bar.labels] == ["-12.0", "0.0", "12.0"]
