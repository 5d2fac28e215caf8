"""The check interface.

A check is a function ``run(ctx: CheckContext) -> CheckResult``, listed with a :class:`CheckSpec`
under the name used on the command line (``--checks NAME``) and in plan files in
:data:`bsdfcheck.checks.REGISTRY`. Checks never print; they return results. A check that does not
apply to the adapter or material raises :class:`NotApplicable`; ``executor.run_task`` turns it
into a result with status ``not_applicable`` and the reason, and the run goes on.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..results import CheckResult, IncidentDirection, Status

if TYPE_CHECKING:  # annotations only: naming checks (the CLI reading a plan) imports neither numpy nor the adapters
    import numpy as np

    from bsdfcheck.adapters.protocol import CheckedAdapter


class NotApplicable(Exception):  # noqa: N818 - a verdict, not an error
    """Raised by a check that does not apply to this adapter, material or incident direction.

    ``executor.run_task`` turns it into a result with status ``not_applicable`` and :attr:`reason`
    (it never fails a run). Examples: ``diff`` for a material without a reference model, the
    smooth checks on a delta-only BSDF, ``delta`` on an adapter without delta components.

    Parameters
    ----------
    reason : str
        Why the check does not apply, in words (the result's ``reason``).
    """

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class CheckContext:
    """Everything a check needs for one (material, incident direction).

    Attributes
    ----------
    adapter : CheckedAdapter
        The BSDF under test.
    adapter_spec : str
        How the adapter was named (for results).
    material : dict
        The material dict the adapter was built with.
    material_spec : str
        The material string, if it came from one.
    wi : IncidentDirection
        The incident direction.
    samples : int
        Sample budget of this check.
    seed : int
        Seed of this check (derived per task from the run's seed).
    alpha : float
        Corrected significance for this check.
    options : dict
        Check options (grid resolution, statistic, tolerances...).
    memo : dict or None
        A dict the caller shares across the tasks of one process for work that does not depend on
        the seed (``calibrate`` passes one, so chi2's cell integrals are computed once per
        material, wi and N); ``None``: nothing is reused.
    progress : callable or None
        ``progress(m)`` after each chunk of ``m`` samples the check has drawn
        (:func:`bsdfcheck.checks.common.run_batches`, the adapters' histograms): the caller's progress bar
        (``bsdfcheck check``/``run`` on a terminal); ``None``: nothing is reported.
    """

    adapter: CheckedAdapter
    adapter_spec: str
    material: dict[str, Any]
    material_spec: str
    wi: IncidentDirection
    samples: int
    seed: int
    alpha: float
    options: dict[str, Any] = field(default_factory=dict)
    memo: dict[Any, Any] | None = None
    progress: Callable[[int], None] | None = None

    @property
    def wi_vector(self) -> np.ndarray:
        """Unit incident vector."""
        return self.wi.vector

    def result(self, check: str, **kw: Any) -> CheckResult:
        """Make a :class:`CheckResult` pre-filled with this context's identity.

        Checks pass ``status=`` (a :class:`Status`) and their typed ``details``. A ``passed=`` boolean
        is still accepted (``passed`` or ``failed``) for checks written before statuses existed.
        """
        if "passed" in kw:
            passed = kw.pop("passed")
            kw.setdefault("status", Status.from_passed(bool(passed)))
        kw.setdefault("samples", self.samples)
        kw.setdefault("alpha", self.alpha)
        return CheckResult(
            check=check,
            material=dict(self.material),
            material_spec=self.material_spec,
            wi=self.wi.to_dict(),
            adapter=self.adapter_spec,
            seed=self.seed,
            **kw,
        )


CheckFn = Callable[[CheckContext], CheckResult]


@dataclass(frozen=True)
class LazyCheck:
    """A check function named by its module and attribute, imported on the first call.

    :data:`bsdfcheck.checks.REGISTRY` lists the checks with these, so naming or counting checks
    imports no check module and a run imports only the checks it runs (start-up,
    docs/architecture.md). Calling it calls the function; :meth:`load` returns the function itself.

    Parameters
    ----------
    module : str
        The module's full name (``bsdfcheck.checks.chi2``).
    attribute : str
        The function's name in it (``run_chi2``).
    """

    module: str
    attribute: str

    def load(self) -> CheckFn:
        """The check function (importing its module if it is not imported yet)."""
        return getattr(importlib.import_module(self.module), self.attribute)

    def __call__(self, ctx: CheckContext) -> CheckResult:
        return self.load()(ctx)


@dataclass(frozen=True)
class CheckSpec:
    """A check of :data:`bsdfcheck.checks.REGISTRY`: its name, its function, whether it is a
    statistical test (counts for Sidak, docs/math.md section 5) and the line ``list-checks`` shows.

    ``per_channel``: the check depends on the values of ``eval`` / ``weight``; on an adapter with
    ``C > 1`` channels it runs once per channel (through ``adapter.channel(c)``) and reports the
    worst. ``one_pass`` (with ``per_channel``): the check takes every channel from one pass over the
    whole adapter (one ``sample`` / ``pdf`` / ``eval`` call where the per-channel runs made ``C``) and
    reports the worst channel itself, as the per-channel runs would (``executor.run_task`` hands it
    the whole adapter; docs/checks.md, "Channels"). ``smooth``: the check tests the smooth
    (non-delta) part of the BSDF; on a delta-only adapter it is ``not_applicable``.
    """

    name: str
    fn: CheckFn
    statistical: bool = True
    description: str = ""
    per_channel: bool = False
    smooth: bool = False
    one_pass: bool = False
