"""Energy: the directional albedo ``A(wi) = integral of f(wi, wo) |cos_o| d wo`` is <= 1 (F <= 1),
and, for the reference models, the weak white furnace of the distribution (docs/math.md 3-4).

The integral runs over the whole sphere of ``wo``. For a BSDF that transmits (or declares indices
of refraction) ``f`` is the eta-unscaled BSDF: a radiance BTDF is multiplied by
``(eta(wo) / eta(wi))^2``, which removes the radiance change across the interface that it carries;
an adjoint (importance) BSDF is used as it is (docs/math.md 10).

The albedo is estimated independently of the adapter's sampler (a biased sampler cannot hide an
energy gain): a deterministic adaptive quadrature over the chi2 domain (lobe-adapted for narrow
lobes) gives ``A_quad`` with an error estimate, and an unbiased Monte Carlo estimate with a
defensive mixture proposal built from the quadrature cells (90 % proportional to the cell
integrals, 10 % uniform over the sphere) gives a mean and standard error. The statistical bound
is the one-sided z test of ``H0: A <= 1``: ``p = norm.sf((mean - 1) / se)``.

Weak white furnace (Heitz 2014, JCGT 3(2)): ``integral over h of G1(wo, h) max(0, wo.h) D(h)``
equals ``wo_z``. It is exact for GGX and Beckmann (tolerance 2e-3). AS-Blinn uses Beckmann's
Lambda with ``alpha = sqrt(2/(e+2))``, a documented approximation (docs/math.md 3: ~4 % at
(10, 100), ~21 % at (1, 30) near theta_o = 1.5 rad), so its tolerance is model-aware:
deviation in ``[-2e-3, 2e-3 + 0.75 max(alpha_x^2, alpha_y^2) (theta_o / 1.5)^2]`` (the
approximation only ever over-estimates the projected area), an envelope of the deviations
measured on the reference over exponents 0..1e4 and anisotropy up to 1000:1 (measured/envelope
<= 0.68; docs/checks.md lists them). Blinn exponents < 0 make ``D ~ h_z^B`` singular at the
horizon, beyond what the integrator can bound, so the weak furnace is skipped there.

Energy bound: with Smith masking, ``G2 <= G1(wi)``, so for F = 1 the albedo is at most
``W(wi) / wi_z`` (the weak furnace at ``wi``), which is exactly 1 for GGX and Beckmann. For
AS-Blinn the computed ``W(wi) / wi_z`` (> 1 at grazing) is the model-aware bound; everything else
is bounded by 1. The weak
furnace runs for the ``reference`` adapter, for any adapter exposing a distribution object
(``.dist`` or ``.bsdf.dist`` with ``D`` and ``G1``), and for reference model names when the
option ``weak_furnace = true`` is set.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from typing import Any

import numpy as np

from ..cell_directions import CellDirections, CellTable
from ..cell_directions import backend_for as cell_directions_backend
from ..domain import Domain
from ..integration import integrate_cells
from ..lobe_domain import lobe_alphas, lobe_domain, mirror_frame
from ..results import CheckResult, FurnaceDetails, Status
from ..statistics import normal_isf, normal_ppf, normal_sf
from .base import CheckContext
from .common import check_domain, chunk_sizes, overlapped, rows_of, run_batches
from .transmission import adjoint, both_sides, describe_transport, energy_scale, ior

MODELS = ("ggx", "beckmann", "blinn")
WEAK_THETAS = (0.0, 0.5, 1.0, 1.5)
WEAK_PHIS = (0.0, math.pi / 4, math.pi / 2)
WEAK_TOL = 2e-3
WI_MAX_THETA = 1.56  # rad; beyond it W(wi) / wi_z is not computed (the bound uses the envelope)
POWER = 0.8
DEFENSIVE = 0.1
CHUNK = 1 << 18
#: Rows per block of :func:`albedo_mc`'s elementwise work within a chunk (the temporaries of a block stay in cache).
MC_BLOCK = 1 << 14
#: Nodes per call of the weak furnace's numpy integrand: its ~20 temporaries of a batch stay in the
#: allocator's reused memory (the integrator's default 2^19 nodes take fresh pages every call, ~1.5x
#: the time); the values do not depend on the batch (elementwise formulas, per-region sums).
WEAK_BATCH = 1 << 13


def _distribution_of(ctx: CheckContext):
    """The adapter's microfacet distribution object, or the reference one when allowed; else None.

    A material the reference cannot build (no reference model, or its roughness under other keys)
    has none: its weak furnace is not applicable, and the albedo bound still runs.
    """
    inner = getattr(ctx.adapter, "inner", ctx.adapter)
    for obj in (getattr(inner, "dist", None), getattr(getattr(inner, "bsdf", None), "dist", None)):
        if obj is not None and callable(getattr(obj, "D", None)) and callable(getattr(obj, "G1", None)):
            return obj
    model = str(ctx.material.get("model", "")).lower()
    if model in MODELS and (ctx.adapter_spec == "reference" or ctx.options.get("weak_furnace", False)):
        from bsdfcheck.reference_impl.distributions import make_distribution
        from bsdfcheck.reference_impl.params import MaterialError, parse_material
        from bsdfcheck.reference_impl.renderer_conventions import model_material

        # The convention's alphas (renderer roughness keys, roughness_remap; docs/math.md section 1) with
        # the exact G1: the weak furnace identity holds for the exact Smith G1 only, and Walter's rational
        # G1 (g1=walter) is off by up to 0.35 %, beyond the tolerance.
        try:
            return make_distribution(parse_material(model_material(ctx.material)[0]))
        except MaterialError:
            return None
    return None


def _weak_furnace_absent(ctx: CheckContext) -> str:
    """Why the weak furnace did not run (the ``weak_furnace`` detail)."""
    if ctx.options.get("weak_furnace", False):
        return (f"not applicable (weak_furnace = true, but material model '{ctx.material.get('model', '')}' has no "
                f"reference distribution to build from this material)")
    return "not run (no reference distribution for this adapter)"


def blinn_tolerance(ex: float, ey: float, theta_o: float) -> float:
    """Model-aware upper weak-furnace tolerance of AS-Blinn with Beckmann masking (module docstring)."""
    a2 = max(2.0 / (ex + 2.0), 2.0 / (ey + 2.0))  # alpha^2 = 2 / (e + 2) (docs/math.md 3)
    return WEAK_TOL + 0.75 * a2 * (theta_o / 1.5) ** 2


def _broadcasts_w(dist) -> bool:
    """Whether ``dist`` is one of the reference distributions, whose ``G1(w, h)`` takes ``w`` as one
    ``(1, 3)`` row broadcast against ``h`` (elementwise formulas: the values of ``w`` repeated per row,
    bit for bit; tests/checks/test_checks.py). Another object (an adapter's own) gets ``w`` per row."""
    from bsdfcheck.reference_impl.distributions import GGX, Beckmann, Blinn, WalterBeckmann, WalterBlinn

    return type(dist) in (GGX, Beckmann, Blinn, WalterBeckmann, WalterBlinn)


def _near_side_sums(integrand, domain: Domain, kernel=None):
    """A :data:`bsdfcheck.integration.RegionFn` of the weak furnace on the domain whose pole is ``wo``.

    Its regions of ``tag = -1`` are the hemisphere ``wo.h < 0`` (the chart's ``z = -(1 - v^2) < 0``;
    its nodes have ``z <= -4e-3``: Gauss-Legendre nodes are interior, and those regions are never
    refined, their error being 0), where ``max(0, wo.h) = 0``; a reference distribution's ``G1(wo, .)``
    and ``D`` are finite there, so its integrand is exactly ``+0.0`` at every node and the rule's sum
    of such a region is ``+0.0``. Those regions get 0 without being evaluated; the others get
    :func:`bsdfcheck.integration.rule_sums`, the numpy path's own values (each region's sum is its
    own nodes', whatever the batch): the integrator's result bit for bit
    (tests/checks/test_checks.py compares it with the full evaluation). ``kernel(regions, order)``
    (optional, :func:`_kernel_sums`): the same sums of the near regions from the adapter's kernel, or
    ``None`` where it cannot (numpy then, from that call on).
    """
    from ..integration import rule_sums

    state = {"kernel": kernel}

    def sums(regions: np.ndarray, order: int) -> np.ndarray:
        out = np.zeros(len(regions))
        near = regions[:, 4] > 0.0
        fast = None if state["kernel"] is None else state["kernel"](regions[near], order)
        if fast is None:
            state["kernel"] = None
            fast = rule_sums(integrand, domain, regions[near], order, WEAK_BATCH)
        out[near] = fast
        return out

    return sums


def _kernel_sums(region_sums, dist, wo: np.ndarray, domain: Domain):
    """``region_sums(dist, wo, frame, regions, order)`` (an adapter's ``weak_furnace_regions``) bound to the
    furnace's ``dist``, ``wo`` and ``domain`` as a :data:`bsdfcheck.integration.RegionFn`; ``None`` without it."""
    if region_sums is None:
        return None

    def fn(regions: np.ndarray, order: int):
        return region_sums(dist, wo, domain.frame, regions, order)

    return fn


def weak_white_furnace(dist, material: dict[str, Any], wi: np.ndarray, n_acc: int = 10**6,
                       memo: dict[Any, Any] | None = None, memo_key: tuple | None = None,
                       region_sums=None) -> dict[str, Any]:
    """Weak white furnace ``W(wo) / wo_z - 1`` over a set of ``wo`` with per-direction tolerances.

    ``memo`` with ``memo_key`` (what identifies ``dist``: the adapter and its material): the
    integral of each direction is computed once per process and reused. It depends on the
    distribution and ``wo`` only (not on ``wi``, the seed or the sample count), so the fixed
    directions are shared by every ``wi`` of a material: the same numbers, computed once.

    ``region_sums(dist, wo, frame, regions, order)`` (optional: the reference adapter's
    ``weak_furnace_regions``, an OpenCL kernel): the integrator's rule sums of the integrand on whole
    regions, or ``None`` where it does not compute ``dist``'s (numpy then). The same nodes, weights
    and refinement; the sums agree with numpy's to rounding (docs/checks.md, "furnace").
    """
    name = getattr(dist, "name", str(material.get("model", "")))
    alphas = lobe_alphas(material)
    narrow = alphas is not None and alphas[0] < 0.05
    phis = WEAK_PHIS if (alphas is None or alphas[0] != alphas[1]) else (0.3,)
    dirs = [(t, p) for t in WEAK_THETAS for p in (phis if t > 0 else (0.0,))]
    t_i = math.acos(min(max(float(wi[2]), -1.0), 1.0))
    wi_row = 0.0 < t_i <= WI_MAX_THETA
    if wi_row:
        dirs.append((t_i, math.atan2(wi[1], wi[0])))
    blinn = name == "blinn"
    if blinn and min(dist.ex, dist.ey) < 0.0:
        return {"model": name, "directions": [], "passed": True, "skipped": "Blinn exponent < 0: D singular at horizon"}
    rows = []
    one_row = _broadcasts_w(dist)
    for k, (theta_o, phi_o) in enumerate(dirs):
        wo = np.array([math.sin(theta_o) * math.cos(phi_o), math.sin(theta_o) * math.sin(phi_o), math.cos(theta_o)])

        def integrand(h: np.ndarray, wo=wo) -> np.ndarray:
            # G1(wo, h) max(0, wo.h) D(h) (Heitz 2014, eq. 12); h below the horizon has D = 0.
            # A reference distribution gets wo as one row (its Lambda(wo) once, broadcast: the same values).
            w = wo[None, :] if one_row else np.broadcast_to(wo, h.shape)
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                return dist.G1(w, h) * np.maximum(0.0, h @ wo) * dist.D(h)

        if narrow:  # concentrated on the lobe of h around the normal
            assert alphas is not None  # narrow implies alphas
            domain = lobe_domain(np.array([0.0, 0.0, 1.0]), *alphas)
        else:  # pole at wo: the kink of max(0, wo.h) is the edge z = 0 of the domain
            frame = mirror_frame(np.array([-wo[0], -wo[1], wo[2]]))
            domain = Domain(np.linspace(0.0, 2 * math.pi, 65), np.linspace(-1.0, 1.0, 33), kind="grid", frame=frame)
        key = ("furnace.weak", *(memo_key or ()), theta_o, phi_o, n_acc)
        if memo is not None and memo_key is not None and key in memo:
            total, total_error = memo[key]
        else:
            # A reference distribution's integrand is exactly 0 on the far hemisphere of the domain
            # around wo (_near_side_sums): only the near one is evaluated, the same rule sums.
            kernel = _kernel_sums(region_sums, dist, wo, domain)
            region_fn = _near_side_sums(integrand, domain, kernel) if (one_row and not narrow) else kernel
            integ = integrate_cells(integrand, domain, n_acc, max_level=6, batch_points=WEAK_BATCH,
                                    region_fn=region_fn)
            total, total_error = integ.total, integ.total_error
            if memo is not None and memo_key is not None:
                memo[key] = (total, total_error)
        dev = total / wo[2] - 1.0
        err = total_error / wo[2]
        upper = (blinn_tolerance(dist.ex, dist.ey, theta_o) if blinn else WEAK_TOL) + err
        lower = WEAK_TOL + err
        rows.append(
            {
                "theta_o": theta_o,
                "phi_o": phi_o,
                "deviation": float(dev),
                "error": float(err),
                "tolerance": float(upper),
                "lower_tolerance": float(lower),
                "passed": bool(-lower <= dev <= upper),
                "is_wi": k == len(dirs) - 1 and wi_row,
            }
        )
    return {"model": name, "directions": rows, "passed": all(r["passed"] for r in rows)}


def _mc_terms_into(y: np.ndarray, f: np.ndarray, wo: np.ndarray, c: np.ndarray, inv_pdf: np.ndarray) -> int:
    """The Monte Carlo terms of a chunk into ``y``, in blocks of :data:`MC_BLOCK` rows (their temporaries stay in
    cache): ``Y = f |cos_o| / p(wo)`` with ``1 / p(wo) = area_c / q_c`` over solid angle (d omega = dz dphi; one
    value per cell, ``inv_pdf``), 0 where not finite. Returns how many were not finite."""
    bad = 0
    for b in range(0, len(c), MC_BLOCK):
        yb = f[b:b + MC_BLOCK] * np.abs(wo[b:b + MC_BLOCK, 2]) * inv_pdf[c[b:b + MC_BLOCK]]
        fin = np.isfinite(yb)
        bad += int(np.count_nonzero(~fin))
        y[b:b + MC_BLOCK] = np.where(fin, yb, 0.0)
    return bad


def albedo_mc(ctx: CheckContext, domain, cell_values: np.ndarray, n: int, seed: int, scale=None):
    """Unbiased albedo estimate with a defensive proposal over the domain's cells.

    ``scale(wi, wo)`` (optional) multiplies ``f``: the eta factor of a transmitting BSDF
    (:func:`bsdfcheck.checks.transmission.energy_scale`). Returns ``(mean, standard error,
    non-finite count)``: the same bits in any process (every sum is numpy's, in chunks of
    :data:`CHUNK` taken in order, whatever the threads of the process's BLAS). Each chunk is reported
    to ``ctx.progress`` (when set) as it is done.
    """
    bounds = domain.cell_bounds()
    area = (bounds[:, 1] - bounds[:, 0]) * (bounds[:, 3] - bounds[:, 2])
    v = np.where(np.isfinite(cell_values), np.maximum(cell_values, 0.0), 0.0)
    q = DEFENSIVE * area / area.sum()
    if v.sum() > 0:
        q = q + (1.0 - DEFENSIVE) * v / v.sum()
    q /= q.sum()
    inv_pdf = area / q  # 1 / p(wo) over solid angle in each cell (no cell with area has q = 0)
    # The cells and directions of the proposal: numpy, or the OpenCL kernel of the same cells (option
    # furnace_directions; bsdfcheck.cell_directions).
    mode = str(ctx.options.get("furnace_directions", "auto")).lower()
    table = CellTable(domain, q)
    directions = CellDirections(table, cell_directions_backend(domain, n, mode))
    rng = np.random.default_rng(seed)
    wi = ctx.wi_vector
    sums = {"s1": 0.0, "s2": 0.0, "bad": 0}
    sizes = chunk_sizes(n, CHUNK)
    # Chunk buffers reused from chunk to chunk (fresh arrays of a chunk's size take fresh pages each time): one
    # set, or two where the adapter declares fresh_outputs and run_batches draws the next chunk in a helper
    # thread while the adapter evaluates this one (the helper reduces a chunk before it draws into its slot
    # again). The random numbers drawn into them are those of rng.random(m) and rng.random((m, 2)).
    rows = sizes[0] if sizes else 0
    slots = 2 if overlapped(ctx.adapter, sizes) else 1
    buffers = itertools.cycle([(np.empty(rows), np.empty((rows, 2)), np.empty(rows, dtype=np.int64),
                                np.empty((rows, 3)), np.empty((rows, 3)), np.empty(rows)) for _ in range(slots)])
    w_all = np.empty((rows, 3))
    w_all[:] = wi

    def draw(m: int) -> tuple[np.ndarray, ...]:
        x_buf, r_buf, c_buf, wo_buf, w_buf, y_buf = next(buffers)
        x, r, c, wo = x_buf[:m], r_buf[:m], c_buf[:m], wo_buf[:m]
        rng.random(out=x)
        rng.random(out=r)
        directions(x, r, c, wo)
        w = w_buf[:m]
        np.copyto(w, w_all[:m])  # every row wi again, whatever the adapter did (a copy: ~3x a broadcast)
        return c, w, wo, y_buf[:m]

    def reduce(inputs: tuple[np.ndarray, ...], out: tuple[np.ndarray]) -> None:
        c, w, wo, y = inputs
        (f,) = out
        if scale is not None:
            f = f * scale(w, wo)
        sums["bad"] += _mc_terms_into(y, f, wo, c, inv_pdf)
        # numpy's pairwise sums of the whole chunk, not BLAS's dot: a threaded ddot splits the sum by its
        # thread count (the cores a process may use, fewer in a --jobs worker), which changes the last bits of se.
        sums["s1"] += float(y.sum())
        sums["s2"] += float(np.sum(y * y))

    run_batches(ctx.adapter, sizes, draw, lambda b: (ctx.adapter.eval(b[1], b[2]),), reduce, ctx.progress,
                what="eval()", thread="bsdfcheck-furnace")
    s1, s2, bad = sums["s1"], sums["s2"], int(sums["bad"])
    mean = s1 / n
    var = max(s2 / n - mean * mean, 0.0) * n / max(n - 1, 1)
    return mean, math.sqrt(var / n), bad


def run_furnace(ctx: CheckContext) -> CheckResult:
    """Energy bound on the albedo (statistical) plus the weak white furnace of reference models."""
    t0 = time.perf_counter()
    wi = ctx.wi_vector
    domain = check_domain(ctx)
    scaled = both_sides(ctx.adapter)  # a one-sided BSDF has no value across the surface
    # Its material's `eta` may be a conductor's: the indices are read only for BSDFs of both sides.
    ext_ior, int_ior = ior(ctx) if scaled else (1.0, 1.0)
    is_adjoint = adjoint(ctx) if scaled else False

    def scale(w: np.ndarray, wo: np.ndarray) -> np.ndarray:
        # The eta-unscaled BSDF over the whole sphere (docs/math.md 10): 1 on wi's side.
        return energy_scale(w, wo, ext_ior, int_ior, is_adjoint)

    wi_rows = rows_of(wi)

    def fcos(wo: np.ndarray) -> np.ndarray:
        w = wi_rows(len(wo))
        f = ctx.adapter.eval(w, wo)
        if scaled:
            f = f * scale(w, wo)
        return f * np.abs(wo[:, 2])

    n = ctx.samples
    integ = integrate_cells(fcos, domain, n, max_level=int(ctx.options.get("max_level", 10)))
    quad = float(np.sum(np.where(np.isfinite(integ.values), integ.values, 0.0)))
    quad_err = float(integ.total_error) if np.isfinite(integ.total_error) else float("inf")
    mean, se, bad = albedo_mc(ctx, domain, integ.values, n, ctx.seed, scale if scaled else None)
    hard: list[str] = []
    if bad or not np.all(np.isfinite(integ.values)):
        hard.append(f"eval() returned NaN/Inf ({bad} of {n} Monte Carlo directions)")
    weak = None
    bound = 1.0
    dist = None if ctx.options.get("weak_furnace") is False else _distribution_of(ctx)
    if dist is not None:
        # The reference adapter's kernel for its own distribution (option no_fast_path: numpy, as chi2's).
        fast = not ctx.options.get("no_fast_path", False) and ctx.adapter.has("weak_furnace_regions")
        weak = weak_white_furnace(dist, ctx.material, wi, memo=ctx.memo,
                                  memo_key=(ctx.adapter_spec, json.dumps(ctx.material, sort_keys=True, default=str),
                                            getattr(ctx.adapter, "channel_index", None), fast),
                                  region_sums=ctx.adapter.inner.weak_furnace_regions if fast else None)
        if weak.get("model") == "blinn":
            rows = [r for r in weak["directions"] if r["is_wi"]]
            if rows:
                bound = 1.0 + max(0.0, rows[0]["deviation"]) + rows[0]["error"]
            elif weak["directions"]:
                bound = 1.0 + blinn_tolerance(dist.ex, dist.ey, math.pi / 2)
        if not weak["passed"]:
            worst = max(weak["directions"], key=lambda r: abs(r["deviation"]) - r["tolerance"])
            hard.append(
                f"weak white furnace of {weak['model']}: deviation {worst['deviation']:+.4f} at theta_o "
                f"{worst['theta_o']:.2f} rad, phi_o {worst['phi_o']:.2f} beyond tolerance {worst['tolerance']:.4f}"
            )
    if quad - quad_err > bound + 1e-3:
        hard.append(f"quadrature albedo {quad:.5f} (+- {quad_err:.1e}) exceeds {bound:.4g}: energy gain")
    if se > 0:
        z = (mean - bound) / se
        p_value = normal_sf(z)
    else:
        z = 0.0
        p_value = 1.0 if mean <= bound else 0.0
    z_alpha = normal_isf(ctx.alpha)
    upper = mean + z_alpha * se
    passed = not hard and p_value > ctx.alpha
    if hard:
        reason = "; ".join(hard)
    elif not passed:
        reason = (
            f"albedo {mean:.5f} +- {se:.1e} exceeds {bound:.4g} (energy gain): one-sided p = {p_value:.3g} <= "
            f"alpha = {ctx.alpha:.3g}"
        )
    else:
        reason = ""
    return ctx.result(
        "furnace",
        status=Status.from_passed(passed),
        p_value=p_value,
        statistic=float(z),
        dof=None,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={
            "smallest_energy_excess": float((z_alpha + normal_ppf(POWER)) * se),
            "power": POWER,
            "samples": n,
        },
        hard_failures=hard,
        details=FurnaceDetails(
            albedo_mc=mean,
            albedo_mc_se=se,
            albedo_upper_confidence=upper,
            energy_bound=bound,
            albedo_quadrature=quad,
            albedo_quadrature_error=quad_err,
            domain=domain.describe(),
            weak_furnace=weak if weak is not None else _weak_furnace_absent(ctx),
            extra={"transport": describe_transport(ctx)} if scaled else {},
        ),
    )
