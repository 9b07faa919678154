"""``--plane`` of ``symfactor build`` and ``symfactor symmetrise`` (issue 13 item 2, CLI part):
the choice reaches the plane fit, is recorded, and the default (robust) is not tilted by a
one-sided deformity where the midpoint fit is."""

from __future__ import annotations

import json

import numpy as np
import pytest

from symfactor_core.cli import main
from symfactor_core.commands.arguments import DEFAULT_PLANE
from symfactor_core.datasets import load_dataset
from symfactor_core.io import write_mesh
from symfactor_core.modelfile import load_model
from symfactor_core.perturb import occipital_flattening
from symfactor_core.synthetic import generate_ict_population, random_rotations


@pytest.fixture(scope="module")
def deformed(tmp_path_factory):
    """Four symmetric ICT heads with a 10 mm right occipital flattening, in known random poses."""
    folder = tmp_path_factory.mktemp("deformed")
    head = load_dataset("ict_head")
    pop = generate_ict_population(4, seed=21, asym_scale=0.0, pose=False)
    rots = random_rotations(4, np.random.default_rng(5), 30.0)
    for k in range(4):
        v = pop.symmetric[k] + occipital_flattening(pop.symmetric[k], head.faces, 10.0, side="right")
        write_mesh(folder / f"h{k}.ply", v @ rots[k].T + [10.0, -20.0, 5.0], head.faces)
    return folder, rots[:, :, 0]          # the true plane normal of each: the rotated x axis


def _angles(normals, truth):
    cos = np.abs(np.sum(np.asarray(normals) * truth, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


def test_symmetrise_plane_choice_reaches_the_fit_and_the_default_is_robust(deformed, tmp_path):
    folder, truth = deformed
    err = {}
    for method in ("midpoints", "robust", None):
        out = tmp_path / str(method)
        argv = ["symmetrise", str(folder), "-q", "-o", str(out)] + ([] if method is None else ["--plane", method])
        assert main(argv) == 0
        used = json.loads((out / "symmetrise.json").read_text())
        assert used["settings"]["plane_method"] == (method or DEFAULT_PLANE)
        err[method] = _angles([m["plane_normal"] for m in used["meshes"]], truth)
    assert DEFAULT_PLANE == "robust"
    np.testing.assert_allclose(err[None], err["robust"], atol=1e-9)
    # the flattening tilts the midpoint plane; the robust plane stays on the true one
    # the flattening tilts the midpoint plane (0.045-0.053 degrees here); the robust plane stays on the true one
    assert np.min(err["midpoints"]) > 0.03
    assert np.max(err["robust"]) < 0.003


def test_build_records_the_plane(deformed, tmp_path, capsys):
    folder, _ = deformed
    out = tmp_path / "m.npz"
    assert main(["build", str(folder), "-q", "--plane", "eq3", "-o", str(out)]) == 0
    assert load_model(out).metadata_["plane_method"] == "eq3"
    with pytest.raises(SystemExit) as exc:
        main(["build", str(folder), "--plane", "sideways", "-o", str(tmp_path / "x.npz")])
    assert exc.value.code == 2
    assert "invalid choice: 'sideways'" in capsys.readouterr().err


def test_render_fits_the_plane_as_symmetrise_does_and_names_it(deformed, tmp_path, capsys):
    """``render --view compare`` and ``symmetrise`` read the same asymmetry for one scan: the same
    default plane fit (--plane, DEFAULT_PLANE), which the caption and the printout name."""
    render = pytest.importorskip("symfactor_app.render")
    from symfactor_app.commands import register

    folder, _ = deformed
    scan = folder / "h0.ply"
    assert main(["symmetrise", str(scan), "-q", "-o", str(tmp_path / "s.ply")]) == 0
    change = json.loads((tmp_path / "s.ply.json").read_text())["meshes"][0]["change_mean_mm"]
    sc = render.view_scene(scan, "compare")
    caption = sc.texts[0][1]
    assert f"symmetry plane: {DEFAULT_PLANE} fit" in caption
    assert f"distance: mean {change:.2f} mm" in caption
    mid = render.view_scene(scan, "compare", plane_method="midpoints")
    assert "symmetry plane: midpoints fit" in mid.texts[0][1]
    assert "symmetry plane: eq3 fit" in render.view_scene(scan, "contour", plane_method="eq3").texts[0][1]
    import argparse

    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    args = sub.choices["render"].parse_args([str(scan), "--view", "compare"])
    assert args.plane == DEFAULT_PLANE
    args = sub.choices["render"].parse_args([str(scan), "--view", "compare", "--plane", "midpoints",
                                             "--size", "64x48", "-o", str(tmp_path / "c.png")])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert str(tmp_path / "c.png") in out and "symmetry plane: midpoints fit (--plane)" in out
