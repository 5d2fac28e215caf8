"""Result objects: dataclasses with ``to_dict()``/``from_dict()``; JSON is the interchange format.

A run's JSON has a top-level ``passed`` (bool; false for an interrupted run), ``interrupted``
(bool) and ``results``: one object per
(material, wi, check) with at least ``check``, ``material``, ``wi``, ``passed``, ``status``,
``p_value``, ``statistic``, ``dof``, ``samples``, ``alpha`` (the corrected significance),
``runtime_s`` and ``details``.

In memory a result's outcome is a :class:`Status`; ``passed`` is derived from it. The
check-specific figures are a typed :class:`Details` object per check (:class:`Chi2Details`,
:class:`WeightDetails`, ...) whose ``to_dict()`` writes exactly the JSON keys of ``details``;
keys a class does not name (the gate's ``baseline`` and ``retest``, the budget's ``budget``)
live in its ``extra`` dict and are written back unchanged.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    import numpy as np

SCHEMA_VERSION = 1


def _plain(value: Any) -> Any:
    """Convert numpy scalars/arrays, non-finite floats and detail objects into JSON-safe values."""
    if isinstance(value, Details):
        return value.to_dict()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    np = sys.modules.get("numpy")  # numpy is imported where used: without it loaded there is no numpy value
    if np is not None:
        if isinstance(value, np.ndarray):
            return _plain(value.tolist())
        if isinstance(value, (np.bool_,)):
            return bool(value)
        if isinstance(value, np.integer):
            return int(value)
    if isinstance(value, float) or (np is not None and isinstance(value, np.floating)):
        f = float(value)
        if math.isnan(f):
            return None
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return value


class Status(StrEnum):
    """Outcome of one check; a ``str`` so that ``status == "passed"`` and JSON keep working.

    ``passed``: the check found nothing wrong. ``failed``: it found a defect (a statistical
    rejection or a hard failure). ``error``: the adapter broke the protocol (raised, wrong shapes),
    so nothing was checked. ``inconclusive``: the harness could not reach its own accuracy (e.g. the
    integrator's error bound is too wide to decide); it does not fail the gate unless asked to.
    ``not_applicable``: the check does not apply to this material or adapter; it never fails.
    """

    PASSED = "passed"
    FAILED = "failed"
    ERROR = "error"
    INCONCLUSIVE = "inconclusive"
    NOT_APPLICABLE = "not_applicable"

    @property
    def is_failure(self) -> bool:
        """True for ``failed`` and ``error``: the outcomes that always fail a run."""
        return self in (Status.FAILED, Status.ERROR)

    @property
    def is_error(self) -> bool:
        """True for ``error`` (the adapter broke the protocol; exit code 3)."""
        return self is Status.ERROR

    @property
    def counts_as_pass(self) -> bool:
        """True when the outcome does not fail a run by default: ``passed``, ``inconclusive``,
        ``not_applicable``. This is what a result's ``passed`` reports."""
        return not self.is_failure

    def fails_gate(self, inconclusive_fails: bool = False) -> bool:
        """Whether this outcome fails a run; ``inconclusive_fails`` makes ``inconclusive`` fail too."""
        return self.is_failure or (inconclusive_fails and self is Status.INCONCLUSIVE)

    @property
    def summary_key(self) -> str:
        """The key of this status in a run's JSON ``summary`` (``errors`` for ``error``)."""
        return "errors" if self is Status.ERROR else self.value

    @classmethod
    def from_passed(cls, passed: bool) -> Status:
        """``passed`` or ``failed``, from the boolean outcome of a check."""
        return cls.PASSED if passed else cls.FAILED

    @classmethod
    def parse(cls, value: Any, passed: Any = None) -> Status:
        """A status from JSON: its ``status`` string, or, when that is missing or empty (files from
        before statuses existed), from its ``passed`` boolean."""
        if isinstance(value, Status):
            return value
        if isinstance(value, bool):
            return cls.from_passed(value)
        if value:
            try:
                return cls(str(value))
            except ValueError:
                allowed = ", ".join(s.value for s in cls)
                raise ValueError(f"unknown result status {value!r} (allowed: {allowed})") from None
        if passed is None:
            raise ValueError("a result needs a 'status' or a 'passed' field")
        return cls.from_passed(bool(passed))


# --------------------------------------------------------------------------------------------
# Typed details
# --------------------------------------------------------------------------------------------


@dataclass(kw_only=True)
class Details(Mapping[str, Any]):
    """Base of the per-check detail objects: named fields plus ``extra`` for any other key.

    A read-only mapping over the JSON keys (``details["pdf_integral"]``, ``details.get("baseline")``,
    ``"retest" in details``) so that readers written for the plain ``details`` dict keep working;
    ``details[key] = value`` sets a named field or an ``extra`` key (annotations such as the gate's
    ``baseline``). New code reads the named attributes.

    Attributes
    ----------
    extra : dict
        Keys the class does not name, kept so that nothing read from JSON is lost.
    """

    extra: dict[str, Any] = field(default_factory=dict)
    _absent: frozenset[str] = field(default=frozenset(), init=False, repr=False)

    #: The name of the check these details belong to (``""`` for :class:`GenericDetails`).
    check: ClassVar[str] = ""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The named fields, in JSON order (``extra`` excluded)."""
        return tuple(f.name for f in fields(cls) if f.name not in ("extra", "_absent"))

    def _present(self) -> Iterator[str]:
        for name in self.field_names():
            if name not in self._absent:
                yield name
        for key in self.extra:
            if key not in self.field_names():
                yield key

    def __getitem__(self, key: str) -> Any:
        if key in self.field_names() and key not in self._absent:
            return getattr(self, key)
        if key in self.extra:
            return self.extra[key]
        raise KeyError(key)

    def __setitem__(self, key: str, value: Any) -> None:
        if key in self.field_names():
            setattr(self, key, value)
            self._absent = self._absent - {key}
        else:
            self.extra[key] = value

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._present()))

    def __len__(self) -> int:
        return sum(1 for _ in self._present())

    def to_dict(self) -> dict[str, Any]:
        """The JSON ``details``: the named fields under their names, then the ``extra`` keys."""
        return {k: _plain(self[k]) for k in self._present()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> Details:
        """Inverse of :meth:`to_dict`; unknown keys go to ``extra``, missing keys stay missing
        (``to_dict`` does not invent them), ``"inf"`` strings of float fields become floats."""
        d = dict(d or {})
        names = cls.field_names()
        floats = {f.name for f in fields(cls) if str(f.type).startswith("float")}
        kw = {}
        for name in names:
            if name in d:
                v = d.pop(name)
                if name in floats and v in ("inf", "-inf"):
                    v = float(v)
                kw[name] = v
        obj = cls(**kw, extra=d)
        obj._absent = frozenset(n for n in names if n not in kw)
        return obj


@dataclass(kw_only=True)
class GenericDetails(Details):
    """Details of a check without a typed class: every key lives in ``extra``."""


@dataclass(kw_only=True)
class Chi2Details(Details):
    """Details of the ``chi2`` check (Pearson or G goodness of fit; docs/math.md 4-5).

    Attributes
    ----------
    statistic_name : str
        ``pearson`` or ``g``.
    domain : dict
        The binning domain, as ``Domain.describe()`` gives it (``kind`` ``sphere`` or ``lobe``, shape...).
    pdf_integral : float
        Integral of ``pdf(wi, .)`` over the sphere (sum of the cell integrals).
    pdf_integral_error : float
        The integrator's error bound on ``pdf_integral``.
    valid_fraction : float
        Share of samples that did not fail (not in the absorbed cell).
    integration_error_bound : float
        Bound on the shift of the statistic caused by the integration error of the expected counts.
    integration_converged : bool
        Whether every cell met the integrator's tolerance.
    integration_evaluations : int
        ``pdf()`` evaluations the integration used.
    integration_tau : float
        The integrator's relative tolerance (option ``integration_tau``).
    observed_effect_size : float
        Cohen's ``w`` of the observed counts against the expected ones.
    pooled_groups : int
        Cells after pooling those with expected < 5 (``dof + 1``).
    time_sampling_s, time_integration_s : float
        Wall time of sampling + binning and of the integration.
    fast_path : bool
        Whether the adapter's ``histogram`` fast path was used.
    histogram_backend : str
        The backend that binned the samples, when the adapter says (``numpy``, ``opencl-histogram``...).
    integration_bound : float
        The integrator's bound on how far integration error can move the statistic (the same figure
        as ``integration_error_bound``, recomputed from the final cells).
    integration_noise_bound, integration_noise_error : float
        The part of the bound (and of the mass error) that comes from cells whose refinement stopped
        at the pdf's own rounding noise.
    integration_stop_reason : str
        Why refinement stopped (``converged``, ``max_level``, ``max_evaluations``, ``noise``).
    integration_max_level : int
        Deepest refinement level reached.
    p_value_range : list
        ``[low, high]`` p-values that exact expected counts could give within the integration bound
        (statistic range ``(sqrt(X^2) -+ sqrt(B))^2``, docs/math.md 5).
    integration_cross_check : dict
        The second integration on an independent domain when the valid-sample fraction disagreed
        with the integral (empty when not needed).
    """

    check: ClassVar[str] = "chi2"
    statistic_name: str = "pearson"
    domain: dict[str, Any] = field(default_factory=dict)
    pdf_integral: float = math.nan
    pdf_integral_error: float = math.nan
    valid_fraction: float = math.nan
    integration_error_bound: float = math.nan
    integration_converged: bool = False
    integration_evaluations: int = 0
    integration_tau: float = math.nan
    observed_effect_size: float = math.nan
    pooled_groups: int = 0
    time_sampling_s: float = 0.0
    time_integration_s: float = 0.0
    fast_path: bool = False
    histogram_backend: str = ""
    integration_bound: float = 0.0
    integration_noise_bound: float = 0.0
    integration_noise_error: float = 0.0
    integration_stop_reason: str = ""
    integration_max_level: int = 0
    p_value_range: list[float] = field(default_factory=list)
    integration_cross_check: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class PdfIntegralDetails(Details):
    """Details of the ``pdf-integral`` check (binomial test of the valid-sample count; docs/math.md 4).

    Attributes
    ----------
    pdf_integral : float
        Integral of ``pdf(wi, .)`` over the sphere.
    pdf_integral_error : float
        The integrator's error bound on it (``inf`` when unknown).
    valid_samples : int
        Samples that did not fail, out of ``samples``.
    valid_fraction : float
        ``valid_samples / samples``.
    binomial_sd : float
        Standard deviation of the valid fraction under the pdf integral, ``sqrt(I (1 - I) / N)``.
    domain : dict
        The integration domain (``Domain.describe()``).
    integration_converged : bool
        Whether every cell met the integrator's tolerance.
    integration_evaluations : int
        ``pdf()`` evaluations the integration used.
    integration_tau : float
        The integrator's relative tolerance (option ``pdf_integral_tau``).
    time_integration_s : float
        Wall time of the integration.
    fast_path : bool
        Whether the valid samples were counted through the adapter's ``histogram``.
    integration_bound : float
        The integrator's bound on how far integration error can move the statistic (the same figure
        as ``integration_error_bound``, recomputed from the final cells).
    integration_noise_bound, integration_noise_error : float
        The part of the bound (and of the mass error) that comes from cells whose refinement stopped
        at the pdf's own rounding noise.
    integration_stop_reason : str
        Why refinement stopped (``converged``, ``max_level``, ``max_evaluations``, ``noise``).
    integration_max_level : int
        Deepest refinement level reached.
    binomial_p_at_integral : float
        Two-sided binomial p-value of the valid-sample count at the integral itself.
    integration_cross_check : dict
        The second integration on an independent domain when the count disagreed (empty otherwise).
    """

    check: ClassVar[str] = "pdf-integral"
    pdf_integral: float = math.nan
    pdf_integral_error: float = math.nan
    valid_samples: int = 0
    valid_fraction: float = math.nan
    binomial_sd: float = math.nan
    domain: dict[str, Any] = field(default_factory=dict)
    integration_converged: bool = False
    integration_evaluations: int = 0
    integration_tau: float = math.nan
    time_integration_s: float = 0.0
    fast_path: bool = False
    integration_bound: float = 0.0
    integration_noise_bound: float = 0.0
    integration_noise_error: float = 0.0
    integration_stop_reason: str = ""
    integration_max_level: int = 0
    binomial_p_at_integral: float = math.nan
    integration_cross_check: dict[str, Any] = field(default_factory=dict)


@dataclass(kw_only=True)
class WeightDetails(Details):
    """Details of the ``weight`` check (``weight == f |cos_o| / pdf`` and sample pdf == ``pdf()``).

    Attributes
    ----------
    checked_samples : int
        Samples compared (those not marked failed by the adapter).
    violators : int
        Samples beyond the relative tolerance (or with NaN/Inf anywhere).
    violator_share : float
        ``violators / checked_samples``.
    max_violation_share : float
        The share of violators allowed (option ``weight_max_violation_share``).
    counts : dict
        Violations by kind: ``pdf_mismatch``, ``weight_mismatch``, ``non_finite``.
    max_relative_error_pdf, max_relative_error_weight : float
        Largest relative error of the sample pdf against ``pdf()`` and of the weight against
        ``eval |cos_o| / pdf``.
    worst_sample : dict
        The sample with the largest error: ``wi``, ``u``, ``wo``, ``sample_pdf``, ``pdf``, ``weight``,
        ``expected_weight``, ``eval``, ``relative_error_pdf``, ``relative_error_weight`` (empty if none).
    floor_rel : float
        Absolute floor relative to the lobe's peak (float32 epsilon by default, option ``weight_floor``;
        harness/checks/tolerance.py).
    peak_pdf, peak_value : float
        Peak of the sampled pdf and of ``f |cos_o|`` over the checked samples.
    abs_floor_pdf, abs_floor : float
        The absolute floors of the pdf and weight comparisons, ``max(floor_rel * peak, 2^-126)``.
    precision, precision_source : str
        The adapter's precision (``float32`` / ``float64``) and where it came from (declared, measured).
    condition_step : float
        Relative step of ``wo`` used to bound how a float32-rounded direction moves ``pdf()``.
    max_precision_slack_pdf : float
        Largest pdf slack granted for that rounding.
    floored_samples : int
        Samples that pass only because of the absolute floor or the precision slack.
    channels : int
        Channels of the adapter's ``eval`` / ``weight`` (1: scalar); with more, the check ran once
        per channel and this is the worst channel's result.
    channel : int or None
        The channel reported (None for a scalar adapter).
    """

    check: ClassVar[str] = "weight"
    checked_samples: int = 0
    violators: int = 0
    violator_share: float = 0.0
    max_violation_share: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    max_relative_error_pdf: float = 0.0
    max_relative_error_weight: float = 0.0
    worst_sample: dict[str, Any] = field(default_factory=dict)
    floor_rel: float = 0.0
    peak_pdf: float = 0.0
    peak_value: float = 0.0
    abs_floor_pdf: float = 0.0
    abs_floor: float = 0.0
    precision: str = "float64"
    precision_source: str = ""
    condition_step: float = 0.0
    max_precision_slack_pdf: float = 0.0
    floored_samples: int = 0
    channels: int = 1
    channel: int | None = None


@dataclass(kw_only=True)
class ReciprocityDetails(Details):
    """Details of the ``reciprocity`` check (``eval(wi, wo) == eval(wo, wi)``).

    Attributes
    ----------
    pairs : int
        Direction pairs compared.
    violators : int
        Pairs beyond the relative tolerance (NaN/Inf included).
    violator_share : float
        ``violators / pairs``.
    non_finite_pairs : int
        Pairs where either ``eval()`` was NaN/Inf.
    max_relative_error : float
        Largest symmetric relative error.
    worst_pair : dict
        The pair with the largest error: ``wi``, ``wo``, ``eval_wi_wo``, ``eval_wo_wi``,
        ``relative_error`` (empty if none).
    floor_rel : float
        Per-pair absolute floor relative to the larger of the two directions' specular peaks
        (option ``reciprocity_floor``; harness/checks/tolerance.py).
    peak_value : float
        The specular peak of ``f`` at the check's wi.
    abs_floor : float
        ``max(floor_rel * peak_value, 2^-126)``, the floor at the check's wi.
    peak_value_max : float
        The largest per-pair peak.
    abs_floor_range : list
        ``[min, max]`` of the per-pair floors.
    floored_pairs : int
        Pairs that pass only because of the floor.
    max_relative_error_unfloored : float
        The largest relative error without the floor.
    precision, precision_source : str
        The adapter's precision (``float32`` / ``float64``) and where it came from (declared, measured).
    condition_step : float
        The relative step of the float32 rounding slack (0 for a float64 adapter; docs/math.md 10).
    slack_pairs : int
        Pairs beyond ``rtol`` + floor that pass only because of the float32 rounding slack.
    max_precision_slack : float
        The largest rounding slack of those pairs, relative to the larger of the pair's values.
    channels : int
        Channels of the adapter's ``eval`` / ``weight`` (1: scalar); with more, the check ran once
        per channel and this is the worst channel's result.
    channel : int or None
        The channel reported (None for a scalar adapter).
    """

    check: ClassVar[str] = "reciprocity"
    pairs: int = 0
    violators: int = 0
    violator_share: float = 0.0
    non_finite_pairs: int = 0
    max_relative_error: float = 0.0
    worst_pair: dict[str, Any] = field(default_factory=dict)
    floor_rel: float = 0.0
    peak_value: float = 0.0
    abs_floor: float = 0.0
    peak_value_max: float = 0.0
    abs_floor_range: list[float] = field(default_factory=list)
    floored_pairs: int = 0
    max_relative_error_unfloored: float = 0.0
    precision: str = "float64"
    precision_source: str = ""
    condition_step: float = 0.0
    slack_pairs: int = 0
    max_precision_slack: float = 0.0
    channels: int = 1
    channel: int | None = None


@dataclass(kw_only=True)
class FurnaceDetails(Details):
    """Details of the ``furnace`` check (albedo bound and weak white furnace; docs/math.md 3-4).

    Attributes
    ----------
    albedo_mc : float
        Monte Carlo estimate of the directional albedo (defensive proposal, independent of the sampler).
    albedo_mc_se : float
        Its standard error.
    albedo_upper_confidence : float
        One-sided upper confidence limit ``albedo_mc + z_{1-alpha} albedo_mc_se``.
    energy_bound : float
        The bound the albedo is tested against (1, or ``W(wi) / wi_z`` for AS-Blinn).
    albedo_quadrature : float
        Deterministic quadrature of the albedo.
    albedo_quadrature_error : float
        The quadrature's error bound (``inf`` when unknown).
    domain : dict
        The quadrature domain (``Domain.describe()``).
    weak_furnace : dict or str
        The weak white furnace: ``model``, ``directions`` (rows with ``theta_o``, ``phi_o``,
        ``deviation``, ``error``, ``tolerance``, ``lower_tolerance``, ``passed``, ``is_wi``),
        ``passed`` and possibly ``skipped``; or a sentence saying why it did not run.
    channels : int
        Channels of the adapter's ``eval`` / ``weight`` (1: scalar); with more, the check ran once
        per channel and this is the worst channel's result.
    channel : int or None
        The channel reported (None for a scalar adapter).
    """

    check: ClassVar[str] = "furnace"
    albedo_mc: float = math.nan
    albedo_mc_se: float = math.nan
    albedo_upper_confidence: float = math.nan
    energy_bound: float = 1.0
    albedo_quadrature: float = math.nan
    albedo_quadrature_error: float = math.nan
    domain: dict[str, Any] = field(default_factory=dict)
    weak_furnace: dict[str, Any] | str = ""
    channels: int = 1
    channel: int | None = None


@dataclass(kw_only=True)
class StabilityDetails(Details):
    """Details of the ``stability`` check (sweep of the extremes; docs/math.md 4 and 7).

    Attributes
    ----------
    counts : dict
        Issues found, by kind (``nan_inf_pdf``, ``non_unit_wo``, ``discontinuity``, ...; zero included).
    examples : dict
        The first example of each kind found (material, ``wi``, ``u``, ``wo``, values).
    rejected_materials : list of dict
        Swept materials the adapter refused (``material``, ``reason``).
    sweep : str
        ``full`` or ``material`` (option ``stability_sweep``).
    float32_map : dict or str
        The float32 OpenCL sampler against the float64 oracle (``rows``, ``ran_out``), or why it did not run.
    float32_map_summary : str
        One line on where float32 precision runs out (or why the map did not run).
    precision, precision_source : str
        The adapter's precision and where it came from; the jump threshold scales with it.
    jump_ratio : float
        A jump must exceed this multiple of the outer step of the stencil.
    jump_threshold_abs : float
        The absolute part of the jump threshold, ``max(1e-4, 4 sqrt(eps))`` or 4x the measured noise.
    noise_ratio : float
        Multiple of the measured precision noise a jump must exceed.
    precision_noise : float
        Largest change of ``wo`` between u and u + one float32 ulp (rounding jitter, not a defect).
    float32_overflow : int
        +Inf pdf/eval values of a float32 adapter at cosines below 1e-6 (the true value overflows).
    float32_overflow_example : dict
        One such probe.
    extreme_cos_theta_i, grazing_cos_theta_o : list
        The extreme probes: cos theta_i down to the smallest normal double and 0; grazing cos theta_o.
    channels : int
        Channels of the adapter's ``eval`` / ``weight`` (1: scalar); with more, the check ran once
        per channel and this is the worst channel's result.
    channel : int or None
        The channel reported (None for a scalar adapter).
    """

    check: ClassVar[str] = "stability"
    counts: dict[str, int] = field(default_factory=dict)
    examples: dict[str, dict[str, Any]] = field(default_factory=dict)
    rejected_materials: list[dict[str, Any]] = field(default_factory=list)
    sweep: str = "full"
    float32_map: dict[str, Any] | str = ""
    float32_map_summary: str = ""
    precision: str = "float64"
    precision_source: str = ""
    jump_ratio: float = 0.0
    jump_threshold_abs: float = 0.0
    noise_ratio: float = 0.0
    precision_noise: float = 0.0
    float32_overflow: int = 0
    float32_overflow_example: dict[str, Any] = field(default_factory=dict)
    extreme_cos_theta_i: list[float] = field(default_factory=list)
    grazing_cos_theta_o: list[float] = field(default_factory=list)
    channels: int = 1
    channel: int | None = None


@dataclass(kw_only=True)
class DiffDetails(Details):
    """Details of the ``diff`` check (adapter against the convention-mapped reference).

    Attributes
    ----------
    tolerance : float
        Largest relative error allowed (option ``diff_tolerance``).
    floor : float
        Relative floor of the error's denominator (option ``diff_floor``).
    input_precision : str
        ``float32`` or ``float64``: the precision the pairs were rounded to.
    input_precision_source : str
        Where that precision came from (option, the adapter's declaration, or measured from its samples).
    applied : dict
        The reference material after the renderer's conventions (``convention``, ``shadowing``, ...).
    pairs, grid_pairs, sampled_pairs : int
        Pairs compared: all, on the hemisphere grid, and drawn from the samplers.
    max_relative_error : dict
        Largest relative error per quantity (``pdf``, ``eval``).
    grid, sampled : dict
        Per quantity, ``max``, ``p99``, ``median`` and ``count`` of the relative error on the grid
        pairs and on the sampled pairs.
    worst_pair : dict
        The worst pair: ``quantity``, ``relative_error``, ``wi``, ``wo``, ``source`` (``grid`` or
        ``sampled``), ``adapter_pdf``, ``reference_pdf``, ``adapter_eval``, ``reference_eval``.
    floor_rel : float
        Absolute floor relative to the reference's peak (option ``diff_abs_floor``).
    peak_value, abs_floor, floored_pairs : dict
        Per quantity (``pdf``, ``eval``): the reference's peak, the absolute floor, and the pairs that
        pass only because of it.
    condition_step : float
        For a float32 adapter, the relative step of each input component with which the float32
        rounding slack of a pair beyond the tolerance is measured (0: float64, no slack).
    slack_pairs : dict
        Per quantity, the pairs beyond tolerance + floor that lie within that rounding slack.
    channels : int
        Channels of the adapter's ``eval`` / ``weight`` (1: scalar); with more, the check ran once
        per channel and this is the worst channel's result.
    channel : int or None
        The channel reported (None for a scalar adapter).
    """

    check: ClassVar[str] = "diff"
    tolerance: float = math.nan
    floor: float = math.nan
    input_precision: str = "float64"
    input_precision_source: str = ""
    applied: dict[str, Any] = field(default_factory=dict)
    pairs: int = 0
    grid_pairs: int = 0
    sampled_pairs: int = 0
    max_relative_error: dict[str, float] = field(default_factory=dict)
    grid: dict[str, dict[str, Any]] = field(default_factory=dict)
    sampled: dict[str, dict[str, Any]] = field(default_factory=dict)
    worst_pair: dict[str, Any] = field(default_factory=dict)
    floor_rel: float = 0.0
    peak_value: dict[str, float] = field(default_factory=dict)
    abs_floor: dict[str, float] = field(default_factory=dict)
    floored_pairs: dict[str, int] = field(default_factory=dict)
    condition_step: float = 0.0
    slack_pairs: dict[str, int] = field(default_factory=dict)
    channels: int = 1
    channel: int | None = None


@dataclass(kw_only=True)
class DeltaDetails(Details):
    """Details of the ``delta`` check (delta components: sampled fraction and delta samples).

    Attributes
    ----------
    delta_samples : int
        Samples ``sample`` marked as delta, out of ``samples``.
    delta_fraction : float
        ``delta_samples / samples``.
    declared_probability : float or None
        ``delta_probability(wi)`` when the adapter declares it (the binomial test's probability).
    binomial_sd : float or None
        ``sqrt(P (1 - P) / N)`` of the fraction under the declared probability.
    weight_violations : int
        Delta samples with a NaN/Inf or negative weight (any channel).
    wo_violations : int
        Delta samples whose ``wo`` is non-finite or off the unit sphere.
    weight_range : list
        ``[min, max]`` of the finite delta weights (empty without delta samples).
    unit_tolerance : float
        Tolerance of ``| |wo| - 1 |`` (option ``delta_unit_tolerance``).
    examples : dict
        The first violating sample of each kind (``weight``, ``wo``): ``u``, ``wo``, ``weight``.
    """

    check: ClassVar[str] = "delta"
    delta_samples: int = 0
    delta_fraction: float = 0.0
    declared_probability: float | None = None
    binomial_sd: float | None = None
    weight_violations: int = 0
    wo_violations: int = 0
    weight_range: list[float] = field(default_factory=list)
    unit_tolerance: float = 0.0
    examples: dict[str, dict[str, Any]] = field(default_factory=dict)


DETAIL_TYPES: Mapping[str, type[Details]] = {
    cls.check: cls
    for cls in (Chi2Details, PdfIntegralDetails, WeightDetails, ReciprocityDetails, FurnaceDetails,
                StabilityDetails, DiffDetails, DeltaDetails)
}


def details_from_dict(check: str, d: Mapping[str, Any] | Details | None) -> Details:
    """The typed details of ``check`` from a plain dict (a :class:`GenericDetails` for other checks).

    Typed details are returned as they are; generic ones (e.g. the empty default) become typed.
    """
    cls = DETAIL_TYPES.get(check, GenericDetails)
    if isinstance(d, GenericDetails) and cls is not GenericDetails:
        return cls.from_dict(d.extra)
    if isinstance(d, Details):
        return d
    return cls.from_dict(d)


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass
class IncidentDirection:
    """An incident direction given in degrees; ``vector`` is the unit vector in the local frame."""

    theta_deg: float
    phi_deg: float

    @property
    def vector(self) -> np.ndarray:
        """Unit vector (x, y, z)."""
        import numpy as np

        t, p = math.radians(self.theta_deg), math.radians(self.phi_deg)
        return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {"theta_deg": self.theta_deg, "phi_deg": self.phi_deg, "vector": self.vector.tolist()}


#: Key order of a result in JSON (``passed`` where it stood before ``status`` existed, ``key`` last).
_RESULT_KEYS = (
    "check", "material", "wi", "passed", "p_value", "statistic", "dof", "samples", "alpha", "runtime_s",
    "adapter", "seed", "status", "reason", "min_detectable_effect", "detectable", "hard_failures", "details",
    "data", "material_spec", "unused_material_keys",
)


@dataclass
class CheckResult:
    """Outcome of one check for one (material, incident direction).

    ``status`` is a :class:`Status`; ``passed`` is derived from it (``status.counts_as_pass``).
    ``reason`` says in words why a check failed. ``details`` holds the check-specific figures as a
    typed :class:`Details` (a plain dict given here is converted with :func:`details_from_dict`),
    ``data`` bulky arrays for reports (histograms), ``detectable`` what the check could detect.
    """

    check: str
    material: dict[str, Any]
    wi: dict[str, Any]
    status: Status
    p_value: float | None
    statistic: float | None
    dof: int | None
    samples: int
    alpha: float
    runtime_s: float
    adapter: str = "reference"
    seed: int | None = None
    reason: str = ""
    min_detectable_effect: float | None = None
    detectable: dict[str, Any] = field(default_factory=dict)
    hard_failures: list[str] = field(default_factory=list)
    details: Details = field(default_factory=GenericDetails)
    data: dict[str, Any] = field(default_factory=dict)
    material_spec: str = ""
    #: Material keys the adapter never read (docs/plans.md, "Material keys").
    unused_material_keys: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.status = Status.parse(self.status)
        self.details = details_from_dict(self.check, self.details)

    @property
    def passed(self) -> bool:
        """True unless the status is a failure (``failed`` or ``error``); see :attr:`Status.counts_as_pass`."""
        return self.status.counts_as_pass

    @property
    def key(self) -> str:
        """Stable identity of the check across runs (adapter, material, wi, check)."""
        m = self.material_spec or json.dumps(self.material, sort_keys=True)
        return f"{self.adapter}|{m}|theta={self.wi.get('theta_deg')},phi={self.wi.get('phi_deg')}|{self.check}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``passed`` and ``status`` both written, ``details`` as a plain dict)."""
        d = {k: _plain(getattr(self, k)) for k in _RESULT_KEYS}
        d["status"] = self.status.value
        d["key"] = self.key
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CheckResult:
        """Inverse of :meth:`to_dict` (unknown keys are ignored). A missing or empty ``status``
        (files written before it existed) is derived from ``passed``."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        kw["status"] = Status.parse(d.get("status"), d.get("passed"))
        return cls(**kw)


def with_details(result: CheckResult, **extra: Any) -> CheckResult:
    """A copy of ``result`` with ``extra`` entries added to its ``details`` (``result`` is unchanged).

    The outputs that annotate results (the gate's ``retest`` and ``baseline``, the budget's
    ``budget``) build new results with this instead of changing the run's.
    """
    return replace(result, details=details_from_dict(result.check, {**result.details, **extra}))


#: The order of :func:`worst_channel`: a higher rank is worse.
_CHANNEL_RANK = {Status.NOT_APPLICABLE: 0, Status.PASSED: 1, Status.INCONCLUSIVE: 2, Status.ERROR: 3, Status.FAILED: 4}


def worst_channel(results: list[CheckResult], channels: int) -> CheckResult:
    """The result of the worst channel (failed > error > inconclusive > passed), with ``details.channels``
    and ``details.channel`` set and the channel named in the reason (``channel c of C: ...``).

    Among channels of the same status the one with the largest statistic is reported (the figure
    each check reports as its ``statistic`` grows with the defect), among equal ones the lowest
    channel; ``runtime_s`` is the sum. ``executor.run_task`` applies it to the per-channel runs of a
    ``per_channel`` check, a ``one_pass`` check (stability) to the per-channel results of its one pass.
    """
    def key(item: tuple[int, CheckResult]) -> tuple[int, float, int]:
        c, r = item
        stat = r.statistic if r.statistic is not None and math.isfinite(r.statistic) else -math.inf
        return _CHANNEL_RANK[r.status], float(stat), -c

    c, worst = max(enumerate(results), key=key)
    reason = f"channel {c} of {channels}: {worst.reason}" if worst.reason else ""
    out = replace(worst, reason=reason, runtime_s=float(sum(r.runtime_s for r in results)))
    return with_details(out, channels=channels, channel=c)


@dataclass
class RunResult:
    """All results of one ``check`` or ``run`` invocation.

    ``interrupted`` marks a run stopped by SIGINT or SIGTERM: ``results`` holds the checks that
    finished, ``interrupt_reason`` says which signal stopped it after how many checks, and
    ``passed`` is False.
    """

    results: list[CheckResult]
    alpha: float
    n_tests: int
    plan: dict[str, Any] = field(default_factory=dict)
    harness_version: str = ""
    runtime_s: float = 0.0
    created: str = ""
    interrupted: bool = False
    interrupt_reason: str = ""

    @property
    def passed(self) -> bool:
        """True when the run finished and no result is a failure (``inconclusive`` and
        ``not_applicable`` do not fail); an interrupted run never passed."""
        return not self.interrupted and all(r.status.counts_as_pass for r in self.results)

    @property
    def has_error(self) -> bool:
        """True when some result is an adapter error."""
        return any(r.status.is_error for r in self.results)

    def counts(self) -> dict[str, int]:
        """Results by status, under the JSON ``summary`` keys (``passed``, ``failed``, ``errors``,
        ``inconclusive``, ``not_applicable``); they add up to the number of results."""
        out = dict.fromkeys((s.summary_key for s in Status), 0)
        for r in self.results:
            out[r.status.summary_key] += 1
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the top-level ``passed``, ``interrupted`` (always written;
        ``interrupt_reason`` too when true) and ``results``."""
        return {
            "schema_version": SCHEMA_VERSION,
            "passed": self.passed,
            "interrupted": self.interrupted,
            **({"interrupt_reason": self.interrupt_reason} if self.interrupted else {}),
            "alpha": self.alpha,
            "n_tests": self.n_tests,
            "harness_version": self.harness_version,
            "created": self.created,
            "runtime_s": self.runtime_s,
            "plan": _plain(self.plan),
            "summary": {"total": len(self.results), **self.counts()},
            "results": [r.to_dict() for r in self.results],
        }

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON, atomically (:func:`bsdfcheck.fileio.write_text_atomic`).

        Raises
        ------
        bsdfcheck.fileio.OutputWriteError
            The file could not be written (path and OS reason named); a previous file is unchanged.
        """
        from .fileio import write_text_atomic

        write_text_atomic(path, json.dumps(self.to_dict(), indent=1, allow_nan=False))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunResult:
        """Inverse of :meth:`to_dict`."""
        return cls(
            results=[CheckResult.from_dict(r) for r in d.get("results", [])],
            alpha=d.get("alpha", 0.01),
            n_tests=d.get("n_tests", len(d.get("results", []))),
            plan=d.get("plan", {}),
            harness_version=d.get("harness_version", ""),
            runtime_s=d.get("runtime_s", 0.0),
            created=d.get("created", ""),
            interrupted=bool(d.get("interrupted", False)),
            interrupt_reason=str(d.get("interrupt_reason") or ""),
        )

    @classmethod
    def read_json(cls, path: str | Path) -> RunResult:
        """Load a results file written by :meth:`write_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))
