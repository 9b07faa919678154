"""Model files: exact round trips, and every kind of damaged file raises ModelFileError."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from symfactor_core.errors import ModelFileError
from symfactor_core.model import PCAModel, SymmetryFactoredModel
from symfactor_core.modelfile import FORMAT_VERSION, export_statismo_h5, load_model, save_model
from symfactor_core.topology import SymmetricTopology

SFM_ARRAYS = [
    "mean_sym_", "components_sym_", "variance_sym_", "components_asym_", "variance_asym_",
    "mean_", "components_", "variance_", "variance_full_", "faces_",
]
PCA_ARRAYS = ["mean_", "components_", "explained_variance_", "explained_variance_ratio_", "faces_"]


@pytest.fixture(scope="module")
def small():
    """A small symmetric topology (5 pairs, 3 midline vertices), 12 random meshes, triangles."""
    topo = SymmetricTopology.from_pairs(np.array([[0, 5], [1, 6], [2, 7], [3, 8], [4, 9]]), 13, np.arange(10, 13))
    rng = np.random.default_rng(2)
    x = rng.normal(0, 10, size=(12, 13, 3))
    faces = rng.integers(0, 13, size=(20, 3))
    return topo, x, faces


@pytest.fixture(scope="module")
def sfm(small):
    topo, x, faces = small
    return SymmetryFactoredModel(topo, n_sym=6).fit(x, faces=faces)


@pytest.fixture(scope="module")
def pca(small):
    _, x, faces = small
    return PCAModel().fit(x, faces=faces)


def test_factored_round_trip_is_exact(sfm, tmp_path):
    path = save_model(tmp_path / "m.npz", sfm, metadata={"symmetrisation": "euclidean", "scale": False})
    m = load_model(path)
    assert isinstance(m, SymmetryFactoredModel)
    for name in SFM_ARRAYS:
        assert np.array_equal(getattr(m, name), getattr(sfm, name)), name
    assert m.topology == sfm.topology
    assert (m.n_sym, m.n_asym, m.n_sym_, m.n_asym_, m.n_samples_) == (6, None, sfm.n_sym_, sfm.n_asym_, 12)
    assert m.total_variance_ == sfm.total_variance_
    assert m.metadata_ == {"symmetrisation": "euclidean", "scale": False}
    assert m.settings_["software"] == "symfactor" and m.settings_["n_samples"] == 12
    assert np.array_equal(m.shape_from_sd([1.0, -2.0], [0.5]), sfm.shape_from_sd([1.0, -2.0], [0.5]))
    # saving the loaded model again keeps its metadata
    m2 = load_model(save_model(tmp_path / "m2.npz", m))
    assert m2.metadata_ == m.metadata_


def test_pca_round_trip_is_exact(pca, tmp_path):
    m = load_model(save_model(tmp_path / "p.npz", pca))
    assert isinstance(m, PCAModel)
    for name in PCA_ARRAYS:
        assert np.array_equal(getattr(m, name), getattr(pca, name)), name
    assert m.n_components_ == pca.n_components_ and m.total_variance_ == pca.total_variance_


def test_model_without_faces_round_trips(small, tmp_path):
    _, x, _ = small
    m = load_model(save_model(tmp_path / "nf.npz", PCAModel(3).fit(x)))
    assert m.faces_ is None and m.n_components == 3


def test_file_is_plain_npz_without_pickles(sfm, tmp_path):
    path = save_model(tmp_path / "m.npz", sfm)
    with np.load(path, allow_pickle=False) as d:
        assert str(d["format"]) == "symfactor-model"
        assert int(d["format_version"]) == FORMAT_VERSION
        assert str(d["model_kind"]) == "symmetry_factored"
        assert all(d[k].dtype != object for k in d.files)
        json.loads(str(d["settings"]))


def test_refuses_to_overwrite(sfm, pca, tmp_path):
    path = save_model(tmp_path / "m.npz", sfm)
    with pytest.raises(ModelFileError, match="already exists") as info:
        save_model(path, pca)
    assert "m.npz" in str(info.value)
    assert isinstance(load_model(path), SymmetryFactoredModel)  # untouched
    save_model(path, pca, overwrite=True)
    assert isinstance(load_model(path), PCAModel)
    with pytest.raises(ModelFileError, match="not fitted"):
        save_model(tmp_path / "x.npz", PCAModel())
    with pytest.raises(ModelFileError, match="does not exist"):
        save_model(tmp_path / "no_such_dir" / "x.npz", pca)
    with pytest.raises(ModelFileError, match="JSON"):
        save_model(tmp_path / "y.npz", pca, metadata={"bad": object()})
    assert not (tmp_path / "y.npz").exists()


def _rewrite(src, dst, drop=(), **replace):
    with np.load(src, allow_pickle=False) as d:
        arrays = {k: d[k] for k in d.files if k not in drop}
    arrays.update(replace)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


def _damaged_files(sfm, tmp_path):
    good = save_model(tmp_path / "good.npz", sfm)
    n3 = sfm.components_asym_.shape[1]
    cases = {}
    cases["missing"] = tmp_path / "missing.npz"
    p = tmp_path / "text.npz"
    p.write_text("this is not a model\n")
    cases["not_npz"] = p
    p = tmp_path / "array.npy"
    np.save(p, np.arange(5))
    cases["plain_npy"] = p
    p = tmp_path / "pickle.npz"
    with open(p, "wb") as fh:
        np.savez(fh, format=np.array(["symfactor-model", None], dtype=object))
    cases["pickled"] = p
    p = tmp_path / "other.npz"
    with open(p, "wb") as fh:
        np.savez(fh, vertices=np.zeros((3, 3)))
    cases["other_npz"] = p
    cases["wrong_name"] = _rewrite(good, tmp_path / "wrong_name.npz", format=np.array("statismo"))
    cases["future"] = _rewrite(good, tmp_path / "future.npz", format_version=np.array(FORMAT_VERSION + 1))
    cases["bad_kind"] = _rewrite(good, tmp_path / "bad_kind.npz", model_kind=np.array("lda"))
    cases["missing_array"] = _rewrite(good, tmp_path / "missing_array.npz", drop=("components_asym",))
    cases["misshaped"] = _rewrite(good, tmp_path / "misshaped.npz", components_asym=np.zeros((2, n3 - 3)))
    cases["variance_mismatch"] = _rewrite(good, tmp_path / "var.npz", variance_sym=np.ones(1))
    cases["bad_settings"] = _rewrite(good, tmp_path / "settings.npz", settings=np.array("{not json"))
    cases["nan"] = _rewrite(good, tmp_path / "nan.npz", mean_sym=np.full(sfm.mean_sym_.shape, np.nan))
    cases["bad_topology"] = _rewrite(good, tmp_path / "topo.npz", topology_pairs=np.array([[0, 0]]))
    cases["int_means"] = _rewrite(good, tmp_path / "int.npz", mean_sym=np.zeros(sfm.mean_sym_.shape, int))
    data = good.read_bytes()
    for frac in (0.3, 0.9):
        p = tmp_path / f"truncated_{frac}.npz"
        p.write_bytes(data[: int(len(data) * frac)])
        cases[f"truncated_{frac}"] = p
    # a zip whose member is cut short but whose directory is intact
    p = tmp_path / "corrupt_member.npz"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(p, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == "components_sym.npy":
                raw = raw[:200]
            zout.writestr(item.filename, raw)
    cases["corrupt_member"] = p
    cases["directory"] = tmp_path
    return cases


EXPECTED = {
    "missing": "does not exist", "not_npz": "not a symfactor model file", "plain_npy": "not a symfactor",
    "pickled": "pickled", "other_npz": "no 'format'", "wrong_name": "'statismo' file", "future": "newer",
    "bad_kind": "unknown model kind", "missing_array": "no 'components_asym'",
    "misshaped": "components_asym", "variance_mismatch": "variance_sym", "bad_settings": "settings",
    "nan": "non-finite", "bad_topology": "topology", "int_means": "floating-point",
    "truncated_0.3": "", "truncated_0.9": "", "corrupt_member": "components_sym", "directory": "directory",
}


def test_every_damaged_file_raises_model_file_error(sfm, tmp_path):
    cases = _damaged_files(sfm, tmp_path)
    assert set(cases) == set(EXPECTED)
    for name, path in cases.items():
        with pytest.raises(ModelFileError) as info:
            load_model(path)
        msg = str(info.value)
        assert str(path) in msg, (name, msg)  # the message names the file
        assert EXPECTED[name] in msg, (name, msg)
        assert info.value.path == path


def test_statismo_export_reads_back(sfm, pca, tmp_path):
    h5py = pytest.importorskip("h5py")
    for model in (sfm, pca):
        path = export_statismo_h5(tmp_path / f"{model.kind}.h5", model)
        with h5py.File(path, "r") as f:
            assert int(f["version/majorVersion"][()]) == 0 and int(f["version/minorVersion"][()]) == 9
            mean = f["model/mean"][()]
            basis = f["model/pcaBasis"][()].astype(np.float64)
            var = f["model/pcaVariance"][()].astype(np.float64)
            points = f["representer/points"][()]
            cells = f["representer/cells"][()]
            assert f["representer"].attrs["datasetType"] == "POLYGON_MESH"
        n3 = model.mean_.size
        np.testing.assert_allclose(mean, model.mean_, rtol=1e-6, atol=1e-5)
        assert basis.shape == (n3, var.size) and points.shape == (3, n3 // 3)
        np.testing.assert_array_equal(cells, model.faces_.T)
        np.testing.assert_allclose(basis.T @ basis, np.eye(var.size), atol=1e-5)  # orthonormal columns
        # same covariance as the model: sum_i var_i u_i u_i^T
        comps = model.components_
        lam = model.variance_ if model.kind == "symmetry_factored" else model.explained_variance_
        cov_model = (comps.T * lam) @ comps
        cov_file = (basis * var) @ basis.T
        np.testing.assert_allclose(cov_file, cov_model, atol=1e-4 * np.abs(cov_model).max())
    with pytest.raises(ModelFileError, match="already exists"):
        export_statismo_h5(tmp_path / "pca.h5", pca)


def test_mean_asymmetric_scores_survive_the_file(tmp_path):
    """A loaded model samples with the population's directional asymmetry, as the fitted one does."""
    from symfactor_core.pipeline import build_model
    from symfactor_core.synthetic import generate_ict_population

    pop = generate_ict_population(40, seed=3)
    model = build_model(pop.vertices, pop.topology, faces=pop.faces).model
    assert model.mean_asym_scores_ is not None and np.abs(model.mean_asym_scores_).max() > 0
    save_model(tmp_path / "m.npz", model)
    back = load_model(tmp_path / "m.npz")
    np.testing.assert_allclose(back.mean_asym_scores_, model.mean_asym_scores_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.sample(3, rng=1), model.sample(3, rng=1), rtol=0, atol=1e-9)


def test_api_saved_model_records_the_build_settings_only_when_given(tmp_path):
    """What README.md says: a model file from the API holds the build's plane fit and
    symmetrisation only when they are passed as metadata (``symfactor build`` passes them)."""
    from pathlib import Path

    from symfactor_core.pipeline import build_model
    from symfactor_core.synthetic import generate_ict_population

    pop = generate_ict_population(4, seed=1)
    result = build_model(pop.vertices, pop.topology, faces=pop.faces, plane_method="robust")
    save_model(tmp_path / "bare.npz", result.model)
    assert "plane_method" not in load_model(tmp_path / "bare.npz").metadata_
    save_model(tmp_path / "m.npz", result.model, metadata=result.config.as_dict())
    m = load_model(tmp_path / "m.npz")
    assert m.metadata_["plane_method"] == "robust" and m.metadata_["symmetrisation"] == "euclidean"
    assert m.settings_["metadata"] == result.config.as_dict()
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    assert "Every model file and `symmetrise.json` records the fit used" not in readme
    assert 'save_model("m.npz", result.model, metadata=result.config.as_dict())' in readme
