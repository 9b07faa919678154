"""State -> scene without VTK: contour, pairs, plane quad, colour ranges, in-place updates."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from symfactor_app.actions import analyse_selected, perform
from symfactor_app.scene import (
    auto_range,
    build_scene,
    compare_scene,
    contour_scene,
    contour_vertices,
    front_camera,
    midline_segments,
    mode_scene,
    pair_segments,
    plane_quad,
    vertex_normals,
)
from symfactor_app.state import ViewerState
from symfactor_app.subjects import Subject, analyse_subject
from symfactor_app.viewmodel import ViewModel
from symfactor_core.geometry import outward_normals
from symfactor_core.symmetrise import METHODS


@pytest.fixture(scope="module")
def sym_head(ict_npz, ict_topology):
    return ict_topology.symmetric_part(ict_npz["vertices"].astype(float))


@pytest.fixture(scope="module")
def asym_subject(ict_npz, ict_topology, ict_faces):
    v = ict_npz["vertices"].astype(float) + 4.0 * ict_npz["identity_modes"][9].astype(float)
    return Subject("asym", v, ict_faces, topology=ict_topology)


@pytest.fixture(scope="module")
def model(ict_npz, ict_topology, ict_faces, sym_head):
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.standard_normal((ict_topology.n_reduced, 3)))
    qa = ict_topology.asymmetric_part(rng.standard_normal((2, ict_topology.n_vertices, 3))).reshape(2, -1)
    return ViewModel.from_arrays(sym_head, ict_faces, {"sym": (q.T, [900.0, 400.0, 100.0]),
                                                       "asym": (qa, [1.0, 0.5])},
                                 topology=ict_topology, mean_reduced=ict_topology.reduce(sym_head))


def test_contour_is_the_midline_edges_and_lies_on_x0(ict_faces, ict_topology, sym_head):
    seg = midline_segments(ict_faces, ict_topology)
    mid = set(ict_topology.midline.tolist())
    assert len(seg) > 150 and all(a in mid and b in mid for a, b in seg)
    # every midline vertex is on the contour except isolated ones; endpoints at x = 0 exactly
    assert np.all(sym_head[seg.ravel(), 0] == 0.0)
    # the contour is a chain: no vertex has more than two contour edges
    assert np.bincount(seg.ravel()).max() <= 2


def test_pair_sample_and_midpoints_on_the_plane(ict_topology, sym_head):
    seg = pair_segments(ict_topology, 50)
    assert seg.shape == (50, 2) and len(np.unique(seg[:, 0])) == 50
    np.testing.assert_array_equal(ict_topology.sym(seg[:, 0]), seg[:, 1])
    mids = 0.5 * (sym_head[seg[:, 0]] + sym_head[seg[:, 1]])
    np.testing.assert_allclose(mids[:, 0], 0.0, atol=1e-9)


def test_plane_quad_corners_lie_on_the_plane():
    n = np.array([0.9, 0.1, -0.3])
    n /= np.linalg.norm(n)
    p = np.array([3.0, -2.0, 10.0])
    q = plane_quad(n, p, 100.0)
    np.testing.assert_allclose(q @ n, p @ n, atol=1e-9)
    side = np.linalg.norm(q[1] - q[0])
    assert side == pytest.approx(200.0) and np.linalg.norm(q[2] - q[1]) == pytest.approx(200.0)
    np.testing.assert_allclose(q.mean(axis=0), p, atol=1e-9)


def test_vertex_normals_of_a_flat_grid_and_rotation():
    x, y = np.meshgrid(np.arange(4.0), np.arange(4.0))
    pts = np.c_[x.ravel(), y.ravel(), np.zeros(16)]
    f = []
    for i in range(3):
        for j in range(3):
            a = 4 * i + j
            f += [[a, a + 1, a + 5], [a, a + 5, a + 4]]
    f = np.array(f)
    n = vertex_normals(pts, f)
    np.testing.assert_allclose(n, np.tile([0, 0, 1.0], (16, 1)), atol=1e-6)
    r = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    r *= np.sign(np.linalg.det(r))
    np.testing.assert_allclose(vertex_normals(pts @ r.T, f), n @ r.T, atol=1e-6)


def test_compare_scene_shares_one_colour_range(asym_subject):
    a = analyse_subject(asym_subject)
    sc = compare_scene(a, asym_subject.faces, topology=asym_subject.topology)
    assert sc.n_viewports == 2
    orig, sym = sc.meshes
    assert orig.viewport == 0 and sym.viewport == 1
    assert orig.clim == sym.clim == (0.0, pytest.approx(a.max_distance))
    np.testing.assert_array_equal(orig.scalars, a.distance)
    assert asym_subject.topology.is_symmetric(sym.points, atol=1e-9)
    fixed = compare_scene(a, asym_subject.faces, color_range=(0.0, 2.5))
    assert all(m.clim == (0.0, 2.5) for m in fixed.meshes if m.scalars is not None)
    over = compare_scene(a, asym_subject.faces, overlay=True)
    assert over.n_viewports == 1 and {m.style for m in over.meshes} == {"surface", "wireframe"}
    assert "mean" in sc.texts[0][1] and f"{a.max_distance:.2f}" in sc.texts[0][1]


def test_mode_scene_points_scalars_and_fixed_camera(model):
    s_plus = {"sym": np.array([3.0, 0, 0]), "asym": np.zeros(2)}
    s_minus = {"sym": np.array([-3.0, 0, 0]), "asym": np.zeros(2)}
    a, b = mode_scene(model, s_plus), mode_scene(model, s_minus)
    np.testing.assert_array_equal(a.meshes[0].points, model.shape(s_plus))
    # coloured by the displacement along the mean's outward normal: +3 SD and -3 SD of a mode
    # read with opposite signs (their lengths |x - mean| are the same)
    n = outward_normals(model.mean, model.faces)
    np.testing.assert_allclose(a.meshes[0].scalars, np.einsum("ij,ij->i", model.shape(s_plus) - model.mean, n))
    np.testing.assert_allclose(b.meshes[0].scalars, -a.meshes[0].scalars, atol=1e-9)
    assert a.meshes[0].clim == (-np.abs(a.meshes[0].scalars).max(), np.abs(a.meshes[0].scalars).max())
    assert a.meshes[0].cmap == "RdBu_r"
    d = a.meshes[0].scalars  # the caption gives the map's largest values both ways (a fixed range clips them)
    assert f"max out {d.max():.1f} / in {-d.min():.1f} mm" in a.texts[0][1]
    assert a.camera == b.camera == front_camera(model.mean, 1.6, 0.09)
    assert a.signature() == b.signature()  # a slider move is an in-place update
    assert "sym 0 = +3.0 SD" in a.texts[0][1]
    # the contour is drawn 0.4 mm off the surface (along the normals) so it is not hidden, on
    # the midline's own vertices (the tube filter's input is the contour, not the whole head)
    ends, seg = contour_vertices(model.faces, model.topology)
    assert len(a.lines[0].points) == len(ends) < len(a.meshes[0].points) // 10
    d = np.linalg.norm(a.lines[0].points - a.meshes[0].points[ends], axis=1)
    np.testing.assert_allclose(d, 0.4, atol=1e-6)
    np.testing.assert_array_equal(ends[a.lines[0].segments], midline_segments(model.faces, model.topology))


def test_mode_scene_drag_proxy_is_rows_of_the_full_mesh(model):
    """Issue 15: a drag's frames draw the model's proxy, whose vertices are rows of the full
    shape at the same scores with the same colours and colour range, on fewer vertices."""
    from symfactor_app.render import decimated_proxy

    s = {"sym": np.array([2.0, -1.0, 0]), "asym": np.array([1.5, 0])}
    full = mode_scene(model, s)
    proxy = decimated_proxy(model.mean, model.faces, n_target=model.n_vertices // 4,
                            segments=midline_segments(model.faces, model.topology))
    draft = mode_scene(model, s, proxy=proxy)
    m, f = draft.meshes[0], full.meshes[0]
    assert m.key == "model_draft" and f.key == "model"
    assert abs(proxy.n_vertices - model.n_vertices // 4) <= 0.05 * model.n_vertices
    np.testing.assert_array_equal(m.points, f.points[proxy.keep])
    np.testing.assert_array_equal(m.scalars, f.scalars[proxy.keep])
    assert m.clim == f.clim
    assert m.faces.max() < proxy.n_vertices and len(m.faces) < len(f.faces) // 3
    assert len(draft.lines[0].segments) > 0 and draft.signature() != full.signature()


def test_build_scene_follows_the_state(model, asym_subject):
    st = ViewerState()
    assert build_scene(st).meshes == []
    st.model = model
    st.add_subject(asym_subject)
    sc = build_scene(st)
    assert sc.view == "contour" and {ln.key for ln in sc.lines} == {"contour"}
    assert any(m.key == "plane" for m in sc.meshes)
    st.show_plane = False
    st.show_pairs = True
    sc2 = build_scene(st)
    assert not any(m.key == "plane" for m in sc2.meshes) and {ln.key for ln in sc2.lines} == {"contour", "pairs"}
    st.view = "compare"
    pending = build_scene(st)  # the scene computes no analysis: it says it is symmetrising
    assert pending.view == "compare-pending" and "symmetrising" in pending.texts[0][1]
    assert st.analysis() is None
    perform(analyse_selected(st))  # the actions layer computes it
    assert build_scene(st).n_viewports == 2
    st.view = "mode"
    before = build_scene(st)
    st.set_score("sym", 1, 2.0)
    after = build_scene(st)
    assert before.signature() == after.signature()
    assert not np.array_equal(before.meshes[0].points, after.meshes[0].points)
    st.color_range = (0.0, 7.0)
    assert build_scene(st).meshes[0].clim == (-7.0, 7.0)  # the model explorer's map is signed


def test_scenes_are_deterministic(model):
    s = {"sym": np.array([1.0, -2.0, 0.5]), "asym": np.array([0.3, 0])}
    a, b = mode_scene(model, s), mode_scene(model, s)
    np.testing.assert_array_equal(a.meshes[0].points, b.meshes[0].points)
    np.testing.assert_array_equal(a.lines[0].points, b.lines[0].points)


def test_auto_range():
    assert auto_range(np.array([0.5, 2.0])) == (0.0, 2.0)
    assert auto_range(np.zeros(3)) == (0.0, 1.0)
    assert auto_range(None) == (0.0, 1.0)


def test_contour_scene_without_topology_draws_only_the_surface():
    v = np.random.default_rng(0).normal(size=(10, 3))
    sc = contour_scene(v, np.array([[0, 1, 2]]), None)
    assert len(sc.meshes) == 1 and sc.lines == []


def test_every_colour_map_uses_the_app_wide_range_and_says_so(model, asym_subject):
    """Issue 12 defect 6: by default (fixed range) the compare maps of every method and the
    model explorer's map share one range, and each colour bar's title names it; with "auto"
    each map scales itself and its title says so."""
    from symfactor_app.state import DEFAULT_FIXED_RANGE

    st = ViewerState()
    st.model = model
    st.add_subject(asym_subject)
    st.view = "compare"
    ranges, auto_ranges = set(), set()
    for method in METHODS:
        st.method = method
        perform(analyse_selected(st))
        bars = [m for m in build_scene(st).meshes if m.scalars is not None]
        assert bars and {m.clim for m in bars} == {DEFAULT_FIXED_RANGE}
        ranges |= {m.clim for m in bars}
        assert [m.scalar_title for m in bars if m.scalar_title] == ["distance (mm), fixed 0.0-10.0"]
        st.range_mode = "auto"
        auto = [m for m in build_scene(st).meshes if m.scalars is not None]
        auto_ranges |= {m.clim for m in auto}
        assert [m.scalar_title for m in auto if m.scalar_title] == ["distance (mm), own range"]
        st.range_mode = "fixed"
    assert len(auto_ranges) == len(METHODS)  # what "auto" did silently: one scale per method
    st.view = "mode"
    st.set_score("sym", 0, 2.0)
    (m,) = [m for m in build_scene(st).meshes if m.scalars is not None]
    assert m.clim == (-DEFAULT_FIXED_RANGE[1], DEFAULT_FIXED_RANGE[1])  # signed: the range's far end both ways
    assert m.scalar_title == "+ out / - in from the mean (mm), fixed ±10.0"


def test_export_names_follow_what_is_shown(model, asym_subject):
    """Issue 12 defect 9: the export dialogs' default names say what is exported."""
    from symfactor_app.scene import export_name

    st = ViewerState()
    assert export_name(st) == "scan.ply"
    st.model = model
    st.add_subject(replace(asym_subject, name="head 7 (left)"))
    assert export_name(st) == "head_7_left.ply" and export_name(st, ".png") == "head_7_left_symmetry.png"
    st.view = "compare"
    assert export_name(st) == "head_7_left.ply"  # not symmetrised yet: the mesh itself
    perform(analyse_selected(st))
    assert export_name(st) == f"head_7_left_symmetrised_{st.method}.ply"
    st.view = "mode"
    assert export_name(st) == "model_mean.ply"
    st.set_score("sym", 0, 3.0)
    st.set_score("asym", 1, -2.0)
    assert export_name(st, ".obj") == "model_sym_0_+3.0_SD_asym_1_-2.0_SD.obj"
    st.view = "correspondence"
    assert export_name(st) == "scan.ply" and export_name(st, ".png") == "scan_landmarks.png"


