"""Symmetric template, raw-scan generator, NICP template morphing and the correspond CLI.

Ground truth: scans are generated subjects of ``ict_head`` remeshed to another topology
(``symfactor_core.scans``), so the true position of every template vertex on the scan is known
and the correspondence error is measured in mm. Scans are coarse (about 20k vertices) to
keep the file fast; the benchmark (bench/bench_correspondence.py) runs the 100k-vertex case.
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from symfactor_core.correspondence import (
    MorphSettings,
    ShapePrior,
    make_symmetric_template,
    mesh_boundary_vertices,
    morph_template,
    surface_distance,
)
from symfactor_core.datasets import load_dataset
from symfactor_core.errors import Cancelled, LandmarkError, MeshInputError, TopologyError
from symfactor_core.geometry import similarity_fit
from symfactor_core.synthetic import generate_ict_population, make_raw_scan, random_rotation

SHORT = dict(stiffness=(50, 20, 5, 2), landmark_weights=(5, 2, 0.5, 0))


@pytest.fixture(scope="module")
def subject(head):
    """One asymmetric generated subject in its canonical frame, (N, 3) mm."""
    return generate_ict_population(1, seed=11, pose=False).vertices[0]


@pytest.fixture(scope="module")
def scan(head, subject):
    """A raw scan of ``subject``: ~20k vertices, noise 0.1 mm, 3 holes, pose up to 30 deg / 50 mm."""
    return make_raw_scan(subject, head.faces, seed=2, max_edge_mm=6.0, landmarks=head.landmarks)


def _errors(result, scan):
    return np.linalg.norm(result.vertices - scan.true_vertices, axis=1)


# ====================================================================== raw scans
def test_raw_scan_is_another_topology_on_the_subject_surface(head, subject):
    s = make_raw_scan(subject, head.faces, seed=4, landmarks=head.landmarks)  # default: ~90k vertices
    assert 30_000 <= s.n_vertices <= 100_000
    # the pose is a proper rigid motion and the ground truth is the posed subject
    np.testing.assert_allclose(s.rotation @ s.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(s.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(s.true_vertices, subject @ s.rotation.T + s.translation, atol=1e-9)
    np.testing.assert_allclose(s.landmarks, s.true_vertices[head.landmarks], atol=1e-12)
    # every scan vertex lies on the subject's surface up to the noise (SD 0.1 mm along normals)
    d = surface_distance(s.vertices, s.true_vertices, head.faces)
    assert np.percentile(d, 99) < 0.35 and np.median(d) < 0.1
    # no scan vertex sits on a subject vertex (the remeshing moved them all)
    from scipy.spatial import cKDTree

    nearest, _ = cKDTree(s.vertices).query(s.true_vertices)
    assert np.median(nearest) > 0.2
    # the jitter folds no triangle over: each keeps the orientation of the subject's surface
    # (measured before the fix: 8 % of the triangles folded)
    v, f = s.vertices, s.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    tv, tf = s.true_vertices, head.faces
    tn = np.cross(tv[tf[:, 1]] - tv[tf[:, 0]], tv[tf[:, 2]] - tv[tf[:, 0]])
    from scipy.spatial import cKDTree as _Tree

    _, near = _Tree(tv[tf].mean(axis=1)).query(v[f].mean(axis=1))
    assert np.mean(np.sum(fn * tn[near], axis=1) < 0) < 0.002
    # the holes add boundary: more boundary vertices than the subject's openings alone
    sub_b = mesh_boundary_vertices(head.faces, head.n_vertices).sum()
    assert mesh_boundary_vertices(s.faces, s.n_vertices).sum() > 2 * sub_b


# ====================================================================== symmetric template
def test_symmetric_template_keeps_an_already_symmetric_mesh(head):
    rot = random_rotation(np.random.default_rng(0), 40.0)
    posed = head.vertices @ rot.T + np.array([10.0, -20.0, 30.0])
    verts, faces, topo, report = make_symmetric_template(posed, head.faces)
    assert not report.remeshed
    assert topo == head.topology  # the shipped pairing is recovered exactly
    assert topo.is_symmetric(verts, atol=1e-9)
    np.testing.assert_array_equal(faces, head.faces)
    # the plane normal is the posed x axis: within 0.01 degrees
    angle = np.degrees(np.arccos(min(1.0, abs(report.plane_normal @ rot[:, 0]))))
    assert angle < 0.01
    # apart from a rotation about x and a shift in y, z, the output is the input
    s, r, t = similarity_fit(posed, verts, scale=False)
    assert np.max(np.linalg.norm(posed @ r.T + t - verts, axis=1)) < 0.05  # shipped asymmetry 0.045 mm


def test_symmetric_template_remeshes_a_mesh_with_unpaired_vertices(head):
    rng = np.random.default_rng(1)
    rot = random_rotation(rng, 20.0)
    # delete 50 left vertices (and their triangles): those have no partner any more
    keep = np.ones(head.n_vertices, bool)
    keep[head.topology.left[rng.choice(head.topology.n_pairs, 50, replace=False)]] = False
    f = head.faces[np.all(keep[head.faces], axis=1)]
    used = np.unique(f)
    remap = np.full(head.n_vertices, -1)
    remap[used] = np.arange(used.size)
    v_in = head.vertices[used] @ rot.T + 5.0
    verts, faces, topo, report = make_symmetric_template(v_in, remap[f])
    assert report.remeshed
    assert report.n_unpaired_input >= 50
    assert topo.is_symmetric(verts, atol=1e-9)
    assert np.all(verts[topo.midline, 0] == 0.0)
    assert faces.min() >= 0 and faces.max() < len(verts)
    # the output surface is the input surface moved to x = 0 (within 0.1 mm)
    back = (verts - report.translation) @ report.rotation
    d = surface_distance(back, v_in, remap[f])
    kept = ~report.mirrored
    assert np.max(d[kept]) < 0.1
    assert np.median(d) < 0.1
    # each mirrored vertex reflects the vertex it came from
    mir = np.flatnonzero(report.mirrored)
    np.testing.assert_allclose(verts[topo.mirror[mir]], verts[mir] * [-1, 1, 1], atol=1e-12)


def test_symmetric_template_rejects_a_non_head():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(300, 3)) * [10, 30, 80]
    f = np.stack([np.arange(298), np.arange(1, 299), np.arange(2, 300)], axis=1)
    with pytest.raises(MeshInputError, match="symmetry plane"):
        make_symmetric_template(v, f, tol=1e-3)


# ====================================================================== morphing
@pytest.mark.slow
def test_morph_with_landmarks_recovers_the_subject(head, template, scan):
    res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                         head.landmarks, scan.landmarks)
    err = _errors(res, scan)
    face = head.region == 0
    # ground-truth tolerances on a 20k-vertex scan (the 100k-vertex figures are in bench/);
    # measured with the defaults: median 0.85 mm, face p95 3.8 mm, residual 0.06 mm,
    # landmark rms 0.5 mm (with the previous, menpo3d schedule and landmark weights:
    # 1.06, 4.1, 0.08, 0.9)
    assert np.median(err) < 1.0, np.median(err)
    assert np.percentile(err[face], 95) < 4.5
    assert np.median(res.residual) < 0.15  # on the scan's surface
    assert res.report.initialisation == "landmarks"
    assert len(res.report.iterations) == 8 and min(res.report.iterations) >= 1
    assert res.report.landmark_error_mm < 1.0
    assert res.report.settings == MorphSettings()  # the defaults, resolved
    # the residual is the distance to the scan surface
    np.testing.assert_allclose(res.residual, surface_distance(res.vertices, scan.vertices, scan.faces))
    # far better than the similarity-aligned template alone
    sim = res.report.similarity
    s, r, t = sim.scale, sim.rotation, sim.translation
    rigid = np.linalg.norm(s * template @ r.T + t - scan.true_vertices, axis=1)
    assert np.median(err) < 0.3 * np.median(rigid)  # measured 0.85 vs 4.13 mm
    # and better than the previous defaults (menpo3d's landmark weights 5, 2, 0.5, 0, ...,
    # bending weight 10, antisymmetric stiffness 10): measured 1.06 mm median
    before = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                            head.landmarks, scan.landmarks, landmark_weights=(5, 2, 0.5, 0, 0, 0, 0, 0),
                            bending_weight=10.0, asym_stiffness=10.0)
    assert np.median(err) < 0.9 * np.median(_errors(before, scan))


@pytest.mark.slow
def test_morph_without_landmarks_starts_from_the_principal_axes(head, template, scan):
    res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces, **SHORT)
    assert res.report.initialisation == "axes"
    # the pose (up to 30 degrees, 50 mm) is found without landmarks: the initial similarity
    # is within 6 degrees of the best similarity onto the true correspondence (measured
    # 1-5 degrees on six subjects; the landmark similarity is within 1-2 degrees)
    r = res.report.similarity.rotation
    _, r_true, _ = similarity_fit(template, scan.true_vertices)
    angle = np.degrees(np.arccos(np.clip((np.trace(r @ r_true.T) - 1) / 2, -1, 1)))
    assert angle < 6.0
    err = _errors(res, scan)
    # without landmarks nothing pins the surface tangentially: a few mm (5 mm measured)
    assert np.median(err) < 7.0
    assert np.median(res.residual) < 0.5


@pytest.mark.slow
def test_symmetric_option_keeps_partners_mirror_consistent(head, template):
    """A symmetric subject scanned with holes on its left side only.

    The correspondence error field E = X - X_true of a mirror-consistent fit is itself
    symmetric; its antisymmetric part |E - E*| / 2 measures how far partners drift apart.
    """
    subj = generate_ict_population(1, seed=5, asym_scale=0.0, pose=False).vertices[0]
    rng = np.random.default_rng(0)
    left_face = head.topology.left[head.region[head.topology.left] == 0]
    holes = rng.choice(left_face, 4, replace=False)
    s = make_raw_scan(subj, head.faces, seed=1, max_edge_mm=6.0, hole_vertices=holes,
                      hole_radius_mm=(10.0, 15.0), landmarks=head.landmarks)
    drift = {}
    for sym in (True, False):
        res = morph_template(template, head.faces, head.topology, s.vertices, s.faces,
                             head.landmarks, s.landmarks, symmetric=sym,
                             stiffness=(50, 20, 5, 2, 0.8), landmark_weights=(5, 2, 0.5, 0, 0))
        x = (res.vertices - s.translation) @ s.rotation  # back to the subject's frame
        e = x - subj
        drift[sym] = np.linalg.norm(e - head.topology.reflect(e), axis=1) / 2
        if sym:
            assert np.median(np.linalg.norm(e, axis=1)) < 1.5
            # the symmetry contour stays on the plane: midline |x| within 0.5 mm
            assert np.max(np.abs(x[head.topology.midline, 0])) < 0.5
    assert np.percentile(drift[True], 95) < 0.4  # mm
    assert np.max(drift[True]) < 1.0
    # and it is the option that does it: plain NICP drifts at least 1.5x more
    assert np.percentile(drift[False], 95) > 1.5 * np.percentile(drift[True], 95)


def test_progress_and_cancel(head, template, scan):
    seen = []
    morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                   head.landmarks, scan.landmarks, stiffness=(50, 5), landmark_weights=(5, 0),
                   max_iter=3, progress=lambda done, total, msg: seen.append((done / total, msg)))
    fracs = [f for f, _ in seen]
    assert fracs[0] == 0.0 and fracs[-1] == 1.0
    assert all(b >= a for a, b in zip(fracs, fracs[1:]))
    assert all(isinstance(m, str) and m for _, m in seen)
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) >= 2

    with pytest.raises(Cancelled):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                       head.landmarks, scan.landmarks, cancel=cancel)
    assert len(calls) == 2  # stopped at the first poll that said so


def test_morph_bad_input_gives_our_errors(head, template, scan):
    args = (template, head.faces, head.topology, scan.vertices, scan.faces)
    with pytest.raises(LandmarkError, match="68 template landmarks but 3"):
        morph_template(*args, head.landmarks, scan.landmarks[:3])
    with pytest.raises(LandmarkError, match="both"):
        morph_template(*args, head.landmarks, None)
    with pytest.raises(LandmarkError, match="outside"):
        morph_template(*args, np.full(68, 10**6), scan.landmarks)
    with pytest.raises(TopologyError, match="topology"):
        morph_template(template, head.faces, None, scan.vertices, scan.faces)
    with pytest.raises(TopologyError, match="symmetric about x = 0"):  # a posed template
        morph_template(template @ random_rotation(np.random.default_rng(3), 20.0).T + 30.0,
                       head.faces, head.topology, scan.vertices, scan.faces)
    bad = scan.vertices.copy()
    bad[5, 1] = np.nan
    with pytest.raises(MeshInputError, match="scan.*NaN"):
        morph_template(template, head.faces, head.topology, bad, scan.faces)
    with pytest.raises(MeshInputError, match="scan.*face refers to vertex"):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces + 10**7)
    with pytest.raises(MeshInputError, match="landmark_weights"):
        morph_template(*args, stiffness=(1, 2), landmark_weights=(1,))
    # inputs are not modified
    v0 = scan.vertices.copy()
    morph_template(*args, stiffness=(50,), landmark_weights=(0,), max_iter=1)
    np.testing.assert_array_equal(scan.vertices, v0)


# ====================================================================== the CLI batch
def test_correspond_batch_skips_a_bad_scan_and_keeps_what_was_written(tmp_path, head, capsys):
    from symfactor_core.commands import correspond
    from symfactor_core.io import write_mesh
    from symfactor_core.landmarks import write_landmarks

    pop = generate_ict_population(3, seed=21, pose=False)
    for k in range(3):
        s = make_raw_scan(pop.vertices[k], head.faces, seed=k, max_edge_mm=8.0, n_holes=1,
                          landmarks=head.landmarks)
        write_mesh(tmp_path / f"s{k}.ply", s.vertices, s.faces)
        write_landmarks(tmp_path / f"s{k}.csv", head.landmark_names, s.landmarks)
    (tmp_path / "s1.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    (tmp_path / "s2.csv").write_text("name,x,y,z\nlm00,1,2,oops\n")  # bad landmarks: skipped too
    out = tmp_path / "out"

    parser = argparse.ArgumentParser()
    correspond.add_parser(parser.add_subparsers())
    argv = ["correspond", str(tmp_path), "-o", str(out), "--jobs", "2",
            "--stiffness", "50,5", "--landmark-weights", "5,0"]
    args = parser.parse_args(argv)
    assert args.func(args) == 1  # finished, with failures
    captured = capsys.readouterr()
    assert "s1.ply" in captured.err and "s2.csv" in captured.err and "line 2" in captured.err
    assert "1 fitted" in captured.out and "2 failed" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["s0.json", "s0.ply", "s0_residual.npy"]
    from symfactor_core.io import read_mesh

    mesh = read_mesh(out / "s0.ply")
    assert mesh.n_vertices == head.n_vertices
    residual = np.load(out / "s0_residual.npy", allow_pickle=False)
    assert residual.shape == (head.n_vertices,) and np.median(residual) < 1.0
    # a second run keeps the finished output untouched
    stamp = (out / "s0.ply").stat().st_mtime_ns
    args = parser.parse_args(argv[:-6] + ["--jobs", "1", "--stiffness", "50", "--landmark-weights", "5"])
    assert args.func(args) == 1
    assert (out / "s0.ply").stat().st_mtime_ns == stamp
    cap = capsys.readouterr()
    assert "already done (1 with other settings)" in cap.out
    # the kept output was made with another schedule: the user is told which settings differ
    assert "made with other settings (stiffness, landmark_weights)" in cap.err


def test_a_scan_in_metres_is_refused():
    """A head scan in metres (1000x too small) is a units error, not a fit."""
    from symfactor_core.correspondence import morph_template
    from symfactor_core.errors import MeshInputError

    head = load_dataset("ict_head")
    tv = head.topology.symmetric_part(head.vertices)
    with pytest.raises(MeshInputError, match="millimetres"):
        morph_template(tv, head.faces, head.topology, head.vertices / 1000.0, head.faces)


# ====================================================================== shape prior
@pytest.fixture(scope="module")
def prior_model(head):
    """A symmetry-factored model of 60 *other* generated subjects (posed), by the pipeline."""
    from symfactor_core.pipeline import build_model

    train = generate_ict_population(60, seed=1234)
    return build_model(train.vertices, head.topology, faces=head.faces).model


def test_shape_prior_from_model_is_one_sd_per_mode(head, prior_model):
    from symfactor_core.model import PCAModel

    prior = ShapePrior.from_model(prior_model)
    assert prior.n_vertices == head.n_vertices
    assert prior.n_modes == prior_model.n_sym_ + prior_model.n_asym_
    # mean + basis_j is +1 SD of mode j, as the model itself makes it
    for kind, j, row in (("sym", 0, 0), ("sym", 2, 2), ("asym", 1, prior_model.n_sym_ + 1)):
        want = prior_model.mode_shape(kind, j, 1.0).reshape(-1, 3)
        np.testing.assert_allclose(prior.mean + prior.basis[row], want, atol=1e-9)
    sub = ShapePrior.from_model(prior_model, n_sym=3, n_asym=2)
    assert sub.n_modes == 5
    np.testing.assert_allclose(sub.basis[3], prior.basis[prior_model.n_sym_], atol=0)
    pca = PCAModel(n_components=4).fit(generate_ict_population(12, seed=5, pose=False).vertices)
    pp = ShapePrior.from_model(pca)
    np.testing.assert_allclose(pp.mean + pp.basis[1], pca.mode_shape(1, 1.0).reshape(-1, 3), atol=1e-9)


def test_shape_prior_bad_input_gives_our_errors(head, template, scan, prior_model):
    with pytest.raises(MeshInputError, match="mean must be"):
        ShapePrior(mean=np.zeros((5, 2)), basis=np.zeros((1, 5, 2)))
    with pytest.raises(MeshInputError, match="basis must be"):
        ShapePrior(mean=np.zeros((5, 3)), basis=np.zeros((1, 4, 3)))
    small = ShapePrior(mean=template[:100], basis=np.zeros((1, 100, 3)))
    with pytest.raises(MeshInputError, match="100 vertices but the template has 11248"):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                       head.landmarks, scan.landmarks, shape_prior=small, **SHORT)
    prior = ShapePrior.from_model(prior_model)
    with pytest.raises(MeshInputError, match="prior_noise_mm"):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                       head.landmarks, scan.landmarks, shape_prior=prior, prior_noise_mm=0.0, **SHORT)
    with pytest.raises(MeshInputError, match="ShapePrior"):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                       head.landmarks, scan.landmarks, shape_prior=prior_model, **SHORT)


@pytest.mark.slow
def test_shape_prior_fit_recovers_a_subject_in_its_span(head, template):
    """Point-to-plane MAP fit alone (no NICP step): a subject made of the prior's own modes.

    Without the off-model field it must come back to the scan noise; with it, nearly.

    The subject's cranium carries several mm of tangential displacement that the surface does
    not show; a point-to-point fit keeps the template's sliding there (3-4 mm), the
    point-to-plane fit lets the modes decide it.
    """
    modes = head.extra["identity_modes"].astype(np.float64)[:30]
    basis = np.stack([head.topology.symmetric_part(m) if k % 3 else m for k, m in enumerate(modes)])
    prior = ShapePrior(mean=template, basis=basis)
    c = np.random.default_rng(3).normal(size=len(basis))
    subject = template + np.tensordot(c, basis, axes=1)
    scan = make_raw_scan(subject, head.faces, seed=8, max_edge_mm=4.0, landmarks=head.landmarks)
    cranium = head.region == 1
    # with the free off-model field (the floor off) the field and the modes share what the scan
    # shows, so the modes settle less exactly: measured median 0.078 mm, cranium p95 0.36 mm,
    # field rms 0.12 mm, the field solved jointly with the modes at stiffness 2 (without it 0.033 /
    # 0.083 mm, below). The price of following heads the model cannot express
    # (tests/test_asymmetry_bias.py; docs/correspondence.md)
    free = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                          head.landmarks, scan.landmarks, shape_prior=prior, prior_stiffness=(),
                          prior_field_floor_mm=0.0)
    assert np.median(_errors(free, scan)) < 0.12
    assert np.percentile(_errors(free, scan)[cranium], 95) < 0.45
    assert 0 < free.report.shape_prior.off_model_rms_mm < 0.15
    assert free.report.iterations == ()  # prior_stiffness=(): the prior's fit alone
    # the default, with the field's floor: the scan is matched as well without the field, so the
    # floor's fit is kept and the modes settle as without a field. Measured median 0.031 mm,
    # cranium p95 0.084 mm, field rms 0.021 mm, the first 20 coefficients within 0.024 SD
    # (free field: 0.122 SD)
    on = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                        head.landmarks, scan.landmarks, shape_prior=prior, prior_stiffness=())
    assert np.median(_errors(on, scan)) < 0.05, np.median(_errors(on, scan))
    assert np.percentile(_errors(on, scan)[cranium], 95) < 0.15
    assert on.report.shape_prior.off_model_rms_mm < 0.05
    np.testing.assert_allclose(on.report.shape_prior.coefficients[:20], c[:20], atol=0.1)
    res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                         head.landmarks, scan.landmarks, shape_prior=prior, prior_stiffness=(),
                         prior_field_stiffness=0.0)
    assert res.report.shape_prior.off_model_rms_mm == 0.0
    err = _errors(res, scan)
    # measured: median 0.033 mm, cranium p95 0.083 mm (scan noise 0.1 mm); a scale left at the
    # landmark similarity's (not mm) gave 0.59 mm, a point-to-point fit several mm on the cranium
    assert np.median(err) < 0.1, np.median(err)
    assert np.percentile(err[cranium], 95) < 0.25, np.percentile(err[cranium], 95)
    # the strong modes come back exactly; a few weak ones barely move the surface (measured
    # 0.03 at most among the first 25, 0.54 for mode 25)
    np.testing.assert_allclose(res.report.shape_prior.coefficients[:20], c[:20], atol=0.1)
    assert res.report.shape_prior.median_match_distance[-1] < 0.12  # mm, on the scan


@pytest.mark.slow
def test_shape_prior_from_other_subjects_cuts_the_cranium_sliding(head, template, scan, prior_model):
    """Ground truth: a model of 60 other subjects (it spans only part of the identity space)."""
    plain = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                           head.landmarks, scan.landmarks)
    res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                         head.landmarks, scan.landmarks, shape_prior=ShapePrior.from_model(prior_model))
    e0, e1 = _errors(plain, scan), _errors(res, scan)
    cranium = head.region == 1
    # measured on this 20k-vertex scan: head-and-neck median 4.4 -> 1.8 mm, overall p95
    # 5.5 -> 2.3 mm, median 0.85 -> 0.35 mm; on the scan either way (residual 0.06 mm)
    assert np.median(e1[cranium]) < 0.6 * np.median(e0[cranium])
    assert np.percentile(e1, 95) < 0.75 * np.percentile(e0, 95)
    assert np.median(e1) < np.median(e0)
    assert np.median(res.residual) < 0.15
    assert res.report.shape_prior.coefficients.shape == (prior_model.n_sym_ + prior_model.n_asym_,)
    # without landmarks (principal-axes start) the model carries the fit too
    bare = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                          shape_prior=ShapePrior.from_model(prior_model))
    assert bare.report.initialisation == "axes"
    assert np.median(_errors(bare, scan)) < 1.0  # mm; measured 0.54 (template only: 2-6 mm)


def test_correspond_with_a_model_file(tmp_path, head, prior_model, capsys):
    import json

    from symfactor_core.commands import correspond
    from symfactor_core.io import read_mesh, write_mesh
    from symfactor_core.landmarks import write_landmarks
    from symfactor_core.model import PCAModel
    from symfactor_core.modelfile import save_model

    save_model(tmp_path / "model.npz", prior_model)
    s = make_raw_scan(generate_ict_population(1, seed=31, pose=False).vertices[0], head.faces, seed=1,
                      max_edge_mm=8.0, n_holes=1, landmarks=head.landmarks)
    (tmp_path / "scans").mkdir()
    write_mesh(tmp_path / "scans" / "a.ply", s.vertices, s.faces)
    write_landmarks(tmp_path / "scans" / "a.csv", head.landmark_names, s.landmarks)
    parser = argparse.ArgumentParser()
    correspond.add_parser(parser.add_subparsers())
    base = ["correspond", str(tmp_path / "scans"), "-o", str(tmp_path / "out")]
    # with --model, --stiffness is the schedule after the model's fit (which has no landmark term)
    args = parser.parse_args(base + ["--model", str(tmp_path / "model.npz"), "--model-modes", "10,5",
                                     "--stiffness", "0.5", "--off-model-stiffness", "4"])
    assert args.func(args) == 0
    rep = json.loads((tmp_path / "out" / "a.json").read_text())
    assert rep["model"] == str(tmp_path / "model.npz")
    assert rep["morph_settings"]["prior_stiffness"] == [0.5] and len(rep["iterations"]) == 1
    # the top-level schedule is the one run (after the model's fit, no landmark term), not the template's
    assert rep["stiffness"] == [0.5] and rep["landmark_weights"] == [0.0]
    assert rep["schedule"].startswith("prior_stiffness")
    assert rep["morph_settings"]["prior_field_stiffness"] == 4.0
    assert rep["shape_prior"]["off_model_rms_mm"] > 0
    # a changed off-model stiffness makes the outputs stale: kept, and said so, without --overwrite
    capsys.readouterr()
    args = parser.parse_args(base + ["--model", str(tmp_path / "model.npz"), "--model-modes", "10,5",
                                     "--stiffness", "0.5", "--off-model-stiffness", "0"])
    args.func(args)
    assert "other settings (off_model_stiffness)" in capsys.readouterr().err
    args = parser.parse_args(base + ["--model", str(tmp_path / "model.npz"), "--landmark-weights", "5"])
    with pytest.raises(MeshInputError, match="does not apply with --model"):
        args.func(args)
    assert len(rep["shape_prior"]["coefficients"]) == 15
    err = np.linalg.norm(read_mesh(tmp_path / "out" / "a.ply").vertices - s.true_vertices, axis=1)
    assert np.median(err) < 1.5  # mm; a coarse 8 mm-edge scan and a one-step schedule
    # a model in another correspondence is refused before any scan is fitted
    other = PCAModel(n_components=2).fit(np.random.default_rng(0).normal(size=(4, 50, 3)))
    save_model(tmp_path / "other.npz", other)
    args = parser.parse_args(base + ["--model", str(tmp_path / "other.npz"), "--overwrite"])
    with pytest.raises(MeshInputError, match="50 vertices but the template has 11248"):
        args.func(args)
    for bad in (["--model-modes", "3"], ["--model-modes", "0,0"], ["--model-modes", "-1,3"],
                ["--model", str(tmp_path / "model.npz"), "--prior-noise", "nan"]):  # refused by the parser
        with pytest.raises(SystemExit):
            parser.parse_args(base + bad)
    out2 = tmp_path / "never"
    for bad, msg in ((["--model-modes", "5,5"], "need --model"), (["--prior-noise", "0.5"], "need --model"),
                     (["--off-model-stiffness", "2"], "need --model")):
        args = parser.parse_args(base[:3] + [str(out2)] + base[4:] + bad)
        with pytest.raises(MeshInputError, match=msg):
            args.func(args)
    assert not out2.exists()  # nothing made for a refused run
    # the report records the prior's settings
    assert rep["shape_prior"]["n_modes"] == 15 and rep["shape_prior"]["noise_mm"] == 1.0
    assert rep["settings"]["model_modes"] == [10, 5]
    with pytest.raises(MeshInputError, match="no modes left"):
        ShapePrior.from_model(prior_model, 0, 0)
    with pytest.raises(MeshInputError, match="non-negative whole number"):
        ShapePrior.from_model(prior_model, -1)
    capsys.readouterr()


# ====================================================================== settings, report, template
def test_morph_settings_resolve_defaults_and_refuse_bad_values():
    from symfactor_core.correspondence import DEFAULT_LANDMARK_WEIGHTS, DEFAULT_STIFFNESS

    d = MorphSettings()
    assert d.stiffness == DEFAULT_STIFFNESS and d.landmark_weights == DEFAULT_LANDMARK_WEIGHTS
    # a schedule without weights gets the default weights cut (or zero-padded) to its length
    assert MorphSettings(stiffness=(50, 5)).landmark_weights == (20.0, 10.0)
    assert MorphSettings(stiffness=DEFAULT_STIFFNESS + (0.1,)).landmark_weights == DEFAULT_LANDMARK_WEIGHTS + (0.0,)
    assert d.replace(stiffness=(50,)).landmark_weights == (20.0,)
    assert MorphSettings(stiffness=None) == d  # None: the default
    short = MorphSettings(stiffness=[50, 5], landmark_weights=[5, 0], max_iter=5.0)
    assert short.stiffness == (50.0, 5.0) and isinstance(short.max_iter, int)
    assert MorphSettings(stiffness=(), landmark_weights=()).stiffness == ()  # the similarity only
    for bad, msg in ((dict(stiffness=(50, 0)), "stiffness"), (dict(stiffness=(50, float("nan"))), "stiffness"),
                     (dict(stiffness=(1, 2), landmark_weights=(1,)), "landmark_weights"),
                     (dict(landmark_weights=(-1,) * 8), "landmark weight"), (dict(max_iter=0), "max_iter"),
                     (dict(max_iter=2.5), "max_iter"), (dict(eps=-1), "eps"), (dict(normal_threshold=2), "cosine"),
                     (dict(max_match_distance_mm=0), "max_match_distance_mm"), (dict(asym_ridge=-1), "asym_ridge"),
                     (dict(regulariser="elastic"), "regulariser"), (dict(bending_weight=0), "bending_weight"),
                     (dict(prior_iterations=0), "prior_iterations"), (dict(prior_noise_mm=float("inf")), "prior_noise_mm"),
                     (dict(prior_field_floor_mm=-0.5), "prior_field_floor_mm"),
                     (dict(prior_field_test_iterations=1.5), "prior_field_test_iterations"),
                     (dict(prior_field_tolerance=float("nan")), "prior_field_tolerance")):
        with pytest.raises(MeshInputError, match=msg):
            MorphSettings(**bad)
    with pytest.raises(TypeError, match="not a morph setting"):
        d.replace(stifness=(1,))
    j = d.to_dict()
    assert j["stiffness"] == list(DEFAULT_STIFFNESS) and j["max_match_distance_mm"] is None
    assert list(j) == [f for f in MorphSettings.__dataclass_fields__]


def test_morph_report_is_typed_and_keeps_the_file_layout(head, template, scan):
    import json

    from symfactor_core._json import jsonable
    from symfactor_core.correspondence import MorphReport, RejectedMatches, Similarity

    cfg = MorphSettings(stiffness=(50,), landmark_weights=(5,), max_iter=2)
    res = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                         head.landmarks, scan.landmarks, settings=cfg)
    rep = res.report
    assert isinstance(rep, MorphReport) and isinstance(rep.similarity, Similarity)
    assert rep.settings == cfg and rep.shape_prior is None and rep.iterations == (2,)
    assert isinstance(rep.rejected[0], RejectedMatches) and rep.rejected[0].boundary > 0  # the scan has holes
    assert rep.median_residual_mm == pytest.approx(res.median_residual)
    # keyword overrides on top of the settings give the same fit
    again = morph_template(template, head.faces, head.topology, scan.vertices, scan.faces,
                           head.landmarks, scan.landmarks, settings=MorphSettings(), stiffness=(50,),
                           landmark_weights=(5,), max_iter=2)
    np.testing.assert_array_equal(again.vertices, res.vertices)
    # mapping-style reads of the former dict report still answer
    assert rep["initialisation"] == rep.initialisation and rep.get("similarity").get("scale") == rep.similarity.scale
    assert rep.get("nothing", 3) == 3
    with pytest.raises(TypeError, match="not a morph setting"):
        morph_template(template, head.faces, head.topology, scan.vertices, scan.faces, stifness=(1,))
    # the JSON layout of the report files: the former fields, plus every setting used
    d = json.loads(json.dumps(jsonable(rep.to_dict())))
    assert list(d) == ["initialisation", "similarity", "iterations", "residuals", "rejected", "landmark_error_mm",
                       "median_residual_mm", "template_boundary_vertices", "seconds", "stiffness",
                       "landmark_weights", "symmetric", "shape_prior", "morph_settings"]
    assert set(d["similarity"]) == {"scale", "rotation", "translation"} and set(d["rejected"][0]) == {"boundary", "normal"}
    assert d["stiffness"] == [50.0] and d["morph_settings"]["max_iter"] == 2


def test_one_template_resolver(tmp_path, head):
    from symfactor_core.correspondence import DEFAULT_TEMPLATE, check_mesh_against_template, resolve_template
    from symfactor_core.io import Mesh, write_mesh
    from symfactor_core.landmarks import write_landmarks
    from symfactor_core.topology import SymmetricTopology

    t = resolve_template()  # one default
    assert t.name == DEFAULT_TEMPLATE == "ict_head" and t.source == "ict_head"
    np.testing.assert_array_equal(t.vertices, head.vertices)
    assert t.landmark_names == tuple(head.landmark_names) and t.topology == head.topology
    exact = resolve_template("ict_head", exact_symmetry=True)
    assert head.topology.is_symmetric(exact.vertices, atol=1e-9)
    assert resolve_template(n_vertices=head.n_vertices).name == "ict_head"  # picked by the vertex count
    bare = resolve_template("makehuman_head")  # a shipped template without landmarks
    assert bare.landmark_names is None and bare.landmarks is None
    with pytest.raises(MeshInputError, match="matches no shipped template"):
        resolve_template(n_vertices=7)
    with pytest.raises(MeshInputError, match="not in its correspondence"):
        resolve_template("ict_head", n_vertices=7)
    # a template file: pairs are needed, and a mirror array is oriented (+x = left)
    write_mesh(tmp_path / "t.ply", exact.vertices, head.faces)
    with pytest.raises(MeshInputError, match="--pairs"):
        resolve_template(str(tmp_path / "t.ply"))
    swapped = head.topology.pairs[:, ::-1]  # (right, left): as a bare pairing would give them
    (tmp_path / "pairs.csv").write_text("".join(f"{a},{b}\n" for a, b in swapped)
                                        + "".join(f"{m}\n" for m in head.topology.midline))
    write_landmarks(tmp_path / "lm.csv", head.landmark_names[:3], exact.vertices[head.landmarks[:3]] + 0.01)
    f = resolve_template(str(tmp_path / "t.ply"), str(tmp_path / "pairs.csv"), landmarks=str(tmp_path / "lm.csv"))
    assert f.name == "t" and f.source == str(tmp_path / "t.ply")
    x = f.vertices[:, 0]
    assert np.all(x[f.topology.left] >= x[f.topology.right])
    np.testing.assert_array_equal(f.landmarks, head.landmarks[:3])  # snapped to the nearest vertex
    assert isinstance(f.topology, SymmetricTopology) and np.array_equal(f.topology.mirror, head.topology.mirror)
    write_mesh(tmp_path / "t.stl", exact.vertices, head.faces)
    with pytest.raises(MeshInputError, match="STL"):
        resolve_template(str(tmp_path / "t.stl"), str(tmp_path / "pairs.csv"))
    # the correspondence check lives with the template
    m = Mesh(exact.vertices, head.faces, tmp_path / "m.ply")
    assert check_mesh_against_template(m, head.n_vertices, head.faces) is m
    other = head.faces.copy()
    other[0] = other[1][::-1]
    with pytest.raises(MeshInputError, match="triangles differ"):
        check_mesh_against_template(m, head.n_vertices, other)


def test_scale_error_says_how_big_the_scan_is():
    """A scan in metres is 0.001 times the template's size, and the message says so (it printed
    the inverse, 1.08e+03, to a user with a scan in metres)."""
    from symfactor_core.correspondence.nicp import _check_scale

    for s, text in ((0.000922, "0.000922 times"), (9.22, "9.22 times")):
        with pytest.raises(MeshInputError, match=text):
            _check_scale(s)
    _check_scale(1.2)
