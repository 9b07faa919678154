"""The README's Python API example runs as written (with fewer heads, for time)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def test_readme_api_example_runs(tmp_path, monkeypatch):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Python API", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert "generate_ict_population(200, seed=0)" in code and "align_to_model(new, result)" in code
    code = code.replace("generate_ict_population(200, seed=0)", "generate_ict_population(16, seed=0)")
    monkeypatch.chdir(tmp_path)
    env: dict = {}
    exec(compile(code, "README.md (Python API)", "exec"), env)  # noqa: S102 - our own README
    assert env["b_new"].shape == env["b"].shape and (tmp_path / "model.npz").is_file()
    assert env["aligned"].shape == env["new"].shape
