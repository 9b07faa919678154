"""Model files that are damaged, hostile or implausible: always ModelFileError, path first.

Reliability issue 9. Each test is a reproducer that failed before the fix (a foreign
exception, a hang, an unbounded read or an accepted nonsense model).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _reliability import npy_bytes, npz_arrays, within

from symfactor_core.errors import ModelFileError
from symfactor_core.model import PCAModel, SymmetryFactoredModel
from symfactor_core.modelfile import load_model, save_model
from symfactor_core.topology import SymmetricTopology


# ---------------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def small():
    """5 pairs + 3 midline vertices, 12 random meshes, 20 triangles."""
    topo = SymmetricTopology.from_pairs(np.array([[0, 5], [1, 6], [2, 7], [3, 8], [4, 9]]), 13, np.arange(10, 13))
    rng = np.random.default_rng(2)
    return topo, rng.normal(0, 10, size=(12, 13, 3)), rng.integers(0, 13, size=(20, 3))


@pytest.fixture(scope="module")
def model_files(small, tmp_path_factory):
    """{"sfm": path, "pca": path} of two good model files."""
    topo, x, faces = small
    d = tmp_path_factory.mktemp("good")
    return {
        "sfm": save_model(d / "sfm.npz", SymmetryFactoredModel(topo, n_sym=6).fit(x, faces=faces)),
        "pca": save_model(d / "pca.npz", PCAModel().fit(x, faces=faces)),
    }




def _write_zip(path: Path, members: dict[str, bytes], compress: bool = False) -> Path:
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", method) as z:
        for name, raw in members.items():
            z.writestr(name, raw)
    return path


def _rewrite(src: Path, dst: Path, drop=(), **replace) -> Path:
    arrays = {k: v for k, v in npz_arrays(src).items() if k not in drop}
    arrays.update(replace)
    return _write_zip(dst, {f"{k}.npy": npy_bytes(np.asarray(v)) for k, v in arrays.items()})


def _with_settings(src: Path, dst: Path, text: str) -> Path:
    return _rewrite(src, dst, settings=np.array(text))


def _settings(src: Path) -> dict:
    return json.loads(str(npz_arrays(src)["settings"]))


def _lyingnpy_bytes(a: np.ndarray, shape: tuple) -> bytes:
    """An .npy whose header declares ``shape`` but whose data is that of ``a``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False, "shape": shape}
    )
    return buf.getvalue() + np.ascontiguousarray(a).tobytes()


