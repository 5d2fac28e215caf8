"""All checks: :data:`REGISTRY` lists every check, by the name ``--checks``, plan files and
``bsdfcheck list-checks`` use (the one place that lists them; nothing registers itself).

``statistical=True`` marks a check that produces a p-value and counts in the run's Sidak
correction (docs/math.md section 5); the deterministic tolerance checks set it to ``False``.
``per_channel``, ``one_pass`` and ``smooth`` say how ``executor.run_task`` runs a check on multi-channel
and on delta-only adapters (:class:`~bsdfcheck.checks.base.CheckSpec`).

The table is static: a check's function is named by module and attribute
(:class:`~bsdfcheck.checks.base.LazyCheck`) and its module is imported on the first call, so
parsing ``--checks chi2`` or counting the statistical checks of a plan imports no check module,
and a ``check --checks chi2`` run imports only :mod:`bsdfcheck.checks.chi2` (start-up,
docs/architecture.md). The check modules stay reachable as attributes of this package
(``bsdfcheck.checks.furnace``), imported when first asked for.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from .base import CheckContext, CheckFn, CheckSpec, LazyCheck, NotApplicable

#: Every check by name (``list-checks`` sorts them by name).
REGISTRY: dict[str, CheckSpec] = {
    "chi2": CheckSpec(
        "chi2", LazyCheck("bsdfcheck.checks.chi2", "run_chi2"), statistical=True,
        description="Pearson chi-square of sampled directions against the integrated pdf",
        smooth=True),
    "delta": CheckSpec(
        "delta", LazyCheck("bsdfcheck.checks.delta", "run_delta"), statistical=True,
        description="delta (specular) samples: fraction against delta_probability(), finite weights, unit wo"),
    "diff": CheckSpec(
        "diff", LazyCheck("bsdfcheck.checks.diff", "run_diff"), statistical=False,
        description="pdf and eval against the reference for the same material (renderer conventions applied)",
        per_channel=True, smooth=True),
    "furnace": CheckSpec(
        "furnace", LazyCheck("bsdfcheck.checks.furnace", "run_furnace"), statistical=True,
        description="directional albedo <= 1 (F = 1) and weak white furnace",
        per_channel=True, smooth=True),
    "pdf-integral": CheckSpec(
        "pdf-integral", LazyCheck("bsdfcheck.checks.pdf_integral", "run_pdf_integral"), statistical=True,
        description="integral of pdf() <= 1 and equal to the valid-sample fraction",
        smooth=True),
    "reciprocity": CheckSpec(
        "reciprocity", LazyCheck("bsdfcheck.checks.reciprocity", "run_reciprocity"), statistical=False,
        description="eval(wi, wo) == eval(wo, wi) over stratified pairs",
        per_channel=True, smooth=True),
    "stability": CheckSpec(
        "stability", LazyCheck("bsdfcheck.checks.stability", "run_stability"), statistical=False,
        description="no NaN/Inf, pdf >= 0, unit wo, continuity, over the extremes",
        per_channel=True, smooth=True, one_pass=True),
    "weight": CheckSpec(
        "weight", LazyCheck("bsdfcheck.checks.weight", "run_weight"), statistical=False,
        description="sample weight == f |cos_o| / pdf() and sample pdf == pdf()",
        per_channel=True, smooth=True),
}

#: The modules of this package a caller may reach as attributes before importing them.
_SUBMODULES = frozenset({"base", "chi2", "common", "delta", "diff", "furnace", "pdf_integral", "reciprocity",
                         "stability", "tolerance", "transmission", "weight"})


def __getattr__(name: str) -> ModuleType:
    """``bsdfcheck.checks.NAME`` for a check module not imported yet: import it (PEP 562)."""
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["REGISTRY", "CheckContext", "CheckFn", "CheckSpec", "LazyCheck", "NotApplicable"]
