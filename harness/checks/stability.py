"""Stability at the extremes (docs/math.md 4 and 7), through the adapter protocol.

Sweeps, for the model of the material under test (every other key is kept):

- GGX / Beckmann: alpha 1e-4 .. 2 and anisotropy 1000:1; AS-Blinn: exponents -1.9 .. 1e7 and
  anisotropy 1000:1 (other models: the material itself only);
- cos(theta_i) from 1e-6 to 1 at three azimuths;
- u1, u2 at 0, 2^-24, 0.25, 0.5, 0.75, 1 - 2^-24 and their neighbours (+-2^-20, +-2^-19), plus
  random u. Continuity is tested at the interior special values (0.25, 0.5, 0.75): u need not be
  periodic (Beckmann VNDF's u1 is not an azimuth), so no stencil wraps around 0 or 1.

It flags NaN/Inf pdf or weight and negative pdf (of samples not marked failed by an exact zero
weight or pdf), non-finite ``wo`` (of any sample), non-unit ``wo`` (of live samples),
NaN/Inf/negative ``pdf()`` / ``eval()`` (at the sampled ``wo``, at grazing ``wo`` and below the horizon), and
discontinuities of ``wo`` at the special u values (a jump more than ``JUMP_RATIO`` times the
neighbouring steps, e.g. the ``atan(tan)`` quarter-point flip). Deterministic: no p-value.

For the reference adapter it also maps the float32 OpenCL sampler against the float64 oracle
(``bsdfcheck.reference_impl.opencl_backend``, when present) and reports where precision runs out; the map
informs, it does not fail the check. Option ``stability_sweep``: ``full`` (default) or
``material`` (only the material under test).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

from ..results import CheckResult, StabilityDetails, Status
from .base import CheckContext
from .common import protocol_failed, spherical, vec_list

U_SPECIALS = (0.0, 2.0**-24, 0.25, 0.5, 0.75, 1.0 - 2.0**-24)
DELTA = 2.0**-20
JUMP_RATIO = 20.0
JUMP_ABS = 1e-4  # above float32 rounding noise of wo (~1e-6), far below a half-plane flip (~1)
UNIT_TOL = 1e-5
COS_I = (1e-6, 1e-4, 1e-2, 0.1, 0.5, 0.9, 1.0)
PHI_I = (0.0, 0.6, math.pi / 2)
ALPHA_SWEEP = [(a, a) for a in (1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0, 2.0)] + [(1e-3, 1.0), (1.0, 1e-3), (2e-3, 2.0)]
EXP_SWEEP = [(e, e) for e in (-1.9, -1.0, 0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6, 1e7)] + [
    (1.0, 1000.0),
    (1e4, 10.0),
    (1e7, 1e4),
]
N_RANDOM = 2048
ISSUE_KINDS = (
    "nan_inf_pdf",
    "nan_inf_weight",
    "negative_pdf",
    "non_finite_wo",
    "non_unit_wo",
    "nan_inf_pdf_eval",
    "negative_pdf_eval",
    "nan_inf_eval",
    "negative_eval",
    "discontinuity",
)


def sweep_materials(material: dict[str, Any], mode: str = "full") -> list[dict[str, Any]]:
    """The materials of the sweep: the material itself first, then its model's extremes."""
    out = [dict(material)]
    if mode != "full":
        return out
    model = str(material.get("model", "")).lower()
    base = {k: v for k, v in material.items() if k not in ("alpha", "alpha_u", "alpha_v", "exponent",
                                                              "exponent_u", "exponent_v")}
    if model in ("ggx", "beckmann"):
        out += [{**base, "alpha_u": a, "alpha_v": b} for a, b in ALPHA_SWEEP]
    elif model == "blinn":
        out += [{**base, "exponent_u": a, "exponent_v": b} for a, b in EXP_SWEEP]
    return out


