"""Renderer conventions: the reference BSDF a renderer's material string should match.

Renderers name the same microfacet conductor differently. The material keys

- ``convention``: ``none`` (default: alphas as given, height-correlated G2), ``pbrt`` (pbrt-v4:
  ``alpha = sqrt(roughness)`` for the given ``alpha_u`` / ``alpha_v`` unless
  ``remaproughness=false``; height-correlated G2) or ``mitsuba`` (Mitsuba 3 roughconductor: alpha
  as given, separable ``G1 G1``, Walter's rational approximation of the Beckmann ``G1``);
- ``shadowing``: ``correlated`` | ``separable`` (overrides the convention's choice)

map a material to the reference :class:`~bsdfcheck.reference_impl.bsdf.ConductorBSDF` the ``diff`` check
compares with.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bsdfcheck.reference_impl.bsdf import ConductorBSDF, DielectricBSDF, make_bsdf
from bsdfcheck.reference_impl.distributions import WalterBeckmann
from bsdfcheck.reference_impl.params import parse_material

from .errors import BadInputError

__all__ = ["CONVENTIONS", "SHADOWING", "WalterBeckmann", "reference_for"]

CONVENTIONS = ("none", "pbrt", "mitsuba")
SHADOWING = ("correlated", "separable")


def _flag(value: Any, name: str) -> bool:
    text = str(value).strip().lower()
    if text in ("1", "1.0", "true", "yes", "on"):
        return True
    if text in ("0", "0.0", "false", "no", "off"):
        return False
    raise BadInputError(name, value, "true | false")


def reference_for(material: dict[str, Any]) -> tuple[ConductorBSDF | DielectricBSDF, dict[str, Any]]:
    """The reference BSDF for ``material`` after its renderer convention.

    Returns
    -------
    (ConductorBSDF or DielectricBSDF, dict)
        The BSDF (the material's ``bsdf`` key: conductor or dielectric) and a description of what was
        applied (convention, shadowing, alphas used).

    Raises
    ------
    BadInputError
        Unknown ``convention`` / ``shadowing``, or a model the convention does not have.
    """
    convention = str(material.get("convention", "none")).lower()
    if convention not in CONVENTIONS:
        raise BadInputError("convention", material.get("convention"), " | ".join(CONVENTIONS))
    m = dict(material)
    applied: dict[str, Any] = {"convention": convention}
    model = str(m.get("model", "")).lower()
    if convention == "pbrt":
        if model != "ggx":
            raise BadInputError("model", model, "ggx for convention=pbrt (pbrt-v4's microfacets are Trowbridge-Reitz)")
        if _flag(m.get("remaproughness", True), "remaproughness"):
            # pbrt-v4 TrowbridgeReitzDistribution::RoughnessToAlpha(roughness) = sqrt(roughness).
            for key in ("alpha_u", "alpha_v", "alpha"):
                if key in m:
                    r = float(m[key])
                    if not r > 0.0:
                        raise BadInputError(key, m[key], "finite and > 0 (a pbrt roughness)")
                    m[key] = float(np.sqrt(r))
            applied["alpha_remap"] = "sqrt (pbrt-v4 RoughnessToAlpha)"
    default_shadowing = "separable" if convention == "mitsuba" else "correlated"
    shadowing = str(m.get("shadowing", default_shadowing)).lower()
    if shadowing not in SHADOWING:
        raise BadInputError("shadowing", m.get("shadowing"), " | ".join(SHADOWING))
    params = parse_material(m)
    bsdf = make_bsdf(params, shadowing=shadowing)
    if convention == "mitsuba" and params.model == "beckmann":
        bsdf.dist = WalterBeckmann(params.ax, params.ay)
        applied["beckmann_g1"] = "Walter 2007 rational approximation"
    applied.update(shadowing=shadowing, alpha_u=params.ax, alpha_v=params.ay, model=params.model,
                   sampling=params.sampling)
    return bsdf, applied
