"""Landmark files: CSV, MeshLab .pp and Slicer .fcsv round-trips and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.errors import LandmarkError
from symfactor_core.landmarks import Landmarks, match_landmarks, read_landmarks, write_landmarks


@pytest.fixture
def some_landmarks(rng):
    names = tuple(f"lm{i:02d}" for i in range(68))
    # awkward floats (many digits, negative, large) must survive exactly
    pts = rng.normal(0.0, 80.0, size=(68, 3)) + rng.uniform(-1e-9, 1e-9, size=(68, 3))
    return names, pts


@pytest.mark.parametrize("suffix", [".csv", ".pp", ".fcsv"])
def test_round_trip_is_exact(tmp_path, some_landmarks, suffix):
    names, pts = some_landmarks
    path = write_landmarks(tmp_path / f"scan{suffix}", names, pts, mesh_name="scan.ply")
    lm = read_landmarks(path)
    assert lm.names == names
    np.testing.assert_array_equal(lm.points, pts)  # bit-exact, not just close
    assert lm.path == path
    # and a Landmarks object writes the same file again
    again = write_landmarks(tmp_path / f"again{suffix}", lm)
    np.testing.assert_array_equal(read_landmarks(again).points, pts)


def test_names_with_xml_characters_round_trip_in_pp(tmp_path):
    names = ("nasion <n>", 'tip "t"', "a&b")
    pts = np.arange(9.0).reshape(3, 3)
    lm = read_landmarks(write_landmarks(tmp_path / "x.pp", names, pts))
    assert lm.names == names


def test_csv_matches_the_shipped_data_format(tmp_path):
    (tmp_path / "s.csv").write_text("name,x,y,z\nlm00,1.5,-2,3e1\n# a comment\n\nlm01, 4 ,5,6\n")
    lm = read_landmarks(tmp_path / "s.csv")
    assert lm.names == ("lm00", "lm01")
    np.testing.assert_array_equal(lm.points, [[1.5, -2.0, 30.0], [4.0, 5.0, 6.0]])


def test_fcsv_in_ras_is_converted_to_lps(tmp_path):
    # Slicer writes RAS (or no coordinate system before 4.11); mesh files are LPS: x, y flip
    text = (
        "# Markups fiducial file version = 4.10\n# CoordinateSystem = 0\n"
        "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
        "vtkMRMLMarkupsFiducialNode_0,10,20,30,0,0,0,1,1,1,0,nasion,,vtkMRMLModelNode4\n"
    )
    (tmp_path / "a.fcsv").write_text(text)
    lm = read_landmarks(tmp_path / "a.fcsv")
    assert lm.names == ("nasion",)
    np.testing.assert_array_equal(lm.points, [[-10.0, -20.0, 30.0]])
    (tmp_path / "b.fcsv").write_text(text.replace("= 0", "= LPS"))
    np.testing.assert_array_equal(read_landmarks(tmp_path / "b.fcsv").points, [[10.0, 20.0, 30.0]])


@pytest.mark.parametrize(
    "name, text, expect",
    [
        ("bad_header.csv", "label,x,y,z\nlm00,1,2,3\n", "line 1"),
        ("not_number.csv", "name,x,y,z\nlm00,1,2,3\nlm01,1,two,3\n", "line 3"),
        ("short_row.csv", "name,x,y,z\nlm00,1,2\n", "line 2"),
        ("duplicate.csv", "name,x,y,z\nlm00,1,2,3\nlm00,4,5,6\n", "appears twice"),
        ("nan.csv", "name,x,y,z\nlm00,nan,2,3\n", "line 2"),
        ("empty.csv", "", "empty"),
        ("header_only.csv", "name,x,y,z\n", "no landmarks"),
        ("broken.pp", "<PickedPoints>\n <point x='1' y='2' z='3' name='a'/>\n <point x=\n", "line 3"),
        ("no_z.pp", "<PickedPoints>\n <point x='1' y='2' name='a'/>\n</PickedPoints>\n", "line 2"),
        ("bad_number.pp", "<PickedPoints>\n\n <point x='1' y='2' z='q' name='a'/>\n</PickedPoints>\n", "line 3"),
        ("wrong_root.pp", "<Other>\n</Other>\n", "PickedPoints"),
        ("bad_cs.fcsv", "# CoordinateSystem = XYZ\n1,1,2,3,0,0,0,1,1,1,0,a,,\n", "line 1"),
        ("short.fcsv", "# CoordinateSystem = LPS\n1,1,2\n", "line 2"),
        ("no_label.fcsv", "# CoordinateSystem = LPS\n1,1,2,3,0,0,0,1,1,1,0,,,\n", "line 2"),
    ],
)
def test_bad_files_name_the_file_and_line(tmp_path, name, text, expect):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(LandmarkError) as info:
        read_landmarks(path)
    msg = str(info.value)
    assert str(path) in msg
    assert expect in msg


def test_binary_missing_and_unknown_files(tmp_path):
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00garbage\x80")
    with pytest.raises(LandmarkError, match="bin.csv.*not a text file"):
        read_landmarks(tmp_path / "bin.csv")
    with pytest.raises(LandmarkError, match="does not exist"):
        read_landmarks(tmp_path / "missing.pp")
    with pytest.raises(LandmarkError, match="unknown landmark file type"):
        read_landmarks(tmp_path / "x.json")
    with pytest.raises(LandmarkError, match="unknown landmark file type"):
        write_landmarks(tmp_path / "x.txt", ["a"], [[0, 0, 0]])


def test_write_rejects_bad_names_and_points(tmp_path):
    with pytest.raises(LandmarkError, match="appears twice"):
        write_landmarks(tmp_path / "a.csv", ["a", "a"], np.zeros((2, 3)))
    with pytest.raises(LandmarkError, match="comma"):
        write_landmarks(tmp_path / "a.csv", ["a,b"], np.zeros((1, 3)))
    with pytest.raises(LandmarkError, match=r"\(L, 3\)"):
        write_landmarks(tmp_path / "a.csv", ["a"], np.zeros((1, 2)))
    with pytest.raises(LandmarkError, match="NaN"):
        write_landmarks(tmp_path / "a.csv", ["a"], [[np.nan, 0, 0]])
    assert not (tmp_path / "a.csv").exists()  # nothing half-written


def test_write_never_leaves_a_partial_file(tmp_path):
    path = write_landmarks(tmp_path / "a.csv", ["a"], [[1.0, 2.0, 3.0]])
    with pytest.raises(LandmarkError):
        write_landmarks(path, ["b", "b"], np.zeros((2, 3)))
    assert read_landmarks(path).names == ("a",)  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]  # no temporary files


def test_match_landmarks_by_name():
    lm = Landmarks(("lm03", "extra", "lm01", "lm02"), np.arange(12.0).reshape(4, 3))
    idx, pts, unknown = match_landmarks(["lm01", "lm02", "lm03"], [10, 20, 30], lm)
    np.testing.assert_array_equal(idx, [30, 10, 20])
    np.testing.assert_array_equal(pts, [[0, 1, 2], [6, 7, 8], [9, 10, 11]])
    assert unknown == ("extra",)
    with pytest.raises(LandmarkError, match="only 1 of the 4"):
        match_landmarks(["lm01", "zz", "yy"], [1, 2, 3], lm)
