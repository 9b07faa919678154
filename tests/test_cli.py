"""The ``symfactor`` command: build, symmetrise, demo, info, --help, failures."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from symfactor_core.cli import main, make_parser
from symfactor_core.io import read_mesh, write_mesh
from symfactor_core.modelfile import load_model
from symfactor_core.pipeline import PipelineConfig
from symfactor_core.synthetic import generate_ict_population


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """Five generated heads written as PLY files in a folder."""
    folder = tmp_path_factory.mktemp("scans")
    pop = generate_ict_population(5, seed=11)
    for k in range(5):
        write_mesh(folder / f"head_{k}.ply", pop.vertices[k], pop.faces)
    return folder, pop


def test_every_command_has_help(capsys):
    parser = make_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    names = set(sub.choices)
    assert {"build", "symmetrise", "demo", "info"} <= names
    for name in sorted(names):
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0
        assert "usage" in capsys.readouterr().out


def test_build_and_info(scans, tmp_path, capsys):
    folder, pop = scans
    out = tmp_path / "model.npz"
    assert main(["build", str(folder), "-q", "-o", str(out)]) == 0
    model = load_model(out)
    assert model.topology == pop.topology
    assert model.mean_.shape == (3 * 11248,)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "symmetric" in text and "asymmetric" in text
    # refuses to overwrite; exits 2 with a one-line reason naming the file
    assert main(["build", str(folder), "-q", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0]


@pytest.mark.parametrize("method, weight", [("euclidean", None), ("regularised", 1e-3)])
def test_model_file_records_every_setting_used(scans, tmp_path, capsys, method, weight):
    """A build with every default records the resolved values, and info prints them."""
    folder, _ = scans
    out = tmp_path / "defaults.npz"
    extra = [] if method == "euclidean" else ["--symmetrisation", method, "--laplacian", "template"]
    assert main(["build", str(folder), "-q", "-o", str(out), *extra]) == 0
    meta = load_model(out).metadata_
    fields = {f.name for f in dataclasses.fields(PipelineConfig)}
    assert fields <= set(meta)
    # None only where it is itself the value: "all modes", and no identity weight for euclidean
    allowed = {"n_sym", "n_asym", "n_components"} | ({"weight"} if weight is None else set())
    assert {k for k in fields if meta[k] is None} <= allowed
    assert meta["symmetrisation"] == method and meta["weight"] == weight
    assert PipelineConfig(**{k: meta[k] for k in fields}).as_dict() == {k: meta[k] for k in fields}
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert f'"symmetrisation": "{method}"' in text and '"max_iter": 100' in text and '"tol": 1e-06' in text
    assert "training meshes: 5" in text


def test_build_says_when_it_keeps_fewer_modes_than_asked(scans, tmp_path, capsys):
    folder, _ = scans
    out = tmp_path / "few.npz"
    assert main(["build", str(folder), "-q", "-o", str(out), "--n-sym", "50", "--n-asym", "2"]) == 0
    m = load_model(out)
    assert m.n_sym_ == 4 and m.n_asym_ == 2  # 5 meshes: at most 4 centred symmetric modes
    err = capsys.readouterr().err
    assert "--n-sym 50 asks for more symmetric modes than 5 meshes give; kept all 4" in err
    assert "--n-asym" not in err


def test_symmetrise_one_file_and_a_folder(scans, tmp_path):
    folder, pop = scans
    one = tmp_path / "one.ply"
    assert main(["symmetrise", str(folder / "head_0.ply"), "-o", str(one)]) == 0
    mesh = read_mesh(one)
    assert pop.topology.is_symmetric(mesh.vertices, atol=1e-5)  # PLY stores float32
    np.testing.assert_array_equal(mesh.faces, pop.faces)
    outdir = tmp_path / "many"
    assert main(["symmetrise", str(folder), "-q", "--symmetrisation", "laplacian", "-o", str(outdir)]) == 0
    written = sorted(p.name for p in outdir.iterdir())
    assert written == [f"head_{k}_sym.ply" for k in range(5)] + ["symmetrise.json"]
    # the settings actually used and each mesh's plane are recorded beside the outputs
    used = json.loads((outdir / "symmetrise.json").read_text())
    assert used["settings"]["method"] == "laplacian" and used["settings"]["weight"] is None
    assert used["settings"]["solver"] in ("cholmod", "scipy") and used["settings"]["laplacian"] == "per_mesh"
    assert used["settings"]["plane_method"] == "robust" and used["template"]  # the CLI default (--plane)
    assert [Path(m["output"]).name for m in used["meshes"]] == written[:5]
    first = json.loads((tmp_path / "one.ply.json").read_text())
    assert first["settings"] == {"method": "euclidean", "weight": None, "laplacian": None, "solver": None,
                                 "plane_method": "robust"}
    assert abs(np.linalg.norm(first["meshes"][0]["plane_normal"]) - 1) < 1e-12
    # input files are never overwritten
    assert main(["symmetrise", str(folder / "head_1.ply"), "-o", str(folder / "head_1.ply"), "--overwrite"]) == 2


def test_failures_are_one_line(tmp_path, capsys):
    assert main(["build", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.ply" in err[0]
    bad = tmp_path / "garbage.obj"
    bad.write_text("this is not a mesh\n")
    assert main(["symmetrise", str(bad), "-o", str(tmp_path / "o.ply")]) == 2
    assert "garbage.obj" in capsys.readouterr().err
    assert main(["info", str(bad)]) == 2


def test_demo_writes_model_and_summary(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--subjects", "6", "--no-view", "-q"]) == 0
    assert (out / "model.npz").is_file() and (out / "summary.md").is_file()
    summary = (out / "summary.md").read_text()
    assert "ground truth" in summary
    model = load_model(out / "model.npz")
    # the asymmetric share is of the full-space variances (the viewer's), not the reduced
    # symmetric ones (where a pair counts once: that read about twice the share)
    full = model.variance_full_
    share = 100 * full[model.n_sym_:].sum() / full.sum()
    assert f"share of variance that is asymmetric: {share:.1f} %" in summary
    reduced = 100 * model.variance_asym_.sum() / (model.variance_sym_.sum() + model.variance_asym_.sum())
    assert abs(reduced - share) > 0.2  # the two readings differ here, so the check above can fail
    assert f"| 0 | {np.sqrt(full[0]):.3f} |" in summary  # whole-mesh SD of the first symmetric mode


def test_console_entry_point_exit_status(tmp_path):
    r = subprocess.run([sys.executable, "-m", "symfactor_core", "info", str(tmp_path / "none.npz")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("symfactor: error:") and "none.npz" in r.stderr


def test_mirror_array_pairs_file_gives_the_same_result_as_the_template(scans, tmp_path):
    """A mirror array does not say which partner is left: the template's geometry decides."""
    folder, pop = scans
    mirror = tmp_path / "mirror.npy"
    np.save(mirror, pop.topology.mirror)
    a, b = tmp_path / "default.ply", tmp_path / "mirror.ply"
    assert main(["symmetrise", str(folder / "head_2.ply"), "-o", str(a)]) == 0
    assert main(["symmetrise", str(folder / "head_2.ply"), "--pairs", str(mirror), "-o", str(b)]) == 0
    np.testing.assert_allclose(read_mesh(b).vertices, read_mesh(a).vertices, atol=1e-5)  # mm


