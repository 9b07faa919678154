"""The SYMFACTOR_* limit variables: good values apply, bad ones are our own error (issue 10)."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.errors import MeshInputError, SymfactorError
from symfactor_core.io import read_mesh, write_mesh
from symfactor_core.limits import CEILINGS, LimitError, limit


@pytest.mark.parametrize("name", sorted(CEILINGS))
@pytest.mark.parametrize("text", ["abc", "nan", "inf", "-5", "0", "1_000", "0x10", "1e999"])
def test_invalid_value_is_refused_naming_the_variable(monkeypatch, name, text):
    monkeypatch.setenv(f"SYMFACTOR_{name}", text)
    with pytest.raises(LimitError, match=f"SYMFACTOR_{name} must be") as e:
        limit(name)
    assert isinstance(e.value, SymfactorError) and isinstance(e.value, MeshInputError)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name", ["MAX_VERTICES", "MAX_FACES", "MAX_LANDMARKS", "MAX_FILE_BYTES"])
def test_count_limits_must_be_whole(monkeypatch, name):
    monkeypatch.setenv(f"SYMFACTOR_{name}", "1.5")
    with pytest.raises(LimitError, match="whole number"):
        limit(name)


@pytest.mark.parametrize("name", sorted(CEILINGS))
def test_values_beyond_the_ceiling_are_refused(monkeypatch, name):
    monkeypatch.setenv(f"SYMFACTOR_{name}", repr(float(CEILINGS[name]) * 10))
    with pytest.raises(LimitError, match="ceiling"):
        limit(name)
    monkeypatch.setenv(f"SYMFACTOR_{name}", "1e300")
    with pytest.raises(LimitError, match="ceiling"):
        limit(name)


@pytest.mark.parametrize("name", sorted(CEILINGS))
def test_the_ceiling_itself_and_small_values_apply(monkeypatch, name):
    monkeypatch.setenv(f"SYMFACTOR_{name}", str(CEILINGS[name]))
    assert limit(name) == CEILINGS[name]
    monkeypatch.setenv(f"SYMFACTOR_{name}", " 5e2 ")
    assert limit(name) == 500
    assert type(limit(name)) is type(CEILINGS[name])


def test_unset_or_empty_gives_the_default(monkeypatch):
    monkeypatch.delenv("SYMFACTOR_MAX_VERTICES", raising=False)
    assert limit("MAX_VERTICES") == 20_000_000
    monkeypatch.setenv("SYMFACTOR_MAX_VERTICES", "")
    assert limit("MAX_VERTICES") == 20_000_000


def test_a_huge_coordinate_limit_cannot_let_a_1e200_mesh_through(monkeypatch, tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float) * 1e200
    p = tmp_path / "huge.obj"
    p.write_text("".join(f"v {a!r} {b!r} {c!r}\n" for a, b, c in v.tolist()) + "f 1 2 3\n")
    monkeypatch.setenv("SYMFACTOR_MAX_COORDINATE_MM", "1e300")
    with pytest.raises(LimitError, match="SYMFACTOR_MAX_COORDINATE_MM"):
        read_mesh(p)
    monkeypatch.setenv("SYMFACTOR_MAX_COORDINATE_MM", "1e9")
    with pytest.raises(MeshInputError, match=r"^" + str(p).replace("\\", "\\\\") + ".*larger in magnitude"):
        read_mesh(p)


def test_a_lowered_limit_applies_to_the_readers(monkeypatch, tmp_path):
    p = tmp_path / "tri.ply"
    write_mesh(p, np.eye(3), np.array([[0, 1, 2]]))
    monkeypatch.setenv("SYMFACTOR_MAX_VERTICES", "2")
    with pytest.raises(MeshInputError, match="more than the 2"):
        read_mesh(p)
