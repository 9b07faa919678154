"""What the commands say about themselves: help texts that follow the code's defaults, flags that
do something, error messages that name the command's flags (not the Python arguments)."""

from __future__ import annotations

import pytest

from symfactor_core.cli import main, make_parser


def _help(capsys, *words: str) -> str:
    with pytest.raises(SystemExit):
        main([*words, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_correspond_help_states_the_schedules_the_code_runs(capsys):
    from symfactor_core.correspondence import DEFAULT_LANDMARK_WEIGHTS, DEFAULT_PRIOR_STIFFNESS, DEFAULT_STIFFNESS

    text = _help(capsys, "correspond")
    csv = [",".join(f"{v:g}" for v in vals) for vals in (DEFAULT_STIFFNESS, DEFAULT_PRIOR_STIFFNESS,
                                                         DEFAULT_LANDMARK_WEIGHTS)]
    assert f"(default {csv[0]};" in text
    assert f"schedule after the model's fit, default {csv[1]}," in text
    assert f"(default {csv[2]};" in text


def _parser_of(name: str):
    parser = make_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sub.choices[name]
