"""Renderer conventions: the reference BSDF a renderer's material string should match.

Renderers name the same microfacet conductor differently. The material key ``convention`` is a
preset (``none``, ``mitsuba``, ``pbrt``, ``sort``) of documented knobs, and each knob given alone
overrides it (docs/adapters.md, "Renderer conventions"; formulas in docs/math.md section 1):

- ``frame`` = ``z-up | y-up`` and ``eval_includes_cosine`` = ``true | false`` convert the adapter's
  values (:mod:`bsdfcheck.adapters.convention_wrapper`, applied by the loader to every adapter);
- ``shadowing`` = ``correlated | separable``, ``g1`` = ``exact | walter`` and ``roughness_remap`` =
  ``none | sqrt | square`` (with the renderer's own roughness keys: pbrt's ``roughness``,
  ``uroughness``, ``vroughness`` and ``remaproughness``, SORT's ``roughness``, ``roughness_u``,
  ``roughness_v``) shape the reference :class:`~bsdfcheck.reference_impl.bsdf.ConductorBSDF` that
  the ``diff`` check compares with (:func:`reference_for`).

The tables and the validation live in :mod:`bsdfcheck.reference_impl.renderer_conventions`, which
the chi2 domain's lobe size reads too.
"""

from __future__ import annotations

from typing import Any

from bsdfcheck.reference_impl.bsdf import ConductorBSDF, DielectricBSDF, make_bsdf
from bsdfcheck.reference_impl.distributions import WalterBeckmann, make_distribution
from bsdfcheck.reference_impl.params import MaterialError, parse_material
from bsdfcheck.reference_impl.renderer_conventions import (
    CONVENTIONS,
    KNOBS,
    PRESETS,
    Convention,
    model_material,
    resolve_convention,
)

from .errors import BadInputError

__all__ = ["CONVENTIONS", "KNOBS", "PRESETS", "SHADOWING", "Convention", "WalterBeckmann", "convention_of",
           "reference_for"]

SHADOWING = KNOBS["shadowing"]


def convention_of(material: dict[str, Any]) -> Convention:
    """The resolved knobs of ``material``; a bad value is a :class:`BadInputError` (exit 2)."""
    try:
        return resolve_convention(material)
    except MaterialError as exc:
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None


def reference_for(material: dict[str, Any]) -> tuple[ConductorBSDF | DielectricBSDF, dict[str, Any]]:
    """The reference BSDF for ``material`` after its renderer convention.

    The reference takes the model-side knobs: the remapped alphas (or Blinn exponents), the
    ``shadowing`` and the ``g1`` form. The adapter-side knobs (``frame``, ``eval_includes_cosine``)
    are undone by the adapter wrapper, so the reference is always z-up and without the cosine.

    Returns
    -------
    (ConductorBSDF or DielectricBSDF, dict)
        The BSDF (the material's ``bsdf`` key: conductor or dielectric) and a description of what
        was applied (every knob, the alphas used).

    Raises
    ------
    BadInputError
        Unknown ``convention`` or knob value, a bad roughness, or a model the convention does not
        have (the message names the key and its allowed values).
    """
    conv = convention_of(material)
    try:
        m, applied = model_material(material, conv)
    except MaterialError as exc:
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None
    params = parse_material(m)
    bsdf = make_bsdf(params, shadowing=conv.shadowing)
    bsdf.dist = make_distribution(params, g1=conv.g1)
    if conv.g1 == "walter" and params.model in ("beckmann", "blinn"):
        applied[f"{params.model}_g1"] = "Walter 2007 rational approximation"
    applied.update(shadowing=conv.shadowing, model=params.model, sampling=params.sampling)
    if params.model == "blinn":
        applied.update(exponent_u=params.ex, exponent_v=params.ey)
    else:
        applied.update(alpha_u=params.ax, alpha_v=params.ay)
    return bsdf, applied
