"""Raw scan landmarking and morphing state without Qt or VTK (app.landmarking, app.scene).

Ground truth: a raw scan made from a generated head (another topology, noise, holes, a random
pose) keeps the true scan position of every template vertex, so the landmarks placed at those
positions are known and a morph that uses them must put the template landmarks there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from symfactor_app.actions import accept_morph
from symfactor_app.landmarking import QUICK_MORPH, CorrespondenceState
from symfactor_app.scene import SELECTED_COLOR, correspondence_scene, midline_segments
from symfactor_app.state import ViewerState
from symfactor_app.subjects import Subject
from symfactor_core.errors import LandmarkError, MeshInputError


@pytest.fixture(scope="module")
def head():
    from symfactor_core.datasets import load_dataset

    return load_dataset("ict_head")


@pytest.fixture(scope="module")
def raw(head):
    """A ~20k-vertex raw scan of an unseen generated head, posed, with its 68 true landmarks."""
    from symfactor_core.synthetic import generate_ict_population, make_raw_scan

    subject = generate_ict_population(1, seed=77, asym_scale=2.0, pose=False).vertices[0]
    return make_raw_scan(subject, head.faces, seed=3, max_edge_mm=6.0, landmarks=head.landmarks)


@pytest.fixture
def cs(head, raw):
    c = CorrespondenceState(template=head, settings=QUICK_MORPH)
    c.set_scan(Subject("scan", raw.vertices, raw.faces, path=Path("/data/scan.ply")))
    return c


@pytest.fixture(scope="module")
def morphed(head, raw):
    """One quick morph with all 68 true landmarks (about 2 s)."""
    c = CorrespondenceState(template=head, settings=QUICK_MORPH)
    c.set_scan(Subject("scan", raw.vertices, raw.faces))
    for n, p in zip(c.names, raw.landmarks):
        c.place(p, n)
    fractions: list[float] = []
    res = c.morph_job()(lambda done, total, msg="": fractions.append(done / total), lambda: False)
    return c, res, fractions


def test_place_advances_move_and_delete(cs, raw):
    seen = []
    cs.events.landmarks.connect(lambda lm: seen.append(len(lm)))
    assert cs.selected_name == "lm00" and cs.names[:2] == ("lm00", "lm01")
    assert cs.handle_pick(raw.landmarks[0]) == "lm00"
    assert cs.selected_name == "lm01"  # the next unplaced name
    cs.handle_pick(raw.landmarks[1])
    np.testing.assert_array_equal(cs.point("lm01"), raw.landmarks[1])
    # move: select a placed name and click elsewhere
    cs.selected_name = "lm00"
    cs.handle_pick(raw.landmarks[5])
    np.testing.assert_array_equal(cs.point("lm00"), raw.landmarks[5])
    assert cs.n_placed == 2 and cs.selected_name == "lm02"
    cs.move("lm01", raw.landmarks[7])
    np.testing.assert_array_equal(cs.point("lm01"), raw.landmarks[7])
    # delete by clicking within the pick radius of a landmark; a click far from all does nothing
    cs.mode = "delete"
    assert cs.handle_pick(raw.landmarks[7] + [1.0, 1.0, 0.0]) == "lm01"
    assert cs.point("lm01") is None and cs.selected_name == "lm01"  # ready to place it again
    far = raw.vertices.max(axis=0) + 100.0
    assert cs.handle_pick(far) is None and cs.n_placed == 1
    assert seen == [1, 2, 2, 2, 1]
    with pytest.raises(ValueError):
        cs.mode = "draw"


def test_bad_picks_become_error_messages(cs):
    errors = []
    cs.events.error.connect(errors.append)
    assert cs.handle_pick(None) is None and errors == []
    assert cs.handle_pick([np.nan, 0.0, 0.0]) is None
    assert "finite" in errors[-1] and cs.n_placed == 0
    with pytest.raises(LandmarkError, match="no landmark named"):
        cs.selected_name = "nose_tip"
    with pytest.raises(LandmarkError, match="not placed"):
        cs.move("lm03", [0, 0, 0])
    empty = CorrespondenceState(template=cs.template)
    with pytest.raises(LandmarkError, match="open a raw scan"):
        empty.place([0, 0, 0], "lm00")
    with pytest.raises(MeshInputError, match="open a raw scan"):
        empty.morph_job()


@pytest.mark.parametrize("suffix", [".csv", ".pp", ".fcsv"])
def test_save_load_round_trip(cs, raw, tmp_path, suffix):
    for n, p in zip(cs.names[::7], raw.landmarks[::7]):
        cs.place(p, n)
    before = cs.landmarks
    path = cs.save_landmarks(tmp_path / f"scan_landmarks{suffix}")
    fresh = CorrespondenceState(template=cs.template)
    fresh.set_scan(cs.scan)
    assert fresh.load_landmarks(path) == ()
    after = fresh.landmarks
    assert list(after) == list(before)
    for n in before:
        np.testing.assert_allclose(after[n], before[n], atol=1e-9)  # mm
    assert fresh.selected_name == "lm01"  # the first name not in the file


def test_loading_keeps_unknown_names_and_bad_files_keep_the_landmarks(cs, tmp_path):
    f = tmp_path / "extra.csv"
    f.write_text("name,x,y,z\nlm00,1,2,3\nnasion_custom,4,5,6\n")
    assert cs.load_landmarks(f) == ("nasion_custom",)
    assert list(cs.landmarks) == ["lm00", "nasion_custom"]
    bad = tmp_path / "broken.csv"
    bad.write_text("name,x,y,z\nlm00,1,oops,3\n")
    with pytest.raises(LandmarkError, match="broken.csv"):
        cs.load_landmarks(bad)
    assert list(cs.landmarks) == ["lm00", "nasion_custom"]  # unchanged
    with pytest.raises(LandmarkError, match="nothing to save"):
        CorrespondenceState(template=cs.template).save_landmarks(tmp_path / "none.csv")


def test_load_scan_of_any_topology_names_bad_files(head, raw, tmp_path):
    from symfactor_core.io import write_mesh

    c = CorrespondenceState(template=head)
    path = write_mesh(tmp_path / "raw.vtp", raw.vertices, raw.faces)
    s = c.load_scan(path)
    assert s.n_vertices == raw.n_vertices and s.topology is None and c.scan is s
    np.testing.assert_allclose(s.vertices, raw.vertices)
    c.place(raw.landmarks[0])
    bad = tmp_path / "bad.obj"
    bad.write_text("v 1 2\nf 1 2 3\n")
    with pytest.raises(MeshInputError, match="bad.obj"):
        c.load_scan(bad)
    assert c.scan is s and c.n_placed == 1  # the previous scan and landmarks are kept


def test_morph_uses_the_named_landmarks(morphed, raw, head):
    """With the true landmarks, the morphed template's landmarks land on them (ground truth),
    and the morphed mesh lies on the scan."""
    c, res, fractions = morphed
    assert res.vertices.shape == (head.n_vertices, 3)
    assert res.report["initialisation"] == "landmarks"
    assert res.report["landmark_error_mm"] < 3.0  # mm rms over the 68 landmarks
    err = np.linalg.norm(res.vertices[head.landmarks] - raw.true_vertices[head.landmarks], axis=1)
    assert np.median(err) < 3.0  # mm
    assert np.median(res.residual) < 1.0  # mm to the scan surface
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and fractions == sorted(fractions)


def test_morph_job_snapshots_the_landmarks(cs, raw, head, monkeypatch):
    """Landmarks edited while a morph runs do not change what that morph uses, and the job
    passes template vertex indices and scan points paired by name."""
    import symfactor_core.correspondence as corr

    seen = {}

    def fake(tv, tf, topo, sv, sf, t_idx, s_pts, **kw):
        seen.update(tv=tv, t_idx=t_idx, s_pts=s_pts, kw=kw)
        return "result"

    monkeypatch.setattr(corr, "morph_template", fake)
    for n in ("lm30", "lm08", "lm36"):
        cs.place(raw.landmarks[int(n[2:])], n)
    job = cs.morph_job()
    cs.clear_landmarks()
    assert job(None, None) == "result"
    np.testing.assert_array_equal(seen["t_idx"], head.landmarks[[8, 30, 36]])  # template order
    np.testing.assert_array_equal(seen["s_pts"], raw.landmarks[[8, 30, 36]])
    assert head.topology.is_symmetric(seen["tv"], atol=1e-9)  # the template made exactly symmetric
    assert seen["kw"]["settings"].stiffness == QUICK_MORPH.stiffness and seen["kw"]["settings"].symmetric is True


def test_accept_adds_a_subject_with_the_template_topology(morphed, head):
    c, res, _ = morphed
    c.set_result(res)
    st = ViewerState()
    st.correspondence = c
    assert st.can_accept_morph
    i, message = accept_morph(st)
    assert f"subject {i + 1}" in message
    s = st.subjects[i]
    assert s.n_vertices == head.n_vertices == 11248 and s.topology is head.topology
    np.testing.assert_array_equal(s.vertices, res.vertices)
    assert s.vertices is not res.vertices and "morphed" in s.name
    assert not st.can_accept_morph and st.accepted_morph_index() == i
    again, message = accept_morph(st)  # the same result a second time: nothing added
    assert again == i and len(st.subjects) == i + 1
    assert f"already in the dataset as subject {i + 1}" in message and "not added again" in message
    st.remove_subject(i)
    assert st.can_accept_morph  # removed from the dataset: it may be accepted again
    with pytest.raises(MeshInputError, match="vertices"):
        c.set_result(type(res)(res.vertices[:10], res.residual[:10], {}))


def test_correspondence_scene_before_and_after_the_morph(morphed, head, raw):
    c, res, _ = morphed
    c.set_result(None)
    c.selected_name = "lm30"
    sc = correspondence_scene(c)
    assert sc.n_viewports == 1 and [m.key for m in sc.meshes] == ["scan"]
    pts = {p.key: p for p in sc.points}
    # every placed landmark, the selected one also inside its amber sphere
    assert len(pts["landmarks"].points) == 68 and pts["selected"].color == SELECTED_COLOR
    np.testing.assert_array_equal(pts["selected"].points[0], raw.landmarks[30])
    assert "68 of 68" in sc.texts[0][1]
    c.set_result(res)
    sc = correspondence_scene(c)
    assert sc.n_viewports == 2
    morph = next(m for m in sc.meshes if m.key == "morphed")
    assert morph.viewport == 1 and "mm" in morph.scalar_title
    np.testing.assert_array_equal(morph.scalars, res.residual)
    seg = midline_segments(head.faces, head.topology)
    assert all(np.array_equal(ln.segments, seg) for ln in sc.lines) and len(sc.lines) == 2
    assert sc.camera is not None and "median" in sc.texts[1][1]
    st = ViewerState()
    st.view = "correspondence"
    from symfactor_app.scene import build_scene

    assert "no raw scan" in build_scene(st).texts[0][1]


# ---------------------------------------------------------------------- the loaded model as a prior
def test_loaded_model_is_offered_as_a_shape_prior(head, monkeypatch, raw):
    """ViewerState passes its model to the raw-scan state; the morph uses it only when it is
    in the template's correspondence and the user has not switched it off."""
    from dataclasses import replace

    import symfactor_core.correspondence as corr
    from symfactor_app.demo import demo_model
    from symfactor_app.viewmodel import ViewModel
    from symfactor_core.model import PCAModel

    st = ViewerState()
    cs = st.correspondence
    cs._template = head  # no reload
    seen = []
    cs.events.prior.connect(seen.append)
    vm = demo_model()
    st.model = vm
    assert cs.prior_model is vm.source and seen == [vm.source] and cs.prior_usable
    got = {}

    def fake(*a, shape_prior=None, **kw):
        got["prior"] = shape_prior
        return "result"

    monkeypatch.setattr(corr, "morph_template", fake)
    cs.set_scan(Subject("scan", raw.vertices, raw.faces))
    cs.morph_job()(None, None)
    assert isinstance(got["prior"], corr.ShapePrior) and got["prior"].n_modes == vm.source.n_components_
    cs.settings = replace(cs.settings, use_prior=False)
    cs.morph_job()(None, None)
    assert got["prior"] is None
    cs.settings = replace(cs.settings, use_prior=True)
    # a model of other meshes is offered but not usable
    other = PCAModel(n_components=2).fit(np.random.default_rng(0).normal(size=(4, 30, 3)),
                                         faces=np.array([[0, 1, 2], [2, 3, 4]]))
    st.model = ViewModel.from_model(other, name="other")
    assert cs.prior_model is other and not cs.prior_usable
    cs.morph_job()(None, None)
    assert got["prior"] is None
    st.model = None
    assert cs.prior_model is None and seen[-1] is None


