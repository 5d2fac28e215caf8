"""Differential check: the adapter's pdf and eval against the reference, pair by pair.

For the same ``(wi, wo)`` pairs, the adapter's ``pdf`` and ``eval`` are compared with the reference
conductor for the same material after the renderer's conventions (``bsdfcheck.conventions``:
``convention=none|mitsuba|pbrt|sort`` and its knobs; docs/adapters.md, "Renderer conventions").
The pairs are the centres of a ``(phi, cos theta)`` grid over the upper hemisphere (they give the
relative-error maps) plus directions drawn from the adapter's sampler and from the reference
sampler (they cover the lobe).
Offline adapters may offer ``diff_grid(wi) -> (wo, phi_edges, z_edges)`` (the directions they
store values at, one per cell); the check then compares at those directions only.

Relative error ``max(|a - r| - abs_floor, 0) / max(|r|, floor * max|r|)``: the floor (option
``diff_floor``, default 1e-6) keeps values far below the lobe's peak from dominating through
float32 round-off, and the absolute floor ``abs_floor = max(diff_abs_floor * max|r|,
FLOAT32_TINY)`` (option ``diff_abs_floor``, default float32's epsilon 2^-23, 0 turns it off;
``harness/checks/tolerance.py``) makes float32 underflow no failure. The
check passes when the largest relative error of pdf and of eval is at most ``diff_tolerance``
(default 1e-3: float32 renderers agree to ~1e-5 where the model is the same, and a wrong
convention or a bug is off by percents) and every value is finite. Options: ``diff_grid``
(``(n_phi, n_z)``, default 64 x 32), ``diff_samples`` (sampled pairs, default min(samples, 2e5)),
``diff_input_precision`` (``float32`` rounds every pair before both sides evaluate it; the default is the adapter's
``precision`` or ``input_precision`` attribute, else ``float32`` when every value its sampler returned
is a float32 number, else ``float64``).

A material whose model is none of the reference models (an external model) has nothing to be
compared with: the check is ``not_applicable`` (:class:`~bsdfcheck.checks.base.NotApplicable`) and
the run goes on. The adapter's sampler gets ``u`` of ``sample_dimension`` columns.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from bsdfcheck.reference_impl.geometry import spherical
from bsdfcheck.reference_impl.params import MODELS, MaterialError

from ..conventions import KNOBS, reference_for
from ..errors import BadInputError
from ..results import CheckResult, DiffDetails, Status
from .base import CheckContext, NotApplicable
from .common import finite_rows, sample_dimension
from .tolerance import DEFAULT_FLOOR_REL, FLOAT32_EPS, abs_floor, adapter_precision, finite_peak, rounding_slack
from .weight import CONDITION_ULPS

DEFAULT_TOLERANCE = 1e-3
DEFAULT_FLOOR = 1e-6
DEFAULT_GRID = (64, 32)
MAX_SAMPLED = 200_000


def _option(ctx: CheckContext, key: str, default: float, lo: float, hi: float) -> float:
    raw = ctx.options.get(key, default)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise BadInputError(f"options.{key}", raw, f"a number in ({lo:g}, {hi:g}]") from None
    if not (lo < value <= hi):
        raise BadInputError(f"options.{key}", raw, f"a number in ({lo:g}, {hi:g}]")
    return value


def hemisphere_grid(n_phi: int, n_z: int, upper: bool = True, lower: bool = False
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell-centre directions of an ``n_z x n_phi`` grid in ``(phi, z)`` over ``z in (0, 1)``
    (``upper``), ``z in (-1, 0)`` (``lower``) or, with both, ``2 n_z`` bands over ``z in (-1, 1)``.

    Returns ``(wo (bands*n_phi, 3), phi_edges, z_edges)``; rows run over z bands, then phi.
    """
    phi_edges = np.linspace(0.0, 2.0 * np.pi, n_phi + 1)
    z_edges = np.linspace(-1.0 if lower else 0.0, 1.0 if upper else 0.0, n_z * (int(upper) + int(lower)) + 1)
    pc = 0.5 * (phi_edges[:-1] + phi_edges[1:])
    zc = 0.5 * (z_edges[:-1] + z_edges[1:])
    zz, pp = np.meshgrid(zc, pc, indexing="ij")
    return spherical(zz.ravel(), pp.ravel()), phi_edges, z_edges


