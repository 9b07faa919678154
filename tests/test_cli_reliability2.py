"""Reproducers of the second hostile-user review of the commands, one test each (or more)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _reliability import write_heads, write_raw_scans

from symfactor_core import files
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
    rec = {"pid": _dead_pid(), "host": files.HOST, "start": "1", "outputs": outputs}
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
    stage = tmp_path / f".m.npz.sf-{files.HOST}-{pid}.stage"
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


# ---------------------------------------------------------------------- 1, 2: compare-images
BASELINES = REPO / "tests" / "baselines"
CONTOUR = BASELINES / "contour.png"


@pytest.mark.parametrize("tol", ["nan", "inf", "-inf", "-1"])
def test_compare_images_refuses_a_non_finite_or_negative_tolerance(tol, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compare-images", str(CONTOUR), str(BASELINES / "compare.png"), f"--tolerance={tol}"])
    assert exc.value.code == 2
    assert "finite number >= 0" in capsys.readouterr().err


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "symfactor_core.cli", *args], capture_output=True,
                          text=True, timeout=120, cwd=REPO, **kw)


def _assert_one_line(r: subprocess.CompletedProcess, path: Path, words: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, r.stderr[-2000:])
    assert lines[0].startswith(f"symfactor: error: {path}: ") and words in lines[0], lines[0]


def _big_png(path: Path, width: int, height: int) -> Path:
    """A 1-bit grey all-zero PNG declaring ``width`` x ``height`` (small on disk, huge decoded)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    row = b"\0" * (1 + (width + 7) // 8)
    comp = zlib.compressobj(9)
    data = b"".join(comp.compress(row) for _ in range(height)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", data) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("cut", [100, 3000])
def test_compare_images_truncated_png_is_one_line(tmp_path, cut):
    bad = tmp_path / "t.png"
    bad.write_bytes(CONTOUR.read_bytes()[:cut])
    _assert_one_line(_cli("compare-images", str(bad), str(CONTOUR), "--tolerance", "1"), bad, "damaged PNG")


def test_compare_images_refuses_a_png_declaring_too_many_pixels(tmp_path):
    bad = _big_png(tmp_path / "huge.png", 65535, 65535)
    _assert_one_line(_cli("compare-images", str(bad), str(CONTOUR)), bad, "65535 x 65535")


def test_compare_images_text_file_and_fifo_are_one_line(tmp_path):
    text = tmp_path / "notes.png"
    text.write_text("not an image\n" * 20)
    _assert_one_line(_cli("compare-images", str(text), str(CONTOUR)), text, "not a PNG")
    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    _assert_one_line(_cli("compare-images", str(CONTOUR), str(fifo)), fifo, "named pipe")


def test_compare_images_sizes_differ_message_has_the_colon(tmp_path, capsys):
    small = tmp_path / "small.png"
    from PIL import Image

    Image.new("RGB", (12, 10)).save(small)
    assert main(["compare-images", str(small), str(CONTOUR)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"symfactor: error: {small}: is 12 x 10 pixels but {CONTOUR} is 400 x 300"), line


def test_compare_images_gives_the_vtk_results_on_the_committed_baselines():
    """Pillow decoding gives exactly what pyvista.read (vtkPNGReader) gave, for every pair."""
    import itertools

    import pyvista as pv

    from symfactor_app.render import compare_image_files

    pngs = sorted(BASELINES.glob("*.png"))
    for a, b in itertools.combinations_with_replacement(pngs, 2):
        assert compare_image_files(a, b) == float(pv.compare_images(pv.read(str(a)), pv.read(str(b)))), (a, b)


# ---------------------------------------------------------------------- 5: correspond arguments
@pytest.mark.parametrize("args", [["--stiffness", "nan,1"], ["--stiffness", "0,1"], ["--stiffness", "inf"],
                                  ["--landmark-weights", "1,-1"], ["--landmark-weights", "nan"],
                                  ["--prior-noise", "nan"], ["--prior-noise=-2"]])
def test_correspond_refuses_bad_numbers_in_the_parser(args, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["correspond", str(tmp_path / "none.ply"), "-o", str(tmp_path / "o"), *args])
    assert exc.value.code == 2
    assert "finite number" in capsys.readouterr().err


# ---------------------------------------------------------------------- 6: correspond cannot write
FAST_NICP = ["--template", "makehuman_head", "--stiffness", "50", "--landmark-weights", "0"]


@pytest.fixture(scope="module")
def raw_scans(tmp_path_factory) -> list[Path]:
    """Two small raw scans of makehuman_head subjects."""
    return write_raw_scans(tmp_path_factory.mktemp("raw2"), 2, seed=21)


@pytest.mark.parametrize("code, words", [(28, "no space left on device"), (30, "the file system is read-only"),
                                         (13, "permission denied")])
def test_correspond_probes_the_output_folder_before_any_fit(raw_scans, tmp_path, capsys, monkeypatch,
                                                            code, words):
    import tempfile

    from symfactor_core.commands import correspond

    real = tempfile.mkstemp

    def mkstemp(*a, **kw):
        if str(kw.get("prefix", "")).startswith(".write-test"):
            raise OSError(code, os.strerror(code))
        return real(*a, **kw)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(correspond, "correspond_one", lambda job: pytest.fail("fitted a scan"))
    out = tmp_path / "out"
    assert main(["correspond", *map(str, raw_scans), "-o", str(out), *FAST_NICP]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"symfactor: error: {out}: ") and words in line


def test_correspond_stops_the_batch_at_the_first_fatal_write_failure(raw_scans, tmp_path, capsys, monkeypatch):
    from symfactor_core.commands import correspond
    from symfactor_core.errors import MeshInputError

    calls = []

    def fail(outs, *a, **kw):
        calls.append(outs)
        raise MeshInputError("cannot write the mesh file (no space left on device)", outs["mesh"])

    monkeypatch.setattr(correspond, "_write_outputs", fail)
    out = tmp_path / "out"
    assert main(["correspond", *map(str, raw_scans), "-o", str(out), *FAST_NICP]) == 2
    assert len(calls) == 1
    line = _one_error_line(capsys)
    assert "no space left on device" in line and "stopped the batch after 1 of 2" in line


def test_correspond_on_a_read_only_folder_fails_before_fitting(raw_scans, tmp_path):
    disk = tmp_path / "ro"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=5m", "tmpfs", str(disk)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("mounting a tmpfs is not permitted here")
    try:
        if subprocess.run(["mount", "-o", "remount,ro", str(disk)], capture_output=True).returncode != 0:
            pytest.skip("remounting read-only is not permitted here")
        res = _cli("correspond", *map(str, raw_scans), "-o", str(disk), *FAST_NICP)
        _assert_one_line(res, disk, "the file system is read-only")
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


# ---------------------------------------------------------------------- 3: render memory
def _limit_as(nbytes: int):
    def pre() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (nbytes, nbytes))
    return pre


def test_render_refuses_a_size_that_cannot_fit_the_address_space_limit(tmp_path):
    out = tmp_path / "big.png"
    r = _cli("render", "demo", "--size", "8192x8192", "-o", str(out), preexec_fn=_limit_as(4 * 2**30))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr[-2000:]
    assert lines[0].startswith("symfactor: error: --size 8192x8192: too large to render here"), lines[0]
    assert not out.exists()


def test_render_under_the_same_limit_still_renders_a_moderate_size(tmp_path):
    out = tmp_path / "ok.png"
    r = _cli("render", "demo", "--size", "1024x768", "-o", str(out), preexec_fn=_limit_as(4 * 2**30))
    assert r.returncode == 0 and out.stat().st_size > 0, r.stderr[-2000:]


# ---------------------------------------------------------------------- 7: messages
def test_symmetrise_trailing_slash_means_a_folder(heads, tmp_path):
    out = tmp_path / "newdir"
    assert main(["symmetrise", str(heads / "h0.ply"), "-o", f"{out}/", "-q"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["h0_sym.ply", "symmetrise.json"]


def test_symmetrise_output_inside_a_file_says_it_is_a_file(heads, tmp_path, capsys):
    assert main(["symmetrise", str(heads / "h0.ply"), "-o", str(heads / "h0.ply" / "x.ply"), "-q"]) == 2
    line = _one_error_line(capsys)
    assert "is a file" in line and "does not exist" not in line


def test_bad_input_list_has_no_stray_full_stop(heads, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("a.ply", "b.ply"):
        (bad / name).write_text("ply\nformat ascii 1.0\nelement vertex 5\nend_header\n")
    assert main(["build", str(bad), "-q", "-o", str(tmp_path / "m.npz")]) == 2
    assert ".;" not in _one_error_line(capsys)