@pytest.mark.slow
def test_morph_with_the_demo_model_as_prior_is_closer_to_the_truth(head, raw):
    """Ground truth: the same quick morph with and without the demo model (60 other subjects)."""
    from dataclasses import replace

    from symfactor_app.demo import demo_model

    out = {}
    for use in (False, True):
        c = CorrespondenceState(template=head, settings=replace(QUICK_MORPH, use_prior=use))
        c.prior_model = demo_model().source
        c.set_scan(Subject("scan", raw.vertices, raw.faces))
        for n, p in zip(c.names, raw.landmarks):
            c.place(p, n)
        res = c.morph_job()(None, None)
        out[use] = np.linalg.norm(res.vertices - raw.true_vertices, axis=1)
        assert (res.report["shape_prior"] is not None) == use
    head_region = head.region == 1
    # measured: head-and-neck median 4.8 -> 1.4 mm, overall median 1.75 -> 0.6 mm, p95 7.1 -> 2.2 mm
    assert np.median(out[True][head_region]) < 0.6 * np.median(out[False][head_region])
    assert np.median(out[True]) < 0.7 * np.median(out[False])


def test_every_template_landmark_has_a_plain_language_place(head):
    """The 68 Multi-PIE names get words, and the words agree with the template's geometry
    (+x is the subject's left)."""
    from symfactor_app.landmarking import describe_landmark

    names = [str(n) for n in head.landmark_names]
    assert all(describe_landmark(n) for n in names) and describe_landmark("nasion?") == ""
    x = head.vertices[head.landmarks][:, 0]
    for i, n in enumerate(names):
        words = describe_landmark(n)
        if "right" in words:
            assert x[i] < -1.0, (n, words)
        elif "left" in words:
            assert x[i] > 1.0, (n, words)
    assert describe_landmark("lm30") == "nose tip" and abs(x[30]) < 1e-6
    assert "chin" in describe_landmark("lm08")


