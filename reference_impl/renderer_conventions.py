"""Renderer conventions as data: the knobs, the presets, and the reference material they imply.

A renderer's material names the same microfacet model differently: other roughness keys, another
roughness-to-alpha mapping, another masking term, another frame. The material key ``convention``
picks a preset of documented knobs (:data:`PRESETS`); each knob may also be given alone and then
overrides the preset (docs/adapters.md, "Renderer conventions"; the formulas in docs/math.md
section 10):

- adapter side (``bsdfcheck.adapters.convention_wrapper`` wraps any adapter): ``frame`` =
  ``z-up | y-up``, ``eval_includes_cosine`` = ``true | false``;
- model side (the reference of ``diff`` and the furnace, the lobe size of chi2's domain):
  ``shadowing`` = ``correlated | separable``, ``g1`` = ``exact | walter``, ``roughness_remap`` =
  ``none | sqrt | square``.

This module only reads and validates; it builds nothing. :func:`resolve_convention` gives the
knobs of a material, :func:`model_material` the reference material they imply (the renderer's
roughness keys turned into alphas or Blinn exponents).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from .params import RENDERER_ROUGHNESS_KEYS, MaterialError, parse_flag

__all__ = ["CONVENTIONS", "KNOBS", "PRESETS", "ROUGHNESS_KEYS", "Convention", "model_material", "remap_roughness",
           "resolve_convention"]

#: The presets of the ``convention`` key.
CONVENTIONS = ("none", "mitsuba", "pbrt", "sort")
#: Every knob and its allowed values (the first is the default of ``convention=none``).
KNOBS: dict[str, tuple[str, ...]] = {
    "frame": ("z-up", "y-up"),
    "eval_includes_cosine": ("false", "true"),
    "shadowing": ("correlated", "separable"),
    "g1": ("exact", "walter"),
    "roughness_remap": ("none", "sqrt", "square"),
}
#: The knobs of each preset (docs/adapters.md, "Renderer conventions").
PRESETS: dict[str, dict[str, str]] = {
    # alphas as given, height-correlated G2 (Heitz 2014)
    "none": {"frame": "z-up", "eval_includes_cosine": "false", "shadowing": "correlated", "g1": "exact",
             "roughness_remap": "none"},
    # Mitsuba 3 roughconductor: alphas as given, G1 G1, Walter's Beckmann G1 (microfacet.h smith_g1)
    "mitsuba": {"frame": "z-up", "eval_includes_cosine": "false", "shadowing": "separable", "g1": "walter",
                "roughness_remap": "none"},
    # pbrt-v4: alpha = TrowbridgeReitzDistribution::RoughnessToAlpha(r) = sqrt(r) when remaproughness
    # (default true), G = 1 / (1 + Lambda(wo) + Lambda(wi)) (scattering.h)
    "pbrt": {"frame": "z-up", "eval_includes_cosine": "false", "shadowing": "correlated", "g1": "exact",
             "roughness_remap": "sqrt"},
    # SORT: y is the normal, f contains cos theta, alpha = r^2 and Blinn e = 2/r^4 - 2, G = G1 G1 with
    # Walter's G1 (microfacet.cpp / microfacet.h)
    "sort": {"frame": "y-up", "eval_includes_cosine": "true", "shadowing": "separable", "g1": "walter",
             "roughness_remap": "square"},
}
#: The renderer's own roughness keys, ``(shared, u axis, v axis)``, for the presets that have them.
ROUGHNESS_KEYS: dict[str, tuple[str, str, str]] = RENDERER_ROUGHNESS_KEYS
#: Every key this module reads, besides ``model`` and the shape keys.
READ_KEYS = ("convention", "remaproughness", *KNOBS)


def _plain(material: Mapping[str, Any]) -> dict[str, Any]:
    """A plain copy that does not mark a TrackedMaterial as read wholesale."""
    if isinstance(material, dict):
        return {k: dict.__getitem__(material, k) for k in dict.keys(material)}
    return dict(material)


@dataclass(frozen=True)
class Convention:
    """The resolved knobs of one material (:func:`resolve_convention`).

    Attributes
    ----------
    name : str
        The preset (``convention`` key, default ``none``).
    frame, shadowing, g1, roughness_remap : str
        The knobs (:data:`KNOBS`).
    eval_includes_cosine : bool
        Whether the adapter's ``eval`` returns ``f |cos theta_o|``.
    overridden : tuple of str
        The knobs the material gave explicitly (they beat the preset).
    """

    name: str = "none"
    frame: str = "z-up"
    eval_includes_cosine: bool = False
    shadowing: str = "correlated"
    g1: str = "exact"
    roughness_remap: str = "none"
    overridden: tuple[str, ...] = ()

    @property
    def adapter_side(self) -> bool:
        """Whether the adapter's values need converting (a y-up frame, or ``f`` with the cosine)."""
        return self.frame != "z-up" or self.eval_includes_cosine

    @property
    def roughness_keys(self) -> tuple[str, str, str] | None:
        """The renderer's own roughness keys under this preset, or None."""
        return ROUGHNESS_KEYS.get(self.name)

    def describe(self) -> dict[str, Any]:
        """The knobs as a JSON-ready dict (the ``applied`` record of the diff check)."""
        d = asdict(self)
        return {"convention": d.pop("name"), **d, "overridden": list(self.overridden)}


