"""A catalogue of planted-bug adapters: each one alters the reference conductor in one known way.

Every class follows the adapter protocol (``Cls(material)``, ``sample``, ``pdf``, ``eval``) and
wraps :class:`bsdfcheck.reference_impl.bsdf.ConductorBSDF` (NDF sampling). :data:`CATALOGUE` maps each
class name to the check meant to catch it, the configuration where it shows, and the checks that
must still pass there. Usable from the CLI, e.g.
``bsdfcheck check --adapter tests/planted_bugs.py:MissingCosineWeight --checks weight``.

:class:`SwappedAlphasAdapter` (a :class:`~bsdfcheck.adapters.reference.ReferenceAdapter` whose sampler
swaps the roughness axes) is the planted regression of the gate, database and pytest-plugin tests.

The bugs model real ones (docs/math.md 7): pbrt-v4 #283/#313 and Mitsuba 2 #32 (NaN),
Mitsuba 3 #134 and three-gpu-pathtracer #847 (pdf mismatch), pbrt-v4 dfa11074 (Jacobian), the
``atan(tan)`` quarter-point flip, and float32 collapse at tiny roughness.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bsdfcheck.adapters.reference import ReferenceAdapter, numpy_histogram
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.distributions import TWO_PI, h_from_tan2
from bsdfcheck.reference_impl.geometry import half_vector, reflect
from bsdfcheck.reference_impl.params import parse_material


class Planted:
    """Base: the correct reference conductor, built from overridable pieces.

    ``sample`` draws ``h`` with :meth:`sample_h`, reflects, and returns ``pdf = self.pdf(wi, wo)``
    (via :meth:`sample_pdf`) and ``weight = self.eval(wi, wo) |cos_o| / pdf`` (via
    :meth:`sample_weight`). A subclass overrides exactly the piece its bug lives in.
    """

    def __init__(self, material: dict[str, Any]):
        self.ref = ConductorBSDF(dict(material))
        self.dist = self.ref.dist
        self.ax, self.ay = self.dist.ax, self.dist.ay

    # pieces --------------------------------------------------------------------------
    def sample_h(self, u: np.ndarray) -> np.ndarray:
        return self.dist.sample_h(u)

    def sample_pdf(self, wi, wo, h):
        return self.pdf(wi, wo)

    def sample_weight(self, wi, wo, pdf):
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.eval(wi, wo) * np.abs(wo[:, 2]) / pdf

    # protocol ------------------------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray):
        wi = np.asarray(wi, dtype=np.float64)
        h = self.sample_h(np.asarray(u, dtype=np.float64))
        wo = reflect(wi, h)
        ok = (wo[:, 2] > 0.0) & (wi[:, 2] > 0.0) & (np.sum(wi * h, axis=-1) > 0.0)
        pdf = np.where(ok, self.sample_pdf(wi, wo, h), 0.0)
        ok &= ~(pdf <= 0.0)
        weight = np.where(ok, self.sample_weight(wi, wo, np.where(ok, pdf, 1.0)), 0.0)
        wo = np.where(ok[:, None] | ~np.isfinite(wo), wo, np.stack([-wi[:, 0], -wi[:, 1], wi[:, 2]], -1))
        return wo, np.where(ok, pdf, 0.0), weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.ref.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.ref.eval(wi, wo)


class Correct(Planted):
    """No bug: the reference assembled from the pieces (a control)."""


class WrongQuadrant(Planted):
    """phi = atan((ay/ax) tan psi) without the quadrant fix: half the azimuths fold by pi."""

    def sample_h(self, u):
        psi = TWO_PI * u[:, 0]
        phi = np.arctan(self.ay / self.ax * np.tan(psi))  # in (-pi/2, pi/2): the bug
        cos_phi, sin_phi = np.cos(phi), np.sin(phi)
        inv_a = 1.0 / ((cos_phi / self.ax) ** 2 + (sin_phi / self.ay) ** 2)
        with np.errstate(divide="ignore"):
            tan2 = u[:, 1] / (1.0 - u[:, 1]) * inv_a
        return h_from_tan2(tan2, cos_phi, sin_phi)


class SwappedAxes(Planted):
    """The sampler uses alpha_v along x and alpha_u along y (pdf and eval are right)."""

    def sample_h(self, u):
        return type(self.dist)(self.ay, self.ax).sample_h(u)


class MissingJacobian(Planted):
    """pdf of wo is p(h), missing 1/(4 |wi.h|), in pdf() and sample() alike (weight consistent)."""

    def pdf(self, wi, wo):
        h = half_vector(wi, wo)
        ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        return np.where(ok, self.dist.pdf_h(h), 0.0)


class SubtleLobeRotation(Planted):
    """Sampled h rotated by 3 degrees about the normal (an off-by-a-bit tangent frame)."""

    ANGLE = np.radians(3.0)

    def sample_h(self, u):
        h = self.dist.sample_h(u)
        c, s = np.cos(self.ANGLE), np.sin(self.ANGLE)
        return np.stack([c * h[:, 0] - s * h[:, 1], s * h[:, 0] + c * h[:, 1], h[:, 2]], -1)


class MissingCosineWeight(Planted):
    """The sample weight is f / pdf: the |cos_o| is missing (eval, pdf, sampling correct)."""

    def sample_weight(self, wi, wo, pdf):
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.eval(wi, wo) / pdf


class MismatchedPdf(Planted):
    """sample() returns 0.93 x pdf(wi, wo) (three-gpu-pathtracer #847) and weights with it."""

    def sample_pdf(self, wi, wo, h):
        return 0.93 * self.pdf(wi, wo)


class NonReciprocalG(Planted):
    """G2 uses only the outgoing direction: G = 1 / (1 + 2 Lambda(wo)), so f(wi,wo) != f(wo,wi)."""

    def eval(self, wi, wo):
        h = half_vector(wi, wo)
        ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        lam_o = self.dist.Lambda(wo)
        g = 1.0 / (1.0 + 2.0 * lam_o)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self.ref.material.fresnel * self.dist.D(h) * g / (4.0 * np.abs(wi[..., 2]) * np.abs(wo[..., 2]))
        return np.where(ok, f, 0.0)


class EnergyGain(Planted):
    """f (and the weight, consistently) scaled by 1.2: the conductor reflects more than it receives."""

    def eval(self, wi, wo):
        return 1.2 * self.ref.eval(wi, wo)


class NaNAtGrazing(Planted):
    """eval and weight are NaN for cos(theta_i) < 1e-3 (a 0/0 of tan(theta_i), pbrt-v4 #313 style)."""

    def eval(self, wi, wo):
        f = self.ref.eval(wi, wo)
        return np.where(wi[..., 2] < 1e-3, np.nan, f)


class QuarterPointFlip(Planted):
    """phi by atan(tan) with a quadrant fix that uses strict inequalities: u1 = 0.25, 0.75 flip."""

    def sample_h(self, u):
        psi = TWO_PI * u[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            phi = np.arctan(self.ay / self.ax * np.tan(psi))
        # Right for every u1 except the quarter points, where tan(psi) is +-1.6e16 and the
        # half-plane test below puts phi on the wrong side (u1 = 0.25 and 0.75 flip by pi).
        phi = np.where((u[:, 0] >= 0.25) & (u[:, 0] < 0.75), phi + np.pi, phi)
        phi = np.where(u[:, 0] >= 0.75, phi + TWO_PI, phi)
        cos_phi, sin_phi = np.cos(phi), np.sin(phi)
        inv_a = 1.0 / ((cos_phi / self.ax) ** 2 + (sin_phi / self.ay) ** 2)
        with np.errstate(divide="ignore"):
            tan2 = u[:, 1] / (1.0 - u[:, 1]) * inv_a
        return h_from_tan2(tan2, cos_phi, sin_phi)


class CollapseTinyAlpha(Planted):
    """float32 sampling with sin(theta) = sqrt(1 - cos^2): at alpha = 1e-4 the lobe collapses."""

    def sample_h(self, u):
        u32 = u.astype(np.float32)
        ax, ay = np.float32(self.ax), np.float32(self.ay)
        psi = np.float32(TWO_PI) * u32[:, 0]
        cx, cy = ax * np.cos(psi), ay * np.sin(psi)
        r = np.hypot(cx, cy)
        cos_phi, sin_phi = cx / r, cy / r
        inv_a = np.float32(1.0) / ((cos_phi / ax) ** 2 + (sin_phi / ay) ** 2)
        with np.errstate(divide="ignore"):
            tan2 = u32[:, 1] / (np.float32(1.0) - u32[:, 1]) * inv_a
        cos_t = np.float32(1.0) / np.sqrt(np.float32(1.0) + tan2)
        sin_t = np.sqrt(np.maximum(np.float32(1.0) - cos_t * cos_t, np.float32(0.0)))  # the bug
        h = np.stack([sin_t * cos_phi, sin_t * sin_phi, cos_t], -1).astype(np.float64)
        return h / np.linalg.norm(h, axis=-1, keepdims=True)


class HorizonNaN(Planted):
    """u2 >= 1 - 2^-24 gives NaN wo, pdf and weight instead of a failed sample (docs/math.md 7)."""

    def sample(self, wi, u):
        wo, pdf, weight = super().sample(wi, u)
        bad = u[:, 1] >= 1.0 - 2.0**-24  # 0/0 for horizon microfacets (pbrt-v4 #313 style)
        wo[bad] = np.nan
        return wo, np.where(bad, np.nan, pdf), np.where(bad, np.nan, weight)


class PdfTooLarge(Planted):
    """pdf() and sample()'s pdf are 0.3 % too large (weights consistent with them)."""

    SCALE = 1.003

    def pdf(self, wi, wo):
        return self.SCALE * self.ref.pdf(wi, wo)


class NoShadowing(Planted):
    """G2 = 1 (masking-shadowing forgotten): energy gain at grazing incidence."""

    def eval(self, wi, wo):
        h = half_vector(wi, wo)
        ok = (wi[..., 2] > 0) & (wo[..., 2] > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self.dist.D(h) / (4.0 * np.abs(wi[..., 2]) * np.abs(wo[..., 2]))
        return np.where(ok, f, 0.0)


class NegativePdfBelowHorizon(Planted):
    """pdf() returns -p for wo below the horizon instead of 0 (a sign slip in |wo.z|)."""

    def pdf(self, wi, wo):
        flipped = wo * np.array([1.0, 1.0, -1.0])
        return np.where(wo[..., 2] < 0, -self.ref.pdf(wi, flipped), self.ref.pdf(wi, wo))


@dataclass(frozen=True)
class Bug:
    """Where a planted bug shows and which checks must catch / pass it."""

    name: str
    caught_by: tuple[str, ...]
    passes: tuple[str, ...]
    material: str = "ggx:alpha_u=0.2,alpha_v=0.05"
    wi: tuple[float, float] = (45.0, 30.0)
    samples: int = 200_000
    options: dict[str, Any] = field(default_factory=dict)


#: name -> Bug. ``samples`` is what the test needs; pdf-integral's mass error needs 1e7 (docs/checks.md, pdf-integral).
CATALOGUE: dict[str, Bug] = {
    b.name: b
    for b in [
        # Samplers that put mass in the wrong place also change the valid-sample fraction, so
        # pdf-integral sees them too; atan(tan) without the quadrant fix jumps at u1 = 0.25, 0.75.
        Bug("WrongQuadrant", ("chi2", "pdf-integral", "stability"), ("weight", "reciprocity", "furnace")),
        Bug("SwappedAxes", ("chi2", "pdf-integral"), ("weight", "reciprocity", "furnace", "stability")),
        Bug("MissingJacobian", ("chi2", "pdf-integral"), ("weight", "reciprocity", "furnace", "stability")),
        Bug("SubtleLobeRotation", ("chi2",), ("weight", "reciprocity", "furnace", "stability"), samples=1_000_000),
        Bug("MissingCosineWeight", ("weight",), ("chi2", "pdf-integral", "reciprocity", "furnace", "stability")),
        Bug("MismatchedPdf", ("weight",), ("chi2", "pdf-integral", "reciprocity", "furnace", "stability")),
        # Without wi's masking the weight diverges as 1 / cos theta_i: Inf at cos theta_i = 2.2e-308,
        # which stability's extreme probes see.
        Bug("NonReciprocalG", ("reciprocity", "stability"), ("chi2", "pdf-integral", "weight")),
        Bug("EnergyGain", ("furnace",), ("chi2", "pdf-integral", "weight", "reciprocity", "stability")),
        Bug("NoShadowing", ("furnace", "stability"), ("chi2", "pdf-integral", "weight", "reciprocity"), wi=(80, 30)),
        # NaN at grazing also shows in reciprocity, whose pairs reach cos theta = 1e-6.
        Bug("NaNAtGrazing", ("stability", "reciprocity"), ("chi2", "pdf-integral", "weight", "furnace")),
        Bug("QuarterPointFlip", ("stability",), ("chi2", "pdf-integral", "weight", "reciprocity", "furnace")),
        Bug("HorizonNaN", ("stability",), ("chi2", "pdf-integral", "weight", "reciprocity", "furnace")),
        Bug(
            "CollapseTinyAlpha",
            ("chi2",),
            ("pdf-integral", "weight", "reciprocity", "furnace", "stability"),
            material="ggx:alpha=1e-4",
        ),
        Bug("PdfTooLarge", ("pdf-integral",), ("weight", "reciprocity", "furnace", "stability"), samples=10_000_000),
        Bug("NegativePdfBelowHorizon", ("chi2", "pdf-integral", "stability"), ("weight", "reciprocity", "furnace")),
    ]
}


class _ScaledD:
    """A distribution whose D is 5 % too large (delegates everything else)."""

    def __init__(self, dist, scale: float):
        self._dist = dist
        self._scale = scale

    def __getattr__(self, name):
        return getattr(self._dist, name)

    def D(self, h):  # noqa: N802
        return self._scale * self._dist.D(h)

    def pdf_h(self, h):
        return self.D(h) * np.maximum(h[..., 2], 0.0)


class BadNormalization(Planted):
    """D is 5 % too large (a wrong normalization constant) in eval, pdf and the exposed distribution.

    Shown by the weak white furnace of the distribution (also by pdf-integral and chi2).
    """

    def __init__(self, material):
        super().__init__(material)
        self.dist = _ScaledD(self.ref.dist, 1.05)
        self.ref.dist = self.dist


# --- a planted regression of the whole reference adapter (gate, db and plugin tests) -------------
_SWAPS = (("alpha_u", "alpha_v"), ("exponent_u", "exponent_v"))


def swapped(material: dict[str, Any]) -> dict[str, Any]:
    """The material with its u and v roughness parameters exchanged."""
    m = dict(material)
    for a, b in _SWAPS:
        if a in m or b in m:
            m[a], m[b] = material.get(b, material.get(a)), material.get(a, material.get(b))
    return m


class SwappedAlphasAdapter(ReferenceAdapter):
    """Reference pdf/eval, but ``sample`` (and the histogram fast path) with swapped roughness.

    ``alpha_u`` and ``alpha_v`` (or the Blinn exponents) are exchanged in the sampler only: the kind
    of bug a refactor introduces. Any anisotropic material fails chi2; an isotropic one is unaffected.
    """

    def __init__(self, material: dict[str, Any]):
        super().__init__(material)
        self.wrong = ConductorBSDF(parse_material(swapped(material)), shadowing=self.bsdf.shadowing)

    def sample(self, wi: np.ndarray, u: np.ndarray):
        """Sample with the swapped parameters (the planted bug)."""
        return self.wrong.sample(wi, u)

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Sample-and-bin with the swapped parameters (numpy)."""
        return numpy_histogram(self.wrong, wi, n, seed, domain)
