"""The whole flow (pipeline.py) against a generated population's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.alignment import align_to_symmetry_plane
from symfactor_core.errors import Cancelled, FittingError, MeshInputError
from symfactor_core.pipeline import STAGES, PipelineConfig, align_to_model, build_model
from symfactor_core.synthetic import generate_ict_population


@pytest.fixture(scope="module")
def pop():
    return generate_ict_population(12, seed=5)


@pytest.fixture(scope="module")
def result(pop):
    return build_model(pop.vertices, pop.topology, faces=pop.faces)


def test_outputs_are_symmetric_and_consistent(pop, result):
    top = pop.topology
    assert result.n_subjects == 12
    for k in range(12):
        assert top.is_symmetric(result.symmetrised[k], atol=1e-9)
        # the model frame is a rigid motion of the input frame
        moved = result.subject_transform(k).apply(pop.vertices[k])
        np.testing.assert_allclose(moved, result.aligned[k], atol=1e-8)


def test_asymmetry_matches_ground_truth_about_the_best_fit_plane(pop, result):
    """The recovered asymmetry map equals the truth relative to each subject's best-fit plane."""
    top = pop.topology
    est = np.linalg.norm(result.aligned - result.symmetrised, axis=2)
    for k in range(12):
        canon, _, _ = align_to_symmetry_plane(pop.canonical[k], top)
        truth = np.linalg.norm(top.asymmetric_part(canon), axis=1)
        np.testing.assert_allclose(est[k], truth, atol=1e-9)  # mm


def test_models_and_baselines(pop, result):
    m = result.model
    k = result.n_subjects
    assert m.variance_sym_.shape[0] <= k - 1 and m.variance_asym_.shape[0] <= k
    assert np.all(np.diff(m.variance_sym_) <= 1e-9) and np.all(m.variance_asym_ >= 0)
    for baseline in (result.gpa_pca, result.sgpa_pca):
        assert baseline.mean_.shape == (3 * pop.topology.n_vertices,)
    # total variance: the factored model and SGPA + PCA describe the same aligned data
    tot_pca = np.sum(np.var(result.aligned.reshape(k, -1), axis=0, ddof=1))
    np.testing.assert_allclose(result.sgpa_pca.explained_variance_.sum(), tot_pca, rtol=1e-8)


def test_symmetric_only_population_has_no_asymmetric_variance():
    pop = generate_ict_population(8, seed=1, asym_scale=0.0)
    r = build_model(pop.vertices, pop.topology, baselines=False)
    # modes of zero variance may be dropped: what is kept must carry (almost) nothing
    assert r.model.variance_asym_.sum() < 1e-12 * r.model.variance_sym_.sum()
    assert np.abs(r.aligned - r.symmetrised).max() < 1e-9  # mm


def test_input_is_not_modified(pop):
    before = pop.vertices.copy()
    build_model(pop.vertices[:3], pop.topology, baselines=False)
    np.testing.assert_array_equal(pop.vertices, before)


@pytest.mark.parametrize("baselines", [True, False])
def test_progress_is_one_monotone_count_over_the_stages(pop, baselines):
    seen = []
    build_model(pop.vertices[:4], pop.topology, baselines=baselines,
                progress=lambda d, t, text="": seen.append((d, t, text)))
    stages = list(STAGES if baselines else STAGES[:-1])
    total = 4 * len(stages)
    assert all(t == total for _, t, _ in seen)
    done = [d for d, _, _ in seen]
    assert done == sorted(done) and done[-1] == total
    assert all(isinstance(d, int) for d in done)
    # the text is the stage's name, the stages come in order, each ends at its share
    texts = [text for _, _, text in seen]
    assert list(dict.fromkeys(texts)) == stages
    for i, stage in enumerate(stages):
        assert (4 * (i + 1), total, stage) in seen


def test_progress_and_cancel(pop):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(Cancelled):
        build_model(pop.vertices[:4], pop.topology, cancel=cancel)


