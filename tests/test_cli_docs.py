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


@pytest.fixture(scope="module")
def heads(tmp_path_factory):
    from symfactor_core.io import write_mesh
    from symfactor_core.synthetic import generate_ict_population

    folder = tmp_path_factory.mktemp("heads")
    pop = generate_ict_population(4, seed=5)
    for k in range(4):
        write_mesh(folder / f"h{k}.ply", pop.vertices[k], pop.faces)
    return folder


def test_errors_name_the_flags_not_the_python_arguments(heads, tmp_path, capsys):
    assert main(["anova", str(heads), "--tangent", "orp", "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "--scale" in err and "--tangent none" in err and "scale=True" not in err and "tangent=" not in err
    assert not (tmp_path / "x.csv").exists()
    for flag in ("--n-sym", "--n-asym"):
        for bad in ("-3", "x", "1.5"):
            with pytest.raises(SystemExit) as exc:
                main(["build", str(heads), flag, bad, "-q", "-o", str(tmp_path / "m.npz")])
            err = capsys.readouterr().err
            assert exc.value.code == 2 and f"argument {flag}: expected a whole number of modes >= 0" in err
            assert "n_sym" not in err and "n_asym" not in err
    assert not (tmp_path / "m.npz").exists()


def test_docs_state_the_plane_fits_and_the_permutation_defaults_the_code_has():
    import inspect
    import re
    from pathlib import Path

    from symfactor_core.anova import anova_table
    from symfactor_core.asymmetry import procrustes_anova
    from symfactor_core.commands.arguments import PLANE_CHOICES

    docs = Path(__file__).resolve().parents[1] / "docs"
    arch = " ".join((docs / "architecture.md").read_text(encoding="utf-8").split())
    for fn in ("fit_symmetry_plane(vertices, topology, ", "align_to_symmetry_plane(vertices, topology, upright=False, "):
        listed = re.search(re.escape(fn) + r'method=((?:"\w+"\|?)+)', arch)
        assert listed is not None, fn
        assert set(re.findall(r'"(\w+)"', listed.group(1))) == set(PLANE_CHOICES), fn
    # no line counts that go stale (model.py was listed at 824 lines when it had 1218)
    assert not re.search(r"\| `[\w/]+\.py` \| \d+ \|", arch)
    anova = " ".join((docs / "anova.md").read_text(encoding="utf-8").split())
    assert inspect.signature(anova_table).parameters["permutations"].default == 999
    assert inspect.signature(procrustes_anova).parameters["permutations"].default == 0
    assert "ours 0" not in anova
    assert "`procrustes_anova()` defaults to 0" in anova and "`anova_table()`'s and `symfactor anova --permutations`'s" in anova
    assert "table.settings()" not in anova and "anova.settings()" in anova and "table.settings " in anova