def _refused(path: Path, expect: str = "") -> ModelFileError:
    """load_model(path) raises ModelFileError: one line, path first, containing ``expect``."""
    with within(10):
        with pytest.raises(ModelFileError) as info:
            load_model(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg, msg
    assert expect in msg, msg
    return info.value


# ---------------------------------------------------------------------- 1. archive structure
def test_npy_with_a_zip_appended_is_refused(model_files, tmp_path):
    p = tmp_path / "npy_zip.npz"
    p.write_bytes(npy_bytes(np.arange(5.0)) + model_files["pca"].read_bytes())
    assert zipfile.is_zipfile(p)  # what fooled the old reader
    _refused(p, "not an .npz")


def test_zip_member_without_npy_suffix_is_refused(model_files, tmp_path):
    members = {f"{k}.npy": npy_bytes(v) for k, v in npz_arrays(model_files["pca"]).items()}
    members["format"] = members.pop("format.npy")
    _refused(_write_zip(tmp_path / "nosuffix.npz", members), "'format'")
    _refused(_write_zip(tmp_path / "junk.npz", {"readme.txt": b"hello"}), "readme.txt")


def test_member_that_is_not_npy_data_is_refused(model_files, tmp_path):
    members = {f"{k}.npy": npy_bytes(v) for k, v in npz_arrays(model_files["pca"]).items()}
    members["components.npy"] = b"this is not an npy array at all"
    _refused(_write_zip(tmp_path / "notnpy.npz", members), "components")


@pytest.mark.parametrize("factor", [10, 10**12])
def test_npy_header_lying_about_shape_is_refused(model_files, tmp_path, factor):
    a = npz_arrays(model_files["pca"])
    members = {f"{k}.npy": npy_bytes(v) for k, v in a.items()}
    comps = a["components"]
    members["components.npy"] = _lyingnpy_bytes(comps, (comps.shape[0] * factor, comps.shape[1]))
    _refused(_write_zip(tmp_path / "lie.npz", members), "components")


def test_npy_header_declaring_less_than_its_data_is_refused(model_files, tmp_path):
    a = npz_arrays(model_files["pca"])
    members = {f"{k}.npy": npy_bytes(v) for k, v in a.items()}
    members["explained_variance.npy"] = _lyingnpy_bytes(a["explained_variance"], (2,))
    _refused(_write_zip(tmp_path / "short_lie.npz", members), "explained_variance")


def test_structured_and_object_members_are_refused_without_unpickling(model_files, tmp_path):
    mean = npz_arrays(model_files["pca"])["mean"]
    structured = np.zeros(mean.size, dtype=[("a", "<f8")])
    _refused(_rewrite(model_files["pca"], tmp_path / "struct.npz", mean=structured), "mean")
    obj = np.array([{"x": 1}, None], dtype=object)
    _refused(_rewrite(model_files["pca"], tmp_path / "obj.npz", components=obj), "pickled")


def test_an_oversized_npy_header_is_refused(model_files, tmp_path):
    a = npz_arrays(model_files["pca"])
    members = {f"{k}.npy": npy_bytes(v) for k, v in a.items()}
    # version 2.0 header that says it is 200 MB long
    members["mean.npy"] = b"\x93NUMPY\x02\x00" + (200 << 20).to_bytes(4, "little") + b"{" * 64
    _refused(_write_zip(tmp_path / "bighead.npz", members), "mean")


# ---------------------------------------------------------------------- 2. settings
@pytest.mark.parametrize(
    "field, value, expect",
    [
        ("n_samples", float("nan"), "n_samples"),
        ("n_samples", "abc", "n_samples"),
        ("n_samples", 2.5, "n_samples"),
        ("n_samples", True, "n_samples"),
        ("n_samples", -3, "n_samples"),
        ("n_samples", 1, "n_samples"),  # fewer than the model's components need
        ("n_samples", None, "n_samples"),
        ("n_vertices", 99, "n_vertices"),
        ("n_components", "all", "n_components"),
        ("n_components", -1, "n_components"),
        ("n_components", 1.5, "n_components"),
        ("n_components", 2, "n_components"),  # fewer than the file's components
        ("metadata", [1, 2], "metadata"),
        ("metadata", "x", "metadata"),
    ],
)
def test_pca_settings_of_the_wrong_type_are_refused(model_files, tmp_path, field, value, expect):
    s = _settings(model_files["pca"])
    s[field] = value
    _refused(_with_settings(model_files["pca"], tmp_path / "s.npz", json.dumps(s)), expect)


@pytest.mark.parametrize(
    "field, value",
    [("n_sym", "six"), ("n_sym", -2), ("n_sym", 2), ("n_asym", 0.5), ("n_asym", [1]), ("n_samples", float("inf"))],
)
def test_factored_settings_of_the_wrong_type_are_refused(model_files, tmp_path, field, value):
    s = _settings(model_files["sfm"])
    s[field] = value
    _refused(_with_settings(model_files["sfm"], tmp_path / "s.npz", json.dumps(s)), field)


def test_deeply_nested_settings_are_refused(model_files, tmp_path):
    deep = '{"n_samples": 12, "metadata": {"x": ' + "[" * 100_000 + "]" * 100_000 + "}}"
    _refused(_with_settings(model_files["pca"], tmp_path / "deep.npz", deep), "nest")


def test_huge_settings_are_refused(model_files, tmp_path):
    s = _settings(model_files["pca"])
    s["metadata"] = {"blob": "x" * (9 << 20)}
    _refused(_with_settings(model_files["pca"], tmp_path / "huge.npz", json.dumps(s)), "settings")


def test_settings_that_are_not_an_object_are_refused(model_files, tmp_path):
    for i, text in enumerate(["[1, 2]", "12", '"text"', "", "{'single': 1}"]):
        _refused(_with_settings(model_files["pca"], tmp_path / f"s{i}.npz", text), "settings")


def test_settings_may_hold_nan_in_the_metadata(model_files, tmp_path):
    s = _settings(model_files["pca"])
    s["metadata"] = {"note": float("nan")}
    m = load_model(_with_settings(model_files["pca"], tmp_path / "nanmeta.npz", json.dumps(s)))
    assert np.isnan(m.metadata_["note"])


# ---------------------------------------------------------------------- 3. plausibility
@pytest.mark.parametrize("name", ["components_sym", "components_asym"])
@pytest.mark.parametrize("scale", [1e300, 2.0, 1e-3])
def test_factored_components_that_are_not_orthonormal_are_refused(model_files, tmp_path, name, scale):
    a = npz_arrays(model_files["sfm"])
    p = _rewrite(model_files["sfm"], tmp_path / "scaled.npz", **{name: a[name] * scale})
    _refused(p, name)


@pytest.mark.parametrize("scale", [1e300, 1.01])
def test_pca_components_that_are_not_orthonormal_are_refused(model_files, tmp_path, scale):
    a = npz_arrays(model_files["pca"])
    _refused(_rewrite(model_files["pca"], tmp_path / "scaled.npz", components=a["components"] * scale), "components")


def test_pca_components_that_are_not_orthogonal_are_refused(model_files, tmp_path):
    c = npz_arrays(model_files["pca"])["components"].copy()
    c[1] = c[0]
    _refused(_rewrite(model_files["pca"], tmp_path / "dup.npz", components=c), "orthonormal")


@pytest.mark.parametrize(
    "name, change, expect",
    [
        ("explained_variance", lambda v: -v, "explained_variance"),
        ("explained_variance", lambda v: v * 0, "explained_variance"),
        ("explained_variance", lambda v: v * 1e300, "variance"),
        ("total_variance", lambda v: -v, "total_variance"),
        ("total_variance", lambda v: v * 0.5, "total_variance"),
        ("total_variance", lambda v: np.array(1e300), "total_variance"),
        ("mean", lambda v: v + 1e7, "mean"),
    ],
)
def test_implausible_pca_arrays_are_refused(model_files, tmp_path, name, change, expect):
    a = npz_arrays(model_files["pca"])
    _refused(_rewrite(model_files["pca"], tmp_path / "bad.npz", **{name: change(a[name])}), expect)


@pytest.mark.parametrize(
    "name, change, expect",
    [
        ("variance_sym", lambda v: -v, "variance_sym"),
        ("variance_asym", lambda v: v * 0, "variance_asym"),
        ("variance_asym", lambda v: v * 1e300, "variance"),
        ("total_variance", lambda v: v * 0.01, "total_variance"),
        ("total_variance", lambda v: -v, "total_variance"),
        ("mean_sym", lambda v: v - 2e6, "mean_sym"),
    ],
)
def test_implausible_factored_arrays_are_refused(model_files, tmp_path, name, change, expect):
    a = npz_arrays(model_files["sfm"])
    _refused(_rewrite(model_files["sfm"], tmp_path / "bad.npz", **{name: change(a[name])}), expect)


def test_more_modes_than_training_meshes_allow_are_refused(model_files, tmp_path):
    s = _settings(model_files["pca"])
    k = npz_arrays(model_files["pca"])["components"].shape[0]
    s["n_samples"] = k  # a centred PCA of K meshes has at most K - 1 modes
    _refused(_with_settings(model_files["pca"], tmp_path / "k.npz", json.dumps(s)), "n_samples")


def test_loaded_models_info_figures_are_finite(model_files):
    pca, sfm = load_model(model_files["pca"]), load_model(model_files["sfm"])
    assert np.all(np.isfinite(pca.explained_variance_ratio_)) and pca.explained_variance_ratio_.sum() <= 1 + 1e-9
    ks = sfm.n_sym_
    for block in (sfm.variance_full_[:ks], sfm.variance_full_[ks:]):
        assert block.sum() > 0 and np.all(np.isfinite(block / block.sum()))


def test_loaded_arrays_are_writable_copies(model_files):
    m = load_model(model_files["pca"])
    assert m.mean_.flags.writeable and m.components_.flags.writeable


# ---------------------------------------------------------------------- 4. size caps
def test_too_many_faces_are_refused_before_reading_them(model_files, tmp_path, monkeypatch):
    monkeypatch.setenv("SYMFACTOR_MAX_FACES", "10")
    _refused(model_files["pca"], "MAX_FACES")


def test_too_many_vertices_are_refused(model_files, tmp_path, monkeypatch):
    monkeypatch.setenv("SYMFACTOR_MAX_VERTICES", "5")
    _refused(model_files["pca"], "MAX_VERTICES")
    _refused(model_files["sfm"], "MAX_VERTICES")


def test_compressed_member_that_expands_too_much_is_refused(model_files, tmp_path):
    # 24 MB of zero triangles compress to ~24 kB: the shape of a zip bomb
    members = {f"{k}.npy": npy_bytes(v) for k, v in npz_arrays(model_files["pca"]).items()}
    members["faces.npy"] = npy_bytes(np.zeros((1_000_000, 3), np.int64))
    p = _write_zip(tmp_path / "bomb.npz", members, compress=True)
    assert p.stat().st_size < 200_000
    _refused(p, "uncompressed")


def test_a_compressed_good_model_still_loads(model_files, tmp_path):
    p = tmp_path / "compressed.npz"
    with open(p, "wb") as fh:
        np.savez_compressed(fh, **npz_arrays(model_files["sfm"]))
    m, ref = load_model(p), load_model(model_files["sfm"])
    assert np.array_equal(m.components_asym_, ref.components_asym_)


def test_topology_declaring_more_vertices_than_its_arrays_is_refused(model_files, tmp_path):
    p = _rewrite(model_files["sfm"], tmp_path / "nv.npz", topology_n_vertices=np.array(10**9))
    _refused(p, "topology")


def test_a_zip_with_many_members_is_refused(model_files, tmp_path):
    members = {f"{k}.npy": npy_bytes(v) for k, v in npz_arrays(model_files["pca"]).items()}
    members.update({f"extra{i}.npy": npy_bytes(np.zeros(1)) for i in range(300)})
    _refused(_write_zip(tmp_path / "many.npz", members), "members")


def test_extra_members_within_the_cap_are_ignored(model_files, tmp_path):
    p = _rewrite(model_files["pca"], tmp_path / "extra.npz", notes=np.array("hello"))
    assert isinstance(load_model(p), PCAModel)


# ---------------------------------------------------------------------- 5. special files
def test_fifo_is_refused_at_once(tmp_path):
    p = tmp_path / "pipe.npz"
    os.mkfifo(p)
    _refused(p, "named pipe")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_symlink_to_a_device_is_refused_at_once(tmp_path, device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    p = tmp_path / "dev.npz"
    p.symlink_to(device)
    _refused(p, "device")


def test_empty_file_and_folder_are_refused(tmp_path):
    (tmp_path / "empty.npz").write_bytes(b"")
    _refused(tmp_path / "empty.npz", "empty")
    (tmp_path / "dir.npz").mkdir()
    _refused(tmp_path / "dir.npz", "directory")
    _refused(tmp_path / "missing.npz", "does not exist")


def test_a_pickle_in_an_unused_member_is_refused(model_files, tmp_path):
    p = _rewrite(model_files["pca"], tmp_path / "extra_pickle.npz", mean_sym=np.array([{"x": 1}, None], dtype=object))
    _refused(p, "pickled")
