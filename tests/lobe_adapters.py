"""Python adapters with the optional protocol declarations (not a test module): two lobes chosen by
the third random number, RGB values, delta + smooth (a plastic), delta only (a mirror), and their
planted twins. Use them as ``--adapter tests/lobe_adapters.py:Class`` or through :data:`SPEC`.

Every correct one is energy conserving (albedo <= 1) and reciprocal, with ``pdf()`` equal to the
density its ``sample`` draws from (docs/math.md 2-4).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bsdfcheck.reference_impl.bsdf import ConductorBSDF

#: ``path:`` prefix of the adapter specs in this file.
SPEC = f"{Path(__file__).resolve()}:"


def lambert_sample(u: np.ndarray) -> np.ndarray:
    """Cosine-weighted hemisphere directions from the 2D sample ``u`` (N, 2) (Malley's method:
    a uniform disk point, ``r = sqrt(u_0)``, lifted to the hemisphere; Pharr et al., PBR 13.6.3)."""
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    z = np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def lambert_pdf(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """``cos theta_o / pi`` on the upper hemisphere (for ``wi`` above it), else 0."""
    return np.where((wi[:, 2] > 0.0) & (wo[:, 2] > 0.0), wo[:, 2] / np.pi, 0.0)


def lambert_eval(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """``1 / pi`` between two directions above the surface, else 0."""
    return np.where((wi[:, 2] > 0.0) & (wo[:, 2] > 0.0), 1.0 / np.pi, 0.0)


def _weight(f: np.ndarray, wo: np.ndarray, pdf: np.ndarray) -> np.ndarray:
    """``f |cos_o| / pdf`` where ``pdf > 0``, else 0 (a failed sample); ``f`` (N,) or (N, C)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(pdf > 0.0, np.abs(wo[:, 2]) / np.where(pdf > 0.0, pdf, 1.0), 0.0)
    return f * (scale if f.ndim == 1 else scale[:, None])


class TwoLobe:
    """Half a Lambertian plus half a GGX conductor, the lobe chosen by ``u[:,0] < 0.5``.

    ``f = KD / pi + KS f_ggx``, ``pdf = 0.5 pdf_lambert + 0.5 pdf_ggx`` (one-sample MIS by the
    selection probabilities). Material key ``alpha`` (GGX roughness, default 0.3).
    """

    sample_dimension = 3
    KD = 0.5
    KS = 0.5
    SELECT = 0.5  # probability that sample() picks the Lambertian lobe
    PDF_SELECT = 0.5  # the probability pdf() assumes (the planted twin lies here)

    def __init__(self, material):
        alpha = float(material.get("alpha", 0.3))
        self.ggx = ConductorBSDF({"model": "ggx", "alpha": alpha, "sampling": "vndf"})

    def sample(self, wi: np.ndarray, u: np.ndarray):
        lam = u[:, 0] < self.SELECT
        wo_g, pdf_g, _w_g = self.ggx.sample(wi, u[:, 1:3])
        wo = np.where(lam[:, None], lambert_sample(u[:, 1:3]), wo_g)
        ok = np.where(lam, wi[:, 2] > 0.0, pdf_g > 0.0)  # a failed GGX sample (below the horizon) stays failed
        pdf = np.where(ok, self.pdf(wi, wo), 0.0)
        return wo, pdf, _weight(self.eval(wi, wo), wo, pdf)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.PDF_SELECT * lambert_pdf(wi, wo) + (1.0 - self.PDF_SELECT) * self.ggx.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.KD * lambert_eval(wi, wo) + self.KS * self.ggx.eval(wi, wo)


class TwoLobeWrongSelection(TwoLobe):
    """Planted bug: ``pdf()`` weights the lobes 0.6 / 0.4 while ``sample()`` picks them 0.5 / 0.5."""

    PDF_SELECT = 0.6


class TwoLobeTwoNumbers(TwoLobe):
    """The same BSDF squeezed into two random numbers: ``u[:,0] < 0.5`` picks the lobe and is reused,
    rescaled to [0, 1), as the first number of the 2D sample (what adapters did before
    ``sample_dimension = 3``): continuous per lobe, but ``wo`` jumps where ``u[:,0]`` crosses 0.5."""

    sample_dimension = 2

    def sample(self, wi: np.ndarray, u: np.ndarray):
        lam = u[:, 0] < self.SELECT
        u1 = np.where(lam, u[:, 0] / self.SELECT, (u[:, 0] - self.SELECT) / (1.0 - self.SELECT))
        return super().sample(wi, np.column_stack([u[:, 0], u1, u[:, 1]]))


