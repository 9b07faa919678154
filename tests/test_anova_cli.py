"""``symfactor anova`` (issue 13 item 1, CLI): replicates from a CSV or ids, the table in three
conventions, atomic outputs, and clinician-readable refusals."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from symfactor_core import asymmetry as asy
from symfactor_core.anova import anova_table, read_replicate_table, replicate_design
from symfactor_core.cli import main
from symfactor_core.commands import anova as anova_command
from symfactor_core.errors import FittingError, MeshInputError
from symfactor_core.io import write_mesh
from symfactor_core.synthetic import generate_makehuman_population

#: Measurement error of the replicate scans, mm per coordinate.
NOISE = 0.3


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """6 individuals scanned twice (iid N(0, 0.3^2) mm per coordinate between scans), posed."""
    folder = tmp_path_factory.mktemp("anova")
    pop = generate_makehuman_population(6, seed=4)
    rng = np.random.default_rng(1)
    lines = ["subject,individual,replicate"]
    meshes = []
    for k in range(6):
        for r in (1, 2):
            v = pop.vertices[k] + rng.normal(0, NOISE, pop.vertices[k].shape)
            write_mesh(folder / f"p{k}_scan{r}.ply", v, pop.faces)
            lines.append(f"p{k}_scan{r}.ply,patient {k},visit {r}")
            meshes.append(v)
    table = folder / "replicates.csv"
    table.write_text("\n".join(lines) + "\n")
    return folder, table, pop


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_anova_command_with_replicates_recovers_the_measurement_error(scans, tmp_path, capsys):
    folder, table, pop = scans
    out = tmp_path / "anova.csv"
    assert main(["anova", str(folder), "--replicates", str(table), "--permutations", "49", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "6 individuals x 2 replicates" in text and "49 permutations" in text
    rows = _rows(out)
    assert [r["convention"] for r in rows] == ["exact"] * 4 + ["morpho"] * 4 + ["geomorph"] * 4
    err = {r["convention"]: r for r in rows if r["effect"] == "error"}
    # PLY stores float32 (~3e-6 mm), far below the 0.09 mm^2 planted; the GPA absorbs a little of it
    assert float(err["exact"]["MS"]) == pytest.approx(NOISE ** 2, rel=0.1)
    fa = next(r for r in rows if r["convention"] == "exact" and r["effect"] == "individual x side")
    assert float(fa["F"]) > 10 and float(fa["p_perm"]) == pytest.approx(1 / 50)   # FA far above the error
    assert all(r["permutations"] == "49" for r in rows)
    # geomorph: twice the SS over observation df; its p_perm the same as ours
    ex = {r["effect"]: r for r in rows if r["convention"] == "exact"}
    gm = {r["effect"]: r for r in rows if r["convention"] == "geomorph"}
    for e in ex:
        assert float(gm[e]["SS"]) == pytest.approx(2 * float(ex[e]["SS"]), rel=1e-12)
        assert gm[e]["p_perm"] == ex[e]["p_perm"]
    assert gm["individual"]["df"] == "5" and gm["error"]["df"] == "12"


def test_ids_give_the_same_table_and_json_states_the_design(scans, tmp_path):
    folder, table, _ = scans
    a, b = tmp_path / "a.csv", tmp_path / "b.json"
    files = sorted(folder.glob("*.ply"))
    ids = [f.name.split("_")[0] for f in files]
    assert main(["anova", str(folder), "--replicates", str(table), "--permutations", "0", "-o", str(a)]) == 0
    assert main(["anova", *map(str, files), "--individuals", *ids, "--permutations", "0", "-o", str(b)]) == 0
    doc = json.loads(b.read_text())
    ra = _rows(a)
    assert len(doc["rows"]) == len(ra)
    for x, y in zip(ra, doc["rows"]):
        assert float(x["SS"]) == pytest.approx(y["SS"], rel=1e-12) and int(x["df"]) == y["df"]
        assert x["p_perm"] == "" and y["p_perm"] is None
    assert doc["settings"]["n_permutations"] == 0 and doc["settings"]["n_replicates"] == 2
    assert doc["design"][0] == {"mesh": files[0].name, "individual": "p0", "replicate": "1"}


def test_scaled_rows_are_in_the_peers_units(scans):
    """With --scale the morpho rows are Procrustes units: ours / CS^2, geomorph twice that."""
    folder, table, pop = scans
    shapes = pop.vertices
    t = anova_table(shapes, pop.topology, None, scale=True, tangent="orp", permutations=0)
    cs2 = t.tables["exact"].centroid_size ** 2
    rows = t.rows()
    ex = {r["effect"]: r for r in rows if r["convention"] == "exact"}
    mo = {r["effect"]: r for r in rows if r["convention"] == "morpho"}
    gm = {r["effect"]: r for r in rows if r["convention"] == "geomorph"}
    assert "error" not in ex                     # no replicates: no error row, no F for individual x side
    assert np.isnan(ex["individual x side"]["F"])
    for e in ex:
        assert mo[e]["SS"] == pytest.approx(ex[e]["SS"] / cs2, rel=1e-12)
        assert gm[e]["SS"] == pytest.approx(2 * ex[e]["SS"] / cs2, rel=1e-12)
    assert mo["side"]["units"].startswith("Procrustes")
    # and the exact rows are procrustes_anova's
    ref = asy.procrustes_anova(asy.object_symmetry(shapes, pop.topology, scale=True, tangent="orp"), pop.topology)
    assert ex["individual"]["SS"] == pytest.approx(ref.row("individual").ss, rel=1e-12)


def test_bad_designs_are_refused_with_reasons(scans, tmp_path, capsys):
    folder, table, _ = scans
    out = tmp_path / "x.csv"
    lines = table.read_text().splitlines()
    cases = {
        "missing": ("\n".join(lines[:-1]), "no line for 1 mesh"),
        "extra": ("\n".join(lines + ["ghost.ply,patient 9,visit 1"]), "not among the meshes"),
        "twice": ("\n".join(lines[:2] + [lines[1].replace("scan1", "scan2")] + lines[3:]), "replicate 'visit 1' twice"),
        "header": ("\n".join(["mesh,person"] + lines[1:]), "header"),
    }
    for name, (text, msg) in cases.items():
        bad = tmp_path / f"{name}.csv"
        bad.write_text(text + "\n")
        assert main(["anova", str(folder), "--replicates", str(bad), "-o", str(out)]) == 2, name
        assert msg in capsys.readouterr().err, name
        assert not out.exists()
    # unbalanced ids; ids that do not match the mesh count; an output over an input
    files = sorted(folder.glob("*.ply"))
    assert main(["anova", *map(str, files[:3]), "--individuals", "a", "a", "b", "-o", str(out)]) == 2
    assert "same number of replicates" in capsys.readouterr().err
    assert main(["anova", *map(str, files[:3]), "--individuals", "a", "b", "-o", str(out)]) == 2
    assert "2 ids for 3 meshes" in capsys.readouterr().err
    assert main(["anova", str(folder), "-o", str(table.with_suffix(".txt"))]) == 2
    assert ".csv or .json" in capsys.readouterr().err
    assert not out.exists()


def test_existing_output_is_kept(scans, tmp_path, capsys):
    folder, table, _ = scans
    out = tmp_path / "keep.json"
    out.write_text("mine")
    assert main(["anova", str(folder), "--permutations", "0", "-o", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err and out.read_text() == "mine"


def test_design_helpers():
    d = replicate_design(["a", "b", "a", "b"])
    assert d.replicates == ("1", "1", "2", "2") and d.n_replicates == 2
    with pytest.raises(FittingError, match="at least two individuals"):
        replicate_design(["a", "a"])
    with pytest.raises(FittingError, match="2 replicate ids were given for 4 meshes"):
        replicate_design(["a", "b", "a", "b"], ["1", "2"])


def test_read_replicate_table_columns_in_any_order(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("# scans of the study\nreplicate,subject,individual\n1,s1.ply,A\n2,s2,A\n")
    assert read_replicate_table(p) == {"s1.ply": ("A", "1"), "s2": ("A", "2")}
    p.write_text("subject,individual,replicate\ns1,A,\n")
    with pytest.raises(MeshInputError, match="empty cell"):
        read_replicate_table(p)


def test_a_dataset_store_carries_the_design(scans, tmp_path):
    """``individual`` and ``replicate`` columns given to ``dataset create --metadata`` are the
    ANOVA's design: the store gives the same table as the files with ``--replicates``."""
    folder, table, _ = scans
    meta = tmp_path / "meta.csv"
    meta.write_text(table.read_text().replace(".ply,", ","))  # subject ids are the file stems
    store = tmp_path / "scans.zarr"
    assert main(["dataset", "create", str(store), str(folder), "--metadata", str(meta)]) == 0
    a, b = tmp_path / "files.csv", tmp_path / "store.csv"
    assert main(["anova", str(folder), "--replicates", str(table), "--permutations", "0", "-o", str(a)]) == 0
    assert main(["anova", str(store), "--permutations", "0", "-o", str(b)]) == 0
    ra, rb = _rows(a), _rows(b)
    assert [r["effect"] for r in rb] == [r["effect"] for r in ra] and any(r["effect"] == "error" for r in rb)
    for x, y in zip(ra, rb):
        assert x["df"] == y["df"]
        # the store holds float32 vertices, as the PLY files do
        assert float(y["SS"]) == pytest.approx(float(x["SS"]), rel=1e-6)
    # a replicate column without an individual column is refused, not ignored
    bad = tmp_path / "bad.csv"
    bad.write_text("subject,replicate\n" + "".join(f"p{k}_scan{r},{r}\n" for k in range(6) for r in (1, 2)))
    store2 = tmp_path / "bad.zarr"
    assert main(["dataset", "create", str(store2), str(folder), "--metadata", str(bad)]) == 0
    with pytest.raises(MeshInputError, match="no 'individual' column"):
        anova_command.store_design([str(store2)], [f"p{k}_scan{r}" for k in range(6) for r in (1, 2)])