def resolve_convention(material: Mapping[str, Any]) -> Convention:
    """The knobs of ``material``: its ``convention`` preset, then each knob it gives explicitly.

    Under ``convention=pbrt`` the pbrt-v4 parameter ``remaproughness=false`` turns the preset's
    ``roughness_remap`` to ``none`` (pbrt-v4 ``ConductorMaterial``); an explicit
    ``roughness_remap`` beats both.

    Raises
    ------
    MaterialError
        An unknown preset or knob value; the message names the key and its allowed values.
    """
    m = _plain(material)
    name = str(m.get("convention", "none")).strip().lower()
    if name not in CONVENTIONS:
        raise MaterialError("convention", m.get("convention"), " | ".join(CONVENTIONS))
    knobs = dict(PRESETS[name])
    if "remaproughness" in m:
        remap = parse_flag(m["remaproughness"], "remaproughness")
        if name == "pbrt" and not remap:
            knobs["roughness_remap"] = "none"
    given = []
    for key, allowed in KNOBS.items():
        if key not in m:
            continue
        raw = m[key]
        if key == "eval_includes_cosine":
            value = "true" if parse_flag(raw, key) else "false"
        else:
            value = str(raw).strip().lower()
            if value not in allowed:
                raise MaterialError(key, raw, " | ".join(allowed))
        knobs[key] = value
        given.append(key)
    return Convention(name=name, frame=knobs["frame"], eval_includes_cosine=knobs["eval_includes_cosine"] == "true",
                      shadowing=knobs["shadowing"], g1=knobs["g1"], roughness_remap=knobs["roughness_remap"],
                      overridden=tuple(given))


def remap_roughness(r: float, remap: str) -> float:
    """``alpha`` of a renderer roughness ``r`` (docs/math.md section 1).

    ``none``: ``alpha = r``; ``sqrt``: ``alpha = sqrt(r)`` (pbrt-v4 ``RoughnessToAlpha``);
    ``square``: ``alpha = r^2`` (SORT).
    """
    if remap == "sqrt":
        return math.sqrt(r)  # pbrt-v4 TrowbridgeReitzDistribution::RoughnessToAlpha
    if remap == "square":
        return r * r  # SORT's GGX / Beckmann convert(roughness)
    return r


def blinn_exponent(alpha: float) -> float:
    """The Blinn exponent of a Beckmann-equivalent ``alpha``: ``e = 2 / alpha^2 - 2`` (Walter et al.
    2007, Phong distribution; docs/math.md section 2)."""
    return 2.0 / (alpha * alpha) - 2.0


