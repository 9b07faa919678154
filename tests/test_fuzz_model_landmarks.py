"""Fuzzing the model-file and landmark-file readers (Hypothesis; reliability issue 9).

Property of every reader: a valid file reads back exactly what was written; any other file
gives either a correct result or the reader's own error (ModelFileError / LandmarkError),
one line starting with the path, within 5 s and with a traced memory peak below
64 x the file's size + 16 MB. Mutations known to make a file inconsistent (a lying npy
header, NaN, scaled components, duplicate landmark names...) must be refused.

Outcomes are labelled with ``hypothesis.event`` (``pytest --hypothesis-show-statistics``).
The default profile runs 40 examples a test; ``--hypothesis-profile=long`` runs 2500.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _reliability import bounded, npy_bytes, npz_arrays
from hypothesis import event, given
from hypothesis import strategies as st

from symfactor_core.errors import LandmarkError, ModelFileError
from symfactor_core.landmarks import Landmarks, read_landmarks, write_landmarks
from symfactor_core.model import PCAModel, SymmetryFactoredModel
from symfactor_core.modelfile import load_model, save_model
from symfactor_core.topology import SymmetricTopology

pytestmark = pytest.mark.fuzz

SFM_ARRAYS = ["mean_sym_", "components_sym_", "variance_sym_", "components_asym_", "variance_asym_", "mean_", "variance_full_"]
PCA_ARRAYS = ["mean_", "components_", "explained_variance_", "explained_variance_ratio_"]


# ---------------------------------------------------------------------- the property

# ---------------------------------------------------------------------- models
@st.composite
def small_models(draw):
    """A small fitted PCAModel or SymmetryFactoredModel (random topology, K meshes, scale)."""
    n_pairs, n_mid = draw(st.integers(1, 4)), draw(st.integers(0, 3))
    nv = 2 * n_pairs + n_mid
    k = draw(st.integers(2, 7))
    seed = draw(st.integers(0, 2**32 - 1))
    scale = draw(st.sampled_from([1e-3, 1.0, 50.0, 1e4]))
    rng = np.random.default_rng(seed)
    perm = rng.permutation(nv)
    pairs = np.stack([perm[:n_pairs], perm[n_pairs : 2 * n_pairs]], axis=1)
    x = rng.normal(0, scale, size=(k, nv, 3)) + rng.normal(0, 10 * scale, size=(1, nv, 3))
    # (an empty faces array is stored as "no faces", F = 0, and reads back as None)
    faces = rng.integers(0, nv, size=(draw(st.integers(1, 6)), 3)) if draw(st.booleans()) else None
    keep = st.one_of(st.none(), st.integers(0, k))
    if draw(st.booleans()):
        return PCAModel(draw(keep)).fit(x, faces=faces)
    topo = SymmetricTopology.from_pairs(pairs, nv, perm[2 * n_pairs :])
    return SymmetryFactoredModel(topo, draw(keep), draw(keep)).fit(x, faces=faces)


def _difference(a, b) -> str | None:
    """What differs between two fitted models (None: every fitted array is bit-identical)."""
    if type(a) is not type(b):
        return "type"
    for n in ("n_samples_", "total_variance_"):
        if getattr(a, n) != getattr(b, n):
            return n
    for n in PCA_ARRAYS if isinstance(a, PCAModel) else SFM_ARRAYS:
        if not np.array_equal(getattr(a, n), getattr(b, n)):
            return n
    if (a.faces_ is None) != (b.faces_ is None) or (a.faces_ is not None and not np.array_equal(a.faces_, b.faces_)):
        return "faces_"
    if not isinstance(a, PCAModel) and a.topology != b.topology:
        return "topology"
    return None


def _figures_finite(m) -> bool:
    """What ``symfactor info`` prints is finite: variance shares of each block."""
    if isinstance(m, PCAModel):
        return bool(np.all(np.isfinite(m.explained_variance_ratio_)))
    ks = m.n_sym_
    return all(b.size == 0 or (b.sum() > 0 and np.all(np.isfinite(b / b.sum())))
               for b in (m.variance_full_[:ks], m.variance_full_[ks:]))


@pytest.fixture(scope="module")
def workdir():
    with tempfile.TemporaryDirectory(prefix="sf-fuzz-") as d:
        yield Path(d)


@pytest.fixture(scope="module")
def good_models(workdir):
    """Two fixed good files (PCA and factored) to mutate: {kind: (path, model)}."""
    topo = SymmetricTopology.from_pairs(np.array([[0, 5], [1, 6], [2, 7], [3, 8], [4, 9]]), 13, np.arange(10, 13))
    rng = np.random.default_rng(2)
    x, faces = rng.normal(0, 10, size=(12, 13, 3)), rng.integers(0, 13, size=(20, 3))
    out = {}
    for kind, model in (("pca", PCAModel().fit(x, faces=faces)),
                        ("sfm", SymmetryFactoredModel(topo, n_sym=6).fit(x, faces=faces))):
        out[kind] = (save_model(workdir / f"good_{kind}.npz", model, metadata={"symmetrisation": "euclidean"}), model)
    return out


_counter = iter(range(10**9))


def _fresh(workdir: Path, suffix: str) -> Path:
    return workdir / f"case{next(_counter)}{suffix}"


@given(model=small_models())
def test_valid_models_round_trip_exactly(workdir, model):
    path = save_model(_fresh(workdir, ".npz"), model)
    loaded = bounded(load_model, path, ModelFileError)
    assert not isinstance(loaded, ModelFileError), loaded
    assert _difference(loaded, model) is None, _difference(loaded, model)
    assert _figures_finite(loaded)
    event(f"round trip: {type(model).__name__}")
    path.unlink()




def _zip(members: dict[str, bytes], compress: bool = False) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, raw in members.items():
            z.writestr(name, raw)
    return buf.getvalue()


def _members(arrays: dict[str, np.ndarray]) -> dict[str, bytes]:
    return {f"{k}.npy": npy_bytes(np.asarray(v)) for k, v in arrays.items()}


def _lyingnpy_bytes(a: np.ndarray, shape: tuple) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False, "shape": shape}
    )
    return buf.getvalue() + np.ascontiguousarray(a).tobytes()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)
SETTINGS_FIELDS = ["n_samples", "n_vertices", "n_components", "n_sym", "n_asym", "metadata", "software", "created"]

#: name -> does the mutation always make the file inconsistent (so it must be refused)?
MUTATIONS = {
    "truncate": False, "flip": False, "drop": False, "rename": False, "replace": False,
    "settings_field": False, "settings_text": False, "settings_deep": True, "settings_huge": True,
    "lying_header": True, "nan": True, "scaled_components": True, "npy_plus_zip": True,
    "non_npy_member": True, "pickled": True, "compressed": False, "junk_appended": False,
}


@st.composite
def mutated_models(draw):
    """(mutation name, function(good path, model) -> bytes of the mutated file)."""
    kind = draw(st.sampled_from(sorted(MUTATIONS)))
    if kind == "truncate":
        frac = draw(st.floats(0, 1, exclude_max=True))
        return kind, lambda p, a: p.read_bytes()[: int(len(p.read_bytes()) * frac)]
    if kind == "flip":
        spots = draw(st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=8))

        def flip(p, a):
            data = bytearray(p.read_bytes())
            for where, bits in spots:
                data[int(where * len(data))] ^= bits
            return bytes(data)
        return kind, flip
    name_pick = st.sampled_from(sorted(["format", "format_version", "model_kind", "settings", "faces", "mean",
                                        "components", "explained_variance", "total_variance", "mean_sym",
                                        "components_sym", "variance_sym", "components_asym", "variance_asym",
                                        "topology_pairs", "topology_midline", "topology_n_vertices"]))
    if kind == "drop":
        name = draw(name_pick)
        return kind, lambda p, a: _zip(_members({k: v for k, v in a.items() if k != name}))
    if kind == "rename":
        name, new = draw(name_pick), draw(st.text(min_size=1, max_size=12).filter(lambda s: "\x00" not in s))

        def rename(p, a):
            m = _members(a)
            if f"{name}.npy" in m:
                m[new] = m.pop(f"{name}.npy")
            return _zip(m)
        return kind, rename
    if kind == "replace":
        name = draw(name_pick)
        dtype = draw(st.sampled_from(["<f8", "<f4", "<i8", "<u2", "<U5", "?", "<c16", ">f8"]))
        shape = draw(st.lists(st.integers(0, 4), max_size=3).map(tuple))
        fill = draw(st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf, 1e300, -7.0]))

        def replace(p, a):
            with np.errstate(all="ignore"):
                arr = np.full(shape, fill).astype(dtype) if dtype != "<U5" else np.full(shape, "abc")
            return _zip(_members({**a, name: arr}))
        return kind, replace
    if kind == "settings_field":
        field, value = draw(st.sampled_from(SETTINGS_FIELDS)), draw(json_values)

        def settings_field(p, a):
            s = json.loads(str(a["settings"]))
            s[field] = value
            return _zip(_members({**a, "settings": np.array(json.dumps(s))}))
        return kind, settings_field
    if kind == "settings_text":
        text = draw(st.text(max_size=200))
        return kind, lambda p, a: _zip(_members({**a, "settings": np.array(text)}))
    if kind == "settings_deep":
        depth = draw(st.integers(65, 200_000))
        opener = draw(st.sampled_from(["[", '{"a":']))
        closer = "]" if opener == "[" else "}"
        text = '{"n_samples": 12, "metadata": ' + opener * depth + "1" + closer * depth + "}"
        return kind, lambda p, a: _zip(_members({**a, "settings": np.array(text)}))
    if kind == "settings_huge":
        n = draw(st.integers(4 << 20, 6 << 20))

        def huge(p, a):
            s = json.loads(str(a["settings"]))
            s["metadata"] = {"blob": "x" * n}
            return _zip(_members({**a, "settings": np.array(json.dumps(s))}))
        return kind, huge
    if kind == "lying_header":
        name = draw(st.sampled_from(["mean", "components", "faces", "mean_sym", "components_asym", "variance_sym"]))
        factor = draw(st.sampled_from([2, 3, 1000, 10**9]))

        def lie(p, a):
            m = _members(a)
            if name in a and a[name].ndim >= 1 and a[name].shape[0] > 0:
                arr = a[name]
                m[f"{name}.npy"] = _lyingnpy_bytes(arr, (arr.shape[0] * factor,) + arr.shape[1:])
            else:  # nothing to lie about in this model: lie about the settings' length instead
                m["settings.npy"] = _lyingnpy_bytes(np.asarray(a["settings"]).reshape(1), (factor,))
            return _zip(m)
        return kind, lie
    if kind == "nan":
        name = draw(st.sampled_from(["mean", "components", "explained_variance", "total_variance", "mean_sym",
                                     "components_sym", "variance_sym", "components_asym", "variance_asym"]))
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf]))

        def nan(p, a):
            key = name if name in a else ("mean" if "mean" in a else "mean_sym")
            arr = a[key].astype(np.float64, copy=True)
            if arr.size == 0:
                key, arr = "total_variance", np.array(a["total_variance"], np.float64)
            arr.reshape(-1)[0] = value
            return _zip(_members({**a, key: arr}))
        return kind, nan
    if kind == "scaled_components":
        scale = draw(st.sampled_from([1e300, 1e10, 2.0, 1.05, 0.9, 1e-3, -3.0]))

        def scaled(p, a):
            key = next(k for k in ("components", "components_sym", "components_asym") if k in a and a[k].size)
            return _zip(_members({**a, key: a[key] * scale}))
        return kind, scaled
    if kind == "npy_plus_zip":
        return kind, lambda p, a: npy_bytes(np.arange(4.0)) + p.read_bytes()
    if kind == "non_npy_member":
        junk_name = draw(st.sampled_from(["readme.txt", "format", "mean.npy/", "x.NPY", ".npy"]))
        return kind, lambda p, a: _zip({**_members(a), junk_name: b"not an array"})
    if kind == "pickled":
        name = draw(name_pick)
        return kind, lambda p, a: _zip({**_members(a), f"{name}.npy": npy_bytes(np.array([{"x": 1}, None], dtype=object))})
    if kind == "compressed":
        return kind, lambda p, a: _zip(_members(a), compress=True)
    junk = draw(st.binary(min_size=1, max_size=64))
    return kind, lambda p, a: p.read_bytes() + junk  # "junk_appended"


@given(which=st.sampled_from(["pca", "sfm"]), mutation=mutated_models())
def test_mutated_model_files_are_read_correctly_or_refused(workdir, good_models, which, mutation):
    kind, mutate = mutation
    good, model = good_models[which]
    path = _fresh(workdir, ".npz")
    path.write_bytes(mutate(good, npz_arrays(good)))
    out = bounded(load_model, path, ModelFileError)
    path.unlink()
    if isinstance(out, ModelFileError):
        event(f"model {kind}: refused")
        return
    assert not MUTATIONS[kind], f"{kind}: an inconsistent file was accepted"
    assert _figures_finite(out), kind
    if kind in ("truncate", "flip", "compressed", "junk_appended"):
        assert _difference(out, model) is None, f"{kind}: accepted with a different {_difference(out, model)}"
    event(f"model {kind}: loaded")


@given(data=st.binary(max_size=2048), prefix=st.sampled_from([b"", b"PK\x03\x04", b"\x93NUMPY\x01\x00"]))
def test_arbitrary_bytes_are_refused_as_model_files(workdir, data, prefix):
    path = _fresh(workdir, ".npz")
    path.write_bytes(prefix + data)
    out = bounded(load_model, path, ModelFileError)
    path.unlink()
    assert isinstance(out, ModelFileError)
    event("random bytes: refused")


# ---------------------------------------------------------------------- landmarks
SUFFIXES = [".csv", ".pp", ".fcsv"]
#: characters that names may hold (no comma, line break, control characters or surrogates)
name_chars = st.characters(blacklist_categories=("Cc", "Cs"), blacklist_characters=",\ufffe\uffff") | st.just("\t")
coordinates = st.floats(-1e6, 1e6, allow_nan=False) | st.sampled_from([0.0, -0.0, 1e-300, -5e-324, 123456.789e-3])


@st.composite
def valid_landmarks(draw, suffix: str):
    """(names, (L, 3) points) that a ``suffix`` file can hold exactly."""
    names = draw(st.lists(
        st.text(name_chars, min_size=1, max_size=12).map(str.strip).filter(
            lambda n: n and not (suffix == ".csv" and n.startswith("#"))),
        min_size=1, max_size=30, unique=True,
    ))
    pts = draw(st.lists(st.tuples(coordinates, coordinates, coordinates), min_size=len(names), max_size=len(names)))
    return names, np.array(pts, dtype=np.float64).reshape(-1, 3)


@given(data=st.data(), suffix=st.sampled_from(SUFFIXES))
def test_valid_landmarks_round_trip_exactly(workdir, data, suffix):
    names, pts = data.draw(valid_landmarks(suffix))
    path = write_landmarks(_fresh(workdir, suffix), names, pts, mesh_name="scan.ply")
    lm = bounded(read_landmarks, path, LandmarkError)
    path.unlink()
    assert isinstance(lm, Landmarks), lm
    assert lm.names == tuple(names)
    np.testing.assert_array_equal(lm.points, pts)
    event(f"landmarks {suffix}: round trip")


@given(names=st.lists(st.text(max_size=8), min_size=1, max_size=6), suffix=st.sampled_from(SUFFIXES),
       big=st.sampled_from([0.0, 2e6, 1e300]))
def test_any_names_are_written_exactly_or_refused(workdir, names, suffix, big):
    path = _fresh(workdir, suffix)
    pts = np.full((len(names), 3), 1.5)
    pts[0, 0] += big
    try:
        write_landmarks(path, names, pts)
    except LandmarkError as exc:
        assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        assert not path.exists()
        event("write: refused")
        return
    lm = bounded(read_landmarks, path, LandmarkError)
    path.unlink()
    assert isinstance(lm, Landmarks), lm
    assert lm.names == tuple(names)
    np.testing.assert_array_equal(lm.points, pts)
    event("write: round trip")


#: name -> must the mutated file be refused?
LANDMARK_MUTATIONS = {
    "truncate": False, "flip": False, "junk": False, "crlf": False, "cr": False, "huge_field": False,
    "drop_column": False, "nan": True, "duplicate": True, "far": True,
}


def _mutate_landmarks(text: str, suffix: str, kind: str, data) -> tuple[str | bytes, bool]:
    """The mutated file content, and whether it keeps the same landmarks when it reads."""
    lines = text.split("\n")
    rows = [i for i, line in enumerate(lines) if ("<point" in line if suffix == ".pp" else line and not line.startswith("#"))]
    if suffix == ".csv":
        rows = rows[1:]  # the header
    row = data.draw(st.sampled_from(rows))
    if kind == "truncate":
        raw = text.encode()
        return raw[: data.draw(st.integers(0, len(raw)))], False
    if kind == "flip":
        raw = bytearray(text.encode())
        for _ in range(data.draw(st.integers(1, 6))):
            raw[data.draw(st.integers(0, len(raw) - 1))] ^= data.draw(st.integers(1, 255))
        return bytes(raw), False
    if kind == "junk":
        at = data.draw(st.integers(0, len(text)))
        return text[:at] + data.draw(st.text(max_size=40)) + text[at:], False
    if kind == "crlf":
        return text.replace("\n", "\r\n"), True
    if kind == "cr":
        return text.replace("\n", "\r"), suffix != ".pp"  # XML normalises CR too, but keep it loose
    if kind == "huge_field":
        lines[row] = lines[row].replace("1", "1" * data.draw(st.sampled_from([200_000, 131_073])), 1)
        return "\n".join(lines), False
    if kind == "drop_column":
        parts = lines[row].split(",")
        if len(parts) > 1:
            del parts[data.draw(st.integers(0, len(parts) - 1))]
        lines[row] = ",".join(parts)
        return "\n".join(lines), False
    if kind == "nan":
        bad = data.draw(st.sampled_from(["nan", "inf", "-inf", "NaN", "1e999"]))
        lines[row] = _set_coordinate(lines[row], suffix, bad)
        return "\n".join(lines), False
    if kind == "far":
        lines[row] = _set_coordinate(lines[row], suffix, data.draw(st.sampled_from(["1e7", "-3e6", "1.5e300"])))
        return "\n".join(lines), False
    # duplicate: the same landmark twice
    lines.insert(row + 1, lines[row])
    return "\n".join(lines), False


def _set_coordinate(line: str, suffix: str, value: str) -> str:
    if suffix == ".pp":
        start = line.index('y="') + 3
        return line[:start] + value + line[line.index('"', start):]
    if suffix == ".csv":  # name,x,y,z: replace z
        head, _, _ = line.rpartition(",")
        return f"{head},{value}"
    parts = line.split(",")  # fcsv: id,x,y,z,...
    parts[1] = value
    return ",".join(parts)


@given(data=st.data(), suffix=st.sampled_from(SUFFIXES), kind=st.sampled_from(sorted(LANDMARK_MUTATIONS)))
def test_mutated_landmark_files_are_read_correctly_or_refused(workdir, data, suffix, kind):
    names, pts = data.draw(valid_landmarks(suffix))
    path = write_landmarks(_fresh(workdir, suffix), names, pts)
    content, same = _mutate_landmarks(path.read_text(encoding="utf-8"), suffix, kind, data)
    if isinstance(content, str):
        path.write_bytes(content.encode("utf-8", "surrogatepass"))
    else:
        path.write_bytes(content)
    out = bounded(read_landmarks, path, LandmarkError)
    path.unlink()
    if isinstance(out, LandmarkError):
        event(f"landmarks {kind}: refused")
        assert not same, f"{kind}: a file with the same landmarks was refused: {out}"
        return
    assert not LANDMARK_MUTATIONS[kind], f"{kind}: an invalid file was accepted"
    if same:
        assert out.names == tuple(names)
        np.testing.assert_array_equal(out.points, pts)
    event(f"landmarks {kind}: read")


@given(data=st.binary(max_size=4096) | st.text(max_size=400).map(str.encode), suffix=st.sampled_from(SUFFIXES))
def test_arbitrary_content_as_a_landmark_file(workdir, data, suffix):
    path = _fresh(workdir, suffix)
    path.write_bytes(data)
    out = bounded(read_landmarks, path, LandmarkError)
    path.unlink()
    event(f"random {suffix}: {'refused' if isinstance(out, LandmarkError) else 'read'}")
