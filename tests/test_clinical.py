"""The clinical assessment's pieces against ground truth: regions, signed asymmetry, indices, normative."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from symfactor_core.alignment import RigidTransform
from symfactor_core.clinical.indices import (
    cephalic_class,
    cephalic_index,
    cranial_vault_asymmetry,
    cvai_class,
    facial_indices,
    transverse_section,
)
from symfactor_core.clinical.normative import percentile_of
from symfactor_core.clinical.patients import DEFORMITIES
from symfactor_core.clinical.regions import REGION_NAMES, derive_ict_regions, load_regions
from symfactor_core.clinical.signed import signed_asymmetry, symmetry_frame
from symfactor_core.errors import MeshInputError
from symfactor_core.perturb import occipital_flattening
from symfactor_core.synthetic import random_rotation


# ----------------------------------------------------------------------------- regions
def test_shipped_regions_are_the_derivation(head):
    """resources/data/ict_head_regions.npz is exactly what derive_ict_regions makes (how it was made is kept)."""
    regions = load_regions()
    label = derive_ict_regions(head.vertices, head.faces, head.topology, head.landmarks)
    np.testing.assert_array_equal(regions.label, label)
    assert regions.names == REGION_NAMES


def test_regions_are_paired_and_cover_both_sides(head):
    r = load_regions()
    top = head.topology
    np.testing.assert_array_equal(r.label[top.mirror], r.label)
    for name in REGION_NAMES:
        assert r.mask(name, 1).sum() > 50 and r.mask(name, -1).sum() > 50, name
    # sides follow the geometry: +x is the subject's left
    assert np.all(head.vertices[r.side > 0, 0] > 0) and np.all(head.vertices[r.side < 0, 0] < 0)
    # anatomy: ears are the most lateral, the neck the lowest, the nose the most forward
    v = head.vertices
    assert np.abs(v[r.mask("ear"), 0]).mean() > np.abs(v[r.mask("temporal"), 0]).mean()
    assert v[r.mask("neck"), 1].mean() < v[r.mask("chin"), 1].mean() < v[r.mask("nose"), 1].mean()
    assert v[r.mask("nose"), 2].mean() > v[r.mask("cheek"), 2].mean() > v[r.mask("occiput"), 2].mean()
    with pytest.raises(MeshInputError, match="unknown region"):
        r.mask("elbow")


# ----------------------------------------------------------------------------- signed asymmetry
def test_signed_asymmetry_of_a_flattened_right_occiput(head, template):
    """A right occiput pushed in by 8 mm reads about -8 mm at the peak on the right, +8 mm on the left."""
    flat = occipital_flattening(template, head.faces, 8.0, side="right")
    depth = np.linalg.norm(flat, axis=1)
    i = int(np.argmax(depth))
    s = signed_asymmetry(template + flat, head.faces, head.topology)
    assert template[i, 0] < 0
    assert s[i] == pytest.approx(-8.0, abs=0.4)
    assert s[head.topology.mirror[i]] == pytest.approx(8.0, abs=0.4)
    # zero where nothing moved (beyond the patch and its mirror image)
    far = (depth == 0) & (depth[head.topology.mirror] == 0)
    assert np.abs(s[far]).max() < 1e-9
    assert np.abs(signed_asymmetry(template, head.faces, head.topology)).max() < 1e-9


def test_symmetry_frame_undoes_a_pose(head, template):
    """Any rigid pose is removed: the frame returns the template's own frame to 1e-6 mm."""
    flat = occipital_flattening(template, head.faces, 8.0, side="right")
    shape = template + flat
    rng = np.random.default_rng(3)
    pose = RigidTransform(random_rotation(rng, 40.0), rng.normal(0, 30, 3))
    a = symmetry_frame(shape, head.topology, template, faces=head.faces).vertices
    b = symmetry_frame(pose.apply(shape), head.topology, template, faces=head.faces).vertices
    np.testing.assert_allclose(a, b, atol=1e-6)
    # the frame keeps +x on the subject's left, +y up and +z forward (the nose stays in front)
    nose = head.landmarks[30]
    assert b[nose, 2] > 100 and b[head.landmarks[45], 0] > 0


