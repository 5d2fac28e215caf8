"""All checks: :data:`REGISTRY` lists every check, by the name ``--checks``, plan files and
``bsdfcheck list-checks`` use (the one place that lists them; nothing registers itself).

``statistical=True`` marks a check that produces a p-value and counts in the run's Sidak
correction (docs/math.md section 5); the deterministic tolerance checks set it to ``False``.
``per_channel`` and ``smooth`` say how ``executor.run_task`` runs a check on multi-channel and on
delta-only adapters (:class:`~bsdfcheck.checks.base.CheckSpec`).
"""

from . import chi2, delta, diff, furnace, pdf_integral, reciprocity, stability, weight
from .base import CheckContext, CheckFn, CheckSpec, NotApplicable

#: Every check by name (``list-checks`` sorts them by name).
REGISTRY: dict[str, CheckSpec] = {
    "chi2": CheckSpec(
        "chi2", chi2.run_chi2, statistical=True,
        description="Pearson chi-square of sampled directions against the integrated pdf",
        smooth=True),
    "delta": CheckSpec(
        "delta", delta.run_delta, statistical=True,
        description="delta (specular) samples: fraction against delta_probability(), finite weights, unit wo"),
    "diff": CheckSpec(
        "diff", diff.run_diff, statistical=False,
        description="pdf and eval against the reference for the same material (renderer conventions applied)",
        per_channel=True, smooth=True),
    "furnace": CheckSpec(
        "furnace", furnace.run_furnace, statistical=True,
        description="directional albedo <= 1 (F = 1) and weak white furnace",
        per_channel=True, smooth=True),
    "pdf-integral": CheckSpec(
        "pdf-integral", pdf_integral.run_pdf_integral, statistical=True,
        description="integral of pdf() <= 1 and equal to the valid-sample fraction",
        smooth=True),
    "reciprocity": CheckSpec(
        "reciprocity", reciprocity.run_reciprocity, statistical=False,
        description="eval(wi, wo) == eval(wo, wi) over stratified pairs",
        per_channel=True, smooth=True),
    "stability": CheckSpec(
        "stability", stability.run_stability, statistical=False,
        description="no NaN/Inf, pdf >= 0, unit wo, continuity, over the extremes",
        per_channel=True, smooth=True),
    "weight": CheckSpec(
        "weight", weight.run_weight, statistical=False,
        description="sample weight == f |cos_o| / pdf() and sample pdf == pdf()",
        per_channel=True, smooth=True),
}

__all__ = ["REGISTRY", "CheckContext", "CheckFn", "CheckSpec", "NotApplicable"]
