"""Material parameters of the reference models, validated.

A material is a plain dict as the adapter protocol defines it::

    {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "ndf"}
    {"model": "blinn", "exponent_u": 10, "exponent_v": 100}
    {"model": "ggx", "bsdf": "dielectric", "alpha": 0.3, "int_ior": 1.5}

``bsdf`` selects the reference BSDF built on the model's distribution: ``conductor`` (default) or
``dielectric`` (Walter et al. 2007, docs/math.md 11), which takes the indices of refraction instead of
``fresnel``.

Validation raises :class:`MaterialError`, which names the parameter and the range it allows.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Collection, Iterable
from dataclasses import asdict, dataclass
from typing import Any

MODELS = ("ggx", "beckmann", "blinn")
SAMPLING_MODES = ("ndf", "vndf")
#: Models that have a visible-normal sampler (docs/math.md section 2).
VNDF_MODELS = ("ggx", "beckmann")
#: Ranges in which the reference's own checks pass in float64 (outside them D, G1 or the sampler
#: under- or overflow and a correct sampler would fail): measured with every check at 2e4 samples,
#: theta_i 45: GGX/Beckmann pass at alpha 1e-7..100 (furnace fails at 1e-10, weight at 300 / 1e3),
#: Blinn at exponents -1.999..1e12 (fails at -1.999999 and 1e300). Bounds keep a margin.
ALPHA_RANGE = (1e-6, 100.0)
EXPONENT_RANGE = (-1.999, 1e12)
#: The shape keys of each model: the shared value first, then the per-axis ones.
SHAPE_KEYS = {
    "ggx": ("alpha", "alpha_u", "alpha_v"),
    "beckmann": ("alpha", "alpha_u", "alpha_v"),
    "blinn": ("exponent", "exponent_u", "exponent_v"),
}
#: Keys every model takes besides its shape keys (:func:`parse_material`).
COMMON_KEYS = ("model", "sampling", "fresnel", "bsdf")
#: The reference BSDFs a material's ``bsdf`` key selects (docs/math.md sections 2 and 11).
BSDF_KINDS = ("conductor", "dielectric")
#: Keys of ``bsdf=dielectric`` besides ``model``, ``bsdf``, the shape keys and ``sampling`` (it has no
#: ``fresnel``: its Fresnel term follows from the indices of refraction).
DIELECTRIC_KEYS = ("int_ior", "ext_ior", "eta", "adjoint")
#: Default indices of refraction of the dielectric: ``int_ior`` on the -z side, ``ext_ior`` on the +z side.
DEFAULT_INT_IOR = 1.5
DEFAULT_EXT_IOR = 1.0
#: Keys the harness itself reads from a material, whatever the adapter: the renderer convention
#: (preset, pbrt's ``remaproughness``, and the knobs of ``reference_impl/renderer_conventions.py``
#: but ``shadowing``, which is also an adapter key).
HARNESS_KEYS = ("convention", "remaproughness", "frame", "eval_includes_cosine", "g1", "roughness_remap")
#: The renderer's own roughness keys per convention preset, ``(shared, u axis, v axis)``
#: (``reference_impl/renderer_conventions.py``).
RENDERER_ROUGHNESS_KEYS = {
    "pbrt": ("roughness", "uroughness", "vroughness"),
    "sort": ("roughness", "roughness_u", "roughness_v"),
}
#: Keys that configure one adapter kind (docs/adapters.md); listed so that a misspelling of one of
#: them can be suggested.
ADAPTER_KEYS = ("backend", "precision", "shadowing", "mitsuba_variant", "exec_timeout", "pdf_source")


def model_keys(model: str, bsdf: str = "conductor") -> tuple[str, ...]:
    """The keys :func:`parse_material` reads for ``model`` and ``bsdf`` (shape keys, ``sampling``,
    ``fresnel`` for the conductor, :data:`DIELECTRIC_KEYS` for the dielectric)."""
    shape = SHAPE_KEYS.get(str(model).lower(), ())
    if str(bsdf).lower() == "dielectric":
        return ("model", "bsdf") + shape + ("sampling",) + DIELECTRIC_KEYS
    return COMMON_KEYS[:1] + shape + COMMON_KEYS[1:]


def known_material_keys() -> tuple[str, ...]:
    """Every material key some part of bsdfcheck reads (the vocabulary of "did you mean")."""
    shape = tuple(k for keys in SHAPE_KEYS.values() for k in keys)
    rough = tuple(k for keys in RENDERER_ROUGHNESS_KEYS.values() for k in keys)
    return tuple(dict.fromkeys(COMMON_KEYS + shape + DIELECTRIC_KEYS + HARNESS_KEYS + ADAPTER_KEYS + rough))


def closest(word: str, choices: Iterable[str]) -> str | None:
    """The choice most similar to ``word`` (``difflib.get_close_matches``), or None."""
    found = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return found[0] if found else None


class MaterialError(ValueError):
    """A material parameter is missing or outside its allowed range.

    Attributes
    ----------
    parameter : str
        Name of the offending parameter.
    allowed : str
        Human-readable allowed range.
    """

    def __init__(self, parameter: str, value: Any, allowed: str):
        self.parameter = parameter
        self.value = value
        self.allowed = allowed
        super().__init__(f"material parameter '{parameter}' = {value!r} is invalid; allowed: {allowed}")


@dataclass(frozen=True)
class Material:
    """A validated reference material.

    ``ax, ay`` are the GGX/Beckmann roughnesses; for Blinn they hold the exponents ``ex, ey``.
    ``bsdf`` is ``conductor`` or ``dielectric``; ``ext_ior`` (+z side), ``int_ior`` (-z side) and
    ``adjoint`` (importance transport) mean something for the dielectric only.
    """

    model: str
    ax: float
    ay: float
    sampling: str = "ndf"
    fresnel: float = 1.0
    bsdf: str = "conductor"
    ext_ior: float = DEFAULT_EXT_IOR
    int_ior: float = DEFAULT_INT_IOR
    adjoint: bool = False

    @property
    def eta(self) -> float:
        """Relative index ``int_ior / ext_ior`` (the dielectric's)."""
        return self.int_ior / self.ext_ior

    @property
    def ex(self) -> float:
        """Blinn exponent along x (only meaningful for ``model == 'blinn'``)."""
        return self.ax

    @property
    def ey(self) -> float:
        """Blinn exponent along y (only meaningful for ``model == 'blinn'``)."""
        return self.ay

    def to_dict(self) -> dict[str, Any]:
        """Return the material in the adapter-protocol dict form."""
        d: dict[str, Any] = {"model": self.model}
        if self.model == "blinn":
            d.update(exponent_u=self.ax, exponent_v=self.ay)
        else:
            d.update(alpha_u=self.ax, alpha_v=self.ay)
        d["sampling"] = self.sampling
        if self.bsdf == "dielectric":
            d.update(bsdf=self.bsdf, ext_ior=self.ext_ior, int_ior=self.int_ior)
            if self.adjoint:
                d["adjoint"] = True
        elif self.fresnel != 1.0:
            d["fresnel"] = self.fresnel
        return d

    def as_record(self) -> dict[str, Any]:
        """All fields, for debugging and JSON."""
        return asdict(self)


def _number(material: dict[str, Any], key: str, default: float | None = None) -> float:
    if key not in material:
        if default is None:
            raise MaterialError(key, None, "required key")
        return default
    raw = material[key]
    if isinstance(raw, bool):
        raise MaterialError(key, raw, "a finite number")
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise MaterialError(key, raw, "a finite number") from None
    return value


def check_material_keys(
    material: dict[str, Any], extra: Collection[str] = (), owner: str = "the reference adapter"
) -> None:
    """Reject keys that neither the material's model nor ``extra`` knows.

    Parameters
    ----------
    material : dict
        The material; its ``model`` selects the shape keys (:func:`model_keys`).
    extra : collection of str
        Further keys the caller reads (an adapter's own configuration keys).
    owner : str
        Who rejects the key, for the message.

    Raises
    ------
    MaterialError
        Naming the first unknown key, the allowed keys and the closest of them.
    """
    bsdf = str(material.get("bsdf", "conductor"))
    allowed = tuple(dict.fromkeys(model_keys(str(material.get("model", "")), bsdf) + tuple(extra)))
    for key in material:
        if key not in allowed:
            hint = closest(key, allowed) or closest(key, known_material_keys())
            suggestion = f"; did you mean `{hint}`?" if hint else ""
            kind = f" (bsdf={bsdf})" if bsdf.lower() != "conductor" else ""
            raise MaterialError(key, material[key], f"the keys {owner} reads for model "
                                f"{material.get('model')!s}{kind}: {', '.join(allowed)}{suggestion}")


def parse_material(material: dict[str, Any], extra_keys: Collection[str] | None = None) -> Material:
    """Validate a material dict and return a :class:`Material`.

    Parameters
    ----------
    material : dict
        ``model`` is one of ``ggx``, ``beckmann``, ``blinn``. GGX/Beckmann take ``alpha_u`` and
        ``alpha_v`` (or ``alpha`` for both), each in :data:`ALPHA_RANGE`. Blinn takes ``exponent_u``
        and ``exponent_v`` (or ``exponent``), each in :data:`EXPONENT_RANGE`. Optional ``sampling`` is ``ndf``
        (default) or ``vndf`` (GGX and Beckmann only); optional ``fresnel`` in [0, 1] is a constant
        reflectance (default 1). ``bsdf`` is ``conductor`` (default) or ``dielectric``; the dielectric
        takes ``int_ior`` (-z side, default 1.5) and ``ext_ior`` (+z side, default 1), or ``eta`` =
        int_ior / ext_ior, each finite and > 0 with int_ior != ext_ior, and ``adjoint`` (true | false,
        default false: radiance transport), instead of ``fresnel``.
    extra_keys : collection of str, optional
        When given, the material may hold only its model's keys and these
        (:func:`check_material_keys`); by default other keys are ignored (they configure an adapter
        or the harness).

    Returns
    -------
    Material

    Raises
    ------
    MaterialError
        If a key is missing or out of range; the message names it and its allowed range.
    """
    if not isinstance(material, dict):
        raise MaterialError("material", material, "a dict with a 'model' key")
    model = str(material.get("model", "")).lower()
    if model not in MODELS:
        raise MaterialError("model", material.get("model"), " | ".join(MODELS))
    if extra_keys is not None:
        check_material_keys(material, extra_keys)
    if model == "blinn":
        keys, (lower, upper), shared = ("exponent_u", "exponent_v"), EXPONENT_RANGE, "exponent"
    else:
        keys, (lower, upper), shared = ("alpha_u", "alpha_v"), ALPHA_RANGE, "alpha"
    rng = f"a number in [{lower:g}, {upper:g}]"
    values = []
    for key in keys:
        if key not in material and shared in material:
            value = _number(material, shared)
            name = shared
        else:
            value = _number(material, key)
            name = key
        if not math.isfinite(value) or not lower <= value <= upper:
            raise MaterialError(name, material.get(name), rng)
        values.append(value)
    sampling = str(material.get("sampling", "ndf")).lower()
    if sampling not in SAMPLING_MODES:
        raise MaterialError("sampling", material.get("sampling"), " | ".join(SAMPLING_MODES))
    if sampling == "vndf" and model not in VNDF_MODELS:
        raise MaterialError("sampling", sampling, f"'ndf' for model '{model}' (vndf exists for ggx, beckmann)")
    bsdf = str(material.get("bsdf", "conductor")).lower()
    if bsdf not in BSDF_KINDS:
        raise MaterialError("bsdf", material.get("bsdf"), " | ".join(BSDF_KINDS))
    if bsdf == "dielectric":
        if "fresnel" in material:
            raise MaterialError("fresnel", material["fresnel"], "no `fresnel` for bsdf=dielectric (its Fresnel "
                                "term is the exact dielectric one of int_ior / ext_ior)")
        ext_ior, int_ior = _iors(material)
        return Material(model=model, ax=values[0], ay=values[1], sampling=sampling, bsdf=bsdf,
                        ext_ior=ext_ior, int_ior=int_ior, adjoint=parse_flag(material.get("adjoint", False), "adjoint"))
    fresnel = _number(material, "fresnel", 1.0)
    if not (0.0 <= fresnel <= 1.0):
        raise MaterialError("fresnel", material.get("fresnel"), "a number in [0, 1]")
    return Material(model=model, ax=values[0], ay=values[1], sampling=sampling, fresnel=fresnel)


def parse_flag(value: Any, name: str) -> bool:
    """A boolean material value: ``true``/``false``, ``yes``/``no``, ``on``/``off`` (any case), ``1``/``0``, a bool."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "1.0", "true", "yes", "on"):
        return True
    if text in ("0", "0.0", "false", "no", "off"):
        return False
    raise MaterialError(name, value, "true | false")


def _iors(material: dict[str, Any]) -> tuple[float, float]:
    """``(ext_ior, int_ior)`` of a dielectric material (docs/plans.md, "Material keys").

    None of ``int_ior``, ``ext_ior``, ``eta`` given: (:data:`DEFAULT_EXT_IOR`, :data:`DEFAULT_INT_IOR`).
    Otherwise ``int_ior`` or ``eta`` (then ``int_ior = eta * ext_ior``; both only when they agree) is
    required, ``ext_ior`` defaults to 1: the harness (``CheckedAdapter.ior``) reads the same keys and
    takes a missing ``int_ior`` as 1, so ``ext_ior`` alone would be ambiguous. Each index is finite
    and > 0, and ``int_ior != ext_ior``: an index-matched interface (eta = 1) does not bend light, its
    transmission is the delta ``wo = -wi`` that a rough BTDF cannot represent.
    """
    positive = "a finite number > 0"
    if not any(k in material for k in ("int_ior", "ext_ior", "eta")):
        return DEFAULT_EXT_IOR, DEFAULT_INT_IOR
    if "int_ior" not in material and "eta" not in material:
        raise MaterialError("ext_ior", material["ext_ior"], "ext_ior together with int_ior or eta (= int_ior / "
                            "ext_ior); alone it leaves int_ior ambiguous (default 1.5 here, 1 in the harness)")
    ext_ior = _number(material, "ext_ior", DEFAULT_EXT_IOR)
    if not (math.isfinite(ext_ior) and ext_ior > 0.0):
        raise MaterialError("ext_ior", material.get("ext_ior"), positive)
    eta = None
    if "eta" in material:
        eta = _number(material, "eta")
        if not (math.isfinite(eta) and eta > 0.0):
            raise MaterialError("eta", material.get("eta"), positive)
    if "int_ior" in material:
        int_ior, name = _number(material, "int_ior"), "int_ior"
        if not (math.isfinite(int_ior) and int_ior > 0.0):
            raise MaterialError("int_ior", material.get("int_ior"), positive)
        if eta is not None and not math.isclose(eta, int_ior / ext_ior, rel_tol=1e-9):
            raise MaterialError("eta", material["eta"], f"int_ior / ext_ior = {int_ior / ext_ior:g} "
                                "(or leave one of them out)")
    else:
        assert eta is not None  # "int_ior" or "eta" is in the material (checked above)
        int_ior, name = eta * ext_ior, "eta"
    if int_ior == ext_ior:
        raise MaterialError(name, material.get(name, int_ior), "a value with int_ior != ext_ior (eta = 1 is an "
                            "index-matched interface: light passes straight through, a delta, not a rough BTDF)")
    return ext_ior, int_ior
