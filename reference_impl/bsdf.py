"""Rough conductor and rough dielectric BSDFs built on a microfacet distribution, numpy float64 (the oracle).

Conductor: ``f = F D G2 / (4 |cos_i| |cos_o|)`` (Walter et al. 2007; Heitz 2014 for the height-correlated
G2), reflection ``wo = 2 (wi.h) h - wi`` and ``p(wo) = p(h) / (4 |wi.h|)`` (docs/math.md 2).
Samples with ``wo_z <= 0`` (or ``wi_z <= 0``) are failed samples: ``pdf = weight = 0``.

Dielectric (:class:`DielectricBSDF`): reflection and refraction through the same microfacets with the
exact unpolarized Fresnel term, wi on either side of the surface (docs/math.md 11).
"""

from __future__ import annotations

import numpy as np

from ..scipy_modules import load_scipy
from .distributions import Distribution, make_distribution
from .geometry import half_vector, reflect, refract
from .params import Material, parse_material

__all__ = ["ConductorBSDF", "DielectricBSDF", "fresnel_dielectric", "half_vector", "make_bsdf"]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


class ConductorBSDF:
    """Microfacet conductor with constant Fresnel ``F`` (1 by default).

    Parameters
    ----------
    material : Material or dict
        A validated :class:`~bsdfcheck.reference_impl.params.Material` or a protocol dict.
    shadowing : {"correlated", "separable"}
        Height-correlated ``G2`` (default) or separable ``G1 G1`` (Mitsuba's roughconductor).
    """

    def __init__(self, material: Material | dict, shadowing: str = "correlated"):
        self.material = material if isinstance(material, Material) else parse_material(material)
        if self.material.bsdf != "conductor":
            raise ValueError(f"ConductorBSDF needs bsdf=conductor, got bsdf={self.material.bsdf} (use make_bsdf)")
        self.dist: Distribution = make_distribution(self.material)
        if shadowing not in ("correlated", "separable"):
            raise ValueError(f"shadowing must be 'correlated' or 'separable', got {shadowing!r}")
        self.shadowing = shadowing
        self.vndf = self.material.sampling == "vndf"

    #: ``sample`` takes ``u`` of shape (N, 2).
    sample_dimension = 2

    # --- the adapter protocol ---------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample ``wo``; returns ``(wo, pdf, weight)`` with ``weight = f |cos_o| / pdf``."""
        wi = np.asarray(wi, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        h = self.dist.sample_vndf(wi, u) if self.vndf else self.dist.sample_h(u)
        cos_ih = _dot(wi, h)
        wo = reflect(wi, h)
        ok = (wi[:, 2] > 0.0) & (wo[:, 2] > 0.0) & (cos_ih > 0.0) & np.all(np.isfinite(wo), axis=-1)
        pdf = np.where(ok, self._pdf_from_h(wi, h, cos_ih), 0.0)
        ok &= pdf > 0.0
        pdf = np.where(ok, pdf, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self._eval_from_h(wi, wo, h)
            weight = np.where(ok, f * np.abs(wo[:, 2]) / pdf, 0.0)
        # Failed samples still return a unit direction (the mirror of wi about the normal).
        wo = np.where(ok[:, None], wo, np.stack([-wi[:, 0], -wi[:, 1], wi[:, 2]], axis=-1))
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Solid-angle density of :meth:`sample` at ``wo``."""
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        h = half_vector(wi, wo)
        cos_ih = _dot(wi, h)
        ok = (wi[..., 2] > 0.0) & (wo[..., 2] > 0.0) & (cos_ih > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = self._pdf_from_h(wi, h, cos_ih)
        return np.where(ok, p, 0.0)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """BRDF value ``f`` (no cosine)."""
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        h = half_vector(wi, wo)
        ok = (wi[..., 2] > 0.0) & (wo[..., 2] > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self._eval_from_h(wi, wo, h)
        return np.where(ok, f, 0.0)

    # --- shared pieces ----------------------------------------------------------------
    def _pdf_from_h(self, wi: np.ndarray, h: np.ndarray, cos_ih: np.ndarray) -> np.ndarray:
        # p(wo) = p(h) / (4 |wi.h|) (docs/math.md 2); for visible normals
        # p(wo) = G1(wi) D(h) / (4 wi_z), using the finite form of (1 + Lambda) wi_z.
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.vndf:
                return self.dist.pdf_vndf(wi, h) / (4.0 * np.abs(cos_ih))
            return self.dist.pdf_h(h) / (4.0 * np.abs(cos_ih))

    def _eval_from_h(self, wi: np.ndarray, wo: np.ndarray, h: np.ndarray) -> np.ndarray:
        # f = F D G2 / (4 |cos_i| |cos_o|)  (Walter et al. 2007, eq. 20).
        g = self.dist.G2(wi, wo, h) if self.shadowing == "correlated" else self.dist.G2_separable(wi, wo, h)
        d = self.dist.D(h)
        f = self.material.fresnel * d * g / (4.0 * np.abs(wi[..., 2]) * np.abs(wo[..., 2]))
        return np.where(g > 0.0, f, 0.0)


def make_bsdf(material: Material | dict, shadowing: str = "correlated") -> ConductorBSDF | DielectricBSDF:
    """The reference BSDF the material's ``bsdf`` key selects (``conductor`` or ``dielectric``)."""
    m = material if isinstance(material, Material) else parse_material(material)
    if m.bsdf == "dielectric":
        return DielectricBSDF(m, shadowing=shadowing)
    return ConductorBSDF(m, shadowing=shadowing)


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unpolarized Fresnel reflectance of a smooth dielectric interface (docs/math.md 11).

    Parameters
    ----------
    cos_i : array
        ``|w . m|``, the cosine of the incident angle on ``w``'s side (its sign is ignored).
    eta : array
        ``eta_t / eta_i``: the index of the far side over the index of ``w``'s side.

    Returns
    -------
    (F, cos_t)
        ``F = (r_s^2 + r_p^2) / 2`` in [0, 1], and the refracted cosine ``cos_t >= 0``; under total
        internal reflection ``F = 1`` and ``cos_t = 0``.
    """
    c = np.clip(np.abs(cos_i), 0.0, 1.0)
    eta = np.asarray(eta, dtype=np.float64)
    sin2_t = (1.0 - c * c) / (eta * eta)  # Snell: sin_t = sin_i / eta
    tir = sin2_t >= 1.0
    cos_t = np.where(tir, 0.0, np.sqrt(np.maximum(1.0 - sin2_t, 0.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        # r_s = (c - eta cos_t) / (c + eta cos_t), r_p = (eta c - cos_t) / (eta c + cos_t)  (docs/math.md 11).
        r_s = (c - eta * cos_t) / (c + eta * cos_t)
        r_p = (eta * c - cos_t) / (eta * c + cos_t)
        f = 0.5 * (r_s * r_s + r_p * r_p)
    return np.where(tir, 1.0, np.clip(f, 0.0, 1.0)), cos_t


class DielectricBSDF:
    """Anisotropic rough dielectric (Walter et al. 2007) on a GGX, Beckmann or Blinn distribution.

    ``wi`` is the fixed direction (the camera side, Mitsuba's ``si.wi``, pbrt's ``wo``), ``wo`` the
    sampled one (towards the light). ``eval`` is the radiance BSDF, or the adjoint (importance) one
    when the material sets ``adjoint``; the two differ in the transmission by ``(eta_i / eta_o)^2``
    (docs/math.md 11). ``int_ior`` is the index on the -z side, ``ext_ior`` on the +z side.

    Parameters
    ----------
    material : Material or dict
        A validated material with ``bsdf == "dielectric"``, or a protocol dict.
    shadowing : {"correlated", "separable"}
        Height-correlated (default; docs/math.md 11 for the transmission form) or separable
        ``G1(wi) G1(wo)`` (Mitsuba's roughdielectric).
    """

    #: ``sample`` takes ``u`` of shape (N, 3): ``u[:, 0]`` chooses the lobe, ``u[:, 1:]`` the microfacet normal.
    sample_dimension = 3
    transmits = True

    def __init__(self, material: Material | dict, shadowing: str = "correlated"):
        self.material = material if isinstance(material, Material) else parse_material(material)
        if self.material.bsdf != "dielectric":
            raise ValueError(f"DielectricBSDF needs bsdf=dielectric, got bsdf={self.material.bsdf}")
        ext, int_ = float(self.material.ext_ior), float(self.material.int_ior)
        if not (np.isfinite(ext) and np.isfinite(int_) and ext > 0.0 and int_ > 0.0 and ext != int_):
            raise ValueError(f"indices of refraction must be finite, > 0 and differ, got ext {ext}, int {int_}")
        self.dist: Distribution = make_distribution(self.material)
        if shadowing not in ("correlated", "separable"):
            raise ValueError(f"shadowing must be 'correlated' or 'separable', got {shadowing!r}")
        self.shadowing = shadowing
        self.vndf = self.material.sampling == "vndf"
        self.ior = (ext, int_)
        self.adjoint = bool(self.material.adjoint)

    # --- the adapter protocol ---------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample ``wo``; returns ``(wo, pdf, weight)`` with ``weight = f |cos_o| / pdf``.

        ``u[:, 0] < F(wi . m)`` reflects, otherwise the sample refracts (docs/math.md 11); failed
        samples (a back-facing or horizon microfacet, a reflection below or a refraction above the
        surface, ``wi_z = 0``) have ``pdf = weight = 0`` and the finite ``wo`` of the conductor.
        """
        wi = np.asarray(wi, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != 3:
            raise ValueError(f"DielectricBSDF.sample needs u of shape (N, 3), got {u.shape}")
        s, eta_i, eta_t = self._sides(wi)
        wi_up = wi * s[:, None]
        h = self.dist.sample_vndf(wi_up, u[:, 1:]) if self.vndf else self.dist.sample_h(u[:, 1:])
        cos_ih = _dot(wi_up, h)
        f_r, cos_t = fresnel_dielectric(cos_ih, eta_t / eta_i)
        is_r = u[:, 0] < f_r
        with np.errstate(divide="ignore", invalid="ignore"):
            wo_up = np.where(is_r[:, None], reflect(wi_up, h), refract(wi_up, h, eta_t / eta_i, cos_t))
            pdf, _, f_cos = self._lobe(wi_up, wo_up, h, is_r, eta_i, eta_t)
        ok = (wi[:, 2] != 0.0) & (cos_ih > 0.0) & np.all(np.isfinite(wo_up), axis=-1)
        ok &= np.where(is_r, wo_up[:, 2] > 0.0, wo_up[:, 2] < 0.0) & (pdf > 0.0) & np.isfinite(pdf)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            weight = np.where(ok, f_cos / np.where(ok, pdf, 1.0), 0.0)
        ok &= np.isfinite(weight)
        weight = np.where(ok, weight, 0.0)
        pdf = np.where(ok, pdf, 0.0)
        wo = np.where(ok[:, None], wo_up * s[:, None], np.stack([-wi[:, 0], -wi[:, 1], wi[:, 2]], axis=-1))
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Solid-angle density of :meth:`sample` at ``wo``, both lobes (Walter et al. 2007, eq. 14 and 17)."""
        wi_up, wo_up, h, is_r, eta_i, eta_t = self._pair(wi, wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            pdf, _, _ = self._lobe(wi_up, wo_up, h, is_r, eta_i, eta_t)
        return np.where(np.isfinite(pdf), pdf, 0.0)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """BSDF value ``f`` (no cosine): reflection where wi and wo are on the same side, else transmission."""
        wi_up, wo_up, h, is_r, eta_i, eta_t = self._pair(wi, wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            _, f, _ = self._lobe(wi_up, wo_up, h, is_r, eta_i, eta_t)
        return np.where(np.isfinite(f), f, 0.0)

    # --- shared pieces ----------------------------------------------------------------
    def _sides(self, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s = sign(wi_z)`` (1 at 0), the index on wi's side ``eta_i`` and on the far side ``eta_t``."""
        s = np.where(wi[..., 2] < 0.0, -1.0, 1.0)
        ext, int_ = self.ior
        return s, np.where(s > 0.0, ext, int_), np.where(s > 0.0, int_, ext)

    def _pair(self, wi, wo):
        """Flip (wi, wo) so that wi is above (``w_up = sign(wi_z) w``) and find the microfacet normal.

        Reflection: ``h = normalize(wi + wo)``; transmission: the generalized half vector
        ``h = -normalize(eta_i wi + eta_o wo)``, turned to ``h_z > 0`` (Walter et al. 2007, eq. 16).
        """
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        s, eta_i, eta_t = self._sides(wi)
        wi_up, wo_up = wi * s[..., None], wo * s[..., None]
        is_r = wo_up[..., 2] > 0.0
        h_t = eta_i[..., None] * wi_up + eta_t[..., None] * wo_up
        with np.errstate(divide="ignore", invalid="ignore"):
            h_t = h_t / np.linalg.norm(h_t, axis=-1, keepdims=True)
        h_t = h_t * np.where(h_t[..., 2] < 0.0, -1.0, 1.0)[..., None]
        h = np.where(is_r[..., None], half_vector(wi_up, wo_up), h_t)
        wi_up = np.where((wi[..., 2] != 0.0)[..., None], wi_up, 0.0)  # wi_z = 0: no lobe (pdf = f = 0)
        return wi_up, wo_up, h, is_r, eta_i, eta_t

    def _lobe(self, wi_up, wo_up, h, is_r, eta_i, eta_t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pdf, f, f |cos_o|)`` of the reflection (``is_r``) or transmission through ``h``; wi_up is above."""
        cos_ih, cos_oh = _dot(wi_up, h), _dot(wo_up, h)
        cos_i, cos_o = np.abs(wi_up[..., 2]), np.abs(wo_up[..., 2])
        fr, _ = fresnel_dielectric(cos_ih, eta_t / eta_i)
        p_h = self.dist.pdf_vndf(wi_up, h) if self.vndf else self.dist.pdf_h(h)
        d = self.dist.D(h)
        front = (wi_up[..., 2] > 0.0) & (cos_ih > 0.0)
        # Reflection: p = F p(h) / (4 |wo.h|) (Walter 2007 eq. 14), f = F G D / (4 |cos_i| |cos_o|) (eq. 20).
        ok_r = front & (wo_up[..., 2] > 0.0) & (cos_oh > 0.0)
        g2 = self.dist.G2 if self.shadowing == "correlated" else self.dist.G2_separable
        g_r = g2(wi_up, wo_up, h)
        pdf_r = fr * p_h / (4.0 * np.abs(cos_oh))
        # G / |cos_i| first: finite at grazing wi, where |cos_i| |cos_o| underflows (docs/math.md 7).
        fc_r = fr * d * (g_r / cos_i) / 4.0
        # Transmission: p = (1 - F) p(h) eta_o^2 |wo.h| / (eta_i wi.h + eta_o wo.h)^2 (Walter 2007 eq. 17);
        # f = |wi.h| |wo.h| / (|cos_i| |cos_o|) eta^2 (1 - F) G D / (eta_i wi.h + eta_o wo.h)^2 with
        # eta = eta_i (radiance, wi the camera side) or eta_o (adjoint) (Walter 2007 eq. 21, docs/math.md 11).
        ok_t = front & (wo_up[..., 2] < 0.0) & (cos_oh < 0.0) & (fr < 1.0)
        denom = (eta_i * cos_ih + eta_t * cos_oh) ** 2
        pdf_t = (1.0 - fr) * p_h * eta_t**2 * np.abs(cos_oh) / denom
        eta_f = eta_t if self.adjoint else eta_i
        g_t = self._g_transmit(wi_up, wo_up, h)
        fc_t = np.abs(cos_ih) * np.abs(cos_oh) * (g_t / cos_i) * eta_f**2 * (1.0 - fr) * d / denom
        ok = np.where(is_r, ok_r, ok_t)
        pdf = np.where(ok, np.where(is_r, pdf_r, pdf_t), 0.0)
        # G is NaN where Lambda overflows (w_z^2 underflows): no throughput there, as for the conductor.
        shadowed = ~(np.where(is_r, g_r, g_t) > 0.0)
        f_cos = np.where(ok & ~shadowed, np.where(is_r, fc_r, fc_t), 0.0)
        return pdf, f_cos / cos_o, f_cos

    def _g_transmit(self, wi_up: np.ndarray, wo_up: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Shadowing-masking of a refraction, wi_up above and wo_up below the surface (docs/math.md 11).

        Separable: ``G1(wi, h) G1(wo, h)``, ``G1`` of the lower ``wo`` taken as that of ``-wo``
        (Lambda depends on ``w_z^2``; Walter 2007 eq. 23's ``chi+(wo.h / wo.n)``). Height-correlated:
        ``B(1 + Lambda(wi), 1 + Lambda(wo))``, the Beta function (docs/math.md 11).
        """
        if self.shadowing == "separable":
            return self.dist.G1(wi_up, h) * self.dist.G1(-wo_up, h)
        special = load_scipy("special")  # imported where used (start-up, docs/architecture.md)

        visible = (_dot(wi_up, h) > 0.0) & (_dot(wo_up, h) < 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            lam_i, lam_o = self.dist.Lambda(wi_up), self.dist.Lambda(wo_up)
        finite = np.isfinite(lam_i) & np.isfinite(lam_o)
        g = special.beta(1.0 + np.where(finite, lam_i, 0.0), 1.0 + np.where(finite, lam_o, 0.0))
        return np.where(visible & finite, g, 0.0)