def relative_error(a: np.ndarray, r: np.ndarray, floor: float, floor_rel: float = 0.0) -> np.ndarray:
    """``max(|a - r| - abs_floor, 0) / max(|r|, floor * max|r|)``; inf where ``a`` is not finite.

    ``abs_floor = max(floor_rel * max|r|, FLOAT32_TINY)`` when ``floor_rel > 0``
    (``harness/checks/tolerance.py``), else 0 (the plain relative error).
    """
    scale = peak_of(r)
    atol = abs_floor(scale, floor_rel) if floor_rel > 0.0 else 0.0
    denom = np.maximum(np.abs(r), floor * scale)
    with np.errstate(divide="ignore", invalid="ignore"):
        excess = np.maximum(np.abs(a - r) - atol, 0.0)
        rel = np.where(denom > 0.0, excess / denom, np.where(excess == 0.0, 0.0, np.inf))
    rel = np.where(a == r, 0.0, rel)
    return np.where(np.isfinite(a), rel, np.inf)


def peak_of(r: np.ndarray) -> float:
    """The reference's peak value over the pairs: ``max |r|`` over its finite values."""
    return finite_peak(r)


def _reference(ctx: CheckContext) -> tuple[Any, dict[str, Any]]:
    """The convention-mapped reference of the material, and what was applied.

    Raises
    ------
    NotApplicable
        The material's model is none of the reference models (an external model): nothing to compare with.
    BadInputError
        A reference model with invalid parameters or conventions (exit 2, as before).
    """
    material = ctx.material
    model = str(material.get("model", ""))
    inner: Any = getattr(ctx.adapter, "inner", ctx.adapter)
    if model.lower() not in MODELS and callable(getattr(inner, "reference_material", None)):
        # The adapter maps its own material to a reference one (e.g. a Mitsuba plugin's parameters);
        # the material's convention and knobs, where given, override the mapping's.
        mapped = inner.reference_material()
        if isinstance(mapped, str):
            raise NotApplicable(f"no reference for material model '{model}': {mapped}")
        material = {**mapped, **{k: material[k] for k in ("convention", *KNOBS) if k in dict.keys(material)}}
    try:
        ref, applied = reference_for(material)
    except (MaterialError, BadInputError) as exc:
        if exc.parameter == "model" and model.lower() not in MODELS and material is ctx.material:
            raise NotApplicable(f"no reference model for material model '{model}' (reference models: "
                                f"{', '.join(MODELS)}): diff has nothing to compare with") from None
        if isinstance(exc, BadInputError):
            raise
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None
    if material is not ctx.material:
        applied = {**applied, "reference_material": dict(material)}
    return ref, applied


