"""Evidence that reciprocity's pairs beyond ``rtol`` on Mitsuba 3's ``roughdielectric`` are float32 rounding.

Usage (from the repository root)::

    .venv/bin/python benchmarks/mitsuba_reciprocity_float32.py [--material M] [--wi-theta T] [--pairs N]

Any other (reflecting) plugin: the pairs beyond ``rtol`` per channel, how grazing and how opposite
they are, and the share of the rounding slack they need. For ``roughdielectric``, for the
reciprocity check's own pairs (``stratified_pairs``) it evaluates Mitsuba's ``f(wi, wo)`` and
``f(wo, wi)`` and Walter et al. 2007's rough dielectric written as Mitsuba writes it (GGX or
Beckmann with Walter's G1 approximation, separable G, Fresnel of ``dot(wi, m)``), in float64:

- on the exact (float64, unit) pairs: the true values, reciprocal to float64 precision;
- on the same pairs rounded to float32 (what Mitsuba receives): not unit vectors any more, so
  ``1 - F`` from the dense side moves where ``cos_t^2 = 1 - eta^2 (1 - cos_i^2)`` is near 0 (the
  critical angle) even in exact arithmetic.

It prints the pairs beyond ``rtol + floor`` before the rounding slack, how many are near the critical
angle or grazing, and how far Mitsuba's values are from the true ones in units of the check's
rounding slack (``bsdfcheck.checks.tolerance.rounding_slack``; below 1 means the slack covers it).
docs/math.md 10 ("Float32 rounding in reciprocity") quotes its output.
"""

from __future__ import annotations

import argparse

import numpy as np

MATERIAL = "mitsuba:roughdielectric,distribution=ggx,alpha=0.3,int_ior=1.5,ext_ior=1"


