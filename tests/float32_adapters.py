"""float32 adapters for the tolerance tests: correct ones that must pass, planted bugs that must fail.

- :class:`Float32Reference`: the reference conductor with every input and output rounded to
  float32 and ``eval`` assembled in float32 as a renderer does (``F D G2 / 4``, then divided by
  the first cosine, then by the second): reciprocal to ~1e-7 wherever values are normal numbers,
  but values in the float32 denormal range (< 1.18e-38, e.g. a Beckmann lobe of small alpha far
  from its peak) round differently in the two argument orders. :class:`DeclaredFloat32Reference`
  is the same with ``precision = "float32"`` declared.
- :class:`PbrtTrowbridgeReitz32`: pbrt-v4's visible-normal Trowbridge-Reitz sampler (Heitz 2018,
  "Sampling the GGX Distribution of Visible Normals", JCGT 7(4)), computed in np.float32 as
  pbrt-v4 writes it; ``sqrt(max(0, 1 - x^2 - y^2))`` jitters by ~sqrt(eps32) near the disk edge.
- Planted bugs: :class:`AsymmetricFactor` (f 1 % larger when wi_x > wo_x), :class:`OneSidedLambda`
  (G2 from wi's Lambda only), :class:`PbrtJumpAtHalf` (pbrt float32 sampler whose wo turns by
  1e-2 rad about the normal for u1 >= 0.5), :class:`QuarterPointFlip32` (the planted quarter-point
  flip with float32 outputs), :class:`NaNDBelow5e12` (D is NaN for cos theta_h < 5e-12, as an old
  pbrt-v4 D was: ``cos^4`` underflows to 0 in float32 and ``tan^2`` is inf).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bsdfcheck.reference_impl.bsdf import ConductorBSDF, half_vector
from tests.planted_bugs import QuarterPointFlip

F32 = np.float32


def _r32(x: np.ndarray) -> np.ndarray:
    """Round to float32 (what a float32 renderer hands back), returned as float32."""
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        return np.asarray(x, dtype=np.float64).astype(np.float32)


class Float32Reference:
    """The reference conductor as a float32 renderer computes it (module docstring)."""

    def __init__(self, material: dict[str, Any]):
        self.ref = ConductorBSDF(dict(material))
        self.dist = self.ref.dist

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wi = _r32(wi).astype(np.float64)
        u = _r32(u).astype(np.float64)
        wo, pdf, weight = self.ref.sample(wi, u)
        return _r32(wo), _r32(pdf), _r32(weight)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = _r32(wi).astype(np.float64), _r32(wo).astype(np.float64)
        return _r32(self.ref.pdf(wi, wo))

    def numerator(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``F D G2 / 4`` rounded to float32 (symmetric in its arguments)."""
        h = half_vector(wi, wo)
        with np.errstate(all="ignore"):
            d = self.dist.D(h)
            g = self.dist.G2(wi, wo, h)
            return _r32(self.ref.material.fresnel * d * g / 4.0)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = _r32(wi).astype(np.float64), _r32(wo).astype(np.float64)
        ok = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        num = self.numerator(wi, wo)
        with np.errstate(all="ignore"):
            # float32, in argument order: (num / |cos_i|) / |cos_o| (docs/math.md 2 for f).
            f = (num / np.abs(wi[:, 2]).astype(F32)) / np.abs(wo[:, 2]).astype(F32)
        return np.where(ok, f, F32(0.0))


class DeclaredFloat32Reference(Float32Reference):
    """:class:`Float32Reference` declaring its precision (docs/adapters.md)."""

    precision = "float32"


class AsymmetricFactor(Float32Reference):
    """Planted: f is 1 % larger when wi_x > wo_x (a real reciprocity bug)."""

    def eval(self, wi, wo):
        f = super().eval(wi, wo)
        return np.where(np.asarray(wi)[:, 0] > np.asarray(wo)[:, 0], f * F32(1.01), f)


class OneSidedLambda(Float32Reference):
    """Planted: G2 = 1 / (1 + 2 Lambda(wi)) (only wi's masking), in float32."""

    def numerator(self, wi, wo):
        h = half_vector(wi, wo)
        with np.errstate(all="ignore"):
            g = 1.0 / (1.0 + 2.0 * self.dist.Lambda(wi))
            return _r32(self.ref.material.fresnel * self.dist.D(h) * g / 4.0)


# --- pbrt-v4's float32 Trowbridge-Reitz (GGX) conductor -----------------------------------------