def test_robust_plane_is_not_tilted_by_a_one_sided_deformity(head, template):
    """A 12 mm one-sided flattening tilts the midpoint plane; the robust plane stays within 0.1 degrees."""
    from symfactor_core.alignment import fit_symmetry_plane

    shape = template + occipital_flattening(template, head.faces, 12.0, side="right")
    robust = fit_symmetry_plane(shape, head.topology, method="robust")
    plain = fit_symmetry_plane(shape, head.topology)
    tilt = np.degrees(np.arccos(min(1.0, abs(robust.normal @ [1.0, 0, 0]))))
    tilt_plain = np.degrees(np.arccos(min(1.0, abs(plain.normal @ [1.0, 0, 0]))))
    assert tilt < 0.1 and abs(robust.offset) < 0.1
    assert tilt_plain > 2 * tilt  # the comparison can fail: the plain fit must be worse for the test to mean anything


def test_surface_plane_ignores_sliding_along_the_surface(head, template):
    """Vertices of one side slid 3 mm along the surface (what a morph does) tilt the pair-based plane,
    not the surface plane (0.02 degrees, 0.05 mm), and the frame needs the faces."""
    from symfactor_core.alignment import fit_symmetry_plane
    from symfactor_core.correspondence import SurfaceQuery

    shape = template + occipital_flattening(template, head.faces, 10.0, side="right")
    slide = np.zeros_like(shape)
    right = shape[:, 0] < 0
    slide[right, 0] = -2.0 * np.exp(-((shape[right, 1] - 40.0) / 80.0) ** 2)  # the right side slides outward
    slid, _, _ = SurfaceQuery(shape, head.faces).closest(shape + slide, k=8)  # back onto the surface
    assert np.abs(slid - shape).max() > 1.0
    pair = fit_symmetry_plane(slid, head.topology, method="robust")
    frame = symmetry_frame(slid, head.topology, template, faces=head.faces)
    n = frame.transform.rotation.T @ np.array([1.0, 0.0, 0.0])  # the fitted plane's normal in the input frame
    tilt = np.degrees(np.arccos(min(1.0, abs(n[0]))))
    tilt_pair = np.degrees(np.arccos(min(1.0, abs(pair.normal[0]))))
    shift = abs(frame.transform.inverse().apply(np.zeros((1, 3)))[0] @ n)  # the plane's offset, mm
    assert tilt < 0.02 and shift < 0.05
    assert tilt_pair > 5 * tilt or abs(pair.offset) > 5 * shift
    with pytest.raises(MeshInputError, match="faces"):
        symmetry_frame(slid, head.topology, template)


