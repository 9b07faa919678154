"""Settings of template morphing (§5.1): the defaults, measured, and :class:`MorphSettings`.

The defaults are resolved here once: :class:`MorphSettings` holds the values a morph uses,
``MorphSettings()`` is the measured default, and ``to_dict()`` is what a report file records.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..errors import MeshInputError

__all__ = [
    "MorphSettings",
    "DEFAULT_STIFFNESS",
    "DEFAULT_LANDMARK_WEIGHTS",
    "DEFAULT_BENDING_WEIGHT",
    "DEFAULT_ASYM_STIFFNESS",
    "DEFAULT_PRIOR_NOISE_MM",
    "DEFAULT_ASYM_RIDGE",
    "DEFAULT_PRIOR_FIELD_STIFFNESS",
    "DEFAULT_PRIOR_STIFFNESS",
    "DEFAULT_PRIOR_ITERATIONS",
    "DEFAULT_PRIOR_FIELD_FLOOR_MM",
    "DEFAULT_PRIOR_FIELD_TEST_ITERATIONS",
    "DEFAULT_PRIOR_FIELD_TOLERANCE",
    "MAX_SCALE_RATIO",
    "REGULARISERS",
    "default_landmark_weights",
]

#: Stiffness schedule of the optimal-step NICP (menpo3d / LSFM defaults). Measured and not
#: kept: two stiffer steps in front (200, 100, ...; or 1000, 300, 100, ...) gained 0.25 mm
#: p95 on one of four 100k-vertex ``ict_head`` scans and lost 0.04-0.12 mm on the other three;
#: going on to 0.1, 0.05 or capping at 100 iterations a step did not help either.
DEFAULT_STIFFNESS = (50.0, 20.0, 5.0, 2.0, 0.8, 0.5, 0.35, 0.2)
#: Landmark weight of each stiffness step. Four times menpo3d's / LSFM's (5, 2, 0.5, 0, ...)
#: in the stiff steps: with 68 landmarks on an 11k-vertex template, beta = 5 gives the
#: landmarks 68 * 25 = 1.7k of weight against ~11k of matches, too little to hold the face's
#: features in place while the template is stiff, and what slides then is not undone later.
#: Measured on four 100k-vertex ``ict_head`` scans (bench/bench_correspondence.py, bending
#: weight 10 and antisymmetric stiffness 10 in both): median correspondence error 1.37 -> 1.05 mm,
#: p95 4.65 -> 4.27 mm with exact landmarks, and 1.44 -> 1.30 mm, p95 4.61 -> 4.26 mm with
#: landmarks clicked with 1.5 mm SD noise per axis, so the gain is not bought by trusting
#: the landmarks more than they deserve: the landmark term is off from the fourth step on
#: (stiffness 2), so their noise does not end in the fit. Keeping a weight to the end
#: (20, 10, 5, 2, 1, 0.5, 0.5, 0.5) was better with exact landmarks (median 0.93 mm) and
#: worse with noisy ones (1.41 mm).
DEFAULT_LANDMARK_WEIGHTS = (20.0, 10.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: Weight ``c`` of the bending term (see :func:`~symfactor_core.correspondence.morph_template`).
#: On the four scans, median / p95 error 0.93 / 4.33 mm with 3, 0.96 / 4.28 with 5, 1.01 / 4.24
#: with 10 (the previous default), 1.10 / 4.22 with 30; the surface distance grows with it
#: (0.044 .. 0.063 mm).
DEFAULT_BENDING_WEIGHT = 5.0
#: Stiffness factor of the antisymmetric part of the displacement (``symmetric=True``): its
#: bending costs ``asym_stiffness^2`` times the symmetric part's. This penalises *rough*
#: antisymmetric displacement (partners drifting apart, noise, one-sided landmark errors) but
#: not smooth real asymmetry. Chosen with the asymmetry a clinician reads, not only the
#: position error (issue 16; ``bench/bench_asymmetry.py``, 60k-vertex scans, landmarks with
#: 1.5 mm noise, mean asymmetry bias on 0 mm heads / the 10 mm flattening, 3 scans each):
#: stiffness 3 with the previous ridge 0.02 -6.3 / -12.2 % (it under-read); with no ridge,
#: stiffness 2 +18.1 / +9.1 %, 3 +12.4 / +3.0 %, 5 +7.1 / -1.7 %, 10 +0.9 / -5.1 %. Off the
#: model the new default over-reads (+24 % at 5 mm, +36 % at 10 mm; the old one -4 and -36 %):
#: BENCHMARKS.md, docs/correspondence.md. Plain NICP (``symmetric=False``) over-read by +22 %
#: at 0 mm and +15 % on the flattening (2 scans): sliding that is not mirror-consistent reads
#: as asymmetry.
DEFAULT_ASYM_STIFFNESS = 5.0
#: Ridge on the antisymmetric part of the displacement, relative to a match's weight. Not 0.02
#: any more: a ridge shrinks *all* antisymmetric displacement, smooth real asymmetry included,
#: and it was what made the previous default under-report (see above).
DEFAULT_ASYM_RIDGE = 0.0
#: Stiffness of the off-model field of a shape prior's fit (0 turns the field off): a smooth
#: displacement along the normals for what the prior cannot express, solved jointly with the
#: model's coefficients (``shape_prior.fit_prior``). With the field alternating with the model,
#: 5 was chosen (on scans 5 mm off the model it took the prior's fit from median 1.75 / 2.68 mm
#: to 1.19 / 1.57 mm; 1 and 2 were looser and worse). Solved jointly, a looser field is better:
#: on three scans 5 mm off the model (bench/bench_asymmetry.py, seed 4242) stiffness 2 gave
#: median 0.80 mm, p95 2.56 mm, asymmetry error p95 0.76 mm, mean asymmetry bias -0.3 %;
#: 5 gave 0.97 / 3.00 / 1.04 mm, +3.1 %; the alternation with 5 had given 1.36 / 3.91 / 1.19 mm.
#: On one scan 1 was worse again (0.92 / 3.19 mm).
DEFAULT_PRIOR_FIELD_STIFFNESS = 2.0
#: Stiffness schedule of the NICP after a shape prior's fit, with no landmark term (the prior's
#: fit holds the landmarks already). Restarting the template schedule (50 .. 0.2 with landmark
#: weights 20, 10, 2) after the fit dragged the fitted head back towards the clicked landmarks
#: and their noise: on a scan of an in-model head with landmarks clicked with 1.5 mm noise,
#: median 0.59 -> 0.32 mm, asymmetry error p95 0.37 -> 0.24 mm, mean asymmetry bias +12.5 ->
#: +1.7 %; with the 10 mm flattening 0.54 -> 0.33 mm; 5 mm off the model 1.18 -> 1.32 and
#: 1.58 -> 1.62 mm (bench/bench_asymmetry.py). Starting at 2 instead of 0.8 changed no median
#: by more than 0.01 mm and took twice as long.
#: With the field solved jointly with the model (issue 16, 2026-12-18), the four steps were cut to
#: two with no loss: on the bench's 15 scans (0-10 mm off the model and the flattening, 3 each)
#: (0.5, 0.2) with 20 prior iterations read 0.34 / 0.46 / 0.85 / 1.95 mm median and -1.7 / -7.0 /
#: -0.2 / +6.4 / -4.6 % bias, against 0.34 / 0.46 / 0.80 / 2.08 mm and -1.7 / -7.4 / -0.3 / +9.0 /
#: -4.6 % with these four steps and 30 iterations, in 9.1-10.9 s a scan instead of 14.5-15.2 s.
DEFAULT_PRIOR_STIFFNESS = (0.5, 0.2)
#: Iterations of a shape prior's fit. 30 while the off-model field alternated with the model; the
#: joint solve converges in fewer (20 and 30 agreed to 0.002 mm median on scans 2, 5 and 10 mm off
#: the model; see DEFAULT_PRIOR_STIFFNESS for the whole bench).
DEFAULT_PRIOR_ITERATIONS = 20
#: SD of a scan's deviation from a shape prior, mm (``MorphSettings.prior_noise_mm``):
#: on two benchmark scans with the 200-subject model, 0.5 fitted closer (p95 0.24 / 0.28 mm
#: against 0.43 / 0.43 mm with 1) and 2 looser (0.93 / 0.83 mm). Those heads lie in the
#: model's span; 1 leaves room for what a model of real heads lacks.
DEFAULT_PRIOR_NOISE_MM = 1.0
#: The off-model field's floor, mm (0 turns the floor's test off: the free field). The free
#: field takes smooth shape from the model's modes on heads the model expresses (its regulariser
#: is bending, so smooth shape costs it almost nothing) and the vertices slide. Per scan, the
#: floor's test holds heights well below 0.5 mm at zero (``shape_prior.fit_prior``) and keeps that
#: fit if it matches the scan as well. On the bench's 15 scans (bench/bench_asymmetry.py; BENCHMARKS.md,
#: "The off-model field's floor"): heads in the model's range 0.17 / 0.37 mm median / p95 against
#: 0.34 / 0.77 with the free field (0.19 / 0.42 without a field), asymmetry p95 0.10 mm against 0.17;
#: the 10 mm flattening 0.18 / 0.44 mm, 97 % recovered, bias -1.1 %, against 0.36 / 1.12 mm, 95 %,
#: -4.6 %; heads 2-10 mm off the model fail the test and read as with the free field. A floor of
#: 1 mm read the flattening a little worse (0.18 / 0.45 mm on scan 0 against 0.18 / 0.41 at 0.5,
#: the penalty held from the field's 3rd iteration).
DEFAULT_PRIOR_FIELD_FLOOR_MM = 0.5
#: Iterations of the floor's test, the last of the prior's fit; it decides after 3 of them
#: (``shape_prior.FLOOR_DECIDE``). 6, 8 and 12 (of 20) read heads in the model's range and the
#: flattening the same (0.17 and 0.18 mm median, scan 0).
DEFAULT_PRIOR_FIELD_TEST_ITERATIONS = 6
#: The floor's fit is kept if its RMS point-to-plane residual is at most this much (relative)
#: above the free field's: on scan 0 of each bench condition the ratio was 1.005-1.021 for heads
#: in the model's range and with the flattening, 1.12-1.39 for heads 2-10 mm off the model.
DEFAULT_PRIOR_FIELD_TOLERANCE = 0.05
#: A scan more than this many times larger or smaller than the template is refused (units).
MAX_SCALE_RATIO = 3.0
#: The regularisers of the NICP displacement: uniform-Laplacian bending or edge membrane.
REGULARISERS = ("bending", "membrane")


def default_landmark_weights(n_steps: int) -> tuple[float, ...]:
    """The landmark weights of a schedule of ``n_steps`` steps: :data:`DEFAULT_LANDMARK_WEIGHTS`
    cut to that length, or padded with zeros (the landmark term is off in the later steps)."""
    n = int(n_steps)
    return tuple(DEFAULT_LANDMARK_WEIGHTS[:n]) + (0.0,) * max(0, n - len(DEFAULT_LANDMARK_WEIGHTS))


def _numbers(value: Any, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(a) for a in value)
    except (TypeError, ValueError):
        raise MeshInputError(f"{what} must be a sequence of numbers, got {value!r}") from None
    return vals


def _finite(value: Any, what: str, low: float | None = None, strict: bool = False, unit: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MeshInputError(f"{what} must be a number{unit}, got {value!r}") from None
    ok = math.isfinite(v) and (low is None or (v > low if strict else v >= low))
    if not ok:
        bound = "" if low is None else f" {'>' if strict else '>='} {low:g}"
        raise MeshInputError(f"{what} must be a finite number{unit}{bound}, got {value!r}")
    return v


def _whole(value: Any, what: str, low: int) -> int:
    if isinstance(value, bool) or not float(value).is_integer() or int(value) < low:
        raise MeshInputError(f"{what} must be a whole number >= {low}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class MorphSettings:
    """Settings of :func:`~symfactor_core.correspondence.morph_template` (optimal-step NICP).

    Every value is checked (and converted: tuples of floats, ints) when the object is made, so a
    ``MorphSettings`` always holds the values a morph will use; ``MorphSettings()`` is the
    measured default and :meth:`to_dict` is what report files record.

    Attributes
    ----------
    stiffness : tuple of float, default :data:`DEFAULT_STIFFNESS`
        Without a shape prior: stiffness ``alpha`` of each step, dimensionless (the template is scaled to a unit
        bounding-box diagonal, so the values mean what they mean in menpo3d); each > 0. May be
        empty (then only the similarity initialisation and a shape prior's fit are done). None
        is taken as the default.
    landmark_weights : tuple of float, default :data:`DEFAULT_LANDMARK_WEIGHTS`
        Landmark weight ``beta`` of each step, >= 0, one per stiffness step. Not given (None):
        the default weights cut or zero-padded to the schedule's length
        (:func:`default_landmark_weights`; :data:`DEFAULT_LANDMARK_WEIGHTS` for the default
        schedule).
    symmetric : bool, default True
        Keep symmetric partners mirror-consistent: the antisymmetric part of the displacement
        gets ``asym_stiffness`` times the stiffness plus a ridge of ``asym_ridge`` (relative to
        the weight of a match), so the symmetry contour does not drift. Needs the template's
        symmetric topology. With the defaults it keeps smooth real asymmetry (False
        over-read asymmetry by 15-22 %: sliding that is not mirror-consistent reads as
        asymmetry; docs/correspondence.md).
    max_iter : int, default 30
        Iteration cap per stiffness step, >= 1.
    eps : float, default 1e-4
        A step stops when the rms vertex change falls below ``eps`` times the template's
        bounding-box diagonal (dimensionless, >= 0; menpo3d uses 1e-3 on its affine unknowns;
        1e-4 on the vertices was measured to be needed here, about 0.04 mm on a head).
    normal_threshold : float, default 0.9
        Reject a match when the dot product of the template and scan unit normals is below
        this (in [-1, 1]).
    max_match_distance_mm : float or None, default None
        Also reject matches farther than this, mm (> 0); None: no distance rejection.
    asym_stiffness : float, default :data:`DEFAULT_ASYM_STIFFNESS`
        Stiffness factor of the antisymmetric part (``symmetric=True``), >= 0: rough
        asymmetry (drift, noise) costs this squared times more bending than symmetric
        displacement; smooth real asymmetry is kept. Higher reads less asymmetry.
    asym_ridge : float, default :data:`DEFAULT_ASYM_RIDGE`
        Ridge penalty on the antisymmetric part relative to a match's weight, >= 0. It
        shrinks real asymmetry too (0.02 under-reported the mean asymmetry by 6-12 %).
    regulariser : {"bending", "membrane"}, default "bending"
        ``bending_weight * ||L d||^2`` (uniform Laplacian) or ``||E d||^2`` (edge differences).
    bending_weight : float, default :data:`DEFAULT_BENDING_WEIGHT`
        ``c`` of the bending term, > 0.
    prior_iterations : int, default :data:`DEFAULT_PRIOR_ITERATIONS`
        ICP iterations of a shape prior's fit, >= 1 (used only with a shape prior); the
        off-model field joins after a third of them (after the 3rd at most:
        ``shape_prior.FIELD_START``). With the field alternating with the model, 20 (the
        previous default, with the field from the 6th) fitted a head 5 mm off the model to
        1.32 / 1.62 mm median against 1.22 / 1.56 mm.
    prior_noise_mm : float, default :data:`DEFAULT_PRIOR_NOISE_MM`
        SD of the scan's deviation from a shape prior, mm, > 0: the weight of the prior's
        N(0, I) on the coefficients against the matches (used only with a shape prior).
    prior_stiffness : tuple of float, default :data:`DEFAULT_PRIOR_STIFFNESS`
        With a shape prior, the NICP after the prior's fit runs this schedule (each > 0; may be
        empty: the prior's fit is the result) with no landmark term, instead of ``stiffness``
        and ``landmark_weights``. None: ``stiffness`` and ``landmark_weights`` (what a morph
        with a prior did before this setting existed).
    prior_field_stiffness : float, default :data:`DEFAULT_PRIOR_FIELD_STIFFNESS`
        Stiffness of the off-model field fitted with a shape prior (a smooth displacement
        along the normals for the shape the model cannot express), >= 0; 0 turns it off, and
        then a head unlike the training data is pulled towards the population.
    prior_field_floor_mm : float, default :data:`DEFAULT_PRIOR_FIELD_FLOOR_MM`
        The off-model field's floor, mm, >= 0 (0 turns it off: the free field, the default
        before it). Per scan, the last ``prior_field_test_iterations`` iterations of the prior's
        fit hold field heights well below the floor at zero (a robust penalty; heights well
        above it stay almost free), and that fit is kept if it matches the scan as well as the
        free field's (``prior_field_tolerance``): on a head the model expresses, or one with a
        local deformity, the model's modes then decide where vertices lie along the surface
        instead of sharing smooth shape with the field.
    prior_field_test_iterations : int, default :data:`DEFAULT_PRIOR_FIELD_TEST_ITERATIONS`
        Iterations with the floor, >= 0 (0 turns the floor off); the test decides after
        ``shape_prior.FLOOR_DECIDE`` of them, and if the floor is not kept the free field's fit
        goes on from where the test started (so such a fit takes that many iterations more).
    prior_field_tolerance : float, default :data:`DEFAULT_PRIOR_FIELD_TOLERANCE`
        How much higher (relative, >= 0) the RMS point-to-plane residual of the floor's fit may
        be than the free field's for the floor's fit to be kept.

    Raises
    ------
    MeshInputError
        A value out of its range, or a different number of landmark weights and stiffness steps.
    """

    stiffness: tuple[float, ...] = DEFAULT_STIFFNESS
    # None (the default) is resolved in __post_init__ to the default weights for the schedule
    landmark_weights: tuple[float, ...] = None  # type: ignore[assignment]
    symmetric: bool = True
    max_iter: int = 30
    eps: float = 1e-4
    normal_threshold: float = 0.9
    max_match_distance_mm: float | None = None
    asym_stiffness: float = DEFAULT_ASYM_STIFFNESS
    asym_ridge: float = DEFAULT_ASYM_RIDGE
    regulariser: str = "bending"
    bending_weight: float = DEFAULT_BENDING_WEIGHT
    prior_iterations: int = DEFAULT_PRIOR_ITERATIONS
    prior_noise_mm: float = DEFAULT_PRIOR_NOISE_MM
    prior_field_stiffness: float = DEFAULT_PRIOR_FIELD_STIFFNESS
    prior_stiffness: tuple[float, ...] | None = DEFAULT_PRIOR_STIFFNESS
    prior_field_floor_mm: float = DEFAULT_PRIOR_FIELD_FLOOR_MM
    prior_field_test_iterations: int = DEFAULT_PRIOR_FIELD_TEST_ITERATIONS
    prior_field_tolerance: float = DEFAULT_PRIOR_FIELD_TOLERANCE

    def __post_init__(self) -> None:
        put = object.__setattr__
        stiff = DEFAULT_STIFFNESS if self.stiffness is None else _numbers(self.stiffness, "stiffness")
        if not all(math.isfinite(a) and a > 0 for a in stiff):
            raise MeshInputError(
                f"every stiffness must be a finite number > 0 (0 leaves the fit unconstrained), got {self.stiffness!r}")
        lmw = (default_landmark_weights(len(stiff)) if self.landmark_weights is None
               else _numbers(self.landmark_weights, "landmark_weights"))
        if len(lmw) != len(stiff):
            raise MeshInputError(
                f"landmark_weights has {len(lmw)} entries but stiffness has {len(stiff)}; give one weight per step")
        if not all(math.isfinite(b) and b >= 0 for b in lmw):
            raise MeshInputError(f"every landmark weight must be a finite number >= 0, got {self.landmark_weights!r}")
        put(self, "stiffness", stiff)
        put(self, "landmark_weights", lmw)
        put(self, "symmetric", bool(self.symmetric))
        put(self, "max_iter", _whole(self.max_iter, "max_iter (iterations per stiffness step)", 1))
        put(self, "eps", _finite(self.eps, "eps (the relative vertex change that ends a step)", 0.0))
        nt = _finite(self.normal_threshold, "normal_threshold (a cosine)")
        if not -1.0 <= nt <= 1.0:
            raise MeshInputError(f"normal_threshold is a cosine and must lie in [-1, 1], got {self.normal_threshold!r}")
        put(self, "normal_threshold", nt)
        if self.max_match_distance_mm is not None:
            put(self, "max_match_distance_mm",
                _finite(self.max_match_distance_mm, "max_match_distance_mm", 0.0, strict=True, unit=" of mm"))
        put(self, "asym_stiffness", _finite(self.asym_stiffness, "asym_stiffness", 0.0))
        put(self, "asym_ridge", _finite(self.asym_ridge, "asym_ridge", 0.0))
        if self.regulariser not in REGULARISERS:
            raise MeshInputError(f"unknown regulariser {self.regulariser!r}; use 'bending' or 'membrane'")
        put(self, "bending_weight", _finite(self.bending_weight, "bending_weight", 0.0, strict=True))
        put(self, "prior_iterations", _whole(self.prior_iterations, "prior_iterations", 1))
        if self.prior_stiffness is not None:  # None: the template's schedule and landmark weights
            pst = _numbers(self.prior_stiffness, "prior_stiffness")
            if not all(math.isfinite(a) and a > 0 for a in pst):
                raise MeshInputError(
                    f"every prior_stiffness must be a finite number > 0, got {self.prior_stiffness!r}")
            put(self, "prior_stiffness", pst)
        put(self, "prior_field_stiffness", _finite(self.prior_field_stiffness, "prior_field_stiffness", 0.0))
        put(self, "prior_field_floor_mm",
            _finite(self.prior_field_floor_mm, "prior_field_floor_mm (the off-model field's floor)", 0.0,
                    unit=" of mm"))
        put(self, "prior_field_test_iterations",
            _whole(self.prior_field_test_iterations, "prior_field_test_iterations", 0))
        put(self, "prior_field_tolerance",
            _finite(self.prior_field_tolerance, "prior_field_tolerance (a relative residual increase)", 0.0))
        put(self, "prior_noise_mm",
            _finite(self.prior_noise_mm, "prior_noise_mm (the scan's SD from the shape model)", 0.0, strict=True,
                    unit=" of mm"))

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain JSON-ready values (tuples as lists), in field order.

        Only the fields of :class:`MorphSettings` itself (a subclass's extra fields, such as the
        viewer's, are not morph settings).
        """
        out: dict[str, Any] = {}
        for f in fields(MorphSettings):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes: Any) -> MorphSettings:
        """A copy with some values changed (checked like the constructor's).

        Raises
        ------
        TypeError
            For a name that is not a setting (a programming error, not bad data).
        """
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(f"not a morph setting: {', '.join(unknown)} (settings: {', '.join(sorted(names))})")
        kw = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        if "stiffness" in changes and "landmark_weights" not in changes:
            kw["landmark_weights"] = None  # a new schedule alone: the default weights for its length
        kw.update(changes)
        return type(self)(**kw)
