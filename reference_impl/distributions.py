"""The three anisotropic microfacet distributions in numpy float64: the oracle.

Every formula follows ``docs/math.md`` (sections 2 and 3); the line comments name the
source paper. Directions are ``(N, 3)`` arrays in the local frame (z = normal, x = the axis
``alpha_u`` / ``exponent_u`` acts along). Random numbers are ``(N, 2)`` arrays in [0, 1).

This module is written to be read: one small function per formula, no tricks beyond the
numerically robust forms that docs/math.md section 7 asks for.
"""

from __future__ import annotations

import numpy as np

from ..scipy_modules import load_scipy
from .geometry import TWO_PI
from .params import Material

__all__ = ["TWO_PI", "SQRT_PI", "Distribution", "GGX", "Beckmann", "WalterBeckmann", "Blinn", "WalterBlinn",
           "h_from_tan2", "make_distribution", "G1_FORMS"]

#: The forms of the Smith ``G1`` a distribution can be built with (:func:`make_distribution`).
G1_FORMS = ("exact", "walter")

SQRT_PI = np.sqrt(np.pi)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.sum(a * b, axis=-1)`` for directions, component by component: ``(a0 b0 + a1 b1) + a2 b2``.

    numpy sums a length-3 axis in that order, so these are its values (bit for bit but for the sign of
    a zero sum, which numpy's sum of long arrays may give as +0.0; tests/reference_impl/test_geometry.py).
    With ``a`` one ``(1, 3)`` row against ``(N, 3)`` the broadcast product over rows of 3 costs several
    times the column products.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


class Distribution:
    """Common interface of an anisotropic microfacet distribution ``D(h)``.

    Subclasses implement :meth:`D`, :meth:`sample_h` (sampling ``p(h) = D(h) h_z``) and
    :meth:`Lambda` (Smith masking).
    """

    name = "base"

    def __init__(self, ax: float, ay: float):
        self.ax = float(ax)
        self.ay = float(ay)

    # --- distribution of normals -------------------------------------------------------
    def D(self, h: np.ndarray) -> np.ndarray:  # noqa: N802 - the field's name
        """Microfacet distribution, normalized so that the integral of ``D(h) h_z`` is 1."""
        raise NotImplementedError

    def pdf_h(self, h: np.ndarray) -> np.ndarray:
        """Density of :meth:`sample_h` over solid angle: ``p(h) = D(h) h_z`` (docs/math.md 2)."""
        return self.D(h) * np.maximum(h[..., 2], 0.0)

    def sample_h(self, u: np.ndarray) -> np.ndarray:
        """Sample a microfacet normal from ``D(h) h_z`` by the marginal/conditional inversion."""
        raise NotImplementedError

    # --- masking ----------------------------------------------------------------------
    def Lambda(self, w: np.ndarray) -> np.ndarray:  # noqa: N802
        """Smith Lambda (Heitz 2014, JCGT 3(2))."""
        raise NotImplementedError

    def G1(self, w: np.ndarray, h: np.ndarray) -> np.ndarray:  # noqa: N802
        """``G1(w, h) = chi+(w.h) / (1 + Lambda(w))`` (Heitz 2014)."""
        return np.where(_dot(w, h) > 0.0, 1.0 / (1.0 + self.Lambda(w)), 0.0)

    def G2(self, wi: np.ndarray, wo: np.ndarray, h: np.ndarray) -> np.ndarray:  # noqa: N802
        """Height-correlated ``G2 = chi+ chi+ / (1 + Lambda(wi) + Lambda(wo))`` (Heitz 2014)."""
        visible = (np.sum(wi * h, axis=-1) > 0.0) & (np.sum(wo * h, axis=-1) > 0.0)
        return np.where(visible, 1.0 / (1.0 + self.Lambda(wi) + self.Lambda(wo)), 0.0)

    def G2_separable(self, wi: np.ndarray, wo: np.ndarray, h: np.ndarray) -> np.ndarray:  # noqa: N802
        """Separable ``G1(wi, h) G1(wo, h)`` (Heitz 2014; Mitsuba's roughconductor uses it)."""
        return self.G1(wi, h) * self.G1(wo, h)

    def one_plus_lambda_times_cos(self, w: np.ndarray) -> np.ndarray:
        """``(1 + Lambda(w)) w_z``, finite at grazing (w_z = 0) where Lambda is not."""
        raise NotImplementedError

    # --- visible normals -------------------------------------------------------------
    has_vndf = False

    def sample_vndf(self, wi: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Sample ``h`` from the visible-normal density ``G1(wi,h) max(0, wi.h) D(h) / wi_z``."""
        raise NotImplementedError(f"{self.name} has no visible-normal sampler")

    def pdf_vndf(self, wi: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Visible-normal density over solid angle (Heitz 2014, eq. of D_wi)."""
        cos_ih = np.sum(wi * h, axis=-1)
        denom = self.one_plus_lambda_times_cos(wi)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.where(cos_ih > 0.0, cos_ih * self.D(h) / denom, 0.0)
        return np.where(denom > 0.0, p, 0.0)

    # --- helpers ----------------------------------------------------------------------
    def _stretched_q(self, w: np.ndarray) -> np.ndarray:
        """``q(w) = (ax^2 wx^2 + ay^2 wy^2) / wz^2`` (docs/math.md 3)."""
        s2 = (self.ax * w[..., 0]) ** 2 + (self.ay * w[..., 1]) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            return s2 / w[..., 2] ** 2

    def _phi_from_psi(self, u1: np.ndarray, sx: float, sy: float) -> tuple[np.ndarray, np.ndarray]:
        """(cos phi, sin phi) = normalize(sx cos psi, sy sin psi), psi = 2 pi u1.

        The vector form keeps the quadrant of psi at u1 = 0.25, 0.5, 0.75 (docs/math.md 7), where
        ``atan(k tan psi)`` flips half-planes.
        """
        psi = TWO_PI * u1
        cx, cy = sx * np.cos(psi), sy * np.sin(psi)
        r = np.hypot(cx, cy)
        return cx / r, cy / r


class GGX(Distribution):
    """Anisotropic GGX / Trowbridge-Reitz (Walter et al. 2007; docs/math.md 2)."""

    name = "ggx"
    has_vndf = True

    def D(self, h: np.ndarray) -> np.ndarray:  # noqa: N802
        # D = 1 / (pi ax ay (hx^2/ax^2 + hy^2/ay^2 + hz^2)^2), component form (docs/math.md 7).
        hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
        t = (hx / self.ax) ** 2 + (hy / self.ay) ** 2 + hz**2
        return np.where(hz > 0.0, 1.0 / (np.pi * self.ax * self.ay * t**2), 0.0)

    def sample_h(self, u: np.ndarray) -> np.ndarray:
        # phi from the marginal: tan(phi) = (ay/ax) tan(psi); theta from the conditional:
        # tan^2(theta) = u2 / (1 - u2) / A(phi) ("Sampling anisotropic microfacet BRDF").
        cos_phi, sin_phi = self._phi_from_psi(u[:, 0], self.ax, self.ay)
        inv_a = 1.0 / ((cos_phi / self.ax) ** 2 + (sin_phi / self.ay) ** 2)  # 1 / A(phi)
        u2 = u[:, 1]
        with np.errstate(divide="ignore"):
            tan2 = u2 / (1.0 - u2) * inv_a
        return h_from_tan2(tan2, cos_phi, sin_phi)

    def Lambda(self, w: np.ndarray) -> np.ndarray:  # noqa: N802
        # Lambda = (sqrt(1 + q) - 1) / 2 = q / (2 (sqrt(1 + q) + 1))  (Heitz 2014, eq. 86).
        q = self._stretched_q(w)
        return q / (2.0 * (np.sqrt(1.0 + q) + 1.0))

    def one_plus_lambda_times_cos(self, w: np.ndarray) -> np.ndarray:
        # (1 + Lambda) wz = (wz + sqrt(wz^2 + ax^2 wx^2 + ay^2 wy^2)) / 2, from Heitz 2014 eq. 86.
        s2 = (self.ax * w[..., 0]) ** 2 + (self.ay * w[..., 1]) ** 2
        wz = w[..., 2]
        return 0.5 * (wz + np.sqrt(wz**2 + s2))

    def sample_vndf(self, wi: np.ndarray, u: np.ndarray) -> np.ndarray:
        # Dupuy & Benyoub 2023, "Sampling Visible GGX Normals with Spherical Caps": stretch wi to
        # the hemisphere configuration, sample the spherical cap, add wi, unstretch.
        ws = _unit(np.stack([self.ax * wi[:, 0], self.ay * wi[:, 1], wi[:, 2]], axis=-1))
        phi = TWO_PI * u[:, 0]
        z = (1.0 - u[:, 1]) * (1.0 + ws[:, 2]) - ws[:, 2]
        sin_theta = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
        c = np.stack([sin_theta * np.cos(phi), sin_theta * np.sin(phi), z], axis=-1)
        hs = c + ws
        h = np.stack([self.ax * hs[:, 0], self.ay * hs[:, 1], np.maximum(hs[:, 2], 0.0)], axis=-1)
        return _unit(h)


class Beckmann(Distribution):
    """Anisotropic Beckmann (Walter et al. 2007; docs/math.md 2)."""

    name = "beckmann"
    has_vndf = True

    def D(self, h: np.ndarray) -> np.ndarray:  # noqa: N802
        # D = exp(-(hx^2/ax^2 + hy^2/ay^2) / hz^2) / (pi ax ay hz^4).
        hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
        pos = hz > 0.0
        hz_safe = np.where(pos, hz, 1.0)
        e = ((hx / self.ax) ** 2 + (hy / self.ay) ** 2) / hz_safe**2
        # hz^4 underflows to 0 below hz ~ 1e-81, where exp(-e) is already 0: D = 0, not 0/0 (docs/math.md 7).
        pos &= hz_safe**4 > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(pos, np.exp(-e) / (np.pi * self.ax * self.ay * hz_safe**4), 0.0)

    def sample_h(self, u: np.ndarray) -> np.ndarray:
        # Same phi as GGX; tan^2(theta) = -log(1 - u2) / A(phi), with log1p (docs/math.md 2, 7).
        cos_phi, sin_phi = self._phi_from_psi(u[:, 0], self.ax, self.ay)
        inv_a = 1.0 / ((cos_phi / self.ax) ** 2 + (sin_phi / self.ay) ** 2)  # 1 / A(phi)
        with np.errstate(divide="ignore"):
            tan2 = -np.log1p(-u[:, 1]) * inv_a
        return h_from_tan2(tan2, cos_phi, sin_phi)

    def Lambda(self, w: np.ndarray) -> np.ndarray:  # noqa: N802
        # a = 1/sqrt(q); Lambda = (erf(a) - 1)/2 + exp(-a^2) / (2 a sqrt(pi))  (Heitz 2014, eq. 84).
        special = load_scipy("special")  # imported where used (start-up, docs/architecture.md)

        q = self._stretched_q(w)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = 1.0 / np.sqrt(q)
            lam = -0.5 * special.erfc(a) + np.exp(-a * a) / (2.0 * a * SQRT_PI)
        return np.where(q > 0.0, np.maximum(lam, 0.0), 0.0)

    def one_plus_lambda_times_cos(self, w: np.ndarray) -> np.ndarray:
        # (1 + Lambda) wz = wz (1 + erf(a))/2 + s exp(-a^2) / (2 sqrt(pi)), s = sqrt(q) wz.
        special = load_scipy("special")

        s = np.hypot(self.ax * w[..., 0], self.ay * w[..., 1])
        wz = w[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(s > 0.0, wz / s, np.inf)
            tail = np.where(s > 0.0, s * np.exp(-a * a) / (2.0 * SQRT_PI), 0.0)
        return wz * 0.5 * (1.0 + special.erf(a)) + tail

    def sample_vndf(self, wi: np.ndarray, u: np.ndarray) -> np.ndarray:
        # Jakob 2014, "An Improved Visible Normal Sampling Routine for the Beckmann Distribution":
        # stretch wi, sample the slope (x~, y~) of the visible standard Beckmann distribution,
        # whose density is proportional to max(0, cot(theta_i) - x~) exp(-x~^2) exp(-y~^2), rotate
        # and unstretch. The x~ marginal CDF is inverted in b = erf(x~) by a safeguarded Newton solve.
        special = load_scipy("special")

        ws = _unit(np.stack([self.ax * wi[:, 0], self.ay * wi[:, 1], wi[:, 2]], axis=-1))
        sin_i = np.hypot(ws[:, 0], ws[:, 1])
        cos_i = ws[:, 2]
        slope_x = _beckmann_visible_slope_x(cos_i, sin_i, u[:, 0])
        slope_y = special.erfinv(2.0 * u[:, 1] - 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            cos_phi = np.where(sin_i > 0.0, ws[:, 0] / sin_i, 1.0)
            sin_phi = np.where(sin_i > 0.0, ws[:, 1] / sin_i, 0.0)
        sx = (cos_phi * slope_x - sin_phi * slope_y) * self.ax
        sy = (sin_phi * slope_x + cos_phi * slope_y) * self.ay
        h = np.stack([-sx, -sy, np.ones_like(sx)], axis=-1)
        h = _unit(h)
        bad = ~np.all(np.isfinite(h), axis=-1)
        h[bad] = (0.0, 0.0, 0.0)  # infinite slope: a horizon microfacet, pdf 0 (failed sample)
        return h


class WalterBeckmann(Beckmann):
    """Beckmann with Walter et al. 2007's rational ``G1`` (eq. 27), as Mitsuba 3's ``smith_g1``.

    ``G1 = (3.535 a + 2.181 a^2) / (1 + 2.276 a + 2.577 a^2)`` for ``a < 1.6``, else 1, with
    ``a = 1 / sqrt(q)``; within 0.35% of the exact Smith ``G1`` (docs/math.md 3). Only ``G1`` (and
    so the separable ``G1 G1``) changes: the height-correlated ``G2``, written with ``Lambda``, and
    the visible-normal pdf keep the exact ``Lambda`` (docs/math.md section 1).
    """

    def G1(self, w: np.ndarray, h: np.ndarray) -> np.ndarray:  # noqa: N802
        # Walter et al. 2007 eq. 27 (the form in Mitsuba 3's microfacet.h smith_g1).
        q = self._stretched_q(w)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = 1.0 / np.sqrt(q)
            g = np.where(a >= 1.6, 1.0, (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a))
        g = np.where(q > 0.0, g, 1.0)
        return np.where(_dot(w, h) * w[..., 2] > 0.0, g, 0.0)


#: Tolerances of the slope solve in ``b = erf(x)`` (absolute, relative): the root is located to
#: ``SLOPE_XATOL + SLOPE_XRTOL |b|`` (the tolerances of the bracketing solve this one replaced).
SLOPE_XATOL, SLOPE_XRTOL = 1e-15, 4e-16
#: Iterations of the slope solve at most (bisection alone would need ~52 to reach SLOPE_XATOL).
SLOPE_MAXITER = 100


def _beckmann_visible_slope_x(cos_i: np.ndarray, sin_i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Invert the CDF of the visible standard-Beckmann x-slope (Jakob 2014).

    With ``c = cot(theta_i)``, ``t = tan(theta_i)`` and ``b = erf(x)``:
    ``CDF(b) = (1 + b + t exp(-erfinv(b)^2) / sqrt(pi)) / (1 + erf(c) + t exp(-c^2) / sqrt(pi))``,
    increasing and concave in b on [-1, erf(c)], with ``CDF'(b) = (1 - t erfinv(b)) / norm``
    (d erfinv/db = sqrt(pi)/2 exp(x^2)). Solved by Halley's method safeguarded by bisection
    (:func:`_halley_bisect`) from the start of Jakob's revised routine (pbrt-v3, microfacet.cpp
    ``BeckmannSample11``): ``b0 = erf(c) - (1 + erf(c)) (1 - u)^fit(theta_i)``,
    ``fit = 1 + theta_i (-0.876 + theta_i (0.4265 - 0.0594 theta_i))``, exact at normal incidence.
    """
    special = load_scipy("special")

    with np.errstate(divide="ignore", invalid="ignore"):
        tan_i = np.where(cos_i > 0.0, sin_i / cos_i, np.inf)
        cot_i = np.where(sin_i > 0.0, cos_i / sin_i, np.inf)
    finite = np.isfinite(tan_i)
    tan_or_0 = np.where(finite, tan_i, 0.0)
    tan_over_sqrtpi = np.where(finite, tan_i / SQRT_PI, 0.0)
    # Normalization written to stay finite at tan_i -> inf (grazing): divide through by t.
    upper = special.erf(cot_i)
    norm = 1.0 + upper + tan_over_sqrtpi * np.exp(-(cot_i**2))

    def cdf_minus_u(b, uu, ts, tt, nn):
        # CDF(b) - u, CDF'(b) and CDF''(b) = -t (sqrt(pi)/2) exp(x^2) / norm; t x = 0 (-inf) is NaN at
        # b = -1, normal incidence: the solver bisects there. t x overflows for t > 1.8e308 / |x| (cos theta_i
        # below ~1e-307; CDF' = inf stopped the solve at its start): there CDF' = 1/norm - (t/norm) x.
        x = special.erfinv(b)
        e = np.exp(-x * x)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            d1 = (1.0 - tt * x) / nn
            d1 = np.where(np.isinf(d1), 1.0 / nn - (tt / nn) * x, d1)
            return (1.0 + b + ts * e) / nn - uu, d1, -tt * (0.5 * SQRT_PI) / (e * nn)

    theta_i = np.arctan2(sin_i, cos_i)
    fit = 1.0 + theta_i * (-0.876 + theta_i * (0.4265 - 0.0594 * theta_i))
    b0 = np.clip(upper - (1.0 + upper) * (1.0 - u) ** fit, -1.0, upper)
    b = _halley_bisect(cdf_minus_u, b0, np.full_like(u, -1.0), upper, (u, tan_over_sqrtpi, tan_or_0, norm))
    return special.erfinv(np.clip(b, -1.0, upper))


def _halley_bisect(fun, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, args: tuple) -> np.ndarray:
    """Roots of an increasing ``f`` on ``[lo, hi]``, elementwise, by Halley's method safeguarded by bisection.

    The safeguard of Press et al., Numerical Recipes (3rd ed.), section 9.4 (``rtsafe``), around
    Halley's step ``s = (f/f') / (1 - f f'' / (2 f'^2))`` (docs/math.md 2): a step that leaves
    the bracket or is not at most half the step before last is replaced by bisection; every
    evaluated point narrows the bracket; an element is done once its step is below ``SLOPE_XATOL +
    SLOPE_XRTOL |x|`` or ``f`` is exactly 0. ``fun(x, *args)`` returns ``(f, f', f'')``; ``args``
    are arrays of ``x``'s shape. Each element's result is that of its own iterations up to the one
    that finishes it, whatever the other elements of the call (finished elements may iterate on,
    unread, until enough have finished to take them out).
    """
    out, all_args = x.copy(), args
    todo = np.arange(len(x))  # the elements still iterated; `live`: those of them not finished
    live = np.ones(len(x), dtype=bool)
    f, df, d2f = fun(x, *args)
    lo, hi = np.where(f < 0.0, x, lo), np.where(f > 0.0, x, hi)
    step_old = step = hi - lo
    for _ in range(SLOPE_MAXITER):
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            newton = f / df
            halley = newton / (1.0 - 0.5 * newton * d2f / df)
            x_halley = x - halley
            ok = (x_halley >= lo) & (x_halley <= hi) & (2.0 * np.abs(halley) <= np.abs(step_old))
            step_old, step = step, np.where(ok, halley, x - 0.5 * (lo + hi))
            x_next = x - step
            done = live & ((np.abs(step) <= SLOPE_XATOL + SLOPE_XRTOL * np.abs(x_next)) | (f == 0.0))
        if done.any():
            out[todo[done]] = np.where(f == 0.0, x, x_next)[done]
            live &= ~done
            n_live = np.count_nonzero(live)
            if n_live == 0:
                break
            if 2 * n_live <= len(live):  # take the finished elements out
                todo, live, x_next, lo, hi, step, step_old = (
                    todo[live], live[live], x_next[live], lo[live], hi[live], step[live], step_old[live])
                args = tuple(a[todo] for a in all_args)
        x = x_next
        f, df, d2f = fun(x, *args)
        lo, hi = np.where(f < 0.0, x, lo), np.where(f > 0.0, x, hi)
    else:
        out[todo[live]] = x[live]  # the last iterate, inside the bracket
    return out


class Blinn(Distribution):
    """Energy-normalized anisotropic Ashikhmin-Shirley Blinn (Ashikhmin & Shirley 2000)."""

    name = "blinn"

    def __init__(self, ex: float, ey: float):
        super().__init__(ex, ey)
        self.ex = float(ex)
        self.ey = float(ey)
        # Beckmann-equivalent roughness used for masking: a = sqrt(2 / (e + 2)) (docs/math.md 3).
        self._masking = Beckmann(np.sqrt(2.0 / (self.ex + 2.0)), np.sqrt(2.0 / (self.ey + 2.0)))

    def exponent(self, h: np.ndarray) -> np.ndarray:
        """``B = (ex hx^2 + ey hy^2) / (hx^2 + hy^2)``, with its limit (ex+ey)/2 at the pole."""
        hx2, hy2 = h[..., 0] ** 2, h[..., 1] ** 2
        s = hx2 + hy2
        with np.errstate(divide="ignore", invalid="ignore"):
            b = (self.ex * hx2 + self.ey * hy2) / s
        return np.where(s > 0.0, b, 0.5 * (self.ex + self.ey))

    def D(self, h: np.ndarray) -> np.ndarray:  # noqa: N802
        # D = sqrt((ex+2)(ey+2)) / (2 pi) hz^B (Ashikhmin & Shirley 2000; docs/math.md 2).
        hz = h[..., 2]
        pos = hz > 0.0
        norm = np.sqrt((self.ex + 2.0) * (self.ey + 2.0)) / TWO_PI
        with np.errstate(divide="ignore"):
            logz = np.log(np.where(pos, hz, 1.0))
        return np.where(pos, norm * np.exp(self.exponent(h) * logz), 0.0)

    def pdf_h(self, h: np.ndarray) -> np.ndarray:
        """``p(h) = D(h) h_z = norm h_z^(B+1)`` in one power: ``h_z^B`` alone overflows for B < 0 near the horizon."""
        hz = h[..., 2]
        pos = hz > 0.0
        norm = np.sqrt((self.ex + 2.0) * (self.ey + 2.0)) / TWO_PI
        with np.errstate(divide="ignore", over="ignore"):
            logz = np.log(np.where(pos, hz, 1.0))
            return np.where(pos, norm * np.exp((self.exponent(h) + 1.0) * logz), 0.0)

    def sample_h(self, u: np.ndarray) -> np.ndarray:
        # tan(phi) = sqrt((ex+2)/(ey+2)) tan(psi); cos(theta) = (1 - u2)^(1 / (B + 2)).
        cos_phi, sin_phi = self._phi_from_psi(u[:, 0], np.sqrt(self.ey + 2.0), np.sqrt(self.ex + 2.0))
        b = self.ex * cos_phi**2 + self.ey * sin_phi**2
        log_cos = np.log1p(-u[:, 1]) / (b + 2.0)
        cos_t = np.exp(log_cos)
        sin_t = np.sqrt(-np.expm1(2.0 * log_cos))  # sin from expm1, not 1 - cos^2 (docs/math.md 7)
        return np.stack([sin_t * cos_phi, sin_t * sin_phi, cos_t], axis=-1)

    def Lambda(self, w: np.ndarray) -> np.ndarray:  # noqa: N802
        return self._masking.Lambda(w)

    def one_plus_lambda_times_cos(self, w: np.ndarray) -> np.ndarray:
        return self._masking.one_plus_lambda_times_cos(w)


class WalterBlinn(Blinn):
    """AS-Blinn with Walter et al. 2007's Phong ``G1`` (SORT's ``Blinn::G1``).

    Walter et al. 2007 give the Phong ``G1`` as the Beckmann rational approximation (eq. 27) with
    ``a = sqrt(0.5 e + 1) / tan(theta)``, which is :class:`WalterBeckmann` at the Beckmann-equivalent
    ``alpha = sqrt(2 / (e + 2))`` (per axis through the stretched ``q``; docs/math.md section 1).
    """

    def __init__(self, ex: float, ey: float):
        super().__init__(ex, ey)
        self._masking = WalterBeckmann(self._masking.ax, self._masking.ay)

    def G1(self, w: np.ndarray, h: np.ndarray) -> np.ndarray:  # noqa: N802
        # Walter et al. 2007 eq. 27 with a = sqrt(0.5 e + 1) / tan(theta) = 1 / (alpha tan(theta)).
        return self._masking.G1(w, h)


def h_from_tan2(tan2: np.ndarray, cos_phi: np.ndarray, sin_phi: np.ndarray) -> np.ndarray:
    """Unit vector from tan^2(theta) and phi; sin from tan (docs/math.md 7), inf -> horizon."""
    cos_t = 1.0 / np.sqrt(1.0 + tan2)
    sin_t = np.where(np.isfinite(tan2), np.sqrt(tan2) * cos_t, 1.0)
    return np.stack([sin_t * cos_phi, sin_t * sin_phi, cos_t], axis=-1)


def make_distribution(material: Material, g1: str = "exact") -> Distribution:
    """Build the distribution object of a validated material.

    ``g1 = "walter"`` gives Beckmann and Blinn Walter et al. 2007's rational ``G1``
    (:class:`WalterBeckmann`, :class:`WalterBlinn`); GGX's ``G1`` is exact in either form (Walter et
    al. 2007, eq. 34, is the closed form).
    """
    if g1 not in G1_FORMS:
        raise ValueError(f"g1 must be one of {G1_FORMS}, got {g1!r}")
    walter = g1 == "walter"
    if material.model == "ggx":
        return GGX(material.ax, material.ay)
    if material.model == "beckmann":
        return (WalterBeckmann if walter else Beckmann)(material.ax, material.ay)
    return (WalterBlinn if walter else Blinn)(material.ax, material.ay)