def test_symmetrise_several_inputs_need_a_folder(scans, tmp_path, capsys):
    folder, _ = scans
    existing = tmp_path / "exists.ply"
    existing.write_text("x")
    assert main(["symmetrise", str(folder), "-q", "-o", str(existing)]) == 2
    assert main(["symmetrise", str(folder), "-q", "-o", str(tmp_path / "new.ply")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("output folder" in e for e in err)


def test_view_without_a_display_is_one_line(monkeypatch, capsys):
    pytest.importorskip("symfactor_app.commands")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("QT_QPA_PLATFORM", raising=False)
    assert main(["view"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no display" in err[0]


def test_evaluate_refuses_to_replace_a_report(tmp_path, capsys):
    (tmp_path / "report.md").write_text("old")
    assert main(["evaluate", "ict_head", "--quick", "-o", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (tmp_path / "report.md").read_text() == "old"


def test_an_extension_command_does_not_import_the_core_commands():
    """``symfactor view`` starts without importing the core's command modules (issue 12 start-up:
    they cost 1.3 s, the clinical package and scipy.stats among them); ``--help`` still lists all."""
    import subprocess
    import sys

    code = ("import sys; from symfactor_core.cli import make_parser; make_parser('view'); "
            "print(sorted(m for m in sys.modules if m.startswith('symfactor_core.commands.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "symfactor_core.commands.assess" not in out and "symfactor_core.commands.build" not in out
    from symfactor_core.cli import CORE_COMMANDS, _commands_of, make_parser

    assert set(CORE_COMMANDS) <= _commands_of(make_parser())


def test_build_jobs_gives_the_same_model(scans, tmp_path, capsys, monkeypatch):
    """``--jobs 2`` symmetrises the per-mesh Laplacian on two worker processes (the pool is
    made to start at 2 meshes a worker here) and writes the same model as ``--jobs 1``."""
    from symfactor_core import symmetrise as symmod

    monkeypatch.setattr(symmod, "POOL_MIN_MESHES", 2)
    folder, _ = scans
    common = ["build", str(folder), "-q", "--symmetrisation", "laplacian"]
    assert main([*common, "--jobs", "1", "-o", str(tmp_path / "one.npz")]) == 0
    assert main([*common, "--jobs", "2", "-o", str(tmp_path / "two.npz")]) == 0
    one, two = load_model(tmp_path / "one.npz"), load_model(tmp_path / "two.npz")
    assert np.array_equal(one.mean_, two.mean_) and np.array_equal(one.components_, two.components_)
    assert "jobs" not in one.metadata_
    for bad in ("0", "-2", "two"):
        with pytest.raises(SystemExit) as exc:
            main([*common, "--jobs", bad, "-o", str(tmp_path / "bad.npz")])
        assert exc.value.code == 2
        assert "positive number of processes" in capsys.readouterr().err


def test_build_notes_a_symmetrisation_that_drifts(scans, tmp_path, capsys):
    """The pure Laplacian drifts many mm on open meshes and its asymmetric modes carry the drift
    (a user read 92 % of the asymmetric variance in mode 0): build says so; not for euclidean."""
    folder, _ = scans
    assert main(["build", str(folder), "-q", "--symmetrisation", "laplacian", "-o", str(tmp_path / "l.npz")]) == 0
    err = capsys.readouterr().err
    assert "note: the laplacian symmetrisation moved the meshes" in err and "regularised" in err
    assert main(["build", str(folder), "-q", "-o", str(tmp_path / "e.npz")]) == 0
    assert "symmetrisation moved" not in capsys.readouterr().err


def test_sigterm_ends_a_command_like_ctrl_c(capsys):
    """SIGTERM while a command runs unwinds its stack (files being written are removed, pools shut
    down; killed by default, a build left 'leaked semaphore' warnings) and exits 143; the handler
    before is put back."""
    import argparse
    import os
    import signal

    from symfactor_core import cli

    cleaned = []

    def command(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            raise AssertionError("SIGTERM did not interrupt the command")
        finally:
            cleaned.append(True)

    before = signal.getsignal(signal.SIGTERM)
    with cli._sigterm_unwinds():
        assert cli._run(argparse.Namespace(func=command)) == 143
    assert cleaned == [True] and "symfactor: terminated" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before