def _normalize32(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True, dtype=F32))


class PbrtTrowbridgeReitz32:
    """pbrt-v4's visible-normal GGX sampling in float32 (wi here is pbrt's ``wo``); F = 1.

    ``sample`` follows pbrt-v4's ``TrowbridgeReitzDistribution::Sample_wm(w, u)`` (Heitz 2018,
    JCGT 7(4)) and ``ConductorBxDF::Sample_f`` in float32: pdf ``D(wm) G1(wi) / (4 cos_i)`` and
    weight ``G2 / G1(wi)``. ``pdf`` and ``eval`` are the reference (float64, VNDF), rounded.
    """

    precision = "float32"

    def __init__(self, material: dict[str, Any]):
        mat = {**dict(material), "sampling": "vndf"}
        self.ref = ConductorBSDF(mat)
        self.ax, self.ay = F32(self.ref.dist.ax), F32(self.ref.dist.ay)

    def D32(self, wm: np.ndarray) -> np.ndarray:  # noqa: N802
        """pbrt-v4 ``D(wm)`` in float32, with its ``cos^4 < 1e-16`` guard (Walter et al. 2007, eq. 33)."""
        c2 = wm[:, 2] * wm[:, 2]
        s2 = np.maximum(F32(0.0), F32(1.0) - c2)
        with np.errstate(all="ignore"):
            tan2 = s2 / c2
            s = np.sqrt(s2)
            cphi = np.where(s == 0, F32(1.0), np.clip(wm[:, 0] / s, F32(-1), F32(1)))
            sphi = np.where(s == 0, F32(0.0), np.clip(wm[:, 1] / s, F32(-1), F32(1)))
            e = tan2 * (cphi * cphi / (self.ax * self.ax) + sphi * sphi / (self.ay * self.ay))
            d = F32(1.0) / (F32(np.pi) * self.ax * self.ay * c2 * c2 * (F32(1.0) + e) ** 2)
        return self.guard(d, c2, tan2)

    def guard(self, d: np.ndarray, c2: np.ndarray, tan2: np.ndarray) -> np.ndarray:
        """pbrt-v4's guards: D = 0 where tan^2 is inf or cos^4 < 1e-16."""
        return np.where(np.isinf(tan2) | (c2 * c2 < F32(1e-16)), F32(0.0), d)

    def lambda32(self, w: np.ndarray) -> np.ndarray:
        """Smith Lambda of GGX in float32 (Heitz 2014, eq. 72)."""
        c2 = w[:, 2] * w[:, 2]
        s2 = np.maximum(F32(0.0), F32(1.0) - c2)
        with np.errstate(all="ignore"):
            tan2 = s2 / c2
            s = np.sqrt(s2)
            cphi = np.where(s == 0, F32(1.0), np.clip(w[:, 0] / s, F32(-1), F32(1)))
            sphi = np.where(s == 0, F32(0.0), np.clip(w[:, 1] / s, F32(-1), F32(1)))
            a2 = (cphi * self.ax) ** 2 + (sphi * self.ay) ** 2
            lam = (F32(-1.0) + np.sqrt(F32(1.0) + a2 * tan2)) / F32(2.0)
        return np.where(np.isinf(tan2), F32(0.0), lam)

    def sample_wm(self, w: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Heitz 2018 visible normals, as pbrt-v4's ``Sample_wm`` writes them, in float32."""
        wh = _normalize32(np.stack([self.ax * w[:, 0], self.ay * w[:, 1], w[:, 2]], -1))
        wh = np.where(wh[:, 2:3] < 0, -wh, wh)
        z = np.zeros_like(wh[:, 0])
        cross = np.stack([-wh[:, 1], wh[:, 0], z], -1)  # (0, 0, 1) x wh
        with np.errstate(all="ignore"):
            t1 = np.where(wh[:, 2:3] < F32(0.99999), _normalize32(cross), np.array([1, 0, 0], dtype=F32))
        t2 = np.cross(wh, t1).astype(F32)
        # SampleUniformDiskPolar: r = sqrt(u0), theta = 2 pi u1.
        r = np.sqrt(u[:, 0])
        theta = F32(2.0 * np.pi) * u[:, 1]
        px, py = r * np.cos(theta), r * np.sin(theta)
        h = np.sqrt(F32(1.0) - px * px)
        t = (F32(1.0) + wh[:, 2]) / F32(2.0)
        py = (F32(1.0) - t) * h + t * py  # Lerp(t, h, py)
        pz = np.sqrt(np.maximum(F32(0.0), F32(1.0) - (px * px + py * py)))  # the jitter near the disk edge
        nh = px[:, None] * t1 + py[:, None] * t2 + pz[:, None] * wh
        return _normalize32(np.stack([self.ax * nh[:, 0], self.ay * nh[:, 1], np.maximum(F32(1e-6), nh[:, 2])], -1))

    def turn(self, wo: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Hook for planted bugs: the correct sampler leaves ``wo`` as it is."""
        return wo

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wi, u = _r32(wi), _r32(u)
        wm = self.sample_wm(wi, u)
        dot = np.sum(wi * wm, axis=-1, dtype=F32)
        wo = self.turn(F32(2.0) * dot[:, None] * wm - wi, u)  # Reflect(wo, wm)
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        lam_i, lam_o = self.lambda32(wi), self.lambda32(wo)
        with np.errstate(all="ignore"):
            pdf = self.D32(wm) / (F32(1.0) + lam_i) / (F32(4.0) * wi[:, 2])  # PDF(wo, wm) / (4 |wo.wm|)
            weight = (F32(1.0) + lam_i) / (F32(1.0) + lam_i + lam_o)  # f |cos| / pdf = G2 / G1
        ok &= np.isfinite(pdf) & (pdf > 0)
        return wo, np.where(ok, pdf, F32(0.0)), np.where(ok, weight, F32(0.0))

    def pdf(self, wi, wo):
        return _r32(self.ref.pdf(np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)))

    def eval(self, wi, wo):
        return _r32(self.ref.eval(np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)))


class PbrtJumpAtHalf(PbrtTrowbridgeReitz32):
    """Planted: wo turns by 1e-2 rad about the normal for u1 >= 0.5 (a real discontinuity, ~7e-3 at 45 deg)."""

    ANGLE = 1e-2

    def turn(self, wo, u):
        c, s = F32(np.cos(self.ANGLE)), F32(np.sin(self.ANGLE))
        turned = np.stack([c * wo[:, 0] - s * wo[:, 1], s * wo[:, 0] + c * wo[:, 1], wo[:, 2]], -1)
        return np.where(u[:, :1] >= F32(0.5), turned, wo)


class NaNDBelow5e12(PbrtTrowbridgeReitz32):
    """Planted: an old pbrt-v4 D without the ``cos^4`` guard: NaN for cos theta_h below ~5e-12.

    ``eval`` and ``pdf`` use this float32 D at ``h = normalize(wi + wo)``; elsewhere they agree
    with the reference to float32 precision.
    """

    def guard(self, d, c2, tan2):
        # Only the inf tan^2 guard: below cos ~5e-12, cos^4 underflows to 0, (1 + e)^2 overflows, 1 / (0 inf) = NaN.
        return np.where(np.isinf(tan2), F32(0.0), d)

    def _scale(self, wi, wo):
        wi64, wo64 = np.asarray(wi, dtype=np.float64), np.asarray(wo, dtype=np.float64)
        h = half_vector(wi64, wo64)
        d32 = self.D32(_r32(h)).astype(np.float64)
        return np.where(np.isnan(d32), np.nan, 1.0), wi64, wo64

    def pdf(self, wi, wo):
        s, wi64, wo64 = self._scale(wi, wo)
        return _r32(s * self.ref.pdf(wi64, wo64))

    def eval(self, wi, wo):
        s, wi64, wo64 = self._scale(wi, wo)
        return _r32(s * self.ref.eval(wi64, wo64))


class QuarterPointFlip32(QuarterPointFlip):
    """Planted: the quarter-point flip of tests/planted_bugs.py, its outputs rounded to float32."""

    precision = "float32"

    def sample(self, wi, u):
        wo, pdf, weight = super().sample(wi, u)
        return _r32(wo), _r32(pdf), _r32(weight)


class MismatchedPdf32(Float32Reference):
    """Planted: sample() returns 0.93 x the pdf (three-gpu-pathtracer #847), weights consistent with it, in float32."""

    def sample(self, wi, u):
        wo, pdf, weight = super().sample(wi, u)
        return wo, pdf * F32(0.93), weight / F32(0.93)


class PbrtDeclaredFloat64(PbrtTrowbridgeReitz32):
    """pbrt-v4's float32 sampler wrongly declaring ``precision = "float64"`` (the threshold then stays at 1e-4)."""

    precision = "float64"
