"""What template morphing returns (§5.1): :class:`MorphResult` and its typed report.

The report classes are frozen dataclasses. For the code written against the former plain-dict
report (``result.report["initialisation"]``, ``report.get("similarity", {})``), each also
answers ``[name]`` and ``get(name, default)`` with its attributes; new code uses the
attributes. :meth:`MorphReport.to_dict` is the JSON layout of ``symfactor correspond``'s
report files (the same fields as before the report was typed, plus ``morph_settings``).

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .settings import MorphSettings

__all__ = ["MorphResult", "MorphReport", "Similarity", "RejectedMatches", "PriorFitReport"]


class _FieldAccess:
    """``obj[name]`` and ``obj.get(name, default)`` for the fields of a report dataclass."""

    def __getitem__(self, name: str) -> Any:
        if name not in {f.name for f in fields(self)}:  # type: ignore[arg-type]
            raise KeyError(name)
        return getattr(self, name)

    def get(self, name: str, default: Any = None) -> Any:
        try:
            return self[name]
        except KeyError:
            return default

    def keys(self) -> list[str]:
        return [f.name for f in fields(self)]  # type: ignore[arg-type]


@dataclass(frozen=True)
class Similarity(_FieldAccess):
    """The initial similarity mapping the template into the scan's frame.

    ``scan ~= scale * template @ rotation.T + translation``.

    Attributes
    ----------
    scale : float
    rotation : (3, 3) float64, proper rotation
    translation : (3,) float64, mm
    """

    scale: float
    rotation: NDArray[np.float64] = field(repr=False)
    translation: NDArray[np.float64] = field(repr=False)


@dataclass(frozen=True)
class RejectedMatches(_FieldAccess):
    """Matches rejected at the last iteration of a stiffness step (template vertex counts).

    Attributes
    ----------
    boundary : int
        Matched to a vertex on the scan's open boundary.
    normal : int
        Normals disagree (and not on the boundary).
    """

    boundary: int
    normal: int


@dataclass(frozen=True)
class PriorFitReport(_FieldAccess):
    """The shape prior's fit to the scan (before the NICP).

    Attributes
    ----------
    coefficients : (k,) float64
        Fitted mode coefficients, in SD.
    median_match_distance : tuple of float
        Median point-to-plane match distance after each iteration, mm, on the scan.
    scale : float
        Scale of the fit relative to the initial similarity (1 for a model in mm).
    n_modes : int
    noise_mm : float
        The ``prior_noise_mm`` used, mm.
    iterations : int
        The ``prior_iterations`` used.
    off_model_rms_mm : float
        Root mean square over the vertices of the off-model field (the smooth displacement
        along the normals that the model could not express, ``prior_field_stiffness``), mm:
        how far this head lies outside the prior. 0 with the field off.
    off_model_max_mm : float
        Its largest absolute value, mm.
    """

    coefficients: NDArray[np.float64] = field(repr=False)
    median_match_distance: tuple[float, ...]
    scale: float
    n_modes: int
    noise_mm: float
    iterations: int
    off_model_rms_mm: float = 0.0
    off_model_max_mm: float = 0.0


@dataclass(frozen=True)
class MorphReport(_FieldAccess):
    """How a morph went.

    Attributes
    ----------
    initialisation : {"landmarks", "axes"}
        Similarity from >= 3 landmarks (refined by a landmark-keeping ICP), or from principal
        axes plus a short ICP.
    similarity : Similarity
        The initial similarity, template -> scan frame.
    iterations : tuple of int
        Iterations run in each stiffness step.
    residuals : tuple of float
        Median match distance after each stiffness step, mm (NaN when every match was rejected).
    rejected : tuple of RejectedMatches
        Rejected matches at the last iteration of each step.
    landmark_error_mm : float or None
        Rms distance of the morphed template landmarks to the scan landmarks, mm (None without
        landmarks).
    median_residual_mm : float
        Median distance of the morphed vertices to the scan surface, mm.
    template_boundary_vertices : int
        Template vertices on an open boundary of the template.
    seconds : float
        Wall time of the morph, s.
    settings : MorphSettings
        The settings used (every default resolved).
    shape_prior : PriorFitReport or None
        The shape prior's fit, None without a prior.
    """

    initialisation: str
    similarity: Similarity
    iterations: tuple[int, ...]
    residuals: tuple[float, ...]
    rejected: tuple[RejectedMatches, ...]
    landmark_error_mm: float | None
    median_residual_mm: float
    template_boundary_vertices: int
    seconds: float
    settings: MorphSettings = field(repr=False)
    shape_prior: PriorFitReport | None = None

    def to_dict(self) -> dict[str, Any]:
        """The report as a dict of plain values and arrays (pass it through ``_json.jsonable``).

        The layout of the report files written so far: the settings that were reported before
        (``stiffness``, ``landmark_weights``, ``symmetric``) at the top level, and every
        setting used under ``morph_settings``.
        """
        s = self.settings
        return {
            "initialisation": self.initialisation,
            "similarity": asdict(self.similarity),
            "iterations": list(self.iterations),
            "residuals": list(self.residuals),
            "rejected": [asdict(r) for r in self.rejected],
            "landmark_error_mm": self.landmark_error_mm,
            "median_residual_mm": self.median_residual_mm,
            "template_boundary_vertices": self.template_boundary_vertices,
            "seconds": self.seconds,
            "stiffness": list(s.stiffness),
            "landmark_weights": list(s.landmark_weights),
            "symmetric": s.symmetric,
            "shape_prior": None if self.shape_prior is None else asdict(self.shape_prior),
            "morph_settings": s.to_dict(),
        }


@dataclass(frozen=True)
class MorphResult:
    """Output of :func:`~symfactor_core.correspondence.morph_template`.

    Attributes
    ----------
    vertices : (N, 3) float64
        The morphed template in the scan's frame, mm; same topology as the template.
    residual : (N,) float64
        Distance of each morphed vertex to the scan surface, mm.
    report : MorphReport
    """

    vertices: NDArray[np.float64] = field(repr=False)
    residual: NDArray[np.float64] = field(repr=False)
    report: MorphReport = field(repr=False)

    @property
    def median_residual(self) -> float:
        """Median of :attr:`residual`, mm."""
        return float(np.median(self.residual))
