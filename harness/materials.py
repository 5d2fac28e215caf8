"""Material strings: ``model:key=value,...`` -> the adapter protocol's material dict."""

from __future__ import annotations

from typing import Any

from .errors import BadInputError


def _value(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def parse_material_string(spec: str, name: str = "--material") -> dict[str, Any]:
    """Parse ``'ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf'``.

    Every key goes into the dict; numbers become floats, other values stay strings. The model
    itself is not validated here (the adapter does that, so external adapters may define their own
    models and keys; docs/plans.md, "Material keys"). ``name`` names the input in messages (the flag,
    or the plan key such as ``materials[0]``).

    Raises
    ------
    BadInputError
        On a malformed string.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise BadInputError(name, spec, "'model:key=value,...', e.g. 'ggx:alpha_u=0.2,alpha_v=0.05'")
    model, _, rest = spec.strip().partition(":")
    model = model.strip()
    if not model or "=" in model:
        raise BadInputError(name, spec, "'model:key=value,...' starting with a model name")
    material: dict[str, Any] = {"model": model}
    if rest.strip():
        for item in rest.split(","):
            key, sep, val = item.partition("=")
            key, val = key.strip(), val.strip()
            if not sep or not key or not val:
                raise BadInputError(name, spec, f"comma-separated key=value pairs (bad item {item!r})")
            if key in material:
                raise BadInputError(name, spec, f"each key once ({key!r} is repeated)")
            material[key] = _value(val)
    return material


def material_to_string(material: dict[str, Any]) -> str:
    """Inverse of :func:`parse_material_string` (numbers printed with ``repr``)."""
    items = []
    for k, v in material.items():
        if k == "model":
            continue
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        items.append(f"{k}={v}")
    return f"{material.get('model', '?')}:" + ",".join(items)