def incident_directions() -> np.ndarray:
    """The swept incident directions (cos theta_i from 1e-6 to 1)."""
    dirs = []
    for c in COS_I:
        for p in PHI_I if c < 1.0 else (0.0,):
            dirs.append(spherical(np.array(c), np.array(p)))
    return np.array(dirs)


def _u_axis() -> np.ndarray:
    """Special values with neighbours at +-DELTA and +-2 DELTA (circular in [0, 1))."""
    vals = []
    for s in U_SPECIALS:
        for k in (-2, -1, 0, 1, 2):
            vals.append((s + k * DELTA) % 1.0)
    return np.array(vals)


def _jumps(wo: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Discontinuity flags of 5-point stencils ``(s-2d, s-d, s, s+d, s+2d)``: shape (M, 5, 3) -> (M,)."""
    d = np.linalg.norm(np.diff(wo, axis=1), axis=-1)  # (M, 4) steps
    ok = live[:, :-1] & live[:, 1:]
    d = np.where(ok, d, np.nan)
    centre = np.fmax(d[:, 1], d[:, 2])  # steps touching s
    outer = np.fmax(d[:, 0], d[:, 3])
    with np.errstate(invalid="ignore"):
        jump = (centre > JUMP_RATIO * outer + JUMP_ABS) & np.isfinite(outer)
    return jump


class _Tally:
    def __init__(self):
        self.counts = dict.fromkeys(ISSUE_KINDS, 0)
        self.examples: dict[str, dict[str, Any]] = {}
        self.samples = 0

    def add(self, kind: str, mask: np.ndarray, example):
        n = int(np.count_nonzero(mask))
        if n:
            self.counts[kind] += n
            if kind not in self.examples:
                self.examples[kind] = example(int(np.flatnonzero(mask)[0]))


def _probe(adapter, material: dict[str, Any], wi: np.ndarray, tally: _Tally, rng) -> None:
    ax = _u_axis()
    n_ax = len(ax)
    u1, u2 = np.meshgrid(ax, ax, indexing="ij")
    grid = np.stack([u1.ravel(), u2.ravel()], -1)
    u = np.concatenate([grid, rng.random((N_RANDOM, 2))])
    w = np.broadcast_to(wi, (len(u), 3)).copy()
    wo, pdf, weight = adapter.sample(w, u)
    tally.samples += len(u)

    def ex(i, extra=None):
        d = {"material": material, "wi": vec_list(wi), "u": vec_list(u[i]), "wo": vec_list(wo[i]),
             "pdf": float(pdf[i]), "weight": float(weight[i])}
        if extra:
            d.update(extra)
        return d

    # A sample marked failed by an exact zero weight or pdf (the protocol) carries no usable value;
    # everything else must be finite and non-negative.
    marked_failed = protocol_failed(pdf, weight)
    tally.add("nan_inf_pdf", ~np.isfinite(pdf) & ~marked_failed, ex)
    tally.add("nan_inf_weight", ~np.isfinite(weight) & ~marked_failed, ex)
    tally.add("negative_pdf", (pdf < 0.0) & ~marked_failed, ex)
    live = ~protocol_failed(pdf, weight) & np.isfinite(pdf) & np.isfinite(weight)
    fin = np.all(np.isfinite(wo), axis=1)
    tally.add("non_finite_wo", ~fin, ex)  # even for failed samples: renderers may touch wo first
    norm = np.linalg.norm(np.where(fin[:, None], wo, 0.0), axis=1)
    tally.add("non_unit_wo", live & fin & (np.abs(norm - 1.0) > UNIT_TOL), ex)
    live &= fin
    # pdf() and eval() at the sampled directions and at grazing / mirror directions.
    phis = np.array([0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi])
    graze = np.concatenate([spherical(np.full(4, c), phis) for c in (0.0, 1e-6, 1e-3)])
    mirror = np.array([[-wi[0], -wi[1], wi[2]]])
    below = np.concatenate([mirror * np.array([1.0, 1.0, -1.0]), spherical(np.full(4, -0.5), phis)])
    probe_wo = np.concatenate([wo[live], graze, mirror, below])
    pw = np.broadcast_to(wi, probe_wo.shape).copy()
    p2 = adapter.pdf(pw, probe_wo)
    f = adapter.eval(pw, probe_wo)

    def ex2(i):
        return {"material": material, "wi": vec_list(wi), "wo": vec_list(probe_wo[i]),
                "pdf_eval": float(p2[i]), "eval": float(f[i])}

    tally.add("nan_inf_pdf_eval", ~np.isfinite(p2), ex2)
    tally.add("negative_pdf_eval", p2 < 0.0, ex2)
    tally.add("nan_inf_eval", ~np.isfinite(f), ex2)
    tally.add("negative_eval", f < 0.0, ex2)
    # Continuity at the special values, along u1 (u2 fixed) and along u2 (u1 fixed).
    g_wo = wo[: n_ax * n_ax].reshape(n_ax, n_ax, 3)
    g_live = live[: n_ax * n_ax].reshape(n_ax, n_ax)
    centres = [5 * k + 2 for k in range(len(U_SPECIALS))]
    for axis in (0, 1):
        for k, c in enumerate(centres):
            if not (2 * DELTA <= U_SPECIALS[k] <= 1.0 - 2 * DELTA):
                continue  # u need not be periodic (e.g. Beckmann VNDF): no stencil wraps around 0 or 1
            sl = slice(c - 2, c + 3)
            if axis == 0:
                st_wo, st_live = g_wo[sl].transpose(1, 0, 2), g_live[sl].T
                fixed = ax
            else:
                st_wo, st_live = g_wo[:, sl], g_live[:, sl]
                fixed = ax
            jump = _jumps(st_wo, st_live)
            if np.any(jump):
                j = int(np.flatnonzero(jump)[0])
                uu = [float(U_SPECIALS[k]), float(fixed[j])] if axis == 0 else [float(fixed[j]), float(U_SPECIALS[k])]
                tally.counts["discontinuity"] += int(np.count_nonzero(jump))
                tally.examples.setdefault(
                    "discontinuity",
                    {"material": material, "wi": vec_list(wi), "u": uu, "axis": f"u{axis + 1}",
                     "wo_stencil": [vec_list(v) for v in st_wo[j]]},
                )


def float32_map(material: dict[str, Any]) -> dict[str, Any] | str:
    """float32 OpenCL sampler vs the float64 oracle over alpha x cos(theta_i), or 'unavailable'."""
    try:
        from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler, opencl_available
    except ImportError:
        return "unavailable (bsdfcheck.reference_impl.opencl_backend not installed)"
    try:
        if not opencl_available():
            return "unavailable (no OpenCL device)"
    except Exception as exc:  # noqa: BLE001 - optional backend
        return f"unavailable ({type(exc).__name__}: {exc})"
    from bsdfcheck.reference_impl.bsdf import ConductorBSDF

    rng = np.random.default_rng(12345)
    rows: list[dict[str, Any]] = []
    for mat in sweep_materials(material):
        try:
            ref = ConductorBSDF(mat)
            cl = OpenCLSampler(ref.material, precision="float32")
        except Exception as exc:  # noqa: BLE001
            rows.append({"material": mat, "error": f"{type(exc).__name__}: {exc}"})
            continue
        for c in (1e-4, 1e-2, 0.5, 1.0):
            wi1 = spherical(np.array(c), np.array(0.6))
            u = rng.random((4096, 2))
            wi = np.broadcast_to(wi1, (len(u), 3)).copy()
            wo64, p64, w64 = ref.sample(wi, u)
            wo32, p32, w32 = (np.asarray(a, dtype=np.float64) for a in cl.sample(wi, u))
            ok64, ok32 = p64 > 0, p32 > 0
            both = ok64 & ok32
            with np.errstate(invalid="ignore", divide="ignore"):
                ang = np.arccos(np.clip(np.sum(wo64 * wo32, axis=1), -1.0, 1.0))
                rp = np.abs(p32 - p64) / p64
                rw = np.abs(w32 - w64) / np.abs(w64)

            def med(a: np.ndarray, both=both) -> float | None:
                return float(np.nanmedian(a[both])) if both.any() else None

            row: dict[str, Any] = {
                "material": mat,
                "cos_theta_i": c,
                "status_mismatch_share": float(np.mean(ok64 != ok32)),
                "median_angle_error_rad": med(ang),
                "median_pdf_rel_error": med(rp),
                "median_weight_rel_error": med(rw),
            }
            row["precision_ran_out"] = bool(
                row["status_mismatch_share"] > 0.01 or (row["median_pdf_rel_error"] or 0.0) > 1e-3
            )
            rows.append(row)
    return {"rows": rows, "ran_out": [r for r in rows if r.get("precision_ran_out")]}


def run_stability(ctx: CheckContext) -> CheckResult:
    """Sweep materials, incident directions and special random numbers through the adapter."""
    from bsdfcheck.adapters.loader import load_adapter

    t0 = time.perf_counter()
    mode = str(ctx.options.get("stability_sweep", "full"))
    rng = np.random.default_rng(ctx.seed)
    tally = _Tally()
    rejected = []
    mats = sweep_materials(ctx.material, mode)
    wis = incident_directions()
    for i, mat in enumerate(mats):
        if i == 0:
            adapter = ctx.adapter
        else:
            try:
                adapter = load_adapter(ctx.adapter_spec, mat)
            except (BadInputError, AdapterError) as exc:  # a swept material the adapter does not support
                rejected.append({"material": mat, "reason": str(exc)})
                continue
        with np.errstate(all="ignore"):  # extremes raise floating-point warnings by design
            for wi in wis:
                _probe(adapter, mat, wi, tally, rng)
    bad = {k: v for k, v in tally.counts.items() if v}
    passed = not bad
    labels = {
        "nan_inf_pdf": "NaN/Inf pdf from sample()",
        "nan_inf_weight": "NaN/Inf weight from sample()",
        "negative_pdf": "negative pdf from sample()",
        "non_finite_wo": "non-finite wo",
        "non_unit_wo": "wo off the unit sphere",
        "nan_inf_pdf_eval": "NaN/Inf pdf()",
        "negative_pdf_eval": "negative pdf()",
        "nan_inf_eval": "NaN/Inf eval()",
        "negative_eval": "negative eval()",
        "discontinuity": "discontinuity of wo at a special u",
    }
    reason = ""
    if not passed:
        parts = []
        for k, v in bad.items():
            e = tally.examples.get(k, {})
            wi_first = np.round(e.get("wi", []), 7).tolist()
            where = f" (first: material {e.get('material')}, wi {wi_first}, u {e.get('u')})"
            parts.append(f"{labels[k]}: {v}{where}")
        reason = "; ".join(parts)
    f32 = float32_map(ctx.material) if ctx.adapter_spec == "reference" and ctx.options.get("float32_map", True) else (
        "not applicable (reference adapter only)"
    )
    return ctx.result(
        "stability",
        status=Status.from_passed(passed),
        p_value=None,
        statistic=float(sum(bad.values())),
        dof=None,
        samples=tally.samples,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={
            "materials": len(mats) - len(rejected),
            "incident_directions": len(wis),
            "u_specials": list(U_SPECIALS),
            "neighbour_step": DELTA,
            "samples": tally.samples,
        },
        details=StabilityDetails(
            counts=tally.counts,
            examples=tally.examples,
            rejected_materials=rejected,
            sweep=mode,
            float32_map=f32,
            float32_map_summary=f32 if isinstance(f32, str) else f"{len(f32['ran_out'])} of {len(f32['rows'])} "
            "(material, cos theta_i) cells where float32 precision runs out",
        ),
    )
