"""The reference conductor's ``sample``/``pdf``/``eval`` with each formula evaluated once (numpy float64).

:class:`~bsdfcheck.reference_impl.bsdf.ConductorBSDF` (the oracle) is written to be read: one small
function per formula on ``(N, 3)`` arrays, so a call evaluates ``D``, the dot products and ``Lambda``
several times and reduces over the last axis (slow in numpy). :class:`FastConductor` computes the
same formulas on the components ``x, y, z`` as 1-D arrays, each intermediate once: ``h`` and its dot
products, ``D(h)`` shared by the pdf and the BRDF of a sample, ``Lambda(wi)`` and ``Lambda(wo)``.
The microfacet normals of ``sample`` come from the oracle's own samplers, so both draw the same
``h`` for the same ``u``; every formula keeps the oracle's operation order, so the results agree
with the oracle to float64 rounding (tests/reference_impl/test_fast_conductor.py). The built-in
``reference`` adapter answers the protocol with it (adapters/reference.py).

Formulas: docs/math.md sections 2, 3 and 7 (Walter et al. 2007, Heitz 2014, Ashikhmin & Shirley 2000).
"""

from __future__ import annotations

import numpy as np

from ..scipy_modules import load_scipy
from .bsdf import ConductorBSDF
from .distributions import GGX, SQRT_PI, Beckmann, Blinn
from .geometry import same_rows

Components = tuple[np.ndarray, np.ndarray, np.ndarray]

#: Rows per block of :meth:`FastConductor.sample` / ``pdf`` / ``eval``: the ~40 temporaries of a block
#: stay in cache (every formula is per row, so the block size does not change a bit of the results).
BLOCK = 1 << 15
#: Beckmann's ``Lambda`` is below ``2^-53`` for ``q <= 1/36`` (``a = 1/sqrt(q) >= 6``): :meth:`FastConductor._lambda`.
LAMBDA_ZERO_Q = 1.0 / 36.0


def _blocked(fn, n_out: int, a: np.ndarray, b: np.ndarray):
    """``fn(a, b)`` on blocks of :data:`BLOCK` rows, the outputs concatenated (``n_out`` arrays)."""
    n = len(a)
    if n <= BLOCK:
        return fn(a, b)
    parts = [fn(a[s:s + BLOCK], b[s:s + BLOCK]) for s in range(0, n, BLOCK)]
    if n_out == 1:
        return np.concatenate(parts)
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(n_out))


def _xyz(v: np.ndarray) -> Components:
    """The components of ``(N, 3)`` directions as contiguous 1-D arrays (one copy; strided operands are slower)."""
    c = np.ascontiguousarray(v.T)
    return c[0], c[1], c[2]


def _one_row(c: Components) -> Components | None:
    """The first row of ``c`` as length-1 arrays where every row equals it bit for bit, else ``None``.

    A check that holds ``wi`` fixed (weight, furnace, chi2's integrals) passes the same direction in
    every row: the terms of ``wi`` alone (``Lambda(wi)``, ``(1 + Lambda(wi)) wi_z``) are then
    evaluated once. Every formula is per row and numpy's and scipy's float64 ufuncs give the same
    bits for an element alone as within an array, so the values do not change (tested).
    """
    if len(c[0]) < 2 or not all(same_rows(a) for a in c):
        return None
    return c[0][:1], c[1][:1], c[2][:1]


def _fill(mask: np.ndarray, a: np.ndarray, other: float = 0.0) -> np.ndarray:
    """``np.where(mask, a, other)`` for a freshly computed array ``a`` (overwritten in place; not a view
    of an input): the same values, without the copy where ``mask`` holds everywhere (``np.where``
    costs ~5x an arithmetic operation)."""
    if not mask.all():
        a[~mask] = other
    return a


def supports(bsdf: object) -> bool:
    """Whether :class:`FastConductor` covers ``bsdf``: a :class:`ConductorBSDF` with the exact Smith
    masking of GGX, Beckmann or AS-Blinn (the distributions :func:`make_distribution` builds by default)."""
    return isinstance(bsdf, ConductorBSDF) and type(bsdf.dist) in (GGX, Beckmann, Blinn)