def _roughness(m: dict[str, Any], key: str, conv: str) -> float:
    raw = m[key]
    try:
        r = float(raw)
    except (TypeError, ValueError):
        r = math.nan
    if isinstance(raw, bool) or not (math.isfinite(r) and r > 0.0):
        raise MaterialError(key, raw, f"a finite number > 0 (a {conv} roughness)")
    return r


def model_material(material: Mapping[str, Any],
                   conv: Convention | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The reference material ``material`` describes under its convention, and what was applied.

    - The preset's own roughness keys (:data:`ROUGHNESS_KEYS`; pbrt: ``roughness``, ``uroughness``,
      ``vroughness``; sort: ``roughness``, ``roughness_u``, ``roughness_v``; an axis's own key
      beats the shared one) become ``alpha_u``/``alpha_v`` through ``roughness_remap``, or for
      ``model=blinn`` the exponents ``e = 2 / alpha^2 - 2`` (docs/math.md section 1).
    - Without them, a ``roughness_remap`` other than ``none`` maps the ``alpha``/``alpha_u``/
      ``alpha_v`` values of GGX and Beckmann (they hold the renderer's roughness: the material
      strings of earlier releases, ``ggx:alpha_u=0.04,convention=pbrt``); Blinn exponents are
      never remapped.

    Returns
    -------
    (dict, dict)
        The material for :func:`~bsdfcheck.reference_impl.params.parse_material` (the renderer's
        roughness keys removed) and a JSON-ready record of the knobs and the mapping applied.

    Raises
    ------
    MaterialError
        A bad knob, a roughness that is not finite and > 0, roughness keys next to alpha or
        exponent keys, or ``convention=pbrt`` with another model than GGX.
    """
    conv = resolve_convention(material) if conv is None else conv
    m = _plain(material)
    model = str(m.get("model", "")).lower()
    applied = conv.describe()
    if conv.name == "pbrt" and model != "ggx":
        raise MaterialError("model", m.get("model"),
                            "ggx for convention=pbrt (pbrt-v4's microfacets are Trowbridge-Reitz)")
    keys = conv.roughness_keys
    given = [k for k in keys if k in m] if keys else []
    shape_keys = ("alpha", "alpha_u", "alpha_v", "exponent", "exponent_u", "exponent_v")
    if given and keys:
        clash = [k for k in shape_keys if k in m]
        if clash:
            raise MaterialError(clash[0], m[clash[0]], f"either the {conv.name} roughness keys "
                                f"({', '.join(keys)}) or alpha / exponent keys, not both")
        shared, ku, kv = keys
        applied["roughness_keys"] = {k: m[k] for k in given}
        per_axis = []
        for key in (ku, kv):
            source = key if key in m else shared
            if source not in m:
                raise MaterialError(key, None, f"required key (or `{shared}` for both axes)")
            per_axis.append(remap_roughness(_roughness(m, source, conv.name), conv.roughness_remap))
        for key in keys:
            m.pop(key, None)
        if model == "blinn":
            m["exponent_u"], m["exponent_v"] = (blinn_exponent(a) for a in per_axis)
        else:
            m["alpha_u"], m["alpha_v"] = per_axis
    elif conv.roughness_remap != "none" and model != "blinn":
        for key in ("alpha", "alpha_u", "alpha_v"):
            if key in m:
                m[key] = remap_roughness(_roughness(m, key, conv.name), conv.roughness_remap)
    if conv.roughness_remap == "sqrt":
        applied["alpha_remap"] = "sqrt (pbrt-v4 RoughnessToAlpha)"
    elif conv.roughness_remap == "square":
        applied["alpha_remap"] = "square (SORT: alpha = r^2, Blinn e = 2/r^4 - 2)"
    return m, applied
