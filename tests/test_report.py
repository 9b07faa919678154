"""The §6 report: `symfactor evaluate` writes every promised file; bad inputs give clear errors."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from symfactor_core import report as rp
from symfactor_core.asymmetry import asymmetry_maps
from symfactor_core.commands import evaluate as cmd
from symfactor_core.errors import Cancelled, FittingError, MeshInputError
from symfactor_core.evaluation import region_mask
from symfactor_core.experiments import STAGE_UNITS, EvaluationSettings, evaluate_result
from symfactor_core.io import write_mesh
from symfactor_core.model import PCAModel
from symfactor_core.modelfile import save_model
from symfactor_core.pipeline import build_model
from symfactor_core.synthetic import generate_makehuman_population

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _args(source, out, **kw):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    cmd.add_parser(sub)
    argv = ["evaluate", str(source), "-o", str(out), "-q"]
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        argv += [flag] if v is True else [flag, str(v)]
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def makehuman_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    args = _args("makehuman_head", out, quick=True, n_subjects=24, seed=3)
    assert args.func(args) == 0
    return out


def test_cli_writes_every_promised_file(makehuman_report):
    out = makehuman_report
    for name in rp.REPORT_FILES:
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == PNG_MAGIC, name
    md = (out / "report.md").read_text()
    for name in rp.REPORT_FILES:
        if name.endswith(".png"):
            assert f"]({name})" in md, f"{name} is not in report.md"
    html = (out / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>") and 'src="generalisation.png"' in html


def test_metrics_json_has_every_experiment(makehuman_report):
    m = json.loads((makehuman_report / "metrics.json").read_text())
    for key in ("spectra_mm2", "compactness", "generalisation", "specificity", "fitting", "completion",
                "classification", "asymmetry"):
        assert key in m, key
    g = m["generalisation"]["symmetry_factored"]
    assert len(g["mean_error_mm"]) == len(g["n_components"]) == 10
    # every default is recorded as the value used
    used = m["settings_used"]
    assert None not in used.values() and used["fit_components"] == m["split"]["pca_components"]
    assert used["n_components"] == 10 and used["generalisation"] == "leave-one-out"
    assert all(e > 0 for e in g["mean_error_mm"])
    assert set(m["classification"]["results"]) == {"PCA", "Sym", "Asym", "Sym+Asym", "|Asym|", "Sym+|Asym|"}
    for r in m["classification"]["results"].values():
        assert 0 <= r["precision"] <= 1 and 0 <= r["f_score"] <= 1
    assert set(m["asymmetry"]["procrustes_anova"]) == {"individual", "side", "individual x side"}
    # the joint symmetry-factored completion is reported beside the paper's two-step fit
    assert "symmetry_factored_joint" in m["completion"] and m["completion"]["symmetry_factored_joint"]["mean_mm"] > 0
    # the completion CDFs end at or below 1 and are non-decreasing
    for curve in m["completion"]["cdf"].values():
        assert np.all(np.diff(curve) >= 0) and curve[-1] <= 1.0


def test_model_file_source_reports_spectra(tmp_path, rng):
    model = PCAModel().fit(rng.normal(size=(6, 10, 3)))
    path = tmp_path / "m.npz"
    save_model(path, model)
    args = _args(path, tmp_path / "rep")
    assert args.func(args) == 0
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    np.testing.assert_allclose(m["compactness"]["pca"][-1], 1.0)
    assert (tmp_path / "rep" / "eigenvalues.png").is_file()


def test_model_file_source_writes_no_placeholder_classification(tmp_path, rng, capsys):
    """A model file has no labels: no classification.png that only says "not run"; the summary and
    metrics.json say why classification did not run."""
    model = PCAModel().fit(rng.normal(size=(6, 10, 3)))
    save_model(tmp_path / "m.npz", model)
    (tmp_path / "rep").mkdir()
    (tmp_path / "rep" / "classification.png").write_bytes(PNG_MAGIC)  # an earlier run's
    args = _args(tmp_path / "m.npz", tmp_path / "rep", overwrite=True)
    assert args.func(args) == 0
    assert not (tmp_path / "rep" / "classification.png").exists()
    out = capsys.readouterr().out
    assert "classification.png" not in out
    assert "classification not run: a model file holds no training meshes or age labels" in out
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["classification_not_run"] == cmd.MODEL_NO_CLASSIFICATION
    assert "](classification.png)" not in (tmp_path / "rep" / "report.md").read_text()


def test_unknown_source_and_too_few_subjects(tmp_path):
    with pytest.raises(MeshInputError, match="neither a shipped dataset"):
        cmd.run(_args(tmp_path / "missing", tmp_path / "r"))
    with pytest.raises(MeshInputError, match="at least 4 subjects"):
        cmd.run(_args("ict_head", tmp_path / "r", n_subjects=3))


def test_evaluate_result_rejects_mismatched_labels(ict_npz, ict_topology, ict_faces, rng):
    modes = ict_npz["identity_modes"][:5].astype(np.float64)
    x = ict_npz["vertices"] + np.einsum("kj,jnc->knc", rng.normal(size=(6, 5)), modes)
    res = build_model(x, ict_topology, faces=ict_faces, baselines=True)
    with pytest.raises(FittingError, match="5 labels were given for 6 subjects"):
        evaluate_result(res, labels=np.zeros(5, int), experiments=["classification"])
    with pytest.raises(MeshInputError, match="unknown region 'cranium'"):
        region_mask(ict_npz["region"], ["face", "head_and_neck"], "cranium")


def test_evaluate_result_progress_is_one_monotone_count_and_cancel_stops(ict_npz, ict_topology, ict_faces, rng):
    """progress(done, total, text) of symfactor_core.progress over every stage run; cancel -> Cancelled."""
    modes = ict_npz["identity_modes"][:5].astype(np.float64)
    x = ict_npz["vertices"] + np.einsum("kj,jnc->knc", rng.normal(size=(8, 5)), modes)
    res = build_model(x, ict_topology, faces=ict_faces, baselines=True)
    calls = []
    settings = EvaluationSettings(n_components=3)
    evaluate_result(res, settings, experiments=["spectra", "generalisation", "fitting"],
                    progress=lambda d, t, text="": calls.append((d, t, text)))
    done = [c[0] for c in calls]
    assert done == sorted(done) and calls[-1] == (5 * STAGE_UNITS, 5 * STAGE_UNITS, "fitting")
    assert {c[2] for c in calls} == {"spectra", "LOO GPA+PCA", "LOO SGPA+PCA", "LOO sym-fact", "fitting"}
    with pytest.raises(Cancelled, match="cancelled"):
        evaluate_result(res, settings, experiments=["generalisation"], cancel=lambda: True)


def test_report_renders_markdown_and_html():
    r = rp.Report("T")
    r.heading("H")
    r.paragraph("a `code` and **bold** <tag>")
    r.table(["m", "error (mm)"], [[1, "0.5"]])
    r.figure("x.png", "cap")
    md = r.markdown()
    assert "| m | error (mm) |" in md and "![cap](x.png)" in md
    h = r.html()
    assert "<code>code</code>" in h and "<strong>bold</strong>" in h and "&lt;tag&gt;" in h


def test_folder_source_checks_scans_and_restores_stl_order(tmp_path):
    """A folder of scans goes through load_scans: an STL scan (no vertex order of its own) is put
    back into template order, so the asymmetry the report measures is the subject's true
    asymmetry (a scrambled order would give tens of mm); a scan with other triangles is refused
    with a message naming the file."""

    pop = generate_makehuman_population(6, seed=4)
    scans = tmp_path / "scans"
    scans.mkdir()
    for k in range(6):
        write_mesh(scans / f"s{k}.{'stl' if k == 0 else 'ply'}", pop.vertices[k], pop.faces)
    args = _args(scans, tmp_path / "rep", quick=True)
    assert args.func(args) == 0
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["n_subjects"] == 6
    # the asymmetry index does not depend on the pose: the same as for the unposed arrays (mm)

    true = asymmetry_maps(pop.symmetric + pop.asymmetric, pop.topology, aligned=False).mean(axis=1)
    got = m["asymmetry"]["population_whole_mean_mm"]
    assert true.max() > 0.5                                   # a real asymmetry to recover
    np.testing.assert_allclose([got["min"], got["max"], got["mean"]], [true.min(), true.max(), true.mean()],
                               atol=1e-3)
    np.testing.assert_allclose(m["asymmetry"]["subject_indices"]["whole"]["mean_mm"], true[0], atol=1e-3)
    bad = tmp_path / "bad"
    bad.mkdir()
    for k in range(4):
        write_mesh(bad / f"s{k}.ply", pop.vertices[k], pop.faces if k else pop.faces[:, [0, 2, 1]][::-1][:-1])
    with pytest.raises(MeshInputError, match="s0.ply"):
        cmd.run(_args(bad, tmp_path / "rep2", quick=True))


def test_data_without_labels_writes_no_placeholder_classification(tmp_path, capsys):
    from symfactor_core.synthetic import generate_ict_population

    pop = generate_ict_population(5, seed=2)
    (tmp_path / "heads").mkdir()
    for k in range(5):
        write_mesh(tmp_path / "heads" / f"h{k}.ply", pop.vertices[k], pop.faces)
    args = _args(tmp_path / "heads", tmp_path / "rep", quick=True)
    assert args.func(args) == 0
    assert (tmp_path / "rep" / "generalisation.png").is_file()
    assert not (tmp_path / "rep" / "classification.png").exists()
    assert "classification not run: this data has no age labels" in capsys.readouterr().out
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert "classification" not in m and m["classification_not_run"] == cmd.NO_LABELS_NO_CLASSIFICATION
