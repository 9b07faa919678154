"""Reproducers of the second hostile-user review of the commands, one test each (or more)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _reliability import write_heads

from symfactor_core import _files
from symfactor_core.cli import main
from symfactor_core.commands._outputs import file_identity

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "demo"


@pytest.fixture(scope="module")
def heads(tmp_path_factory) -> Path:
    return write_heads(tmp_path_factory.mktemp("heads2"), 6, seed=3)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    err = [ln for ln in err if ln.strip()]
    assert len(err) == 1 and err[0].startswith("symfactor: error: "), err
    return err[0]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _record(folder: Path, key: str, outputs: list[str], done: dict | None = None) -> Path:
    rec = {"pid": _dead_pid(), "host": _files.HOST, "start": "1", "outputs": outputs}
    if done is not None:
        rec["done"] = done
    path = folder / f".{key}.sf-run.json"
    path.write_text(json.dumps(rec))
    return path


# ---------------------------------------------------------------------- 4: run records
def test_a_stale_record_does_not_let_a_rerun_replace_a_file_it_never_wrote(heads, tmp_path, capsys):
    out = tmp_path / "model.npz"
    out.write_bytes(b"the user's own file")
    _record(tmp_path, "model.npz", ["model.gpa_pca.npz", "model.sgpa_pca.npz", "model.npz"])
    assert main(["build", str(heads), "-q", "-o", str(out)]) == 2
    assert "--overwrite" in _one_error_line(capsys)
    assert out.read_bytes() == b"the user's own file"


def test_a_completed_output_changed_since_is_not_replaced(heads, tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 0
    base = tmp_path / "m.gpa_pca.npz"
    ident = file_identity(base)
    out.unlink()
    _record(tmp_path, "m.npz", ["m.gpa_pca.npz", "m.sgpa_pca.npz", "m.npz"], {"m.gpa_pca.npz": [ident]})
    base.write_bytes(b"edited by the user since")
    capsys.readouterr()
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 2
    assert "m.gpa_pca.npz" in _one_error_line(capsys)
    assert base.read_bytes() == b"edited by the user since"


def test_a_rerun_replaces_completed_outputs_and_removes_the_stage(heads, tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 0
    out.unlink()
    names = ["m.gpa_pca.npz", "m.sgpa_pca.npz"]
    rec = _record(tmp_path, "m.npz", [*names, "m.npz"], {n: [file_identity(tmp_path / n)] for n in names})
    pid = json.loads(rec.read_text())["pid"]
    stage = tmp_path / f".m.npz.sf-{_files.HOST}-{pid}.stage"
    stage.mkdir()
    (stage / "m.npz").write_bytes(b"half")
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gpa_pca.npz", "m.npz", "m.sgpa_pca.npz"]


def test_the_record_lists_each_completed_output_with_its_identity(heads, tmp_path, monkeypatch):
    """Killed (here: failing) after the first output: the record names it, with its identity."""
    from symfactor_core.commands import _outputs

    real = _outputs.RunRecord.commit
    calls = []

    def commit(self, staged, final):
        if calls:
            raise KeyboardInterrupt  # as a kill after the first file
        calls.append(final)
        return real(self, staged, final)

    monkeypatch.setattr(_outputs.RunRecord, "commit", commit)
    out = tmp_path / "m.npz"
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) != 0
    rec = json.loads((tmp_path / ".m.npz.sf-run.json").read_text())
    assert rec["done"] == {"m.gpa_pca.npz": [file_identity(tmp_path / "m.gpa_pca.npz")]}
    assert not list(tmp_path.glob(".*.stage"))