class FastConductor:
    """``sample``, ``pdf`` and ``eval`` of a :class:`ConductorBSDF`, each formula evaluated once.

    Parameters
    ----------
    bsdf : ConductorBSDF
        The oracle (``supports(bsdf)`` must hold); its distribution samples ``h``.
    """

    def __init__(self, bsdf: ConductorBSDF):
        if not supports(bsdf):
            raise ValueError("FastConductor covers ConductorBSDF with GGX, Beckmann or Blinn (exact G1)")
        self.bsdf = bsdf
        self.dist = bsdf.dist
        self.model = bsdf.material.model
        self.fresnel = float(bsdf.material.fresnel)
        self.vndf = bsdf.vndf
        self.correlated = bsdf.shadowing == "correlated"
        d = self.dist
        self.ax, self.ay = d.ax, d.ay
        # Masking roughness: Blinn masks with its Beckmann-equivalent alpha (docs/math.md 3).
        m = d._masking if isinstance(d, Blinn) else d
        self.mx, self.my = m.ax, m.ay
        if isinstance(d, Blinn):
            self.ex, self.ey = d.ex, d.ey
            self.blinn_norm = np.sqrt((d.ex + 2.0) * (d.ey + 2.0)) / (2.0 * np.pi)

    # --- formulas on components ------------------------------------------------------------------
    def _lambda(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Smith ``Lambda`` for :meth:`_g2`; Beckmann's is 0 where it is below ``2^-53`` (see below)."""
        # q = (mx^2 x^2 + my^2 y^2) / z^2 (docs/math.md 3).
        s2 = (self.mx * x) ** 2 + (self.my * y) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            q = s2 / z**2
            if self.model == "ggx":
                # Lambda = q / (2 (sqrt(1 + q) + 1))  (Heitz 2014, eq. 86).
                return q / (2.0 * (np.sqrt(1.0 + q) + 1.0))
            # For q <= 1/36 (a >= 6) the oracle's Lambda below is at most 1.5e-19 < 2^-53 (its maximum over
            # q in (0, 1/36], tests/reference_impl/test_fast_conductor.py), so 1 + Lambda rounds to 1 and
            # Lambda added to 1 + Lambda(other) changes nothing: G2 and G1 are bit for bit those of
            # Lambda = 0 there, which skips erfc and exp for the directions near the normal.
            need = q > LAMBDA_ZERO_Q
            if need.all():
                return np.maximum(self._beckmann_lambda(q), 0.0)
            lam = np.zeros_like(q)
            lam[need] = np.maximum(self._beckmann_lambda(q[need]), 0.0)
            return lam

    @staticmethod
    def _beckmann_lambda(q: np.ndarray) -> np.ndarray:
        # a = 1/sqrt(q); Lambda = (erf(a) - 1)/2 + exp(-a^2) / (2 a sqrt(pi))  (Heitz 2014, eq. 84).
        special = load_scipy("special")  # imported where used (start-up, docs/architecture.md)

        with np.errstate(divide="ignore", invalid="ignore"):
            a = 1.0 / np.sqrt(q)
            return -0.5 * special.erfc(a) + np.exp(-a * a) / (2.0 * a * SQRT_PI)

    def _one_plus_lambda_times_cos(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        if self.model == "ggx":
            # (1 + Lambda) wz = (wz + sqrt(wz^2 + ax^2 wx^2 + ay^2 wy^2)) / 2  (Heitz 2014, eq. 86).
            s2 = (self.mx * x) ** 2 + (self.my * y) ** 2
            return 0.5 * (z + np.sqrt(z**2 + s2))
        # (1 + Lambda) wz = wz (1 + erf(a))/2 + s exp(-a^2) / (2 sqrt(pi)), s = sqrt(q) wz (Heitz 2014, eq. 84).
        special = load_scipy("special")

        s = np.hypot(self.mx * x, self.my * y)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = _fill(s > 0.0, z / s, np.inf)
            tail = _fill(s > 0.0, s * np.exp(-a * a) / (2.0 * SQRT_PI))
        return z * 0.5 * (1.0 + special.erf(a)) + tail

    def _d_and_pdf_h(self, hx: np.ndarray, hy: np.ndarray, hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D(h)`` and ``p(h) = D(h) h_z`` (docs/math.md 2), with the oracle's guards (docs/math.md 7)."""
        ax, ay = self.ax, self.ay
        pos = hz > 0.0
        if self.model == "ggx":
            # D = 1 / (pi ax ay (hx^2/ax^2 + hy^2/ay^2 + hz^2)^2)  (Walter et al. 2007).
            t = (hx / ax) ** 2 + (hy / ay) ** 2 + hz**2
            with np.errstate(divide="ignore"):
                d = _fill(pos, 1.0 / (np.pi * ax * ay * t**2))
            return d, d * np.maximum(hz, 0.0)
        if self.model == "beckmann":
            # D = exp(-(hx^2/ax^2 + hy^2/ay^2) / hz^2) / (pi ax ay hz^4)  (Walter et al. 2007).
            hz_safe = _fill(pos, hz.copy(), 1.0)
            e = ((hx / ax) ** 2 + (hy / ay) ** 2) / hz_safe**2
            pos &= hz_safe**4 > 0.0
            with np.errstate(divide="ignore", invalid="ignore"):
                d = _fill(pos, np.exp(-e) / (np.pi * ax * ay * hz_safe**4))
            return d, d * np.maximum(hz, 0.0)
        # AS-Blinn: D = norm hz^B, p(h) = norm hz^(B + 1) in one power (Ashikhmin & Shirley 2000).
        hx2, hy2 = hx**2, hy**2
        s = hx2 + hy2
        with np.errstate(divide="ignore", invalid="ignore"):
            b = (self.ex * hx2 + self.ey * hy2) / s
        b = _fill(s > 0.0, b, 0.5 * (self.ex + self.ey))
        with np.errstate(divide="ignore", over="ignore"):
            logz = np.log(_fill(pos, hz.copy(), 1.0))
            d = _fill(pos, self.blinn_norm * np.exp(b * logz))
            p = _fill(pos, self.blinn_norm * np.exp((b + 1.0) * logz))
        return d, p

    def _per_wi(self, fn, wi: Components, wi1: Components | None) -> np.ndarray:
        """``fn(*wi)``, on the single row ``wi1`` and broadcast where every row is ``wi1`` (:func:`_one_row`)."""
        if wi1 is None:
            return fn(*wi)
        return np.broadcast_to(fn(*wi1), wi[0].shape)

    def _g2(self, wi: Components, wo: Components, cos_ih: np.ndarray, cos_oh: np.ndarray,
            wi1: Components | None = None) -> np.ndarray:
        """Height-correlated ``G2`` or separable ``G1 G1`` (Heitz 2014), ``Lambda`` once per direction."""
        lam_i, lam_o = self._per_wi(self._lambda, wi, wi1), self._lambda(*wo)
        if self.correlated:
            return _fill((cos_ih > 0.0) & (cos_oh > 0.0), 1.0 / (1.0 + lam_i + lam_o))
        g1_i = _fill(cos_ih > 0.0, 1.0 / (1.0 + lam_i))
        g1_o = _fill(cos_oh > 0.0, 1.0 / (1.0 + lam_o))
        return g1_i * g1_o

    def _pdf_wo(self, wi: Components, h: Components, cos_ih: np.ndarray, d: np.ndarray,
                pdf_h: np.ndarray, wi1: Components | None = None) -> np.ndarray:
        # p(wo) = p(h) / (4 |wi.h|); visible normals: G1(wi) D(h) (wi.h) / wi_z / (4 |wi.h|)  (docs/math.md 2).
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.vndf:
                denom = self._per_wi(self._one_plus_lambda_times_cos, wi, wi1)
                p = _fill(cos_ih > 0.0, cos_ih * d / denom)
                p = _fill(denom > 0.0, p)
                return p / (4.0 * np.abs(cos_ih))
            return pdf_h / (4.0 * np.abs(cos_ih))

    def _f(self, wi: Components, wo: Components, d: np.ndarray, g: np.ndarray) -> np.ndarray:
        # f = F D G2 / (4 |cos_i| |cos_o|)  (Walter et al. 2007, eq. 20).
        f = self.fresnel * d * g / (4.0 * np.abs(wi[2]) * np.abs(wo[2]))
        return _fill(g > 0.0, f)

    @staticmethod
    def _half(wi: Components, wo: Components) -> Components:
        # h = normalize(wi + wo), zero where wi = -wo (docs/math.md 2).
        hx, hy, hz = wi[0] + wo[0], wi[1] + wo[1], wi[2] + wo[2]
        n = np.sqrt(hx * hx + hy * hy + hz * hz)
        with np.errstate(invalid="ignore", divide="ignore"):
            pos = n > 0.0
            return _fill(pos, hx / n), _fill(pos, hy / n), _fill(pos, hz / n)

    # --- the adapter protocol ----------------------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`ConductorBSDF.sample`: ``(wo, pdf, weight)``, failed samples ``pdf = weight = 0``."""
        return _blocked(self._sample, 3, np.asarray(wi, dtype=np.float64), np.asarray(u, dtype=np.float64))

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """:meth:`ConductorBSDF.pdf`: the solid-angle density of :meth:`sample` at ``wo``."""
        return _blocked(self._pdf, 1, np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """:meth:`ConductorBSDF.eval`: the BRDF value ``f`` (no cosine)."""
        return _blocked(self._eval, 1, np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64))

    def _sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        h = self.dist.sample_vndf(wi, u) if self.vndf else self.dist.sample_h(u)
        wi_c, h_c = _xyz(wi), _xyz(h)
        wi1 = _one_row(wi_c)
        cos_ih = wi_c[0] * h_c[0] + wi_c[1] * h_c[1] + wi_c[2] * h_c[2]
        # wo = 2 (wi.h) h - wi  (docs/math.md 2)
        two_c = 2.0 * cos_ih
        wo_c = (two_c * h_c[0] - wi_c[0], two_c * h_c[1] - wi_c[1], two_c * h_c[2] - wi_c[2])
        ok = (wi_c[2] > 0.0) & (wo_c[2] > 0.0) & (cos_ih > 0.0)
        ok &= np.isfinite(wo_c[0]) & np.isfinite(wo_c[1]) & np.isfinite(wo_c[2])
        d, pdf_h = self._d_and_pdf_h(*h_c)
        pdf = _fill(ok, self._pdf_wo(wi_c, h_c, cos_ih, d, pdf_h, wi1))
        ok &= pdf > 0.0
        pdf = _fill(ok, pdf)
        cos_oh = wo_c[0] * h_c[0] + wo_c[1] * h_c[1] + wo_c[2] * h_c[2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            f = self._f(wi_c, wo_c, d, self._g2(wi_c, wo_c, cos_ih, cos_oh, wi1))
            weight = _fill(ok, f * np.abs(wo_c[2]) / pdf)
        # Failed samples still return a unit direction (the mirror of wi about the normal).
        wo = np.empty_like(wi)
        wo[:, 0], wo[:, 1], wo[:, 2] = wo_c
        if not ok.all():
            bad = ~ok
            wo[bad, 0] = -wi_c[0][bad]
            wo[bad, 1] = -wi_c[1][bad]
            wo[bad, 2] = wi_c[2][bad]
        return wo, pdf, weight

    def _pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi_c, wo_c = _xyz(wi), _xyz(wo)
        h_c = self._half(wi_c, wo_c)
        cos_ih = wi_c[0] * h_c[0] + wi_c[1] * h_c[1] + wi_c[2] * h_c[2]
        ok = (wi_c[2] > 0.0) & (wo_c[2] > 0.0) & (cos_ih > 0.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            d, pdf_h = self._d_and_pdf_h(*h_c)
            p = self._pdf_wo(wi_c, h_c, cos_ih, d, pdf_h, _one_row(wi_c) if self.vndf else None)
        return _fill(ok, p)

    def _eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi_c, wo_c = _xyz(wi), _xyz(wo)
        h_c = self._half(wi_c, wo_c)
        ok = (wi_c[2] > 0.0) & (wo_c[2] > 0.0)
        cos_ih = wi_c[0] * h_c[0] + wi_c[1] * h_c[1] + wi_c[2] * h_c[2]
        cos_oh = wo_c[0] * h_c[0] + wo_c[1] * h_c[1] + wo_c[2] * h_c[2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            d, _ = self._d_and_pdf_h(*h_c)
            f = self._f(wi_c, wo_c, d, self._g2(wi_c, wo_c, cos_ih, cos_oh, _one_row(wi_c)))
        return _fill(ok, f)
