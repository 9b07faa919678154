"""The Clinical panel: one assessment's summary, indices, regions and maps (binds to ClinicalState).

What it shows is computed by the core (``symfactor_core.clinical``), the same as ``symfactor
assess`` writes: the panel only binds to :class:`symfactor_app.clinical.ClinicalState`. Clicking a
region in the list, or on the head in the 3D view (the main window calls
:meth:`ClinicalState.pick_vertex`), shows its numbers and outlines it.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QPushButton,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from ..clinical import INDEX_COLUMNS, MAP_LABELS, MAPS, ClinicalState, index_table_rows
from .panels import _Bound

__all__ = ["ClinicalPanel", "index_table_rows"]

#: Widest the index table's name column gets, pixels.
INDEX_NAME_WIDTH_PX = 170


class ClinicalPanel(_Bound):
    """Buttons (assess a scan, open an assessment, export), map chooser, summary, indices, regions."""

    assess_requested = Signal()
    open_requested = Signal()
    export_requested = Signal()

    def __init__(self, state: ClinicalState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)  # type: ignore[arg-type]  # _Bound only keeps the state
        lay = QVBoxLayout(self)
        buttons = QHBoxLayout()
        self.assess_button = QPushButton("Assess scan…")
        self.open_button = QPushButton("Open assessment…")
        self.export_button = QPushButton("Export CSV + PDF…")
        for b in (self.assess_button, self.open_button, self.export_button):
            buttons.addWidget(b)
        lay.addLayout(buttons)
        self.map = QComboBox()
        self.map.addItems([MAP_LABELS[k] for k in MAPS])
        lay.addWidget(self.map)
        self.summary = QLabel("No assessment: assess a raw scan, or open a folder written by symfactor assess.")
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        self.indices = QTableWidget(0, len(INDEX_COLUMNS))
        self.indices.setHorizontalHeaderLabels(list(INDEX_COLUMNS))
        self.indices.verticalHeader().setVisible(False)
        lay.addWidget(self.indices, 2)
        self.regions = QListWidget()
        lay.addWidget(self.regions, 1)
        self.region_text = QLabel("")
        self.region_text.setWordWrap(True)
        lay.addWidget(self.region_text)

        self.assess_button.clicked.connect(self.assess_requested)
        self.open_button.clicked.connect(self.open_requested)
        self.export_button.clicked.connect(self.export_requested)
        self.map.currentIndexChanged.connect(lambda i: setattr(self.state, "map_kind", MAPS[i]))
        self.regions.currentTextChanged.connect(self._region_chosen)
        self._on(state.events.view, self._sync_view)
        self._on(state.events.map_kind, self._sync_map)
        self._on(state.events.region, self._sync_region)
        self._sync_view()

    def _region_chosen(self, text: str) -> None:
        if text and self.state.view is not None:
            self.state.region = text.split("  ")[0]

    def _sync_view(self, *_: object) -> None:
        v = self.state.view
        self.export_button.setEnabled(v is not None)
        old = self.regions.blockSignals(True)
        self.regions.clear()
        if v is None:
            self.indices.setRowCount(0)
            self.regions.blockSignals(old)
            return
        self.summary.setText("\n".join([f"{v.name}", *v.summary, f"Reference: {v.reference or 'none'}"]))
        rows = index_table_rows(v.index_rows, followup=True)
        has_change = any(r.get("change") is not None for r in v.index_rows)
        numbers = {INDEX_COLUMNS.index(c) for c in ("change", "percentile", "z")}
        self.indices.setRowCount(len(rows))
        for i, row in enumerate(rows):
            for j, text in enumerate(row):
                item = QTableWidgetItem(text)
                if j in numbers:  # right-aligned, each in its own column
                    item.setTextAlignment(Qt.AlignRight | Qt.AlignVCenter)
                item.setToolTip(text if j != 1 or v.index_rows[i].get("value") is not None
                                else str(v.index_rows[i].get("reason", "")))
                self.indices.setItem(i, j, item)
        self.indices.setColumnHidden(INDEX_COLUMNS.index("change"), not has_change)
        self.indices.resizeColumnsToContents()
        # the index names elided (the tooltip has them whole), so the class is in sight without scrolling
        self.indices.setColumnWidth(0, min(self.indices.columnWidth(0), INDEX_NAME_WIDTH_PX))
        self.indices.horizontalScrollBar().setValue(0)  # a new assessment opens at its index names
        for r in v.region_rows:
            lr = r.get("left_minus_right_mm")
            tail = f"  L - R {lr:+.2f} mm" if r.get("computable", True) and lr is not None else "  not computable"
            self.regions.addItem(f"{r['region']}{tail}")
        self.regions.blockSignals(old)
        self._sync_map()

    def _sync_map(self, *_: object) -> None:
        old = self.map.blockSignals(True)
        available = self.state.available_maps()
        model = self.map.model()
        for i, kind in enumerate(MAPS):  # a map the assessment lacks (z, change) cannot be chosen
            item = model.item(i) if hasattr(model, "item") else None
            if item is not None:
                item.setEnabled(kind in available)
        self.map.setCurrentIndex(MAPS.index(self.state.map_kind))
        self.map.blockSignals(old)

    def _sync_region(self, *_: object) -> None:
        v, name = self.state.view, self.state.region
        self.region_text.setText("" if v is None or name is None else v.region_text(name))
        if v is None or name is None:
            return
        for i in range(self.regions.count()):
            if self.regions.item(i).text().split("  ")[0] == name:
                old = self.regions.blockSignals(True)
                self.regions.setCurrentRow(i)
                self.regions.scrollToItem(self.regions.item(i))  # the chosen row in sight
                self.regions.blockSignals(old)
                break