def test_laplacian_pipeline_needs_faces_and_is_symmetric(pop):
    r = build_model(pop.vertices[:4], pop.topology, faces=pop.faces, symmetrisation="laplacian", baselines=False)
    assert all(pop.topology.is_symmetric(s, atol=1e-9) for s in r.symmetrised)
    with pytest.raises(MeshInputError):
        build_model(pop.vertices[:4], pop.topology, symmetrisation="laplacian", baselines=False)


def test_bad_inputs(pop):
    with pytest.raises(FittingError, match="at least two"):
        build_model(pop.vertices[:1], pop.topology)
    with pytest.raises(MeshInputError, match="unknown symmetrisation"):
        PipelineConfig(symmetrisation="magic")
    with pytest.raises(MeshInputError, match="11248"):
        build_model(np.zeros((3, 10, 3)), pop.topology)


def test_folder_of_scans(tmp_path, pop):
    from symfactor_core.io import write_mesh

    for k in range(3):
        write_mesh(tmp_path / f"s{k}.obj", pop.vertices[k], pop.faces)
    r = build_model(tmp_path, pop.topology, faces=pop.faces, baselines=False)
    assert r.names == ["s0", "s1", "s2"]
    np.testing.assert_allclose(r.subject_transform(1).apply(pop.vertices[1]), r.aligned[1], atol=1e-4)


def test_config_resolves_every_default_once():
    c = PipelineConfig()
    d = c.as_dict()
    # None is left only where it is itself the setting: "keep all modes", "no identity term"
    assert {k for k, v in d.items() if v is None} == {"weight", "n_sym", "n_asym", "n_components"}
    assert d["symmetrisation"] == "euclidean" and d["max_iter"] == 100 and d["plane_method"] == "midpoints"
    r = PipelineConfig(symmetrisation="regularised")
    assert r.weight == 1e-3
    assert PipelineConfig(symmetrisation=None).symmetrisation == "euclidean"
    assert PipelineConfig(**d) == c  # a recorded config rebuilds the same config
    with pytest.raises(MeshInputError, match="regularised"):
        PipelineConfig(weight=0.1)
    with pytest.raises(FittingError, match="tolerance"):
        PipelineConfig(tol=0)
    with pytest.raises(FittingError, match="n_sym"):
        PipelineConfig(n_sym=-2)
    with pytest.raises(MeshInputError, match="plane_method"):
        PipelineConfig(plane_method="magic")


def test_bad_argument_types_and_unknown_settings_are_our_errors(pop):
    with pytest.raises(MeshInputError, match="no meshes given"):
        build_model(None, pop.topology)
    with pytest.raises(MeshInputError, match="topology must be a SymmetricTopology"):
        build_model(pop.vertices, None)
    with pytest.raises(FittingError, match=r"unknown build setting 'symmetrisaton' \(did you mean 'symmetrisation'\?\)"
                                           r".*plane_method"):
        build_model(pop.vertices, pop.topology, symmetrisaton="euclidean")
    with pytest.raises(FittingError, match="unknown build setting 'colour'"):
        build_model(pop.vertices, pop.topology, config=PipelineConfig(), colour="red")


@pytest.mark.parametrize("symmetrisation", ["euclidean", "laplacian"])
def test_align_to_model_poses_a_new_head_as_the_build_posed_its_subjects(pop, symmetrisation):
    """A training head given again alone, in its raw pose, lands within 1e-6 mm of where the build
    put it (the build's SGPA converged to 1e-10 mm), with the build's own transform."""
    res = build_model(pop.vertices, pop.topology, faces=pop.faces, symmetrisation=symmetrisation,
                      baselines=False, tol=1e-10)
    raw = pop.vertices[3].copy()
    aligned, transform = align_to_model(raw, res)
    np.testing.assert_array_equal(raw, pop.vertices[3])
    assert np.abs(aligned - res.aligned[3]).max() < 1e-6                     # mm
    np.testing.assert_allclose(transform.apply(raw), aligned, atol=1e-9)
    np.testing.assert_allclose(transform.as_matrix(), res.subject_transform(3).as_matrix(), atol=1e-8)
    with pytest.raises(MeshInputError, match="11248"):
        align_to_model(raw[:-1], res)
    with pytest.raises(MeshInputError, match="PipelineResult"):
        align_to_model(raw, res.model)