def test_landmark_edits_undo_and_redo_without_qt(cs, raw, tmp_path):
    """Issue 12 (undo for landmark edits): place, move, delete, clear and load each undo to
    the landmarks and selected name before them, and redo to those after; a new edit drops
    the redo list; a new scan starts a new history; every change of what undo / redo would
    do is an event (the Edit menu's enabled state follows it)."""
    history = []
    cs.events.history.connect(lambda: history.append((cs.undo_label, cs.redo_label)))
    assert cs.undo() is None and cs.redo() is None and cs.undo_label is None
    cs.place(raw.landmarks[0])  # lm00, the selection moves on to lm01
    cs.place(raw.landmarks[1])
    cs.move("lm00", raw.landmarks[0] + 1.0)
    cs.delete("lm01")
    assert set(cs.landmarks) == {"lm00"} and cs.selected_name == "lm01"
    assert cs.undo_label == "delete lm01"
    assert cs.undo() == "delete lm01"
    np.testing.assert_array_equal(cs.point("lm01"), raw.landmarks[1])
    assert cs.selected_name == "lm02"  # as it was after placing lm01
    assert cs.undo() == "move lm00"
    np.testing.assert_array_equal(cs.point("lm00"), raw.landmarks[0])
    assert (cs.undo_label, cs.redo_label) == ("place lm01", "move lm00")
    assert cs.redo() == "move lm00"
    np.testing.assert_array_equal(cs.point("lm00"), raw.landmarks[0] + 1.0)
    assert cs.redo() == "delete lm01" and cs.point("lm01") is None and cs.redo() is None
    cs.undo()
    cs.undo()
    cs.handle_pick(raw.landmarks[5])  # a click is an edit: the redo list is gone
    assert cs.redo_label is None and cs.undo_label.startswith("place ")
    cs.clear_landmarks()
    assert cs.n_placed == 0 and cs.undo() == "clear 3 landmarks" and cs.n_placed == 3
    cs.save_landmarks(tmp_path / "lm.csv")
    cs.clear_landmarks()
    cs.load_landmarks(tmp_path / "lm.csv")
    assert cs.undo() == "load lm.csv" and cs.n_placed == 0
    seen = len(history)
    assert seen >= 10 and history[-1] == ("clear 3 landmarks", "load lm.csv")
    cs.place(raw.landmarks[9], name="lm09")
    cs.place(raw.landmarks[9], name="lm09")  # no change: nothing to undo for it
    assert cs.undo() == "place lm09" and cs.undo_label == "clear 3 landmarks"
    cs.set_scan(cs.scan)  # a new scan: nothing of the old one can be undone
    assert cs.undo_label is None and cs.redo_label is None and history[-1] == (None, None)