def test_bare_string_designs_fractional_permutations_and_ragged_meshes_are_refused(scans):
    """replicate_design("aabb") read 4 ids; permutations=2.5 ran 2; a ragged list raised numpy's
    "inhomogeneous shape" ValueError."""
    _, _, pop = scans
    with pytest.raises(FittingError, match="not one string"):
        replicate_design("aabb")
    with pytest.raises(FittingError, match="not one string"):
        replicate_design(["a", "a", "b", "b"], "1212")
    for bad in (2.5, -1, True, "9"):
        with pytest.raises(FittingError, match="whole number >= 0"):
            anova_table(pop.vertices[:4], pop.topology, permutations=bad)
    with pytest.raises(FittingError, match="whole number >= 0"):
        asy.procrustes_anova(asy.object_symmetry(pop.vertices[:4], pop.topology), pop.topology, permutations=2.5)
    ragged = [pop.vertices[0], pop.vertices[1][:-1], pop.vertices[2]]
    with pytest.raises(MeshInputError, match="mesh 1 is"):
        anova_table(ragged, pop.topology, permutations=0)
    with pytest.raises(MeshInputError, match="mesh 1 is"):
        asy.object_symmetry(ragged, pop.topology)
    assert anova_table(pop.vertices[:4], pop.topology, permutations=3.0).tables["exact"].n_permutations == 3
