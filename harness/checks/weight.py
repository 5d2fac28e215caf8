"""Weight consistency: for sampled ``wo``, ``weight == f |cos_o| / pdf(wi, wo)`` and the pdf that
``sample`` returned equals ``pdf(wi, wo)`` (docs/math.md 4; a chi2 test cannot see eval bugs,
Mitsuba 3 issue #134).

Deterministic tolerance check: every non-failed sample is compared; NaN/Inf anywhere is a
violation. Options: ``weight_rtol`` (default 1e-3, Falcor's pdf-error threshold) and
``weight_max_violation_share`` (default 0: any violator fails) and ``weight_floor`` (the absolute
floor relative to the peaks of ``pdf()`` and ``f |cos_o|``, default float32's epsilon 2^-23; see
``harness/checks/tolerance.py``). For float32 adapters (declared or measured) the pdf comparison
also allows for how much ``pdf()`` changes when ``wo`` moves by its float32 rounding.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..results import CheckResult, Status, WeightDetails
from .base import CheckContext
from .common import (
    CHUNK,
    chunk_sizes,
    draw_inputs,
    finite_rows,
    protocol_failed,
    run_batches,
    sample_dimension,
    vec_list,
)
from .tolerance import (
    DEFAULT_FLOOR_REL,
    FLOAT32_EPS,
    abs_floor,
    adapter_precision,
    finite_peak,
    floored_relative_error,
    relative_errors,
)

DEFAULT_RTOL = 1e-3
TINY = 1e-300
#: Rows of a batch whose errors and counts are computed at once (:meth:`_Tally.add`): their temporaries stay
#: in cache (about 1.6x faster than whole batches of 2^18 rows here); the values are the same.
BLOCK = 1 << 14
CONDITION_ULPS = 4.0  # relative step per component: 8x float32 rounding (half an ulp = eps32 / 2)


def relative_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``|a - b| / max(|b|, tiny)``, infinite where either is not finite or ``b`` is 0 and ``a`` is not."""
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        e = np.abs(a - b) / np.maximum(np.abs(b), TINY)
    e = np.where(a == b, 0.0, e)
    return np.where(np.isfinite(a) & np.isfinite(b), e, np.inf)


def detectable_share(n: int, confidence: float = 0.95) -> float:
    """Smallest share of bad samples seen at least once with probability ``confidence``: ``1-(1-c)^(1/n)``."""
    if n <= 0:
        return 1.0
    return float(-np.expm1(np.log1p(-confidence) / n))


def pdf_slack(ctx: CheckContext, wi: np.ndarray, wo: np.ndarray, p: np.ndarray, rel_step: float) -> np.ndarray:
    """``sum_k |pdf(wi, wo with component k scaled by 1 + rel_step) - p|``: pdf's sensitivity to rounding of wo.

    The linearized bound on how much ``pdf()`` moves when each component of ``wo`` is rounded by
    up to ``rel_step`` relative (components, not unit directions: a rounded ``wo`` is not unit).
    """
    slack = np.zeros_like(p)
    for k in range(3):
        w = wo.copy()
        w[:, k] *= 1.0 + rel_step
        with np.errstate(invalid="ignore"):
            slack = slack + np.abs(ctx.adapter.pdf(wi, w) - p)
    return np.where(np.isfinite(slack), slack, 0.0)