def test_decimated_proxy_keeps_mesh_vertices_the_contour_and_the_orientation():
    """The drag proxy of the demo template (11,248 vertices) at 3,000: every proxy vertex is a
    template vertex, the whole symmetry contour is kept, and the coarse surface faces the same
    way as the full one (vertex normals within 60 degrees at 95 % of the kept vertices) and
    stays near it (proxy triangle centroids to the full surface: median < 0.25 mm, 95 % < 1 mm)."""
    import trimesh

    from symfactor_app.demo import template
    from symfactor_app.render import decimated_proxy

    head = template()
    v, f = head.vertices, np.asarray(head.faces, dtype=np.int64)
    seg = midline_segments(f, head.topology)
    p = decimated_proxy(v, f, 3000, segments=seg)
    assert abs(p.n_vertices - 3000) <= 150 and np.all(np.diff(p.keep) > 0)
    np.testing.assert_array_equal(p.keep[p.segments], seg)  # the contour, whole
    assert set(np.unique(p.faces)) == set(range(p.n_vertices))
    cos = np.sum(vertex_normals(v[p.keep], p.faces) * vertex_normals(v, f)[p.keep], axis=1)
    assert np.mean(cos > 0.5) > 0.95
    _, d, _ = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), v[p.keep][p.faces].mean(axis=1))
    assert np.median(d) < 0.25 and np.percentile(d, 95) < 1.0 and d.max() < 3.0  # mm (measured 0.11 / 0.52 / 1.85)
    same = decimated_proxy(v, f, v.shape[0] + 1)
    np.testing.assert_array_equal(same.faces, f)
