"""The Clinical view in a real window (Xvfb): open an assessment, pick a region, switch maps, export."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6.QtWidgets", reason="PySide6 (or the X libraries Qt needs) is not installed")
pytest.importorskip("pyvistaqt", reason="pyvistaqt is not installed (pip install symfactor[app])")

from PySide6.QtWidgets import QMessageBox  # noqa: E402

from symfactor_app.clinical import MAPS  # noqa: E402
from symfactor_app.qt.main_window import MainWindow  # noqa: E402
from symfactor_core.clinical.assessment import assess  # noqa: E402
from symfactor_core.clinical.patients import deformational_plagiocephaly  # noqa: E402
from symfactor_core.clinical.regions import load_regions  # noqa: E402
from symfactor_core.clinical.report import write_assessment  # noqa: E402

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def folder(tmp_path_factory, head, template):
    reg = load_regions()
    v = template + deformational_plagiocephaly(template, head.faces, reg, 10.0, "right")
    a = assess(v, head.faces, head.topology, template, reg, head.landmarks, head.landmark_names, name="patient")
    return write_assessment(tmp_path_factory.mktemp("assessments"), a)


def test_clinical_view_shows_an_assessment_and_picks_regions(qapp, qtbot, folder, tmp_path, monkeypatch):
    seen: list[str] = []
    monkeypatch.setattr(QMessageBox, "critical", staticmethod(lambda parent, title, text, *a, **k: seen.append(text)))
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    try:
        assert w.open_assessment(folder)
        st = w.state
        assert st.view == "clinical" and w.tabs.tabText(w.tabs.currentIndex()) == "Clinical"
        panel = w.clinical_panel
        assert panel.indices.rowCount() == len(st.clinical.view.index_rows) > 10
        assert "CVAI" in panel.indices.item(0, 0).text()
        # the drawn mesh carries the signed map with a symmetric range
        scene = w.current_scene()
        assert scene.view == "clinical" and scene.meshes[0].clim[0] == -scene.meshes[0].clim[1]
        # a region chosen in the list is outlined and its numbers shown
        row = next(i for i in range(panel.regions.count()) if panel.regions.item(i).text().startswith("occiput"))
        panel.regions.setCurrentRow(row)
        assert st.clinical.region == "occiput" and "L - R +" in panel.region_text.text()
        assert [ln.key for ln in w.current_scene().lines] == ["region"]
        # a click on the head (the picking callback) selects the region under it
        nose = int(np.flatnonzero(load_regions().mask("nose"))[0])
        w.on_scan_picked(st.clinical.view.vertices[nose] + 0.01)
        assert st.clinical.region == "nose" and "nose" in panel.region_text.text()
        # the map chooser: unsigned works, change (no previous visit) is refused with a message
        panel.map.setCurrentIndex(MAPS.index("unsigned"))
        assert st.clinical.map_kind == "unsigned" and w.current_scene().meshes[0].clim[0] == 0.0
        assert not panel.map.model().item(MAPS.index("change")).isEnabled()  # no previous visit: not offered
        assert panel.map.model().item(MAPS.index("unsigned")).isEnabled()
        st.clinical.map_kind = "change"  # asked for anyway (a script): refused with a message
        assert st.clinical.map_kind == "unsigned" and any("no previous visit" in s for s in seen)
        # export: a copy of the folder; a second export into the same place is refused, nothing replaced
        out = w.export_assessment(tmp_path)
        assert out is not None and (out / "report.pdf").is_file()
        before = (out / "indices.csv").read_bytes()
        assert w.export_assessment(tmp_path) is None and any("never written over" in s for s in seen)
        assert (out / "indices.csv").read_bytes() == before
    finally:
        monkeypatch.setattr(QMessageBox, "question", staticmethod(lambda *a, **k: QMessageBox.Discard))
        w.close()


def test_panel_index_table_has_a_percentile_column(qapp, qtbot, folder):
    """Percentiles and z are their own columns (not inside the range text); change only with a previous visit."""
    from symfactor_app.clinical import INDEX_COLUMNS, ClinicalState, ClinicalView
    from symfactor_app.qt.clinical_panel import ClinicalPanel

    view = ClinicalView.from_folder(folder)
    for i, r in enumerate(view.index_rows):  # as a reference gives them: range, percentile, z
        r.update(reference_range=[-1.0 - i, 1.0 + i], percentile=10.0 + 5 * i, z=-1.0 + 0.25 * i)
    st = ClinicalState()
    panel = ClinicalPanel(st)
    qtbot.addWidget(panel)
    st.set_view(view)
    head = [panel.indices.horizontalHeaderItem(j).text() for j in range(panel.indices.columnCount())]
    assert head == list(INDEX_COLUMNS)
    col = {c: j for j, c in enumerate(head)}
    for i in range(len(view.index_rows)):
        assert panel.indices.item(i, col["percentile"]).text() == f"{10.0 + 5 * i:.0f}"
        assert panel.indices.item(i, col["z"]).text() == f"{-1.0 + 0.25 * i:+.1f}"
        rng = panel.indices.item(i, col["reference 95 % range"]).text()
        unit = view.index_rows[i].get("unit")
        assert rng == f"{-1.0 - i:.2f} to {1.0 + i:.2f}" + (f" {unit}" if unit else "") and "pct" not in rng
    assert panel.indices.isColumnHidden(col["change"])  # no previous visit
    view.index_rows[0]["change"] = -0.5
    st.set_view(view)
    assert not panel.indices.isColumnHidden(col["change"]) and panel.indices.item(0, col["change"]).text() == "-0.50"
