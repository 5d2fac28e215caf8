"""Material strings: ``model:key=value,...`` -> the adapter protocol's material dict.

Two forms for Mitsuba 3 (docs/adapters.md, "Mitsuba"): ``mitsuba:PLUGIN,key=value,...`` (a bare
first item after the model ``mitsuba`` is the key ``plugin``) and ``@path/to/bsdf.xml`` (a Mitsuba
XML ``<bsdf>`` element read from a file: ``{"model": "mitsuba", "xml": text, "xml_path": path}``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import BadInputError

#: The model whose material strings may name a plugin as a bare first item.
MITSUBA_MODEL = "mitsuba"


def _value(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def xml_material(path: str, name: str = "--material", base_dir: str | Path | None = None) -> dict[str, Any]:
    """The material of ``@path``: a Mitsuba XML ``<bsdf>`` element read from ``path``.

    ``path`` is relative to ``base_dir`` (a plan file's directory), else to the current directory.
    The text is kept as it is (the Mitsuba adapter hands it to Mitsuba's own XML loader); the
    resolved path goes along as ``xml_path`` (messages, and Mitsuba's file resolver for files the
    element names).

    Raises
    ------
    BadInputError
        When the file cannot be read.
    """
    if not path.strip():
        raise BadInputError(name, "@" + path, "'@path/to/bsdf.xml', a file holding a Mitsuba <bsdf> element")
    p = Path(path.strip()).expanduser()
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    p = p.resolve()
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInputError(name, "@" + path, f"a readable XML file holding a Mitsuba <bsdf> element ({exc})") from None
    return {"model": MITSUBA_MODEL, "xml": text, "xml_path": str(p)}


def parse_material_string(spec: str, name: str = "--material", base_dir: str | Path | None = None) -> dict[str, Any]:
    """Parse ``'ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf'``.

    Every key goes into the dict; numbers become floats, other values stay strings. The model
    itself is not validated here (the adapter does that, so external adapters may define their own
    models and keys; docs/plans.md, "Material keys"). ``name`` names the input in messages (the flag,
    or the plan key such as ``materials[0]``).

    Mitsuba forms: in ``'mitsuba:roughdielectric,alpha=0.1'`` the bare first item is the key
    ``plugin``; ``'@bsdf.xml'`` reads a Mitsuba XML element (:func:`xml_material`; ``base_dir``: the
    directory a relative path starts from, None for the current directory).

    Raises
    ------
    BadInputError
        On a malformed string.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise BadInputError(name, spec, "'model:key=value,...', e.g. 'ggx:alpha_u=0.2,alpha_v=0.05'")
    if spec.strip().startswith("@"):
        return xml_material(spec.strip()[1:], name, base_dir)
    model, _, rest = spec.strip().partition(":")
    model = model.strip()
    if not model or "=" in model:
        raise BadInputError(name, spec, "'model:key=value,...' starting with a model name")
    material: dict[str, Any] = {"model": model}
    if rest.strip():
        for i, item in enumerate(rest.split(",")):
            key, sep, val = item.partition("=")
            key, val = key.strip(), val.strip()
            if i == 0 and not sep and key and model == MITSUBA_MODEL:
                material["plugin"] = key  # mitsuba:PLUGIN,...
                continue
            if not sep or not key or not val:
                raise BadInputError(name, spec, f"comma-separated key=value pairs (bad item {item!r})")
            if key in material:
                raise BadInputError(name, spec, f"each key once ({key!r} is repeated)")
            material[key] = _value(val)
    return material


def material_to_string(material: dict[str, Any]) -> str:
    """Inverse of :func:`parse_material_string` (numbers printed with ``repr``).

    A Mitsuba XML material prints as ``@xml_path``; a Mitsuba plugin as ``mitsuba:PLUGIN,...``.
    """
    if material.get("model") == MITSUBA_MODEL and "xml" in material and "xml_path" in material:
        return "@" + str(material["xml_path"])
    items = []
    if material.get("model") == MITSUBA_MODEL and isinstance(material.get("plugin"), str):
        items.append(material["plugin"])
    for k, v in material.items():
        if k == "model" or (k == "plugin" and items):
            continue
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        items.append(f"{k}={v}")
    return f"{material.get('model', '?')}:" + ",".join(items)