def _live(index: np.ndarray | None, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows ``index`` of each array (``None``: the arrays as they are)."""
    return arrays if index is None else tuple(np.take(a, index, axis=0) for a in arrays)


class _Tally:
    """The running counts, maxima, peaks and worst sample of :func:`run_weight`, one batch after the other
    (:meth:`add`, in batch order: the floors follow the peaks of the batches so far)."""

    def __init__(self, rtol: float, floor_rel: float):
        self.rtol, self.floor_rel = rtol, floor_rel
        self.checked = self.violators = self.floored = 0
        self.counts = {"pdf_mismatch": 0, "weight_mismatch": 0, "non_finite": 0}
        self.max_pdf_err = self.max_w_err = self.max_slack = 0.0
        self.peak_pdf = self.peak_fc = 0.0
        self.worst: dict[str, Any] = {}
        self.worst_err = -1.0

    def add(self, inputs: tuple[np.ndarray, np.ndarray], outputs: tuple) -> None:
        """One batch: ``inputs = (wi, u)`` as drawn, ``outputs = (index, wo, pdf, weight, pdf(), eval(), slack)``:
        ``index`` the rows of the live samples (``None``: all), ``pdf`` and ``weight`` as sampled (every row), the
        others at the live samples; ``(None,)``: none is live."""
        if len(outputs) == 1:
            return
        index, wo, pdf, weight, p2, f, slack = outputs
        pdf, weight = _live(index, pdf, weight)
        with np.errstate(invalid="ignore", over="ignore"):
            fc = f * np.abs(wo[:, 2])
        # The floors follow the peaks of the batches so far, this one's included, then the rows in blocks.
        self.peak_pdf = max(self.peak_pdf, finite_peak(p2))
        self.peak_fc = max(self.peak_fc, finite_peak(fc))
        atols = abs_floor(self.peak_pdf, self.floor_rel), abs_floor(self.peak_fc, self.floor_rel)
        if slack is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                self.max_slack = max(self.max_slack, float(np.max(np.where(p2 > 0, slack / p2, 0.0))))
        self.checked += len(pdf)
        for lo in range(0, len(pdf), BLOCK):
            b = slice(lo, lo + BLOCK)
            self._add_rows(inputs, index, lo, wo[b], pdf[b], weight[b], p2[b], f[b], fc[b],
                           None if slack is None else slack[b], atols)

    def _add_rows(self, inputs: tuple[np.ndarray, np.ndarray], index: np.ndarray | None, lo: int, wo: np.ndarray,
                  pdf: np.ndarray, weight: np.ndarray, p2: np.ndarray, f: np.ndarray, fc: np.ndarray,
                  slack: np.ndarray | None, atols: tuple[float, float]) -> None:
        """The errors, counts and worst sample of a batch's rows ``lo, lo + 1, ...`` (a block of :data:`BLOCK`),
        at the batch's floors ``atols`` (pdf, weight). Elementwise tests and counts of the rows, and a worst
        sample that only a strictly larger error replaces: blocks taken in order give the whole batch's."""
        rtol = self.rtol
        atol_pdf, atol_w = atols
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            w_exp = fc / p2
            wp = weight * p2
        if slack is None:  # the floored and the plain error of (pdf, pdf()) share their parts
            e_pdf, raw_pdf = relative_errors(pdf, p2, atol_pdf)
        else:
            e_pdf, raw_pdf = floored_relative_error(pdf, p2, atol_pdf, slack), relative_error(pdf, p2)
        e_w = floored_relative_error(wp, fc, atol_w)
        nonfinite = ~(np.isfinite(pdf) & np.isfinite(weight) & finite_rows(wo) & np.isfinite(p2) & np.isfinite(f))
        pdf_bad, w_bad = e_pdf > rtol, e_w > rtol
        bad = pdf_bad | w_bad | nonfinite
        raw_bad = (raw_pdf > rtol) | (relative_error(weight, w_exp) > rtol)
        self.violators += int(np.count_nonzero(bad))
        self.floored += int(np.count_nonzero(raw_bad & ~bad))
        self.counts["pdf_mismatch"] += int(np.count_nonzero(pdf_bad))
        self.counts["weight_mismatch"] += int(np.count_nonzero(w_bad))
        self.counts["non_finite"] += int(np.count_nonzero(nonfinite))
        top_pdf, top_w = float(e_pdf.max()), float(e_w.max())
        self.max_pdf_err = max(self.max_pdf_err, top_pdf)
        self.max_w_err = max(self.max_w_err, top_w)
        # The rows' worst sample, only where it beats the worst so far: the largest score max(e_pdf, e_w)
        # is max(top_pdf, top_w) (the errors are never NaN: non-finite pairs are inf).
        if max(top_pdf, top_w) > self.worst_err:
            score = np.maximum(e_pdf, e_w)
            i = int(np.argmax(score))
            row = lo + i if index is None else int(index[lo + i])
            wi, u = inputs
            self.worst_err = float(score[i])
            self.worst = {
                "wi": vec_list(wi[row]),
                "u": vec_list(u[row]),
                "wo": vec_list(wo[i]),
                "sample_pdf": float(pdf[i]),
                "pdf": float(p2[i]),
                "weight": float(weight[i]),
                "expected_weight": float(w_exp[i]),
                "eval": float(f[i]),
                "relative_error_pdf": float(e_pdf[i]),
                "relative_error_weight": float(e_w[i]),
                "precision_slack_pdf": 0.0 if slack is None else float(slack[i]),
            }


def run_weight(ctx: CheckContext) -> CheckResult:
    """Compare each sample's weight and pdf with eval() and pdf() at the sampled direction.

    pdf: violation when ``|pdf_s - pdf()| > rtol pdf() + abs_floor_pdf + slack``; weight: when
    ``|weight pdf() - f |cos_o|| > rtol f |cos_o| + abs_floor_weight`` (the weight error times
    the density it is drawn with: its share of the estimator's expectation). The floors are
    ``max(floor_rel * peak, FLOAT32_TINY)`` over the running peaks of ``pdf()`` and
    ``f |cos_o|``; ``slack`` (float32 adapters only) is how much ``pdf()`` moves when the components
    of ``wo`` move by ``CONDITION_ULPS`` float32 epsilons (:func:`pdf_slack`): a float32 ``wo`` is
    the rounding of the direction the sampler computed its pdf for (``harness/checks/tolerance.py``).
    """
    t0 = time.perf_counter()
    rtol = float(ctx.options.get("weight_rtol", DEFAULT_RTOL))
    max_share = float(ctx.options.get("weight_max_violation_share", 0.0))
    floor_rel = float(ctx.options.get("weight_floor", DEFAULT_FLOOR_REL))
    precision: tuple[str, str] | None = None

    def call(inputs: tuple[np.ndarray, np.ndarray]) -> tuple:
        # The adapter's part of a batch (this thread): sample, and pdf() and eval() at the live samples.
        nonlocal precision
        wi, u = inputs
        wo, pdf, weight = ctx.adapter.sample(wi, u)
        live = ~protocol_failed(pdf, weight)
        if not np.any(live):
            return (None,)
        index = None
        if not live.all():  # (no copies where every sample is live)
            index = np.flatnonzero(live)  # the same rows as a boolean mask, gathered ~4x faster by take
            wi, wo = np.take(wi, index, axis=0), np.take(wo, index, axis=0)  # pdf and weight: in the reduction
        p2 = ctx.adapter.pdf(wi, wo)
        f = ctx.adapter.eval(wi, wo)
        if precision is None:
            precision = adapter_precision(ctx.adapter, wo, *_live(index, pdf, weight), p2, f)
        slack = None  # float64: no slack (0 everywhere)
        if precision[0] == "float32":
            slack = pdf_slack(ctx, wi, wo, p2, CONDITION_ULPS * FLOAT32_EPS)
        return index, wo, pdf, weight, p2, f, slack

    tally = _Tally(rtol, floor_rel)
    draw = draw_inputs(np.random.default_rng(ctx.seed), sample_dimension(ctx), ctx.wi_vector)
    run_batches(ctx.adapter, chunk_sizes(ctx.samples, CHUNK), draw, call, tally.add, ctx.progress,
                what="sample(), pdf() or eval()", thread="bsdfcheck-weight")
    checked, violators, floored, counts = tally.checked, tally.violators, tally.floored, tally.counts
    max_pdf_err, max_w_err, max_slack, worst = tally.max_pdf_err, tally.max_w_err, tally.max_slack, tally.worst
    peak_pdf, peak_fc = tally.peak_pdf, tally.peak_fc
    share = violators / checked if checked else 0.0
    hard: list[str] = []
    if checked == 0:
        hard.append("no valid samples to check (every sample failed)")
    passed = checked > 0 and share <= max_share
    if not passed and checked:
        parts = []
        if counts["non_finite"]:
            parts.append(f"{counts['non_finite']} with NaN/Inf pdf, weight, wo, pdf() or eval()")
        if counts["pdf_mismatch"]:
            parts.append(f"{counts['pdf_mismatch']} where sample()'s pdf != pdf(wi, wo)")
        if counts["weight_mismatch"]:
            parts.append(f"{counts['weight_mismatch']} where weight != eval |cos_o| / pdf")
        reason = (
            f"{violators} of {checked} samples ({share:.3%}) violate rtol {rtol:g} (+ floor {floor_rel:.3g} x peak): "
            + "; ".join(parts) + f"; max relative error pdf {max_pdf_err:.3g}, weight {max_w_err:.3g}"
        )
    else:
        reason = "; ".join(hard)
    prec, prec_source = precision or ("float64", "no samples")
    return ctx.result(
        "weight",
        status=Status.from_passed(passed),
        p_value=None,
        statistic=max(max_pdf_err, max_w_err),
        dof=None,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={
            "rtol": rtol,
            "samples": checked,
            "min_detectable_share": detectable_share(checked),
            "confidence": 0.95,
        },
        hard_failures=hard,
        details=WeightDetails(
            checked_samples=checked,
            violators=violators,
            violator_share=share,
            max_violation_share=max_share,
            counts=counts,
            max_relative_error_pdf=max_pdf_err,
            max_relative_error_weight=max_w_err,
            worst_sample=worst,
            # Absolute floors and precision slack (harness/checks/tolerance.py).
            floor_rel=floor_rel,
            peak_pdf=peak_pdf,
            peak_value=peak_fc,
            abs_floor_pdf=abs_floor(peak_pdf, floor_rel),
            abs_floor=abs_floor(peak_fc, floor_rel),
            precision=prec,
            precision_source=prec_source,
            condition_step=CONDITION_ULPS * FLOAT32_EPS if prec == "float32" else 0.0,
            max_precision_slack_pdf=max_slack,
            floored_samples=floored,
        ),
    )