class Rgb:
    """A Lambertian with an RGB albedo: ``eval`` and ``weight`` are (N, 3)."""

    ALBEDO = np.array([0.9, 0.5, 0.2])

    def __init__(self, material):
        self.albedo = self.ALBEDO * float(material.get("scale", 1.0))

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wo = lambert_sample(u)
        pdf = lambert_pdf(wi, wo)
        return wo, pdf, _weight(self.eval(wi, wo), wo, pdf)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return lambert_pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return lambert_eval(wi, wo)[:, None] * self.albedo[None, :]


class RgbWrongGreen(Rgb):
    """Planted bug: the green channel of the sample weight is 10 % too high (eval is right)."""

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wo, pdf, weight = super().sample(wi, u)
        return wo, pdf, weight * np.array([1.0, 1.1, 1.0])


class RgbNanBlueGrazing(Rgb):
    """Planted bug at an extreme: the blue channel of ``eval`` (and so of the sample weight) is NaN
    for ``cos theta_o < 1e-9`` (red and green are right)."""

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        f = super().eval(wi, wo)
        f[np.abs(wo[:, 2]) < 1e-9, 2] = np.nan
        return f


class RgbNanGreenWeight(Rgb):
    """Planted bug at an extreme: the green channel of the sample weight is NaN for
    ``cos theta_i < 1e-9`` and the blue one 0 (a failed sample in blue only); ``eval`` is right.
    Every channel then has its own live samples."""

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wo, pdf, weight = super().sample(wi, u)
        weight[wi[:, 2] < 1e-9, 1] = np.nan
        weight[wi[:, 2] < 1e-9, 2] = 0.0
        return wo, pdf, weight


class RgbCounted(RgbNanBlueGrazing):
    """:class:`RgbNanBlueGrazing` counting its ``sample`` calls (class attribute ``SAMPLE_CALLS``)."""

    SAMPLE_CALLS = 0

    def sample(self, wi: np.ndarray, u: np.ndarray):
        type(self).SAMPLE_CALLS += 1
        return super().sample(wi, u)


class Plastic:
    """A specular delta reflection picked with probability ``P(wi)`` plus a Lambertian.

    ``P(wi) = R(wi) = f0 + (1 - f0) (1 - cos theta_i)^5`` (Schlick's Fresnel, also the specular
    reflectance); the delta sample's weight is ``R / P = 1``; the diffuse lobe
    ``f = (1 - R(wi)) (1 - R(wo)) / ((1 - f0) pi)`` is drawn with probability ``1 - P``, so
    ``pdf() = (1 - P) cos theta_o / pi``. Material key ``f0`` (default 0.04).
    """

    sample_dimension = 3
    LIE = 0.0  # added to the declared delta_probability (the planted twin)

    def __init__(self, material):
        self.f0 = float(material.get("f0", 0.04))

    def reflectance(self, wi: np.ndarray) -> np.ndarray:
        c = np.clip(wi[:, 2], 0.0, 1.0)
        return self.f0 + (1.0 - self.f0) * (1.0 - c) ** 5

    def delta_probability(self, wi: np.ndarray) -> np.ndarray:
        return np.clip(self.reflectance(wi) + self.LIE, 0.0, 1.0)

    def sample(self, wi: np.ndarray, u: np.ndarray):
        p = self.reflectance(wi)
        delta = u[:, 0] < p
        wo_d = wi * np.array([-1.0, -1.0, 1.0])
        wo_s = lambert_sample(u[:, 1:3])
        wo = np.where(delta[:, None], wo_d, wo_s)
        pdf_s = self.pdf(wi, wo_s)
        pdf = np.where(delta, p, pdf_s)
        weight = np.where(delta, 1.0, _weight(self.eval(wi, wo_s), wo_s, pdf_s))
        return wo, pdf, weight, delta

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return (1.0 - self.reflectance(wi)) * lambert_pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        # Reciprocal, and the albedo R(wi) + (1 - R(wi)) E[1 - R(wo)] / (1 - f0) stays <= 1.
        return (1.0 - self.reflectance(wi)) * (1.0 - self.reflectance(wo)) / (1.0 - self.f0) * lambert_eval(wi, wo)


class PlasticLying(Plastic):
    """Planted bug: declares a delta probability 0.05 higher than the one it samples with."""

    LIE = 0.05


class Mirror:
    """A perfect mirror: every sample is a delta sample (``delta_only`` is not declared: probed)."""

    def __init__(self, material):
        self.material = material

    def sample(self, wi: np.ndarray, u: np.ndarray):
        n = len(wi)
        return wi * np.array([-1.0, -1.0, 1.0]), np.ones(n), np.ones(n), np.ones(n, dtype=bool)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return np.zeros(len(wi))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return np.zeros(len(wi))


class MirrorDeclared(Mirror):
    """The mirror, declaring ``delta_only`` and ``delta_probability``."""

    delta_only = True

    def delta_probability(self, wi: np.ndarray) -> np.ndarray:
        return np.ones(len(wi))
