"""The Clinical panel's headless state: an assessment folder or a core Assessment, maps, regions."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_app.clinical import ClinicalState, ClinicalView
from symfactor_core.clinical.assessment import assess
from symfactor_core.clinical.patients import deformational_plagiocephaly
from symfactor_core.clinical.regions import load_regions
from symfactor_core.clinical.report import write_assessment
from symfactor_core.errors import MeshInputError


@pytest.fixture(scope="module")
def assessment(head, template):
    reg = load_regions()
    patient = template + deformational_plagiocephaly(template, head.faces, reg, 10.0, "right")
    return assess(patient, head.faces, head.topology, template, reg, head.landmarks, head.landmark_names, name="p")


def test_view_from_folder_equals_view_from_assessment(tmp_path, assessment):
    folder = write_assessment(tmp_path, assessment)
    a = ClinicalView.from_assessment(assessment, folder)
    b = ClinicalView.from_folder(folder)
    assert set(a.maps) == set(b.maps) == {"signed", "unsigned"}  # no reference, no previous visit
    np.testing.assert_allclose(a.maps["signed"], b.maps["signed"], atol=1e-12)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-4)  # PLY stores float32
    assert [r["name"] for r in a.index_rows] == [r["name"] for r in b.index_rows]
    # the report's fixed ±6 mm, whatever the map holds (it was the map's own p99, so a worse visit
    # was drawn on a narrower scale than a milder one), from a folder and in the app alike
    assert a.clim("signed") == b.clim("signed") == (-6.0, 6.0)
    assert np.abs(b.maps["signed"]).max() > 6.0  # this 10 mm flattening passes it
    assert b.summary == a.summary and any(t.startswith("Cranial vault: CVAI") for t in b.summary)
    with pytest.raises(MeshInputError, match="not an assessment folder"):
        ClinicalView.from_folder(tmp_path)


def test_state_picks_regions_and_refuses_missing_maps(assessment):
    st = ClinicalState()
    seen: dict[str, list] = {"region": [], "error": [], "map_kind": []}
    for k, lst in seen.items():
        getattr(st.events, k).connect(lst.append)
    st.set_view(ClinicalView.from_assessment(assessment))
    reg = load_regions()
    i = int(np.flatnonzero(reg.mask("occiput", -1))[0])
    assert st.pick_vertex(i) == "occiput" and st.region == "occiput" and seen["region"][-1] == "occiput"
    text = st.view.region_text("occiput")
    assert "L - R +" in text  # the right occiput is flattened: left minus right is positive
    st.map_kind = "change"  # no previous visit: refused with a message, the map stays
    assert st.map_kind == "signed" and "no previous visit" in seen["error"][-1]
    st.map_kind = "unsigned"
    assert seen["map_kind"][-1] == "unsigned" and st.available_maps() == ["signed", "unsigned"]
    with pytest.raises(MeshInputError):
        st.region = "elbow"


def test_region_outline_is_the_boundary(assessment):
    v = ClinicalView.from_assessment(assessment)
    edges = v.region_outline("nose")
    inside = v.regions.mask("nose")
    assert len(edges) > 20 and inside[edges].all()
    # every outline vertex touches a vertex outside the region
    f = v.faces
    outside_nbr = np.zeros(len(inside), bool)
    for a_, b_ in ((0, 1), (1, 2), (2, 0)):
        m = inside[f[:, a_]] & ~inside[f[:, b_]]
        outside_nbr[f[m, a_]] = True
        m = inside[f[:, b_]] & ~inside[f[:, a_]]
        outside_nbr[f[m, b_]] = True
    assert outside_nbr[np.unique(edges)].mean() > 0.9


def test_clinical_scene(assessment):
    from symfactor_app.clinical_scene import DIVERGING_CMAP, clinical_scene

    st = ClinicalState()
    assert clinical_scene(st).meshes == []  # nothing assessed: a hint only
    st.set_view(ClinicalView.from_assessment(assessment))
    sc = clinical_scene(st)
    (m,) = sc.meshes
    assert m.cmap == DIVERGING_CMAP and m.clim == (-6.0, 6.0) and "±6.0" in m.scalar_title
    assert m.culling in ("back", "front")  # no inside through the eye openings
    np.testing.assert_array_equal(m.scalars, assessment.measures.signed)
    st.region = "occiput"
    sc = clinical_scene(st)
    assert [ln.key for ln in sc.lines] == ["region"] and "occiput" in sc.texts[0][1]
    st.map_kind = "unsigned"
    assert clinical_scene(st).meshes[0].clim[0] == 0.0


def test_side_labels_and_orientation_marker_follow_the_camera():
    """Front view: the subject's R on the image's left; from behind L; a side view names no side."""
    from symfactor_app.render import orientation_text, side_labels

    up = np.array([0.0, 1.0, 0.0])
    assert side_labels(np.array([0, 0, 500.0]), np.zeros(3), up) == ("R", "L")
    assert side_labels(np.array([0, 0, -500.0]), np.zeros(3), up) == ("L", "R")
    assert side_labels(np.array([500.0, 0, 0]), np.zeros(3), up) is None
    assert orientation_text(np.array([0, 0, 500.0]), np.zeros(3), up, True) == "right: L   up: S"
    assert orientation_text(np.array([0, 0, -500.0]), np.zeros(3), up, True) == "right: R   up: S"
    assert orientation_text(np.array([500.0, 0, 0]), np.zeros(3), up, True) == "right: P   up: S"
    assert orientation_text(np.array([0, 0, 500.0]), np.zeros(3), up, False).startswith("right: +x   up: +y")


@pytest.mark.slow
def test_assess_scan_action_uses_the_core_assessment(tmp_path, head, template):
    """"Assess scan…" runs the same core function as ``symfactor assess`` (here a mesh in
    correspondence, so no morph) and shows it, with the reference's z-map."""
    from symfactor_app.actions import assess_scan, perform
    from symfactor_app.state import ViewerState
    from symfactor_core.io import write_mesh

    reg = load_regions()
    v = template + deformational_plagiocephaly(template, head.faces, reg, 10.0, "right")
    write_mesh(tmp_path / "patient.ply", v, head.faces)
    st = ViewerState()
    msg = perform(assess_scan(st, tmp_path / "patient.ply"))
    assert msg == "assessed patient.ply" and st.view == "clinical"
    view = st.clinical.view
    assert set(view.maps) == {"signed", "unsigned", "z"} and "ICT-FaceKit" in view.reference
    assert view.assessment.normative["local"]["region"] == "occiput"
    # a second visit against the first one's assessment folder: the follow-up and the change map
    first = write_assessment(tmp_path / "visit1", view.assessment)
    v2 = template + deformational_plagiocephaly(template, head.faces, reg, 5.0, "right")
    write_mesh(tmp_path / "visit2.ply", v2, head.faces)
    msg = perform(assess_scan(st, tmp_path / "visit2.ply", previous=first))
    assert "against the previous visit" in msg
    view = st.clinical.view
    assert "change" in view.maps and st.clinical.available_maps() == ["signed", "unsigned", "z", "change"]
    cvai = next(r for r in view.index_rows if r["name"] == "cvai_pct")
    assert cvai["change"] < 0  # the flattening improved from 10 to 5 mm