# ----------------------------------------------------------------------------- indices
def _ellipsoid(a: float, b: float, c: float, yaw_deg: float = 0.0, egg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid with semi-axes a (x), b (y), c (z), turned about y; ``egg`` widens the back (z < 0)."""
    m = trimesh.creation.icosphere(subdivisions=6)
    v = np.asarray(m.vertices, dtype=float) * [a, b, c]
    v[:, 0] *= 1.0 - egg * v[:, 2] / c
    t = np.radians(yaw_deg)
    rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    return v @ rot.T, np.asarray(m.faces, dtype=np.int64)


def test_cephalic_index_and_circumference_of_an_ellipsoid():
    a, c = 75.0, 95.0
    v, f = _ellipsoid(a, 80.0, c)
    sec = transverse_section(v, f, 0.0)
    out = cephalic_index(sec)
    assert out["width_mm"] == pytest.approx(2 * a, abs=0.1)
    assert out["length_mm"] == pytest.approx(2 * c, abs=0.1)
    assert out["cephalic_index"] == pytest.approx(100 * a / c, abs=0.05)
    h = ((a - c) / (a + c)) ** 2  # Ramanujan's perimeter of an ellipse
    per = np.pi * (a + c) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))
    assert out["circumference_mm"] == pytest.approx(per, abs=0.2)
    assert cranial_vault_asymmetry(sec)["cva_mm"] < 0.1


def test_cva_of_a_turned_ellipse():
    """A turned ellipse (the parallelogram head) has diagonals of known length: CVA to 0.1 mm."""
    a, c, yaw = 72.0, 96.0, 8.0
    v, f = _ellipsoid(a, 80.0, c, yaw_deg=yaw)
    out = cranial_vault_asymmetry(transverse_section(v, f, 0.0))

    def chord(theta_deg: float) -> float:  # chord through the centre at theta from +z toward +x
        u = np.radians(theta_deg)
        d = np.array([np.sin(u), np.cos(u)])  # (x, z)
        t = np.radians(yaw)  # the ellipse's axes in (x, z)
        ex, ez = np.array([np.cos(t), -np.sin(t)]), np.array([np.sin(t), np.cos(t)])
        return 2.0 / np.sqrt((d @ ex) ** 2 / a ** 2 + (d @ ez) ** 2 / c ** 2)

    assert out["diagonal_left_front_mm"] == pytest.approx(chord(30.0), abs=0.1)
    assert out["diagonal_right_front_mm"] == pytest.approx(chord(-30.0), abs=0.1)
    cva = abs(chord(30.0) - chord(-30.0))
    assert out["cva_mm"] == pytest.approx(cva, abs=0.1)
    assert out["cvai_pct"] == pytest.approx(100 * cva / max(chord(30.0), chord(-30.0)), abs=0.05)
    # the shorter diagonal's back end is the flattened side
    assert out["flattened_side"] == ("right" if chord(30.0) < chord(-30.0) else "left")


def test_cephalic_index_of_an_egg():
    a, c, egg = 70.0, 95.0, 0.15
    v, f = _ellipsoid(a, 80.0, c, egg=egg)
    t = np.linspace(0, 2 * np.pi, 200001)
    x = a * np.cos(t) * (1 - egg * np.sin(t))
    assert cephalic_index(transverse_section(v, f, 0.0))["cephalic_index"] == pytest.approx(
        100 * (x.max() - x.min()) / (2 * c), abs=0.05)


def test_classes():
    assert cvai_class(3.4)[0] == 1 and cvai_class(3.5)[0] == 2 and cvai_class(7)[0] == 3
    assert cvai_class(10)[0] == 4 and cvai_class(11.5)[0] == 5
    assert cephalic_class(74) == "dolichocephalic" and cephalic_class(82) == "brachycephalic"


def test_open_section_is_not_computable():
    v, f = _ellipsoid(70.0, 80.0, 95.0)
    keep = v[f].mean(axis=1)[:, 2] > -60  # cut the back off: the outline is open
    sec = transverse_section(v, f[keep], 0.0)
    assert not sec.closed
    with pytest.raises(MeshInputError, match="not closed"):
        cranial_vault_asymmetry(sec)


def test_facial_indices_of_known_shifts(head, template):
    """Known displacements of landmarks give the indices: nose tip 3 mm left, mouth corner 4 mm up."""
    v = template.copy()
    lm = dict(zip(head.landmark_names, head.landmarks))
    v[lm["lm30"], 0] += 3.0
    v[lm["lm54"], 1] += 4.0
    out = facial_indices(v, head.landmarks, head.landmark_names)
    assert out["nasal_tip_deviation_mm"] == pytest.approx(3.0, abs=1e-9)
    width = v[lm["lm54"], 0] - v[lm["lm48"], 0]
    assert out["mouth_cant_deg"] == pytest.approx(np.degrees(np.arctan2(4.0, width)), abs=1e-9)
    assert out["chin_deviation_mm"] == pytest.approx(0.0, abs=1e-9)
    mirrored = v * [-1, 1, 1]  # a mirror image puts the left eye on the right: refused
    with pytest.raises(MeshInputError, match="symmetry frame"):
        facial_indices(mirrored, head.landmarks, head.landmark_names)


def test_percentile_of():
    assert percentile_of([1, 2, 3, 4], 2.5) == 50.0
    assert percentile_of([1, 2, 3, 4], 2) == 37.5
    assert percentile_of([1, 2, 3, 4], 9) == 100.0


@pytest.mark.parametrize("name", sorted(DEFORMITIES))
def test_deformities_are_one_sided(name, head, template):
    fn, region = DEFORMITIES[name]
    d = fn(template, head.faces, load_regions(), 8.0, side="right")
    moved = np.linalg.norm(d, axis=1) > 1e-9
    assert moved.any() and np.all(template[moved, 0] < 0)
    assert np.linalg.norm(d, axis=1).max() == pytest.approx(8.0, rel=0.05)
    r = load_regions()
    assert r.names[int(r.label[int(np.argmax(np.linalg.norm(d, axis=1)))])] in (region, "temporal", "parietal",
                                                                                 "occiput", "cheek", "mandible")


def test_an_uncovered_cranium_is_not_computable(head, template):
    """A face-only scan: the cranial indices and the cranial regions are "not computable", with the reason."""
    from symfactor_core.clinical.assessment import assess

    r = load_regions()
    face = np.isin(r.label, [r.names.index(n) for n in ("orbit", "nose", "cheek", "upper lip", "lower lip", "chin",
                                                        "mandible")])
    a = assess(template, head.faces, head.topology, template, r, head.landmarks, head.landmark_names,
               supported=face)
    for name in ("cvai_pct", "cephalic_index", "circumference_mm"):
        ix = a.indices[name]
        assert ix.value is None and "covers only" in ix.reason and "cranial" in ix.reason
    assert a.indices["nasal_tip_deviation_mm"].value == pytest.approx(0.0, abs=1e-6)
    assert a.indices["ear_offset_ap_mm"].value is None  # the ears are not covered either
    rows = {row["region"]: row for row in a.region_rows()}
    assert not rows["occiput"]["computable"] and rows["nose"]["computable"]
    assert all(row["region"] in ("orbit", "nose", "cheek", "upper lip", "lower lip", "chin", "mandible")
               for row in a.ranked_regions())


def test_landmark_facial_indices_of_known_shifts(head, template):
    """Placed landmarks give the same indices as the template's vertices; missing or swapped ones give none."""
    from symfactor_core.clinical.indices import landmark_facial_indices

    pts = template[head.landmarks].copy()
    k = {n: i for i, n in enumerate(head.landmark_names)}
    pts[k["lm48"], 1] -= 5.0  # the right mouth corner 5 mm down: the left is higher
    pts[k["lm08"], 0] += 2.0
    out = landmark_facial_indices(pts, head.landmark_names)
    width = pts[k["lm54"], 0] - pts[k["lm48"], 0]
    assert out["mouth_cant_deg"] == pytest.approx(np.degrees(np.arctan2(5.0, width)), abs=1e-9)
    assert out["chin_deviation_mm"] == pytest.approx(2.0, abs=1e-9)
    assert out["orbit_cant_deg"] == pytest.approx(0.0, abs=1e-9)
    pts[k["lm54"]] = np.nan  # not placed: that index is not given, the others are
    out = landmark_facial_indices(pts, head.landmark_names)
    assert "mouth_cant_deg" not in out and out["chin_deviation_mm"] == pytest.approx(2.0, abs=1e-9)
    swapped = landmark_facial_indices(template[head.landmarks] * [-1, 1, 1], head.landmark_names)
    assert swapped["orbit_cant_deg"] is None and swapped["mouth_cant_deg"] is None


def test_placed_landmarks_follow_the_head_into_its_frame(head, template):
    """A droop the correspondence missed: placed landmarks on the drooped skin, moved into the head's symmetry
    frame with it, read the droop's mouth cant (as the drooped head's own vertices do), not the head's."""
    from symfactor_core.clinical.assessment import assess, placed_landmark_array
    from symfactor_core.clinical.patients import facial_palsy

    r = load_regions()
    drooped = template + facial_palsy(template, head.faces, r, 8.0, "right")
    pose = RigidTransform(random_rotation(np.random.default_rng(3), 25.0), np.array([10.0, -20.0, 5.0]))
    kw = dict(topology=head.topology, template=template, regions=r, landmarks=head.landmarks,
              landmark_names=head.landmark_names)
    truth = assess(drooped, head.faces, **kw).indices["mouth_cant_deg"].value
    eye = head.landmark_names.index("lm36")  # one eye landmark not placed; the rest in a file's (random) order
    order = np.random.default_rng(0).permutation([i for i in range(len(head.landmarks)) if i != eye])
    placed = placed_landmark_array(head.landmarks, head.landmarks[order], pose.apply(drooped[head.landmarks[order]]))
    a = assess(pose.apply(template), head.faces, placed_landmarks=placed, **kw)  # the symmetric head, posed
    assert truth > 2.0 and a.indices["mouth_cant_deg"].value == pytest.approx(0.0, abs=1e-6)
    got = a.indices["mouth_cant_deg_placed"]
    assert got.value == pytest.approx(truth, abs=0.05)  # the frames differ only by the droop's pull on the plane
    assert a.indices["orbit_cant_deg_placed"].value is None and "not placed" in a.indices["orbit_cant_deg_placed"].reason
    assert "placed landmarks" in got.label


def test_ear_offset_reads_the_planted_shift_of_a_plagiocephaly(head):
    """A 10 mm plagiocephaly moves the right ear 3 mm forward and turns the whole head's plane; the ear offset,
    taken along the face's own front-back direction, reads the planted shift (0.2 mm) on a head with its own
    asymmetry (along the whole head's plane it read 0.93 mm short on this head)."""
    from symfactor_core.clinical.assessment import assess
    from symfactor_core.clinical.patients import deformational_plagiocephaly
    from symfactor_core.synthetic import generate_ict_population

    r = load_regions()
    base = generate_ict_population(1, seed=99, pose=False).vertices[0]
    moved = base + deformational_plagiocephaly(base, head.faces, r, 10.0, "right")
    kw = dict(topology=head.topology, template=head.vertices, regions=r, landmarks=head.landmarks,
              landmark_names=head.landmark_names)
    a0, a1 = assess(base, head.faces, **kw), assess(moved, head.faces, **kw)
    el, er, w = r.mask("ear", 1), r.mask("ear", -1), a0.measures.areas

    def ap(x):  # in the head's own (template) frame, no plane fitted
        return (x[el, 2] * w[el]).sum() / w[el].sum() - (x[er, 2] * w[er]).sum() / w[er].sum()

    planted = ap(moved) - ap(base)
    read = a1.indices["ear_offset_ap_mm"].value - a0.indices["ear_offset_ap_mm"].value
    assert planted < -2.5 and read == pytest.approx(planted, abs=0.2)


def test_the_flatter_side_is_named_only_beyond_the_measuring_noise():
    """A turn of 0.3 degrees gives a CVA of a few tenths of a mm: no side is named then (a user
    read "right back flatter" for 0.10 mm); 8 degrees gives several mm and names the side."""
    from symfactor_core.clinical.measure import SIDE_MIN_CVA_MM, _cranial

    for yaw, named in ((0.3, False), (8.0, True)):
        v, f = _ellipsoid(72.0, 80.0, 96.0, yaw_deg=yaw)
        out = _cranial(v, f, 0.0, np.ones(len(v), dtype=bool))
        cva = out["cva_mm"].value
        assert (cva >= SIDE_MIN_CVA_MM) == named
        for key in ("cva_mm", "cvai_pct"):
            cat = out[key].category
            assert ("back flatter" in cat and "no side" not in cat) == named, cat
            if not named:
                assert "no side clearly flatter" in cat


def test_report_table_fits_the_page_and_numbers_read_right():
    """The PDF's index table: long "not computable" reasons become numbered notes, and the
    columns share the axes' width by their longest text (the table ran off both sides of A4);
    percentiles just under 100 keep a decimal, and no "-0.0"."""
    from matplotlib.figure import Figure

    from symfactor_core.clinical.report import _fit_table, _fmt, _noted, _pct, _pct_value

    why = "the scan covers only 66 % of the region it needs (the orbits), so the orbit level is not measured"
    rows = [["Cranial vault asymmetry index (CVAI)", "6.05 %", "level 2 (mild); right back flatter", "0 to 2", "100", "10.3"],
            ["Orbit level difference (left - right)", f"not computable: {why}", "-", "-1 to 1", "-", "-"]]
    noted, notes = _noted(rows)
    assert noted[1][1] == "not computable (note 1)" and notes == [(rows[1][0], why)]
    assert rows[1][1].startswith("not computable: ")  # the input is not changed
    head = ["index", "value", "class", "reference 95 % range", "percentile", "z"]
    ax = Figure(figsize=(8.27, 11.69)).add_axes((0.03, 0.03, 0.94, 0.5))
    t = ax.table(cellText=noted, colLabels=head, loc="upper center", cellLoc="left")
    _fit_table(t, head, noted, 6.5)
    widths = {j: c.get_width() for (i, j), c in t.get_celld().items() if i == 0}
    assert sum(widths.values()) == pytest.approx(1.0)
    assert widths[0] > widths[4] > 0
    assert [_pct_value(p) for p in (0.4, 21.3, 99.0, 99.67, 100.0)] == ["0.4", "21", "99", "99.6", "100"]
    assert _pct(99.67) == "percentile 99.6" and _pct(None) == "-"
    assert _fmt(-0.04, 1) == "0.0" and _fmt(-0.06, 1) == "-0.1" and _fmt(1.234) == "1.23"


def test_a_clipped_colour_map_says_so_on_its_bar_and_in_words():
    """A map beyond the fixed ±range gets arrow ends on the bar and a sentence with its own extremes."""
    from symfactor_core.clinical.report import clip_extend, clip_note

    assert clip_extend(np.array([-5.9, 0.0, 5.9, np.nan]), 6.0) == "neither"
    assert clip_note(np.array([-5.9, 5.9]), 6.0, "mm") == ""
    assert clip_extend(np.array([-11.8, 2.0]), 6.0) == "min"
    assert clip_extend(np.array([-1.0, 6.5]), 6.0) == "max"
    assert clip_extend(np.array([-7.0, 6.5]), 6.0) == "both"
    assert clip_extend(None, 6.0) == "neither"
    note = clip_note(np.array([-11.84, 4.2, np.inf]), 6.0, "mm")
    assert "±6 mm" in note and "-11.8 to +4.2 mm" in note


def test_views_grey_out_what_the_scan_does_not_cover(tmp_path):
    """The maps handed to the renderer are NaN (drawn grey) where the scan does not cover the
    template, and the clipping sentence reads only the covered values (a face-only scan's back
    was coloured from the template's guess)."""
    from symfactor_core.clinical.assessment import assess
    from symfactor_core.clinical.report import write_assessment
    from symfactor_core.datasets import load_dataset

    head = load_dataset("ict_head")
    reg = load_regions()
    v = head.topology.symmetric_part(head.vertices)
    patient = v + occipital_flattening(v, head.faces, 12.0, side="right")
    sup = ~reg.mask("occiput")
    a = assess(patient, head.faces, head.topology, v, reg, head.landmarks, head.landmark_names, supported=sup)
    got = {}

    def renderer(vertices, faces, scalars, clim, folder, **kw):
        got[kw.get("prefix", "view")] = np.asarray(scalars)
        return {}

    folder = write_assessment(tmp_path, a, renderer)
    s = got["view"]
    assert np.isnan(s[~sup]).all() and np.isfinite(s[sup]).all()
    html = (folder / "report.html").read_text(encoding="utf-8")
    covered = a.measures.signed[sup]
    assert np.abs(a.measures.signed[~sup]).max() > np.abs(covered).max()  # the deepest part is not covered
    assert f"reads from {covered.min():+.1f} to {covered.max():+.1f} mm" in html and "Grey: not covered" in html
