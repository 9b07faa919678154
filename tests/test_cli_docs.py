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


def test_anova_takes_no_symmetrisation_options_the_others_keep_them(capsys):
    """The ANOVA symmetrises nothing: --symmetrisation and --weight would change nothing there."""
    anova = {o for a in _parser_of("anova")._actions for o in a.option_strings}
    assert "--symmetrisation" not in anova and "--weight" not in anova
    assert {"--template", "--pairs", "-q"} <= anova
    for name in ("build", "symmetrise", "evaluate"):
        opts = {o for a in _parser_of(name)._actions for o in a.option_strings}
        assert {"--symmetrisation", "--weight", "-q"} <= opts, name
    with pytest.raises(SystemExit) as exc:
        main(["anova", "scans", "--symmetrisation", "laplacian", "-o", "x.csv"])
    assert exc.value.code == 2 and "unrecognized arguments: --symmetrisation" in capsys.readouterr().err


def test_quiet_help_says_what_it_turns_off(capsys):
    """-q hides the progress bars only (the results asked for are printed); the help says so."""
    for name in ("build", "symmetrise", "evaluate"):
        assert "-q, --quiet no progress bars (the results are still printed)" in _help(capsys, name), name
    assert "the ANOVA draws no progress bars and always prints its table" in _help(capsys, "anova")

