"""Landmark files that are damaged, hostile or huge: always LandmarkError, path first, at once.

Reliability issue 9. Each test is a reproducer that failed before the fix (a foreign
``_csv.Error``, a hang on a pipe or device, quadratic reading time, names or coordinates
that do not survive a round trip).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from _reliability import within

from symfactor_core.errors import LandmarkError
from symfactor_core.landmarks import Landmarks, read_landmarks, write_landmarks

SUFFIXES = [".csv", ".pp", ".fcsv"]
FCSV_HEAD = (
    "# Markups fiducial file version = 4.11\n# CoordinateSystem = LPS\n"
    "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
)


def _refused(path: Path, expect: str = "", seconds: float = 10) -> LandmarkError:
    """read_landmarks(path) raises LandmarkError: one line, path first, containing ``expect``."""
    with within(seconds):
        with pytest.raises(LandmarkError) as info:
            read_landmarks(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg and len(msg) < 400 + len(str(path)), msg
    assert expect in msg, msg
    return info.value


# ---------------------------------------------------------------------- 7. csv errors
@pytest.mark.parametrize("suffix", [".csv", ".fcsv"])
def test_a_field_over_the_csv_limit_names_the_line(tmp_path, suffix):
    p = tmp_path / f"long{suffix}"
    big = "x" * 131_073
    if suffix == ".csv":
        p.write_text(f"name,x,y,z\nlm00,1,2,3\n{big},1,2,3\n")
    else:
        p.write_text(FCSV_HEAD + f"1,1,2,3,0,0,0,1,1,1,0,a,,\n2,1,2,3,0,0,0,1,1,1,0,{big},,\n")
    _refused(p, "line 3" if suffix == ".csv" else "line 5")


def test_a_quoted_field_over_the_limit_names_the_line(tmp_path):
    p = tmp_path / "quoted.csv"
    p.write_text('name,x,y,z\n"' + "y" * 200_000 + '",1,2,3\n')
    _refused(p, "line 2")


def test_a_bare_cr_inside_a_field_names_the_line(tmp_path):
    p = tmp_path / "cr.csv"
    p.write_bytes(b"name,x,y,z\nlm00,1,2,3\nlm\r01,4,5,6\n")
    _refused(p, "line 3")


def test_crlf_and_cr_line_ends_read(tmp_path):
    for i, end in enumerate(["\r\n", "\r"]):
        p = tmp_path / f"ends{i}.csv"
        p.write_bytes(end.join(["name,x,y,z", "a,1,2,3", "b,4,5,6", ""]).encode())
        lm = read_landmarks(p)
        assert lm.names == ("a", "b")
        np.testing.assert_array_equal(lm.points, [[1, 2, 3], [4, 5, 6]])


def test_a_huge_bad_header_gives_a_short_message(tmp_path):
    p = tmp_path / "hdr.csv"
    p.write_text("q" * 100_000 + ",x,y,z\n")
    _refused(p, "line 1")


def test_a_huge_bad_number_gives_a_short_message(tmp_path):
    p = tmp_path / "num.csv"
    p.write_text("name,x,y,z\na,1," + "9" * 100_000 + "z,3\n")
    _refused(p, "line 2")


@pytest.mark.parametrize("value", ["1e7", "-2e6", "1e308"])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_coordinates_beyond_the_limit_are_refused(tmp_path, suffix, value):
    p = tmp_path / f"far{suffix}"
    if suffix == ".csv":
        p.write_text(f"name,x,y,z\na,1,{value},3\n")
    elif suffix == ".pp":
        p.write_text(f'<PickedPoints>\n <point x="1" y="{value}" z="3" name="a"/>\n</PickedPoints>\n')
    else:
        p.write_text(FCSV_HEAD + f"1,1,{value},3,0,0,0,1,1,1,0,a,,\n")
    _refused(p, "MAX_COORDINATE_MM")


def test_writing_coordinates_beyond_the_limit_is_refused(tmp_path):
    with pytest.raises(LandmarkError, match="MAX_COORDINATE_MM"):
        write_landmarks(tmp_path / "far.csv", ["a"], [[0.0, 2e6, 0.0]])
    assert not (tmp_path / "far.csv").exists()


# ---------------------------------------------------------------------- 8. row counts
def test_a_file_of_more_than_max_landmarks_rows_is_refused(tmp_path):
    p = tmp_path / "many.csv"
    p.write_text("name,x,y,z\n" + "".join(f"lm{i},{i},0,0\n" for i in range(100_001)))
    _refused(p, "more than 100,000 landmarks", seconds=30)


@pytest.mark.parametrize("suffix", [".pp", ".fcsv"])
def test_the_row_limit_applies_to_every_format(tmp_path, monkeypatch, suffix):
    names = [f"lm{i}" for i in range(60)]
    p = write_landmarks(tmp_path / f"many{suffix}", names, np.zeros((60, 3)))
    monkeypatch.setenv("SYMFACTOR_MAX_LANDMARKS", "50")
    _refused(p, "more than 50 landmarks")


@pytest.mark.parametrize("suffix", [".csv"])
def test_fifty_thousand_rows_read_correctly(tmp_path, suffix):
    rng = np.random.default_rng(7)
    names = [f"lm{i:05d}" for i in range(50_000)]
    pts = rng.normal(0, 80, (50_000, 3))
    p = write_landmarks(tmp_path / f"big{suffix}", names, pts)
    with within(60):  # minutes before the fix; well under a second after
        lm = read_landmarks(p)
    assert lm.names == tuple(names)
    np.testing.assert_array_equal(lm.points, pts)


def test_duplicates_are_still_found_in_a_long_file(tmp_path):
    p = tmp_path / "dup.csv"
    p.write_text("name,x,y,z\n" + "".join(f"lm{i},0,0,0\n" for i in range(20_000)) + "lm7,1,1,1\n")
    _refused(p, "line 20002")


# ---------------------------------------------------------------------- 9. special files
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_fifo_is_refused_at_once(tmp_path, suffix):
    p = tmp_path / f"pipe{suffix}"
    os.mkfifo(p)
    _refused(p, "named pipe")


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_symlink_to_a_device_is_refused_at_once(tmp_path, device, suffix):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    p = tmp_path / f"dev{suffix}"
    p.symlink_to(device)
    _refused(p, "device")


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_empty_file_folder_and_missing_are_refused(tmp_path, suffix):
    (tmp_path / f"empty{suffix}").write_bytes(b"")
    _refused(tmp_path / f"empty{suffix}", "empty")
    (tmp_path / f"dir{suffix}").mkdir()
    _refused(tmp_path / f"dir{suffix}", "folder")
    _refused(tmp_path / f"missing{suffix}", "does not exist")
    (tmp_path / f"dangling{suffix}").symlink_to(tmp_path / "nowhere")
    _refused(tmp_path / f"dangling{suffix}", "does not exist")


# ---------------------------------------------------------------------- 10. round trips and odd XML
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_names_with_quotes_and_unicode_round_trip(tmp_path, suffix):
    names = ('"quoted"', 'mid"quote', "''", "näsion ‹n›", "鼻尖", "tab\tinside", "#hash" if suffix != ".csv" else "h#sh", "a;b|c")
    pts = np.array([[i, -i * 1e-300, 1e5 + i] for i in range(len(names))], float)
    lm = read_landmarks(write_landmarks(tmp_path / f"q{suffix}", names, pts))
    assert lm.names == names
    np.testing.assert_array_equal(lm.points, pts)


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("name", [" lead", "trail ", "bell\x07", "cr\rname", "surrogate\ud800", "nonchar\uffff"])
def test_names_a_file_cannot_hold_are_refused_when_writing(tmp_path, suffix, name):
    with pytest.raises(LandmarkError) as info:
        write_landmarks(tmp_path / f"n{suffix}", ["ok", name], np.zeros((2, 3)))
    assert str(info.value).startswith(str(tmp_path / f"n{suffix}"))
    assert not (tmp_path / f"n{suffix}").exists()


def test_a_csv_name_starting_with_hash_is_refused_when_writing(tmp_path):
    with pytest.raises(LandmarkError, match="comment"):
        write_landmarks(tmp_path / "h.csv", ["#1"], np.zeros((1, 3)))


def test_pp_entity_expansion_bomb_is_refused(tmp_path):
    ents = '<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {c} "{("&" + p + ";") * 10}">' for p, c in zip("abcdefg", "bcdefgh")
    )
    p = tmp_path / "bomb.pp"
    p.write_text(f'<?xml version="1.0"?><!DOCTYPE l [{ents}]><PickedPoints>'
                 '<point x="1" y="2" z="3" name="&h;"/></PickedPoints>')
    _refused(p, "XML")


def test_landmarks_object_is_unchanged_by_writing(tmp_path):
    names = ["a", "b"]
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    before = pts.copy()
    write_landmarks(tmp_path / "x.fcsv", names, pts)
    assert names == ["a", "b"] and np.array_equal(pts, before)
    lm = Landmarks(("a",), [[1.0, 2.0, 3.0]])
    assert not lm.points.flags.writeable


# ---------------------------------------------------------------------- issue 10: hostile review
def _one_landmark(suffix: str, name: str, x: str = "1") -> str:
    if suffix == ".csv":
        return f"name,x,y,z\n{name},{x},2,3\n"
    if suffix == ".fcsv":
        return FCSV_HEAD + f"1,{x},2,3,0,0,0,1,1,1,0,{name},,\n"
    return (f'<!DOCTYPE PickedPoints>\n<PickedPoints>\n <point x="{x}" y="2" z="3" active="1" '
            f'name="{name}"/>\n</PickedPoints>\n')


@pytest.mark.parametrize("char", ["\x00", "\x01", "\x1b", "\x7f"])
@pytest.mark.parametrize("suffix", [".csv", ".fcsv"])
def test_control_characters_in_names_are_refused_naming_the_line(tmp_path, suffix, char):
    p = tmp_path / f"ctl{suffix}"
    p.write_text(_one_landmark(suffix, f"na{char}me"), encoding="utf-8")
    assert "line " in str(_refused(p, "control"))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_names_over_1000_characters_are_refused_in_every_format(tmp_path, suffix):
    p = tmp_path / f"long{suffix}"
    for n in (1001, 100_000) if suffix != ".pp" else (1001, 200_000):
        p.write_text(_one_landmark(suffix, "n" * n))
        _refused(p, "more than the 1,000")


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_names_of_1000_characters_and_tabs_still_round_trip(tmp_path, suffix):
    for i, name in enumerate(("n" * 1000, "a\tb")):
        p = tmp_path / f"ok{i}{suffix}"
        write_landmarks(p, [name], np.array([[1.0, 2.0, 3.0]]))
        assert read_landmarks(p).names == (name,)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_writing_a_name_over_1000_characters_is_refused(tmp_path, suffix):
    with pytest.raises(LandmarkError, match="1,000"):
        write_landmarks(tmp_path / f"w{suffix}", ["n" * 1001], np.array([[1.0, 2.0, 3.0]]))


@pytest.mark.parametrize("x", ["1_0", "1_0.5", "1e1_0"])
@pytest.mark.parametrize("suffix", SUFFIXES)
def test_coordinates_with_underscores_are_refused(tmp_path, suffix, x):
    p = tmp_path / f"under{suffix}"
    p.write_text(_one_landmark(suffix, "nasion", x))
    _refused(p, "is not a number")