def test_index_table_gives_percentiles_their_own_column():
    """The percentile, z and change are in their own columns, never inside the reference range's text."""
    from symfactor_app.clinical import INDEX_COLUMNS, index_table_rows

    rows = [
        {"name": "cvai_pct", "label": "CVAI", "value": 7.123, "unit": "%", "category": "level 3 (moderate)",
         "reference_range": [0.41, 3.52], "percentile": 99.67, "z": 4.26, "change": -1.5},
        {"name": "mouth_cant_deg", "label": "Mouth cant", "value": None, "unit": "deg", "category": "",
         "reason": "the scan covers only 40 % of the region it needs", "reference_range": [-1.2, 1.3]},
        {"name": "orbit_cant_deg", "label": "Orbit cant", "value": 0.5, "unit": "deg", "category": "",
         "reference_range": [float("nan"), 1.0], "percentile": float("nan"), "z": None},
    ]
    table = index_table_rows(rows)
    col = {c: i for i, c in enumerate(INDEX_COLUMNS)}
    assert all(len(r) == len(INDEX_COLUMNS) for r in table)  # a change is present: the change column too
    cvai, mouth, orbit = table
    assert cvai[col["value"]] == "7.12 %" and cvai[col["class"]] == "level 3 (moderate)"
    assert cvai[col["reference 95 % range"]] == "0.41 to 3.52 %"
    assert cvai[col["percentile"]] == "100" and cvai[col["z"]] == "+4.3" and cvai[col["change"]] == "-1.50"
    assert mouth[col["value"]] == "not computable" and "40 %" in mouth[col["class"]]
    assert mouth[col["percentile"]] == mouth[col["z"]] == ""
    assert orbit[col["reference 95 % range"]] == "" and orbit[col["percentile"]] == ""  # NaN is not shown as a number
    assert len(index_table_rows(rows[1:])[0]) == len(INDEX_COLUMNS) - 1  # no previous visit: no change column