def run_diff(ctx: CheckContext) -> CheckResult:
    """Compare the adapter's pdf and eval with the convention-mapped reference."""
    t0 = time.perf_counter()
    tol = _option(ctx, "diff_tolerance", DEFAULT_TOLERANCE, 0.0, 1e6)
    floor = _option(ctx, "diff_floor", DEFAULT_FLOOR, 0.0, 1.0)
    floor_rel = float(ctx.options.get("diff_abs_floor", DEFAULT_FLOOR_REL))
    n_phi, n_z = (int(x) for x in ctx.options.get("diff_grid", DEFAULT_GRID))
    if not (2 <= n_phi <= 4096 and 1 <= n_z <= 4096):
        raise BadInputError("options.diff_grid", (n_phi, n_z), "n_phi in [2, 4096], n_z in [1, 4096]")
    n_sampled = int(_option(ctx, "diff_samples", min(ctx.samples, MAX_SAMPLED), 0.0, 1e8))
    ref, applied = _reference(ctx)

    wi = ctx.wi_vector
    inner: Any = getattr(ctx.adapter, "inner", ctx.adapter)  # the adapter object under the protocol checks
    # The sides compared: both hemispheres where the BSDF transmits, else wi's side (a two-sided BSDF
    # seen from below is compared below the surface).
    transmits = bool(getattr(ref, "transmits", False)) or bool(getattr(ctx.adapter, "transmits", False))
    upper, lower = transmits or wi[2] >= 0.0, transmits or wi[2] < 0.0

    def on_sides(w: np.ndarray) -> np.ndarray:
        return ((w[:, 2] > 0) & upper) | ((w[:, 2] < 0) & lower)

    grid_wo, phi_edges, z_edges = hemisphere_grid(n_phi, n_z, upper, lower)
    if callable(getattr(inner, "diff_grid", None)):
        # Offline adapters (sample files) compare only at the directions they store values at:
        # anywhere else their values are interpolated, and interpolation error is not the renderer's.
        grid_wo, phi_edges, z_edges = inner.diff_grid(wi)
        n_z, n_phi = len(z_edges) - 1, len(phi_edges) - 1
        sampled_wo = np.zeros((0, 3))
        measured: tuple[np.ndarray, ...] = ()
    else:
        rng = np.random.default_rng(ctx.seed)
        half = max(n_sampled // 2, 1)
        wi_s = np.broadcast_to(wi, (half, 3)).copy()
        wo_a, pdf_a, w_a = ctx.adapter.sample(wi_s, rng.random((half, sample_dimension(ctx))))
        ok_a = (pdf_a > 0) & (w_a > 0) & finite_rows(wo_a) & on_sides(wo_a)
        wo_r, pdf_r, _ = ref.sample(wi_s, rng.random((half, int(getattr(ref, "sample_dimension", 2)))))[:3]
        ok_r = (pdf_r > 0) & on_sides(wo_r)
        sampled_wo = np.concatenate([wo_a[ok_a], wo_r[ok_r]])
        measured = (wo_a[ok_a], pdf_a[ok_a], w_a[ok_a])
        sampled_wo /= np.linalg.norm(sampled_wo, axis=1, keepdims=True)
    wo = np.concatenate([grid_wo, sampled_wo])
    wi_all = np.broadcast_to(wi, wo.shape).copy()
    if "diff_input_precision" in ctx.options:
        precision, precision_source = str(ctx.options["diff_input_precision"]), "option diff_input_precision"
    else:
        # Declared (precision / input_precision), else measured from the adapter's own samples.
        precision, precision_source = adapter_precision(ctx.adapter, *measured)
    if precision not in ("float32", "float64"):
        raise BadInputError("options.diff_input_precision", precision, "float32 | float64")
    if precision == "float32":
        # Both sides see the same float32-rounded pairs: near grazing, h = normalize(wi + wo) is
        # ill-conditioned, and rounding the inputs alone would move a narrow lobe's pdf by percents.
        wo = wo.astype(np.float32).astype(np.float64)
        wi_all = wi_all.astype(np.float32).astype(np.float64)

    values = {
        "pdf": (ctx.adapter.pdf(wi_all, wo), ref.pdf(wi_all, wo)),
        "eval": (ctx.adapter.eval(wi_all, wo), ref.eval(wi_all, wo)),
    }
    k = len(grid_wo)
    rel = {q: relative_error(a, r, floor, floor_rel) for q, (a, r) in values.items()}
    unfloored = {q: relative_error(a, r, floor) for q, (a, r) in values.items()}
    # A float32 adapter: the pairs beyond tolerance + floor get the rounding slack of its evaluation
    # (the backward error measured on the adapter, as in reciprocity; docs/math.md 10, "Float32
    # rounding in reciprocity"): near the critical angle and at grazing refraction a float32 f moves
    # by percents within its inputs' rounding. A non-finite value is never excused.
    step = CONDITION_ULPS * FLOAT32_EPS if precision == "float32" else 0.0
    slack_pairs = {q: 0 for q in values}
    fns = {"pdf": ctx.adapter.pdf, "eval": ctx.adapter.eval}
    for q, (a, r) in values.items():
        c = np.flatnonzero((rel[q] > tol) & np.isfinite(rel[q])) if step else np.zeros(0, dtype=np.intp)
        if not len(c):
            continue
        slack = rounding_slack(fns[q], wi_all[c], wo[c], a[c], step)
        rel_c = relative_error(a[c], r[c], floor, floor_rel)
        scale = peak_of(r)
        denom = np.maximum(np.abs(r[c]), floor * scale)
        with np.errstate(divide="ignore", invalid="ignore"):
            excused = np.maximum(rel_c * denom - slack, 0.0) / np.where(denom > 0.0, denom, np.inf)
        rel[q] = rel[q].copy()
        rel[q][c] = np.where(np.isfinite(rel_c), excused, rel_c)
        slack_pairs[q] = int(np.count_nonzero(rel[q][c] <= tol))
    hard: list[str] = []
    for q, (a, _r) in values.items():
        bad = int(np.count_nonzero(~np.isfinite(a)))
        if bad:
            hard.append(f"{bad} non-finite {q}() values")
    max_rel = {q: float(np.max(e)) if e.size else 0.0 for q, e in rel.items()}
    worst_q = max(max_rel, key=lambda q: max_rel[q])
    i = int(np.argmax(rel[worst_q]))
    worst = {
        "quantity": worst_q,
        "relative_error": max_rel[worst_q],
        "wi": wi.tolist(),
        "wo": wo[i].tolist(),
        "source": "grid" if i < k else "sampled",
        "adapter_pdf": float(values["pdf"][0][i]),
        "reference_pdf": float(values["pdf"][1][i]),
        "adapter_eval": float(values["eval"][0][i]),
        "reference_eval": float(values["eval"][1][i]),
    }
    statistic = max(max_rel.values())
    passed = not hard and statistic <= tol
    if hard:
        reason = "; ".join(hard)
    elif not passed:
        reason = (f"{worst_q}() differs from the reference ({applied['convention']} convention, "
                  f"{applied['shadowing']} shadowing) by a relative {statistic:.3g} > tolerance {tol:g} "
                  f"at wo=({', '.join(f'{x:.4f}' for x in wo[i])}): adapter {worst['adapter_' + worst_q]:.6g}, "
                  f"reference {worst['reference_' + worst_q]:.6g}")
    else:
        reason = ""

    def summary(e: np.ndarray) -> dict[str, Any]:
        if not e.size:
            return {"max": 0.0, "p99": 0.0, "median": 0.0, "count": 0}
        finite = np.where(np.isfinite(e), e, np.finfo(float).max)
        return {"max": float(np.max(e)), "p99": float(np.quantile(finite, 0.99)),
                "median": float(np.median(finite)), "count": int(e.size)}

    details = DiffDetails(
        tolerance=tol,
        floor=floor,
        input_precision=precision,
        input_precision_source=precision_source,
        applied=applied,
        pairs=int(len(wo)),
        grid_pairs=k,
        sampled_pairs=int(len(sampled_wo)),
        max_relative_error=max_rel,
        grid={q: summary(e[:k]) for q, e in rel.items()},
        sampled={q: summary(e[k:]) for q, e in rel.items()},
        worst_pair=worst,
        # Absolute floor tied to the reference's peak (harness/checks/tolerance.py).
        floor_rel=floor_rel,
        peak_value={q: peak_of(r) for q, (_a, r) in values.items()},
        abs_floor={q: abs_floor(peak_of(r), floor_rel) if floor_rel > 0 else 0.0 for q, (_a, r) in values.items()},
        floored_pairs={q: int(np.count_nonzero((unfloored[q] > tol) & (rel[q] <= tol))) for q in values},
        condition_step=step,
        slack_pairs=slack_pairs,
    )
    data = {
        "shape": [len(z_edges) - 1, n_phi],
        "phi_edges": phi_edges.tolist(),
        "z_edges": z_edges.tolist(),
        "relative_error_pdf": np.minimum(rel["pdf"][:k], 1e300).reshape(len(z_edges) - 1, n_phi).tolist(),
        "relative_error_eval": np.minimum(rel["eval"][:k], 1e300).reshape(len(z_edges) - 1, n_phi).tolist(),
    }
    return ctx.result(
        "diff",
        status=Status.from_passed(passed),
        p_value=None,
        statistic=statistic,
        dof=None,
        samples=int(len(wo)),
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        hard_failures=hard,
        details=details,
        data=data if ctx.options.get("keep_histograms", True) else {},
    )
