"""Analytic transmitting adapters: a Lambertian transmitter and its planted twins (docs/math.md 10).

:class:`LambertianTransmitter` reflects ``R(wi) / pi`` into ``wi``'s hemisphere and transmits into
the other one. A reciprocal diffuse transmitter cannot transmit the same share from both sides:
``f(wi -> wo) / eta(wo)^2`` must be symmetric (Veach 1997, section 5.2), so the share of light
transmitted from side ``s`` is ``T(s) = kappa eta(other side)^2`` with
``kappa = transmittance / max(ext_ior, int_ior)^2`` (so ``T <= transmittance <= 1``) and
``R(s) = 1 - T(s)``: albedo exactly 1 from both sides. In bsdfcheck's directions (``wi`` towards
the viewer) the radiance BSDF is ``f(wi, wo) = f(wo -> wi)``:

- reflection: ``R(wi) / pi``;
- transmission: radiance ``kappa eta(wi)^2 / pi`` (the adjoint one, ``adjoint = true``:
  ``kappa eta(wo)^2 / pi = T(wi) / pi``).

``sample_dimension = 3``: ``u[:, 0]`` picks transmission with probability ``T(wi)`` and
``u[:, 1:]`` draws a cosine-distributed direction; pdf ``R |cos_o| / pi`` or ``T |cos_o| / pi``.
Material keys: ``transmittance`` (default 0.3), ``ext_ior`` / ``int_ior`` or ``eta``, ``adjoint``.

The twins (each fails the check named in its docstring): :class:`NoEtaTransmitter`,
:class:`UnweightedTransmissionPdf`, :class:`AdjointDeclaredRadiance`.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _flag(value: Any) -> bool:
    return str(value).strip().lower() in ("1", "1.0", "true", "yes", "on")


class LambertianTransmitter:
    """The correct reciprocal Lambertian transmitter (module docstring)."""

    transmits = True
    sample_dimension = 3

    def __init__(self, material: dict[str, Any]):
        self.t = float(material.get("transmittance", 0.3))
        ext = float(material.get("ext_ior", 1.0))
        if "int_ior" in material:
            inn = float(material["int_ior"])
        else:
            inn = ext * float(material.get("eta", 1.0))
        self.ext, self.int = ext, inn
        self.kappa = self.t / max(ext, inn) ** 2
        self.adjoint = _flag(material.get("adjoint", False))

    # the pieces ------------------------------------------------------------------------------
    def eta(self, w: np.ndarray) -> np.ndarray:
        """``eta(w)``: ext_ior above the surface, int_ior below (docs/math.md 10)."""
        return np.where(w[:, 2] > 0.0, self.ext, self.int)

    def t_share(self, wi: np.ndarray) -> np.ndarray:
        """``T(wi)``: the share of light from ``wi``'s side that is transmitted."""
        other = np.where(wi[:, 2] > 0.0, self.int, self.ext)
        return self.kappa * other * other

    def transmission_value(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``f(wi, wo)`` for ``wo`` on the other side: radiance ``kappa eta(wi)^2``, adjoint ``kappa eta(wo)^2``."""
        e = self.eta(wo) if self.adjoint else self.eta(wi)
        return self.kappa * e * e / np.pi

    def transmission_pdf_share(self, wi: np.ndarray) -> np.ndarray:
        """The probability of the transmission lobe in ``pdf()``."""
        return self.t_share(wi)

    # protocol --------------------------------------------------------------------------------
    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        same = (wi[:, 2] > 0.0) == (wo[:, 2] > 0.0)
        return np.where(same, (1.0 - self.t_share(wi)) / np.pi, self.transmission_value(wi, wo))

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        same = (wi[:, 2] > 0.0) == (wo[:, 2] > 0.0)
        share = np.where(same, 1.0 - self.t_share(wi), self.transmission_pdf_share(wi))
        return share * np.abs(wo[:, 2]) / np.pi

    def sample(self, wi: np.ndarray, u: np.ndarray):
        u = np.asarray(u, dtype=np.float64)
        t = self.t_share(wi)
        through = u[:, 0] < t
        if u.shape[1] == 2:  # STAND-IN until stability draws sample_dimension numbers: reuse u[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                u1 = np.where(through, u[:, 0] / t, (u[:, 0] - t) / (1.0 - t))
            u = np.stack([u[:, 0], np.clip(u1, 0.0, 1.0), u[:, 1]], axis=-1)
        r = np.sqrt(u[:, 1])
        phi = 2.0 * np.pi * u[:, 2]
        z = np.sqrt(np.maximum(1.0 - u[:, 1], 0.0))
        up = wi[:, 2] > 0.0
        side = np.where(up != through, 1.0, -1.0)  # wi's side for reflection, the other for transmission
        wo = np.stack([r * np.cos(phi), r * np.sin(phi), side * z], axis=-1)
        pdf = self.pdf(wi, wo)
        with np.errstate(divide="ignore", invalid="ignore"):
            weight = np.where(pdf > 0.0, self.eval(wi, wo) * np.abs(wo[:, 2]) / pdf, 0.0)
        return wo, pdf, weight


class NoEtaTransmitter(LambertianTransmitter):
    """Fails reciprocity: transmits ``transmittance / pi`` from both sides with no eta^2 factor
    (plain symmetry, so it would pass a reciprocity check that ignored the indices)."""

    def t_share(self, wi: np.ndarray) -> np.ndarray:
        return np.full(len(wi), self.t)

    def transmission_value(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return np.full(len(wi), self.t / np.pi)


class UnweightedTransmissionPdf(LambertianTransmitter):
    """Fails chi2: ``pdf()`` (and the pdf ``sample`` returns) omits the transmission lobe's selection
    probability ``T(wi)``; the weight stays consistent with that pdf, so only sampling sees it."""

    def transmission_pdf_share(self, wi: np.ndarray) -> np.ndarray:
        return np.ones(len(wi))


class AdjointDeclaredRadiance(LambertianTransmitter):
    """Fails reciprocity: declares ``adjoint = True`` but evaluates the radiance BSDF (the eta factor
    not swapped to ``eta(wo)^2``)."""

    def __init__(self, material: dict[str, Any]):
        super().__init__(material)
        self.adjoint = True

    def transmission_value(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        e = self.eta(wi)
        return self.kappa * e * e / np.pi
