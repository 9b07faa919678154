"""Reliability of the ``symfactor`` commands (issue 9): no command writes over its inputs, every
existing output is named before any work, every file is written atomically (a full disk is one
line, never a partial file), a killed run is resumed, bad inputs of a batch are named at once."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _reliability import write_heads, write_raw_scans

from symfactor_core import files
from symfactor_core.cli import main
from symfactor_core.datasets import (
    load_dataset,
)
from symfactor_core.io import read_mesh, write_mesh
from symfactor_core.modelfile import load_model

FAST_NICP = ["--template", "makehuman_head", "--stiffness", "50", "--landmark-weights", "0"]


# ---------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def heads(tmp_path_factory) -> Path:
    """Six generated ict_head heads as PLY files in a folder."""
    return write_heads(tmp_path_factory.mktemp("heads"), 6, seed=5)


@pytest.fixture(scope="module")
def model(heads, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("model") / "m.npz"
    assert main(["build", str(heads), "-q", "-o", str(path)]) == 0
    return path


@pytest.fixture(scope="module")
def raw_scans(tmp_path_factory) -> list[Path]:
    """Two small raw scans (about 5000 vertices) of makehuman_head subjects."""
    return write_raw_scans(tmp_path_factory.mktemp("raw"), 2, seed=21)


def _one_error_line(capsys) -> str:
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert len(err) == 1, err
    assert err[0].startswith("symfactor: error: ") and "Traceback" not in err[0]
    return err[0]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*.tmp")]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _huge_ply(path: Path) -> Path:
    """An ASCII PLY of ict_head whose coordinates are finite but about 1e200 mm."""
    head = load_dataset("ict_head")
    v = head.vertices * 1e200
    lines = ["ply", "format ascii 1.0", f"element vertex {len(v)}", "property double x",
             "property double y", "property double z", f"element face {len(head.faces)}",
             "property list uchar int vertex_indices", "end_header"]
    lines += [f"{a!r} {b!r} {c!r}" for a, b, c in v]
    lines += [f"3 {a} {b} {c}" for a, b, c in head.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------- 1-3: never over an input
@pytest.mark.parametrize("overwrite", [False, True])
def test_correspond_refuses_to_write_over_its_input_scan(raw_scans, tmp_path, capsys, overwrite):
    scan = tmp_path / "scan.ply"
    shutil.copy(raw_scans[0], scan)
    before = scan.read_bytes()
    argv = ["correspond", str(scan), "-o", str(tmp_path), *FAST_NICP] + (["--overwrite"] if overwrite else [])
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert str(scan) in line and "inputs" in line
    assert scan.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.ply"]  # nothing fitted or written


def test_correspond_same_stem_scans_get_distinct_outputs(raw_scans, tmp_path, capsys):
    for sub, scan in zip("ab", raw_scans):
        (tmp_path / sub).mkdir()
        shutil.copy(scan, tmp_path / sub / "s.ply")
    out = tmp_path / "out"
    argv = ["correspond", str(tmp_path / "a" / "s.ply"), str(tmp_path / "b" / "s.ply"), "-o", str(out), *FAST_NICP]
    assert main(argv) == 0
    assert "2 fitted" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [
        "a_s.json", "a_s.ply", "a_s_residual.npy", "b_s.json", "b_s.ply", "b_s_residual.npy"]
    for name in ("a_s", "b_s"):
        assert json.loads((out / f"{name}.json").read_text())["scan"].endswith(f"{name[0]}/s.ply")
    assert main(argv) == 0  # the same names on a re-run: both are resumed (kept)
    assert "0 fitted, 2 already done" in capsys.readouterr().out


def test_correspond_refuses_names_that_would_still_clash(raw_scans, tmp_path, capsys):
    for sub in "ab":
        (tmp_path / sub).mkdir()
        shutil.copy(raw_scans[0], tmp_path / sub / "s.ply")
    shutil.copy(raw_scans[1], tmp_path / "a_s.ply")
    argv = ["correspond", str(tmp_path / "a" / "s.ply"), str(tmp_path / "b" / "s.ply"),
            str(tmp_path / "a_s.ply"), "-o", str(tmp_path / "out"), *FAST_NICP]
    assert main(argv) == 2
    assert "same output name" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists()


def _no_overwrite_cases(heads: Path, model: Path, tmp: Path) -> dict[str, list[str]]:
    scan = tmp / "h0.ply"
    shutil.copy(heads / "h0.ply", scan)
    own = tmp / "own.npz"
    shutil.copy(model, own)
    report_named = tmp / "rep" / "metrics.json"  # a model file named like a report output
    report_named.parent.mkdir()
    shutil.copy(model, report_named)
    return {
        "build": ["build", str(heads), "-q", "-o", str(heads / "h1.ply"), "--overwrite"],
        "symmetrise": ["symmetrise", str(scan), "-o", str(scan), "--overwrite"],
        "evaluate": ["evaluate", str(report_named), "-o", str(report_named.parent), "--overwrite"],
        "correspond": ["correspond", str(scan), "-o", str(tmp), "--overwrite"],
        "render": ["render", str(own), "-o", str(own), "--overwrite"],
    }


@pytest.mark.parametrize("command", ["build", "symmetrise", "evaluate", "correspond", "render"])
def test_no_command_writes_over_its_own_inputs(heads, model, tmp_path, capsys, command):
    if command == "render":
        pytest.importorskip("symfactor_app.commands")
    argv = _no_overwrite_cases(heads, model, tmp_path)[command]
    before = {p: p.read_bytes() for p in [*heads.iterdir(), *tmp_path.rglob("*")] if p.is_file()}
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "never writes over its inputs" in line
    after = {p: p.read_bytes() for p in [*heads.iterdir(), *tmp_path.rglob("*")] if p.is_file()}
    assert after == before


def test_info_and_compare_images_write_nothing(model, tmp_path, capsys):
    pytest.importorskip("symfactor_app.commands")
    png = tmp_path / "a.png"
    assert main(["render", str(model), "-o", str(png), "--size", "64x48"]) == 0
    before = _snapshot(tmp_path)
    assert main(["info", str(model)]) == 0
    assert main(["compare-images", str(png), str(png)]) == 0
    assert _snapshot(tmp_path) == before and load_model(model) is not None


# ---------------------------------------------------------------------- 4: every existing output counts
@pytest.mark.parametrize("existing", ["metrics.json", "eigenvalues.png", "report.html"])
def test_evaluate_refuses_any_existing_report_file(model, tmp_path, capsys, existing):
    (tmp_path / existing).write_text("keep me")
    assert main(["evaluate", str(model), "-o", str(tmp_path)]) == 2
    line = _one_error_line(capsys)
    assert str(tmp_path) in line and "--overwrite" in line
    assert (tmp_path / existing).read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == [existing]


def test_evaluate_names_every_existing_report_file(model, tmp_path, capsys):
    for name in ("metrics.json", "compactness.png"):
        (tmp_path / name).write_text("keep me")
    assert main(["evaluate", str(model), "-o", str(tmp_path)]) == 2
    line = _one_error_line(capsys)
    assert "metrics.json" in line and "compactness.png" in line
    assert main(["evaluate", str(model), "-o", str(tmp_path), "--overwrite"]) == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["model_file"] == str(model)
    assert not list(tmp_path.glob(".*"))  # no temporaries, no run record left


# ---------------------------------------------------------------------- 5: a full disk
def _disk_full(monkeypatch) -> None:
    """Every fsync of a file (atomic_write's flush to disk) fails as on a full disk."""
    real = os.fsync

    def fsync(fd: int) -> None:
        import stat

        if stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def _full_disk_cases(heads: Path, model: Path, out: Path) -> dict[str, tuple[list[str], Path]]:
    return {
        "render": (["render", str(model), "-o", str(out / "x.png"), "--size", "64x48"], out / "x.png"),
        "evaluate": (["evaluate", str(model), "-o", str(out / "rep")], out / "rep" / "report.md"),
        "build": (["build", str(heads), "-q", "-o", str(out / "m.npz")], out / "m.npz"),
        "symmetrise": (["symmetrise", str(heads / "h0.ply"), "-o", str(out / "s.ply")], out / "s.ply"),
    }


@pytest.mark.parametrize("command", ["render", "evaluate", "build", "symmetrise"])
def test_full_disk_is_one_line_and_leaves_no_file(heads, model, tmp_path, capsys, monkeypatch, command):
    if command == "render":
        pytest.importorskip("symfactor_app.commands")
    argv, target = _full_disk_cases(heads, model, tmp_path)[command]
    _disk_full(monkeypatch)
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "no space left on device" in line
    assert not target.exists()
    assert not _temporaries(tmp_path)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # nothing half-written anywhere


def _can_mount_tmpfs(folder: Path) -> bool:
    if sys.platform != "linux" or shutil.which("mount") is None:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=5m", "tmpfs", str(folder)], capture_output=True)
    return r.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """A real 5 MB tmpfs, filled up to about 20 kB free."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _can_mount_tmpfs(disk):
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        with open(disk / "filler", "wb") as fh:
            try:
                while True:
                    fh.write(b"\0" * 65536)
                    fh.flush()
            except OSError:
                pass
        os.truncate(disk / "filler", max(0, os.path.getsize(disk / "filler") - 20_000))
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


@pytest.mark.parametrize("command", ["render", "evaluate"])
def test_full_real_disk_is_one_line_and_leaves_no_file(model, small_disk, command):
    if command == "render":
        pytest.importorskip("symfactor_app.commands")
    argv, target = _full_disk_cases(model.parent, model, small_disk)[command]
    argv = [("800x600" if a == "64x48" else a) for a in argv]  # a PNG larger than the space left
    r = subprocess.run([sys.executable, "-m", "symfactor_core", *argv], capture_output=True, text=True,
                       timeout=300)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(err) == 1 and "no space left on device" in err[0] and "Traceback" not in r.stderr
    assert not target.exists()
    assert not _temporaries(small_disk)
    assert sorted(p.name for p in small_disk.rglob("*") if p.is_file()) == ["filler"]


@pytest.mark.parametrize("exc, words", [
    (PermissionError(errno.EACCES, "Permission denied", "/data/x.ply"), "/data/x.ply: permission denied"),
    (OSError(errno.ENOSPC, "No space left on device", "out/m.npz"), "out/m.npz: no space left on device"),
    (OSError(errno.EIO, "Input/output error"), "input/output error"),
    (MemoryError(), "out of memory"),
])
def test_an_os_error_escaping_a_command_is_one_line(monkeypatch, capsys, exc, words):
    from symfactor_core.commands import info

    def fail(args):
        raise exc

    monkeypatch.setattr(info, "run", fail)
    assert main(["info", "m.npz"]) == 2
    assert words in _one_error_line(capsys)


# ---------------------------------------------------------------------- 6: killed runs
def test_stale_temporaries_are_removed_at_the_start(heads, tmp_path):
    pid = _dead_pid()
    stale = tmp_path / f".m.npz.sf-{files.HOST}-{pid}.abcd1234.tmp"
    other = tmp_path / f".h0_sym.ply.sf-{files.HOST}-{pid}.abcd1234.tmp"
    live = tmp_path / f".m.npz.sf-{files.HOST}-{os.getpid()}.abcd1234.tmp"
    for p in (stale, other, live):
        p.write_bytes(b"\0" * 1000)
    assert main(["build", str(heads), "-q", "-o", str(tmp_path / "m.npz")]) == 0
    assert not stale.exists() and not other.exists() and live.exists()


def _killed_build(heads: Path, out: Path, pid: int) -> None:
    """What a build killed before its last file leaves: baselines (recorded as completed, with
    their identity), its run record, no model."""
    from symfactor_core.commands._outputs import file_identity

    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 0
    out.unlink()
    names = [f"{out.stem}.gpa_pca.npz", f"{out.stem}.sgpa_pca.npz", out.name]
    done = {n: [file_identity(out.parent / n)] for n in names[:2]}
    record = {"pid": pid, "host": files.HOST, "start": None, "outputs": names, "done": done}
    (out.parent / f".{out.name}.sf-run.json").write_text(json.dumps(record))


def test_build_rerun_completes_a_killed_run(heads, tmp_path, capsys):
    out = tmp_path / "m.npz"
    _killed_build(heads, out, _dead_pid())
    capsys.readouterr()
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 0
    assert load_model(out).n_samples_ == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gpa_pca.npz", "m.npz", "m.sgpa_pca.npz"]


def test_build_never_replaces_files_no_killed_run_left(heads, tmp_path, capsys):
    out = tmp_path / "m.npz"
    _killed_build(heads, out, _dead_pid())
    (tmp_path / ".m.npz.sf-run.json").unlink()  # not ours: someone else's baselines
    before = _snapshot(tmp_path)
    capsys.readouterr()
    assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 2
    line = _one_error_line(capsys)
    assert "m.gpa_pca.npz" in line and "m.sgpa_pca.npz" in line and "--overwrite" in line
    assert _snapshot(tmp_path) == before


def test_build_refuses_while_another_run_writes_the_same_files(heads, tmp_path, capsys):
    out = tmp_path / "m.npz"
    with subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]) as other:
        try:
            _killed_build(heads, out, other.pid)
            capsys.readouterr()
            assert main(["build", str(heads), "-q", "-o", str(out), "--baselines"]) == 2
            assert "another symfactor run" in _one_error_line(capsys)
        finally:
            other.kill()


def test_correspond_refits_a_scan_a_killed_run_left_half_done(raw_scans, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "s0.ply").write_bytes(b"from a killed run")
    from symfactor_core.commands._outputs import file_identity

    record = {"pid": _dead_pid(), "host": files.HOST, "outputs": ["s0.ply", "s0_residual.npy", "s0.json"],
              "done": {"s0.ply": [file_identity(out / "s0.ply")]}}
    (out / ".s0.sf-run.json").write_text(json.dumps(record))
    assert main(["correspond", str(raw_scans[0]), "-o", str(out), *FAST_NICP]) == 0
    assert read_mesh(out / "s0.ply").n_vertices == load_dataset("makehuman_head").n_vertices
    assert sorted(p.name for p in out.iterdir()) == ["s0.json", "s0.ply", "s0_residual.npy"]


def test_correspond_keeps_partial_outputs_of_another_origin(raw_scans, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "s0.ply").write_bytes(b"somebody's mesh")
    assert main(["correspond", str(raw_scans[0]), "-o", str(out), *FAST_NICP]) == 2
    line = _one_error_line(capsys)
    assert "s0.ply" in line and "--overwrite" in line
    assert (out / "s0.ply").read_bytes() == b"somebody's mesh"


def test_a_worker_whose_parent_is_gone_ends_itself():
    code = ("import os; from symfactor_core._workers import die_with_parent as _die_with_parent;"
            "print('started', flush=True); _die_with_parent(os.getppid() + 100000); print('still running')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and r.stdout.split() == ["started"], r.stderr


# ---------------------------------------------------------------------- 7: batches with bad files
@pytest.fixture
def batch(heads, tmp_path) -> Path:
    """The six heads plus three bad files."""
    folder = tmp_path / "batch"
    shutil.copytree(heads, folder)
    (folder / "bad_a.ply").write_text("not a mesh")
    (folder / "bad_b.obj").write_bytes(b"")
    head = load_dataset("makehuman_head")  # another template: wrong vertex count
    write_mesh(folder / "bad_c.ply", head.vertices, head.faces)
    return folder


@pytest.mark.parametrize("command", ["build", "symmetrise"])
def test_batch_names_every_bad_input_before_any_work(batch, tmp_path, capsys, command):
    out = tmp_path / ("m.npz" if command == "build" else "out")
    argv = [command, str(batch), "-q", "-o", str(out)]
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert "3 of 9 inputs" in line and "--skip-bad" in line
    for name in ("bad_a.ply", "bad_b.obj", "bad_c.ply"):
        assert name in line
    assert not out.exists()


@pytest.mark.parametrize("command", ["build", "symmetrise"])
def test_batch_skip_bad_goes_on_and_lists_them(batch, tmp_path, capsys, command):
    out = tmp_path / ("m.npz" if command == "build" else "out")
    assert main([command, str(batch), "-q", "-o", str(out), "--skip-bad"]) == 1
    err = capsys.readouterr().err
    for name in ("bad_a.ply", "bad_b.obj", "bad_c.ply"):
        assert f"skipped: {batch / name}" in err
    if command == "build":
        assert load_model(out).n_samples_ == 6
    else:
        assert sorted(p.name for p in out.iterdir()) == [f"h{k}_sym.ply" for k in range(6)] + ["symmetrise.json"]


def test_symmetrise_same_stem_inputs_get_distinct_outputs(heads, tmp_path):
    for sub in "ab":
        (tmp_path / sub).mkdir()
        shutil.copy(heads / "h0.ply", tmp_path / sub / "h.ply")
    out = tmp_path / "out"
    assert main(["symmetrise", str(tmp_path / "a"), str(tmp_path / "b"), "-q", "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["a_h_sym.ply", "b_h_sym.ply", "symmetrise.json"]


# ---------------------------------------------------------------------- 8: render arguments
@pytest.mark.parametrize("args, words", [
    (["--mode", "sym:0=nan"], "finite"),
    (["--mode", "sym:0=inf"], "finite"),
    (["--mode", "asym:0=-inf"], "finite"),
    (["--mode", "sym:0=1e9"], "1000 SD"),
    (["--size", "0x0"], "16..8192"),
    (["--size=-5x100"], "16..8192"),
    (["--size", "100000x100000"], "16..8192"),
    (["--size", "800"], "WIDTHxHEIGHT"),
])
def test_render_refuses_bad_arguments_in_one_line(model, tmp_path, capsys, args, words):
    pytest.importorskip("symfactor_app.commands")
    assert main(["render", str(model), "-o", str(tmp_path / "x.png"), *args]) == 2
    assert words in _one_error_line(capsys)
    assert not list(tmp_path.iterdir())


def test_render_output_must_be_a_file_name(model, tmp_path, capsys):
    pytest.importorskip("symfactor_app.commands")
    assert main(["render", str(model), "-o", str(tmp_path)]) == 2
    assert "is a folder" in _one_error_line(capsys)
    keep = tmp_path / "keep.png"
    keep.write_bytes(b"keep")
    assert main(["render", str(model), "-o", str(keep / "x.png")]) == 2
    assert "is a file, not a folder" in _one_error_line(capsys)
    assert main(["render", str(model), "-o", str(keep)]) == 2
    assert "--overwrite" in _one_error_line(capsys)
    assert keep.read_bytes() == b"keep" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]


def test_render_writes_a_complete_png_atomically(model, tmp_path):
    pytest.importorskip("symfactor_app.commands")
    out = tmp_path / "sub" / "x.png"
    assert main(["render", str(model), "-o", str(out), "--size", "64x48"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["compare-images", str(out), str(out), "--tolerance", "0"]) == 0
    assert not _temporaries(tmp_path)


# ---------------------------------------------------------------------- 9: huge coordinates
def test_huge_coordinates_are_one_line_in_symmetrise_render_and_correspond(tmp_path, capsys):
    huge = _huge_ply(tmp_path / "huge.ply")
    assert main(["symmetrise", str(huge), "-o", str(tmp_path / "s.ply")]) == 2
    assert str(huge) in _one_error_line(capsys)
    if pytest.importorskip("symfactor_app.commands", reason="the app is not installed") is not None:
        assert main(["render", str(huge), "--view", "contour", "-o", str(tmp_path / "x.png")]) == 2
        assert str(huge) in _one_error_line(capsys)
    assert main(["correspond", str(huge), "-o", str(tmp_path / "out"), "--stiffness", "50",
                 "--landmark-weights", "0"]) == 1
    captured = capsys.readouterr()
    err = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(err) == 1 and str(huge) in err[0] and "unexpected" not in err[0]
    assert "1 failed" in captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge.ply", "out"]
    assert not list((tmp_path / "out").iterdir())
