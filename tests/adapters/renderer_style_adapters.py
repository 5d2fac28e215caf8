"""Adapters written the way other renderers write their BSDFs, for tests/adapters/test_conventions.py.

Each one speaks its renderer's convention, not bsdfcheck's; the material's ``convention`` key tells
the harness how to read it (docs/adapters.md, "Renderer conventions").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.distributions import GGX, WalterBeckmann, WalterBlinn


def _yz(v: np.ndarray) -> np.ndarray:
    """SORT's (tangent u, normal, tangent v) <-> a z-up (x, y, z)."""
    return np.asarray(v)[:, [0, 2, 1]]


class SortStyle:
    """A SORT-style microfacet conductor (SORT's microfacet.cpp): y is the normal, ``eval`` returns
    ``f |cos theta_o|``, roughness ``r`` (``roughness``, or ``roughness_u`` / ``roughness_v``) maps to
    ``alpha = r^2`` and to the Blinn exponent ``e = 2 / r^4 - 2``, ``G = G1 G1`` with Walter's G1."""

    def __init__(self, material: dict[str, Any]):
        model = str(material["model"])
        r = material.get("roughness")
        ru = float(material.get("roughness_u", r))
        rv = float(material.get("roughness_v", r))
        if model == "blinn":
            eu, ev = 2.0 / ru**4 - 2.0, 2.0 / rv**4 - 2.0
            self.bsdf = ConductorBSDF({"model": "blinn", "exponent_u": eu, "exponent_v": ev}, shadowing="separable")
            self.bsdf.dist = WalterBlinn(eu, ev)
        else:
            au, av = ru * ru, rv * rv
            self.bsdf = ConductorBSDF({"model": model, "alpha_u": au, "alpha_v": av}, shadowing="separable")
            self.bsdf.dist = GGX(au, av) if model == "ggx" else WalterBeckmann(au, av)

    def sample(self, wi: np.ndarray, u: np.ndarray):
        wo, pdf, weight = self.bsdf.sample(_yz(wi), u)
        return _yz(wo), pdf, weight  # weight = f |cos| / pdf, as in every renderer

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.pdf(_yz(wi), _yz(wo))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.eval(_yz(wi), _yz(wo)) * np.abs(np.asarray(wo)[:, 1])


class PbrtStyle:
    """A pbrt-v4-style conductor (ConductorMaterial): ``uroughness`` / ``vroughness`` default to
    ``roughness``, ``alpha = sqrt(r)`` unless ``remaproughness`` is false, Trowbridge-Reitz with
    ``G = 1 / (1 + Lambda(wo) + Lambda(wi))``; z-up, ``f`` without the cosine."""

    def __init__(self, material: dict[str, Any]):
        r = material.get("roughness")
        ru = float(material.get("uroughness", r))
        rv = float(material.get("vroughness", r))
        if str(material.get("remaproughness", "true")).lower() not in ("false", "0", "no", "off"):
            ru, rv = math.sqrt(ru), math.sqrt(rv)
        self.bsdf = ConductorBSDF({"model": "ggx", "alpha_u": ru, "alpha_v": rv})

    def sample(self, wi: np.ndarray, u: np.ndarray):
        return self.bsdf.sample(wi, u)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.eval(wi, wo)
