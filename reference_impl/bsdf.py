"""Rough conductor BSDF built on a microfacet distribution, numpy float64 (the oracle).

``f = F D G2 / (4 |cos_i| |cos_o|)`` (Walter et al. 2007; Heitz 2014 for the height-correlated
G2), reflection ``wo = 2 (wi.h) h - wi`` and ``p(wo) = p(h) / (4 |wi.h|)`` (docs/math.md 2).
Samples with ``wo_z <= 0`` (or ``wi_z <= 0``) are failed samples: ``pdf = weight = 0``.
"""

from __future__ import annotations

import numpy as np

from .distributions import Distribution, make_distribution
from .geometry import half_vector, reflect
from .params import Material, parse_material

__all__ = ["ConductorBSDF", "half_vector"]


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
        self.dist: Distribution = make_distribution(self.material)
        if shadowing not in ("correlated", "separable"):
            raise ValueError(f"shadowing must be 'correlated' or 'separable', got {shadowing!r}")
        self.shadowing = shadowing
        self.vndf = self.material.sampling == "vndf"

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
