"""``symfactor assess`` end to end: planted patients, files, never overwriting, follow-up, calibration."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scipy import stats

from symfactor_core.alignment import RigidTransform
from symfactor_core.cli import main
from symfactor_core.clinical.assessment import assess
from symfactor_core.clinical.normative import default_reference
from symfactor_core.clinical.patients import deformational_plagiocephaly, hemifacial_microsomia
from symfactor_core.clinical.regions import load_regions
from symfactor_core.clinical.report import ASSESSMENT_FILES
from symfactor_core.io import write_mesh
from symfactor_core.synthetic import generate_ict_population, make_raw_scan, random_rotation

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference():
    return default_reference()


@pytest.fixture(scope="module")
def heads():
    """Population heads not in the reference (seed 20260) or the prior (seed 777), template frame."""
    return generate_ict_population(4, seed=99, pose=False).vertices


def _kw(head, reference):
    return dict(topology=head.topology, template=head.vertices, regions=load_regions(), landmarks=head.landmarks,
                landmark_names=head.landmark_names, reference=reference)


def _posed(v, seed):
    rng = np.random.default_rng(seed)
    return RigidTransform(random_rotation(rng, 30.0), rng.normal(0, 20, 3)).apply(v)


def test_assess_command_on_meshes_in_correspondence(tmp_path, head, heads, reference):
    """Meshes with the template's topology skip the morph; the folder holds every file and the right numbers."""
    reg = load_regions()
    patient = heads[0] + deformational_plagiocephaly(heads[0], head.faces, reg, 12.0, "right")
    write_mesh(tmp_path / "patient.ply", _posed(patient, 1), head.faces)
    write_mesh(tmp_path / "normal.ply", _posed(heads[1], 2), head.faces)
    out = tmp_path / "out"
    assert main(["assess", str(tmp_path / "patient.ply"), str(tmp_path / "normal.ply"), "-o", str(out), "-q"]) == 0
    for f in ASSESSMENT_FILES:
        assert (out / "patient" / f).is_file(), f
    doc = json.loads((out / "patient" / "assessment.json").read_text())
    assert doc["source"]["morph"]["morphed"] is False
    assert "ICT-FaceKit" in doc["normative"]["reference"] and "not measured people" in doc["normative"]["reference"]
    direct = assess(patient, head.faces, **_kw(head, reference))
    ind = {r["name"]: r for r in doc["indices"]}
    # the pose does not change the numbers (1e-6 of a mm or a percent)
    assert ind["cvai_pct"]["value"] == pytest.approx(direct.indices["cvai_pct"].value, abs=1e-6)
    assert ind["cvai_pct"]["value"] > 3.5 and ind["cvai_pct"]["category"].startswith("level")
    assert ind["cephalic_index"]["value"] == pytest.approx(direct.indices["cephalic_index"].value, abs=1e-6)
    regions = {r["region"]: r for r in doc["regions"]}
    assert regions["occiput"]["left_minus_right_mm"] > 2.0  # the right is flattened: left minus right > 0
    assert doc["normative"]["local"]["percentile"] > 99 and doc["normative"]["local"]["region"] == "occiput"
    # the 12 mm flattening passes the fixed ±6 mm colour range: the report says so, with the map's extremes
    html = (out / "patient" / "report.html").read_text(encoding="utf-8")
    assert "Values beyond ±6 mm are drawn in the end colours" in html
    import re

    images = re.findall(r'<img[^>]* src="([^"]+)"', html)  # the views and their colour bars, all written
    assert "colourbar_signed.png" in images and all((out / "patient" / i).is_file() for i in images), images
    assert f"from {direct.measures.signed.min():+.1f}" in html and direct.measures.signed.min() < -6.0
    signed = np.load(out / "patient" / "signed_asymmetry.npy")
    np.testing.assert_allclose(signed, direct.measures.signed, atol=1e-6)
    with open(out / "cohort.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["scan"] for r in rows] == ["patient", "normal"]
    assert rows[0]["cvai_class"].startswith("level ") and rows[0]["flatter_side"] == "right back flatter"
    assert rows[0]["cephalic_class"] == ind["cephalic_index"]["category"]


def test_assess_never_writes_over_and_recovers_from_a_killed_run(tmp_path, head, heads):
    write_mesh(tmp_path / "a.ply", heads[2], head.faces)
    write_mesh(tmp_path / "b.ply", heads[3], head.faces)
    out = tmp_path / "out"
    out.mkdir()
    partial = out / ".b.partial"  # what a killed run leaves
    partial.mkdir()
    (partial / "report.pdf").write_bytes(b"%PDF half")
    assert main(["assess", str(tmp_path / "a.ply"), "-o", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in (out / "a").iterdir()}
    # the second run: a is never written over, b is done, the partial folder is gone
    assert main(["assess", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "-o", str(out), "-q"]) == 0
    assert {p.name: p.read_bytes() for p in (out / "a").iterdir()} == before
    assert (out / "b" / "report.pdf").read_bytes().startswith(b"%PDF-")
    assert not partial.exists()


def test_a_bad_scan_is_skipped_and_the_others_go_on(tmp_path, head, heads, capsys):
    write_mesh(tmp_path / "good.ply", heads[2], head.faces)
    (tmp_path / "bad.ply").write_text("this is not a mesh")
    out = tmp_path / "out"
    # exit status 1: a scan was skipped for an error (the others are written)
    assert main(["assess", str(tmp_path / "bad.ply"), str(tmp_path / "good.ply"), "-o", str(out), "-q"]) == 1
    assert (out / "good" / "report.html").is_file() and not (out / "bad").exists()
    captured = capsys.readouterr()
    err = captured.err.splitlines()  # on stderr, once, also with -q
    lines = [t for t in err if "skipped: " in t and "bad.ply" in t]
    assert len(lines) == 1 and "not a PLY file" in lines[0], err
    assert "1 of 2 scans were skipped" in captured.err and "bad.ply" not in captured.out
    # again: the good one exists already (a resume, not an error), the bad one fails again
    assert main(["assess", str(tmp_path / "good.ply"), "-o", str(out)]) == 0
    assert "exists already" in capsys.readouterr().out


def test_missing_scans_fail_before_the_set_up(tmp_path, capsys, monkeypatch):
    """A scan that is not there is reported (stderr, also with -q, exit 1) before the reference
    population is built (minutes on a first run) and before the output folder is made."""
    import symfactor_core.commands.assess as cmd

    def no_set_up(*a, **k):
        raise AssertionError("the set-up ran")

    monkeypatch.setattr(cmd, "_reference", no_set_up)
    out = tmp_path / "out"
    assert main(["assess", str(tmp_path / "nosuch.ply"), str(tmp_path / "nosuchdir"), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "nosuch.ply: folder or mesh file not found" in err and "nosuchdir: folder or mesh file not found" in err
    assert "2 of 2 scans were skipped" in err and not out.exists()
    # a previous visit that is not there fails as early (a typo must not cost the first run's set-up)
    (tmp_path / "now.ply").write_text("ply")
    assert main(["assess", str(tmp_path / "now.ply"), "--previous", str(tmp_path / "nowhere"), "-o", str(out),
                 "-q"]) == 1
    err = capsys.readouterr().err
    assert "the previous visit does not exist" in err and "1 of 1 scans were skipped" in err


def test_landmark_file_gives_the_indices_from_the_placed_landmarks(tmp_path, head, heads, reference, capsys):
    """A landmark file on a mesh whose correspondence missed a droop: the mouth cant from the placed landmarks
    reads the droop (its percentile is among the members' mouth cants), the one from the vertices does not."""
    from symfactor_core.clinical.patients import facial_palsy
    from symfactor_core.landmarks import write_landmarks

    reg = load_regions()
    drooped = heads[0] + facial_palsy(heads[0], head.faces, reg, 10.0, "right")
    pose = RigidTransform(random_rotation(np.random.default_rng(8), 20.0), np.array([5.0, 30.0, -10.0]))
    write_mesh(tmp_path / "p.ply", pose.apply(heads[0]), head.faces)  # the correspondence as if it had not drooped
    write_landmarks(tmp_path / "p.csv", list(head.landmark_names), pose.apply(drooped[head.landmarks]))
    out = tmp_path / "out"
    assert main(["assess", str(tmp_path / "p.ply"), "-o", str(out), "-q"]) == 0  # p.csv is found next to p.ply
    rows = {r["name"]: r for r in json.loads((out / "p" / "assessment.json").read_text())["indices"]}
    truth = assess(drooped, head.faces, **_kw(head, reference)).indices["mouth_cant_deg"].value
    normal = assess(heads[0], head.faces, **_kw(head, reference)).indices["mouth_cant_deg"].value
    placed, vertex = rows["mouth_cant_deg_placed"], rows["mouth_cant_deg"]
    assert truth - normal > 2.0
    assert vertex["value"] == pytest.approx(normal, abs=1e-6)
    assert placed["value"] == pytest.approx(truth, abs=0.1)  # the frames differ by the droop's pull on the plane
    column = reference.index_values[:, reference.index_names.index("mouth_cant_deg")]  # the members' exact cant
    assert placed["percentile"] == pytest.approx(reference.compare(placed["value"], column)[0], abs=1e-9)
    assert placed["percentile"] - vertex["percentile"] > 40 and placed["reference_range"] == vertex["reference_range"]
    with open(out / "p" / "indices.csv", newline="") as fh:
        assert "mouth_cant_deg_placed" in {r["name"] for r in csv.DictReader(fh)}
    # a file with 10 of the 68 landmarks: assessed, with a note that says so (it was silent)
    write_landmarks(tmp_path / "few.csv", list(head.landmark_names)[:10], pose.apply(drooped[head.landmarks[:10]]))
    capsys_out = out / "few"
    capsys.readouterr()
    assert main(["assess", str(tmp_path / "p.ply"), "--landmarks", str(tmp_path / "few.csv"), "-o", str(capsys_out)]) == 0
    assert "names 10 of the template's 68 landmarks" in capsys.readouterr().out


def test_followup_reports_the_change(tmp_path, head, heads):
    """A flattening that improved from 12 to 6 mm reads as a CVAI fall and an outward change at the occiput."""
    reg = load_regions()
    v1 = heads[0] + deformational_plagiocephaly(heads[0], head.faces, reg, 12.0, "right")
    v2 = heads[0] + deformational_plagiocephaly(heads[0], head.faces, reg, 6.0, "right")
    from symfactor_core.landmarks import write_landmarks

    for name, v, seed in (("visit1", v1, 5), ("visit2", v2, 6)):  # each with its placed landmarks
        posed = _posed(v, seed)
        write_mesh(tmp_path / f"{name}.ply", posed, head.faces)
        write_landmarks(tmp_path / f"{name}.csv", list(head.landmark_names), posed[head.landmarks])
    out = tmp_path / "out"
    assert main(["assess", str(tmp_path / "visit1.ply"), "-o", str(out / "v1"), "-q"]) == 0
    assert main(["assess", str(tmp_path / "visit2.ply"), "--previous", str(out / "v1" / "visit1"),
                 "-o", str(out / "v2"), "-q"]) == 0
    doc = json.loads((out / "v2" / "visit2" / "assessment.json").read_text())
    cvai = next(r for r in doc["indices"] if r["name"] == "cvai_pct")
    assert cvai["change"] == pytest.approx(cvai["value"] - cvai["previous"], abs=1e-9)
    assert cvai["change"] < -1.0
    # the previous visit's placed landmarks come back from its folder (head.csv), so the indices
    # from them have a previous value and a change too (they had none with a folder)
    assert (out / "v1" / "visit1" / "head.csv").is_file()
    first = json.loads((out / "v1" / "visit1" / "assessment.json").read_text())
    before = next(r for r in first["indices"] if r["name"] == "mouth_cant_deg_placed")["value"]
    cant = next(r for r in doc["indices"] if r["name"] == "mouth_cant_deg_placed")
    assert cant["previous"] == pytest.approx(before, abs=1e-6)
    assert cant["change"] == pytest.approx(cant["value"] - cant["previous"], abs=1e-9)
    change = np.load(out / "v2" / "visit2" / "change.npy")
    planted = np.linalg.norm(deformational_plagiocephaly(heads[0], head.faces, reg, 6.0, "right"), axis=1)
    i = int(np.argmax(planted))  # the flattening's peak grew back out by 6 mm (to 0.5 mm)
    assert change[i] == pytest.approx(6.0, abs=0.5)


@pytest.mark.parametrize("make,region", [(deformational_plagiocephaly, "occiput"), (hemifacial_microsomia, "mandible")])
def test_planted_deformity_through_a_raw_scan(make, region, head, heads, reference):
    """Raw scan (remeshed, holes, 0.2 mm noise, pose, noisy landmarks) against the true mesh's own measures."""
    from symfactor_core.clinical.assessment import default_prior, morph_scan
    from symfactor_core.correspondence import resolve_template

    reg = load_regions()
    disp = make(heads[1], head.faces, reg, 10.0, "right")
    true = heads[1] + disp
    scan = make_raw_scan(true, head.faces, seed=7, max_edge_mm=3.0, noise_mm=0.2, landmarks=head.landmarks,
                         landmark_noise_mm=1.5)
    tm = resolve_template("ict_head")
    mv, sup, summary = morph_scan(scan.vertices, scan.faces, tm, scan_landmarks=scan.landmarks,
                                  template_landmarks=tm.landmarks, prior=default_prior())
    assert summary["off_model_field_floor_mm"] == 0.0  # the assessment's morph: the free field
    kw = _kw(head, reference)
    a = assess(mv, head.faces, supported=sup, **kw)
    t = assess(true, head.faces, **kw)
    b = assess(heads[1], head.faces, **kw)
    assert abs(a.indices["cvai_pct"].value - t.indices["cvai_pct"].value) < 0.5
    assert abs(a.indices["cephalic_index"].value - t.indices["cephalic_index"].value) < 0.5
    assert abs(a.indices["ear_offset_ap_mm"].value - t.indices["ear_offset_ap_mm"].value) < 1.0
    ra = {r["region"]: r for r in a.region_rows()}
    rt = {r["region"]: r for r in t.region_rows()}
    errors = {(n, k): abs(ra[n][k] - rt[n][k]) for n in rt for k in ("signed_left_mm", "signed_right_mm")}
    assert max(errors.values()) < 0.3, max(errors, key=errors.get)  # every region, both halves
    assert ra[region]["left_minus_right_mm"] > 0
    # the top-ranked region is one the deformity moves (by at least 30 % of its peak displacement)
    dn = np.linalg.norm(disp, axis=1)
    planted = {reg.names[j] for j in range(len(reg.names)) if dn[reg.label == j].max() >= 0.3 * dn.max()}
    assert a.ranked_regions()[0]["region"] in planted
    assert a.normative["mahalanobis"]["shape_percentile"] > 99
    # the planted deformity is recovered, not pulled back to the population (>= 90 %), compared at the
    # same places of the surface (the morphed vertices' closest points on the true head)
    from symfactor_core.clinical.patients import recovered_fraction, values_on_surface

    planted = values_on_surface(t.measures.signed - b.measures.signed, scan.true_vertices, head.faces, mv)
    base_at = values_on_surface(b.measures.signed, scan.true_vertices, head.faces, mv)
    assert recovered_fraction(a.measures.signed, planted, a.measures.areas, base_at) > 0.9


def test_percentiles_of_undeformed_heads_are_uniform(head, reference):
    """200 new members of the reference's population: every percentile is uniform (KS p > 0.01)."""
    pop = generate_ict_population(200, seed=4321)
    kw = _kw(head, reference)
    cols: dict[str, list[float]] = {"whole": [], "in": [], "off": [], "shape": [], "local": [], "occiput": [],
                                    "cvai": []}
    for m in pop.vertices:
        a = assess(m, head.faces, **kw)
        mah = a.normative["mahalanobis"]
        cols["whole"].append(a.normative["whole"]["unsigned_percentile"])
        cols["in"].append(mah["percentile"])
        cols["off"].append(mah["off_model_percentile"])
        cols["shape"].append(mah["shape_percentile"])
        cols["local"].append(a.normative["local"]["percentile"])
        cols["occiput"].append(a.normative["regions"]["occiput"]["lr_percentile"])
        cols["cvai"].append(a.normative["indices"]["cvai_pct"]["percentile"])
    for name, p in cols.items():
        assert stats.kstest(np.asarray(p) / 100.0, "uniform").pvalue > 0.01, name


def test_a_failed_morph_is_refused_with_what_to_do(tmp_path, head, heads, capsys, monkeypatch):
    """A fit far from every head the prior expresses (a face-only scan without landmarks read 7.3 and
    11.2 mm RMS, good fits 0.5-1.1) is skipped with the reason and the remedy, exit 1; with
    --allow-poor-fit it is assessed and the report warns."""
    import symfactor_core.correspondence as corr
    from symfactor_core.clinical.assessment import MORPH_FAILED_MM

    real = corr.morph_template

    def far_off(*args, **kwargs):  # the real morph, reporting a failed fit's off-model field
        res = real(*args, **kwargs)
        object.__setattr__(res.report.shape_prior, "off_model_rms_mm", MORPH_FAILED_MM + 3.0)
        return res

    monkeypatch.setattr(corr, "morph_template", far_off)
    scan = make_raw_scan(heads[3], head.faces, seed=5, max_edge_mm=6.0, noise_mm=0.2)
    write_mesh(tmp_path / "face.ply", scan.vertices, scan.faces)
    out = tmp_path / "out"
    assert main(["assess", str(tmp_path / "face.ply"), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "could not be fitted" in err and "8.0 mm RMS" in err and "--landmarks" in err, err
    assert not (out / "face").exists()
    assert main(["assess", str(tmp_path / "face.ply"), "-o", str(out), "-q", "--allow-poor-fit"]) == 0
    assert "warning:" in capsys.readouterr().err  # on the terminal too, also with -q (a batch run)
    from html import unescape

    text = unescape((out / "face" / "report.html").read_text(encoding="utf-8"))
    assert "WARNING: the template's fit to this scan is poor: 8.0 mm RMS" in text


def test_the_most_unusual_region_is_one_the_scan_covers(head, heads, reference):
    """With the flattened occiput not covered, the headline names another, computable region; with
    nothing covered, none."""
    reg = load_regions()
    patient = heads[0] + deformational_plagiocephaly(heads[0], head.faces, reg, 12.0, "right")
    full = assess(patient, head.faces, **_kw(head, reference))
    assert full.normative["local"]["region"] == "occiput"
    sup = ~reg.mask("occiput")
    part = assess(patient, head.faces, supported=sup, **_kw(head, reference))
    rows = {r["region"]: r for r in part.region_rows()}
    assert not rows["occiput"]["computable"] and np.isnan(rows["occiput"]["peak_z"])
    loc = part.normative["local"]
    assert loc["region"] != "occiput" and rows[loc["region"]]["computable"]
    none = assess(patient, head.faces, supported=np.zeros(len(patient), bool), **_kw(head, reference))
    assert none.normative["local"]["region"] is None
    from symfactor_core.clinical.report import summary_lines

    assert any(t.startswith("Most unusual region: none") for t in summary_lines(none))