def walter(wi: np.ndarray, wo: np.ndarray, alpha: float, eta_rel: float, beckmann: bool) -> tuple[np.ndarray, ...]:
    """``(f, cos_t^2)``: Walter et al. 2007's radiance BSDF (no cosine) as Mitsuba 3 writes it, float64.

    ``cos_t^2`` is the Fresnel term's ``1 - eta_ti^2 (1 - cos_i^2)`` at ``cos_i = dot(wi, m)``.
    """
    ci, co = wi[:, 2], wo[:, 2]
    refl = ci * co > 0
    eta = np.where(ci > 0, eta_rel, 1.0 / eta_rel)
    m = wi + wo * np.where(refl, 1.0, eta)[:, None]
    m = m / np.linalg.norm(m, axis=1, keepdims=True)
    m = m * np.sign(m[:, 2:3])
    if beckmann:
        t2 = (m[:, 0] ** 2 + m[:, 1] ** 2) / (alpha * alpha * m[:, 2] ** 2)
        d = np.exp(-t2) / (np.pi * alpha * alpha * m[:, 2] ** 4)
    else:
        d = 1.0 / (np.pi * alpha * alpha * ((m[:, 0] ** 2 + m[:, 1] ** 2) / alpha**2 + m[:, 2] ** 2) ** 2)

    def g1(v: np.ndarray) -> np.ndarray:
        if beckmann:  # Walter's rational approximation, as Mitsuba uses it
            a = np.abs(v[:, 2]) / (alpha * np.hypot(v[:, 0], v[:, 1]))
            g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a) / (1 + 2.276 * a + 2.577 * a * a))
        else:
            g = 2.0 / (1.0 + np.sqrt(1.0 + alpha * alpha * (v[:, 0] ** 2 + v[:, 1] ** 2) / v[:, 2] ** 2))
        return np.where(np.sum(v * m, axis=1) * v[:, 2] > 0, g, 0.0)

    c = np.sum(wi * m, axis=1)
    eta_it = np.where(c >= 0, eta_rel, 1.0 / eta_rel)
    ct2 = 1.0 - (1.0 - c * c) / eta_it**2
    ca, ct = np.abs(c), np.sqrt(np.maximum(ct2, 0.0))
    a_s = (ca - eta_it * ct) / (ca + eta_it * ct)
    a_p = (ct - eta_it * ca) / (ct + eta_it * ca)
    fr = np.where(ct2 <= 0, 1.0, 0.5 * (a_s**2 + a_p**2))
    dg = d * g1(wi) * g1(wo)
    dim, dom = c, np.sum(wo * m, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        trans = (1.0 - fr) * np.abs(dg * dim * dom / (ci * (dim + eta * dom) ** 2))  # eta^2 * inv_eta^2 = 1
        value = np.where(refl, fr * dg / (4.0 * np.abs(ci)), trans) / np.abs(co)
    return value, ct2


def ctx_for(ad, mat: dict, args: argparse.Namespace):
    """The reciprocity check's context for ``args``."""
    from bsdfcheck.checks import CheckContext
    from bsdfcheck.results import IncidentDirection

    return CheckContext(adapter=ad, adapter_spec="mitsuba", material=mat, material_spec=args.material,
                        wi=IncidentDirection(args.wi_theta, 30.0), samples=int(args.pairs), seed=1, alpha=0.01)


def classify(ctx, ad) -> int:
    """Any other plugin: the pairs beyond ``rtol + floor`` per channel, where they are, and the slack they need."""
    from bsdfcheck.checks.reciprocity import _peak, stratified_pairs
    from bsdfcheck.checks.tolerance import FLOAT32_EPS, FLOAT32_TINY, rounding_slack
    from bsdfcheck.checks.transmission import both_sides
    from bsdfcheck.checks.weight import CONDITION_ULPS

    wi, wo = stratified_pairs(ctx, ctx.samples, 1)
    if both_sides(ad) and getattr(ad, "transmits", False):
        raise SystemExit("a transmitting plugin other than roughdielectric: not covered by this script")
    e1, e2 = ad.eval(wi, wo), ad.eval(wo, wi)
    scale = np.fmax(_peak(ctx, wi, False, 1.0, 1.0), _peak(ctx, wo, False, 1.0, 1.0))
    print(f"{ctx.material_spec} at wi theta {ctx.wi.theta_deg:g}: {len(wi)} pairs")
    for c in range(e1.shape[1]):
        a, b = e1[:, c], e2[:, c]
        floor = np.maximum(FLOAT32_EPS * scale[:, c], FLOAT32_TINY)
        big = np.maximum(np.abs(a), np.abs(b))
        with np.errstate(invalid="ignore", divide="ignore"):
            err = np.where(big > 0, np.maximum(np.abs(a - b) - floor, 0.0) / big, 0.0)
        bad = np.flatnonzero(err > 1e-4)
        if not len(bad):
            print(f"  channel {c}: no pair beyond rtol 1e-4 + floor")
            continue
        lo = np.minimum(np.abs(wi[bad, 2]), np.abs(wo[bad, 2]))
        hi = np.maximum(np.abs(wi[bad, 2]), np.abs(wo[bad, 2]))
        opposite = np.linalg.norm(wi[bad, :2] + wo[bad, :2], axis=1)
        fn = lambda x, y, c=c: ad.eval(x, y)[:, c]  # noqa: E731
        step = CONDITION_ULPS * FLOAT32_EPS
        sl = rounding_slack(fn, wi[bad], wo[bad], a[bad], step) + rounding_slack(fn, wo[bad], wi[bad], b[bad], step)
        need = np.abs(a[bad] - b[bad]) / sl
        print(f"  channel {c}: {len(bad)} pairs beyond rtol 1e-4 + floor (max {err.max():.3g}); smaller |cos| max "
              f"{lo.max():.2g}, larger |cos| max {hi.max():.2g}, |wi_xy + wo_xy| max {opposite.max():.2g}; "
              f"|f1 - f2| / rounding slack max {np.nanmax(need):.3g}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from bsdfcheck.checks.reciprocity import _peak, stratified_pairs
    from bsdfcheck.checks.tolerance import FLOAT32_EPS, FLOAT32_TINY, rounding_slack
    from bsdfcheck.checks.transmission import reciprocity_scales
    from bsdfcheck.checks.weight import CONDITION_ULPS
    from bsdfcheck.executor import cached_adapter
    from bsdfcheck.materials import parse_material_string

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--material", default=MATERIAL)
    ap.add_argument("--wi-theta", type=float, default=45.0)
    ap.add_argument("--pairs", type=float, default=1e6)
    args = ap.parse_args(argv)
    mat = parse_material_string(args.material, base_dir="plans")
    ad = cached_adapter("mitsuba", mat)
    if mat.get("plugin") != "roughdielectric":
        return classify(ctx_for(ad, mat, args), ad)
    alpha, eta_rel = float(mat["alpha"]), float(mat["int_ior"]) / float(mat["ext_ior"])
    beck = str(mat.get("distribution", "beckmann")) == "beckmann"
    ctx = ctx_for(ad, mat, args)
    wi, wo = stratified_pairs(ctx, int(args.pairs), 1)
    wi32, wo32 = (w.astype(np.float32).astype(np.float64) for w in (wi, wo))
    s1, s2 = reciprocity_scales(wi, wo, 1.0, eta_rel, False)
    e1, e2 = ad.eval(wi, wo)[:, 0], ad.eval(wo, wi)[:, 0]
    t1, ct2_1 = walter(wi, wo, alpha, eta_rel, beck)
    t2, ct2_2 = walter(wo, wi, alpha, eta_rel, beck)
    r1, _ = walter(wi32, wo32, alpha, eta_rel, beck)
    r2, _ = walter(wo32, wi32, alpha, eta_rel, beck)
    peak = np.fmax(_peak(ctx, wi, True, 1.0, eta_rel), _peak(ctx, wo, True, 1.0, eta_rel))[:, 0]
    floor = np.maximum(FLOAT32_EPS * peak, FLOAT32_TINY)

    def beyond(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        big = np.maximum(np.abs(a), np.abs(b))
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(big > 0, np.maximum(np.abs(a - b) - floor, 0.0) / big, 0.0)

    err, err_true, err_r32 = beyond(e1 * s1, e2 * s2), beyond(t1 * s1, t2 * s2), beyond(r1 * s1, r2 * s2)
    bad = np.flatnonzero(err > 1e-4)
    print(f"{args.material} at wi theta {args.wi_theta:g}: {len(wi)} pairs")
    both = (t1 > 0) & (e1 > 0)
    print(f"  Mitsuba vs the float64 formula on the exact pairs: median relative difference "
          f"{np.median(np.abs(e1[both] / t1[both] - 1)):.2g}")
    print(f"  reciprocity beyond rtol 1e-4 + floor: Mitsuba {len(bad)} pairs (max {err.max():.3g}); float64 formula "
          f"on the exact pairs {np.sum(err_true > 1e-4)} (max {err_true.max():.2g}); float64 formula on the "
          f"float32-rounded pairs {np.sum(err_r32 > 1e-4)} (max {err_r32.max():.3g})")
    if not len(bad):
        return 0
    crit = np.minimum(np.abs(ct2_1[bad]), np.abs(ct2_2[bad])) < 1e-2
    graze = np.minimum(np.abs(wi[bad, 2]), np.abs(wo[bad, 2])) < 1e-3
    print(f"  of Mitsuba's {len(bad)}: {crit.sum()} within cos_t^2 < 0.01 of the critical angle, {graze.sum()} grazing "
          f"(|cos| < 1e-3), {np.sum(~crit & ~graze)} neither")
    step = CONDITION_ULPS * FLOAT32_EPS
    channel = lambda a, b: ad.eval(a, b)[:, 0]  # noqa: E731
    sl1 = rounding_slack(channel, wi[bad], wo[bad], e1[bad], step)
    sl2 = rounding_slack(channel, wo[bad], wi[bad], e2[bad], step)
    with np.errstate(invalid="ignore", divide="ignore"):
        u1 = np.abs(e1[bad] - t1[bad]) / sl1
        u2 = np.abs(e2[bad] - t2[bad]) / sl2
        need = np.abs(e1[bad] * s1[bad] - e2[bad] * s2[bad]) / (s1[bad] * sl1 + s2[bad] * sl2)
    print(f"  |Mitsuba - true| in units of its rounding slack ({CONDITION_ULPS:g} eps32): f(wi,wo) max "
          f"{np.nanmax(u1):.3g}, f(wo,wi) max {np.nanmax(u2):.3g}; |f1 s1 - f2 s2| / slack max {np.nanmax(need):.3g}")
    print("  worst pairs: wi, wo, cos_t^2 (both orders), Mitsuba f1 s1, f2 s2, true value, error")
    for j in np.argsort(-err[bad])[:5]:
        b = bad[j]
        print(f"    wi {np.round(wi[b], 5).tolist()} wo {np.round(wo[b], 5).tolist()} cos_t^2 {ct2_1[b]:.3g}, "
              f"{ct2_2[b]:.3g}: {e1[b] * s1[b]:.6g}, {e2[b] * s2[b]:.6g}, true {t1[b] * s1[b]:.6g}; {err[b]:.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
