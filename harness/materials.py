"""Material strings: ``model:key=value,...`` -> the adapter protocol's material dict."""

from __future__ import annotations

from typing import Any

from .errors import BadInputError


def _value(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def parse_material_string(spec: str) -> dict[str, Any]:
    """Parse ``'ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf'``.

    Every key goes into the dict; numbers become floats, other values stay strings. The model
    itself is not validated here (the adapter does that, so external adapters may define their own
    models).

    Raises
    ------
    BadInputError
        On a malformed string.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise BadInputError("--material", spec, "'model:key=value,...', e.g. 'ggx:alpha_u=0.2,alpha_v=0.05'")
    model, _, rest = spec.strip().partition(":")
    model = model.strip()
    if not model or "=" in model:
        raise BadInputError("--material", spec, "'model:key=value,...' starting with a model name")
    material: dict[str, Any] = {"model": model}
    if rest.strip():
        for item in rest.split(","):
            key, sep, val = item.partition("=")
            key, val = key.strip(), val.strip()
            if not sep or not key or not val:
                raise BadInputError("--material", spec, f"comma-separated key=value pairs (bad item {item!r})")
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