def test_report_views_show_the_whole_head_and_no_inside(tmp_path):
    """The report's views (issue 11): the whole head in every view (the top of the head was cut
    off in four of them), and back faces culled, so that the eye openings show the background
    and not the inside of the back of the head in its colours (which read as orbit asymmetry)."""
    import trimesh
    from PIL import Image

    from symfactor_app.clinical_views import VIEW_CAMERAS, render_clinical_views, view_half_extent
    from symfactor_core.clinical.signed import outward_faces
    from symfactor_core.datasets import load_dataset

    head = load_dataset("ict_head")
    out = render_clinical_views(head.vertices, head.faces, head.vertices[:, 0] / 30.0, (-3.0, 3.0), tmp_path,
                                size=(300, 300))
    for name, path in out.items():
        img = np.asarray(Image.open(path).convert("RGB")).astype(int)
        edges = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
        assert (edges.sum(axis=1) >= 750).all(), f"{name}: the head touches the image's edge"
    # the front view through the left eye opening: background white, not the occiput's red
    front = np.asarray(Image.open(out["front"]).convert("RGB")).astype(int)
    ys, xs = np.nonzero(np.all(front >= 250, axis=2))
    inside = (ys > 90) & (ys < 115) & (xs > 105) & (xs < 195)  # the eye openings (300 x 300 image)
    assert inside.sum() > 50
    sphere = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert np.array_equal(outward_faces(v, f), f) and np.array_equal(outward_faces(v, f[:, ::-1]), f)
    d, u = VIEW_CAMERAS["front"]
    assert view_half_extent(np.array([100.0, 200.0, 50.0]), d, u, (300, 300)) == pytest.approx(100.0)
    assert view_half_extent(np.array([300.0, 200.0, 50.0]), d, u, (300, 300)) == pytest.approx(150.0)


def test_region_rows_and_text_carry_the_follow_up(head, template, assessment):
    """The region's L - R before and now reach regions.csv and the panel's text (the data was in
    assessment.json only), with the L - R percentile where there is a reference."""
    reg = load_regions()
    milder = template + deformational_plagiocephaly(template, head.faces, reg, 6.0, "right")
    prev = assess(milder, head.faces, head.topology, template, reg, head.landmarks, head.landmark_names, name="p0")
    now = assess(assessment.vertices, head.faces, head.topology, template, reg, head.landmarks, head.landmark_names,
                 name="p", previous=prev)
    row = next(r for r in now.region_rows() if r["region"] == "occiput")
    assert row["left_minus_right_change_mm"] == pytest.approx(
        row["left_minus_right_mm"] - row["left_minus_right_previous_mm"]) and row["left_minus_right_change_mm"] > 0
    text = ClinicalView.from_assessment(now).region_text("occiput")
    assert "since the previous visit: L - R" in text and "right side flatter" in text


def test_what_the_scan_does_not_cover_is_drawn_grey(tmp_path, head, template):
    """covered.npy goes with the folder, and the viewer draws the uncovered vertices as NaN (grey)."""
    from symfactor_app.clinical_scene import clinical_scene

    reg = load_regions()
    sup = ~reg.mask("occiput")
    a = assess(template, head.faces, head.topology, template, reg, head.landmarks, head.landmark_names, name="part",
               supported=sup)
    view = ClinicalView.from_folder(write_assessment(tmp_path, a))
    np.testing.assert_array_equal(view.covered, sup)
    st = ClinicalState()
    st.set_view(view)
    s = clinical_scene(st).meshes[0].scalars
    assert np.isnan(s[~sup]).all() and np.isfinite(s[sup]).all()
