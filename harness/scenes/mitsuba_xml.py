"""Mitsuba 3 XML scenes without Mitsuba: resolving the format, the BSDF tree, and directions by ray casting.

:func:`read_xml` resolves a scene file as Mitsuba's loader does: ``<include filename>`` (relative to
the including file), ``<default name value>`` and ``$name`` substitution in attribute values (the
``-D name=value`` defines override the defaults), ids and ``<ref id>``, BSDFs nested in BSDFs
(``twosided``, ``blendbsdf``, ``mask``, ``bumpmap``, ``normalmap``) and in shapes, by nesting or by
reference. It returns an :class:`XmlScene`: every ``<bsdf>`` element in document order
(:class:`XmlBSDF`, with the resolved element kept for the case's XML material), the shapes and the
sensor.

The records :class:`BSDFNode` / :class:`ShapeNode` are what both readers hand to :func:`assemble`:
this module's fallback builds them from the XML, :mod:`bsdfcheck.scenes.mitsuba_scene` from Mitsuba's
own parser. :func:`assemble` turns them and a first-hit buffer (per pixel: shape hit and incident
direction in its local shading frame) into a :class:`~bsdfcheck.scenes.model.Scene`: the BSDFs inside
containers become the cases, with the container's rules applied to each pixel's direction and weight
(``twosided``: the back side sees ``wi`` mirrored to the front; ``blendbsdf``: weights ``1 - w`` and
``w``; ``mask``: the opacity).

:func:`fallback_hits` is the buffer without Mitsuba: the sensor's primary rays (``perspective`` or
``orthographic``, ``to_world``, ``fov``/``fov_axis``, the film's width and height) cast with numpy
against the shapes :mod:`bsdfcheck.scenes.raycast` supports (rectangle, disk, sphere, cube, OBJ and
PLY meshes). Other shapes are skipped and the scene's notes say so.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.errors import BadInputError

from . import raycast
from .model import Scene, SceneBSDF

#: BSDFs that hold other BSDFs; the BSDFs inside them are the cases (a container is not tested alone).
CONTAINERS = ("twosided", "blendbsdf", "mask", "bumpmap", "normalmap")
#: Leaf plugins that reflect only (wi below the horizon is black): their back-side pixels are counted in
#: the coverage but give no direction.
ONE_SIDED = ("diffuse", "conductor", "roughconductor", "plastic", "roughplastic", "measured", "pplastic")
#: Property tags whose values a ``mitsuba:PLUGIN,key=value`` material can carry.
FLAT_TAGS = ("float", "integer", "boolean", "string")
#: Mitsuba 3's named indices of refraction (Mitsuba's ``ior.h``, from Hecht's Optics), for references.
NAMED_IORS = {
    "vacuum": 1.0, "helium": 1.00004, "hydrogen": 1.00013, "air": 1.000277, "carbon dioxide": 1.00045,
    "water": 1.3330, "acetone": 1.36, "ethanol": 1.361, "carbon tetrachloride": 1.461, "glycerol": 1.4729,
    "benzene": 1.501, "silicone oil": 1.52045, "bromine": 1.661, "water ice": 1.31, "fused quartz": 1.458,
    "pyrex": 1.470, "acrylic glass": 1.49, "polypropylene": 1.49, "bk7": 1.5046, "sodium chloride": 1.544,
    "amber": 1.55, "pet": 1.5750, "diamond": 2.419,
}
#: Mitsuba's defaults the references need (the plugin documentation of roughconductor / roughdielectric).
DEFAULTS = {"alpha": 0.1, "distribution": "beckmann", "sample_visible": True, "int_ior": "bk7", "ext_ior": "air"}
#: Id of the BSDF Mitsuba gives a shape without one.
DEFAULT_BSDF_ID = "diffuse#default"
#: Texture quantiles a bitmap-textured parameter is tested at (the levels' names in ids and notes).
TEXTURE_LEVELS = (("min", 0.0), ("median", 0.5), ("max", 1.0))
_VAR = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")


# ----------------------------------------------------------------------------------------------------
# records shared by both readers
# ----------------------------------------------------------------------------------------------------
@dataclass
class BSDFNode:
    """One ``<bsdf>`` of the scene (document order), as either reader sees it.

    ``children`` are node indices of the BSDFs nested in it (inline or by reference, in order);
    ``params`` its flat parameters (float, integer, boolean, string values); ``flat``: it has no
    other kind of parameter (colours, spectra, textures other than a bitmap, nested objects);
    ``textures``: bitmap-textured parameters, name -> image file (absolute); ``xml``: the resolved
    element for an XML material (None: the plugin form only).
    """

    kind: str
    xml_id: str | None
    file: str
    line: int
    children: list[int] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    flat: bool = True
    textures: dict[str, str] = field(default_factory=dict)
    raw_textures: dict[str, bool] = field(default_factory=dict)
    xml: ET.Element | None = None


@dataclass
class ShapeNode:
    """One ``<shape>``: its plugin, the node index of its BSDF (None: Mitsuba's default diffuse)."""

    kind: str
    xml_id: str | None
    file: str
    line: int
    bsdf: int | None
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    params: dict[str, Any] = field(default_factory=dict)


@dataclass
class SensorNode:
    """The first ``<sensor>``: ``perspective`` or ``orthographic`` and what its rays need."""

    kind: str
    to_world: np.ndarray
    fov: float = 39.3077
    fov_axis: str = "x"
    width: int = 768
    height: int = 576


@dataclass
class XmlScene:
    """A resolved scene file: BSDFs and shapes in document order, the sensor, notes."""

    path: str
    bsdfs: list[BSDFNode]
    shapes: list[ShapeNode]
    sensor: SensorNode | None
    notes: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------------
# the XML resolver
# ----------------------------------------------------------------------------------------------------
@dataclass
class _Parsed:
    root: ET.Element
    where: dict[int, tuple[str, int]]  # id(element) -> (file, line)


def _parse_file(path: Path) -> _Parsed:
    """The XML tree of ``path`` with each element's line (expat; ElementTree keeps no lines)."""
    builder = ET.TreeBuilder()
    where: dict[int, tuple[str, int]] = {}
    parser = xml.parsers.expat.ParserCreate()

    def start(name: str, attrs: dict[str, str]) -> None:
        where[id(builder.start(name, attrs))] = (str(path), parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    try:
        parser.Parse(path.read_bytes(), True)
    except (OSError, xml.parsers.expat.ExpatError) as exc:
        raise BadInputError("scene", str(path), f"a readable, well-formed Mitsuba XML file ({exc})") from None
    return _Parsed(builder.close(), where)


class _Resolver:
    """Includes, defaults and ``$variables``, in document order (Mitsuba's parser semantics)."""

    def __init__(self, defines: dict[str, str]):
        self.variables = {str(k): str(v) for k, v in defines.items()}
        self.substituted: set[str] = set()
        self.where: dict[int, tuple[str, int]] = {}
        self.depth = 0
        self.keep: list[ET.Element] = []  # the parsed trees stay alive: ``where`` is keyed by id()

    def substitute(self, el: ET.Element, file: str) -> None:
        for k, v in el.attrib.items():
            if "$" in v:
                def repl(m: re.Match[str], v: str = v) -> str:
                    if m.group(1) not in self.variables:
                        raise BadInputError(f"${m.group(1)}", v, f"a variable given by <default> or -D "
                                            f"({os.path.basename(file)}:{self.where[id(el)][1]})")
                    self.substituted.add(m.group(1))
                    return self.variables[m.group(1)]
                el.attrib[k] = _VAR.sub(repl, v)

    def expand(self, path: Path) -> list[ET.Element]:
        """The children of the ``<scene>`` in ``path`` with includes spliced in, substituted."""
        if self.depth > 15:
            raise BadInputError("include", str(path), "at most 15 nested includes (a cycle?)")
        parsed = _parse_file(path)
        self.keep.append(parsed.root)
        self.where.update(parsed.where)
        if parsed.root.tag != "scene":
            raise BadInputError("scene", str(path), f"a Mitsuba <scene> document (found <{parsed.root.tag}>)")
        out: list[ET.Element] = []
        for child in list(parsed.root):
            if child.tag == "default":
                self.substitute(child, str(path))
                self.variables.setdefault(child.get("name", ""), child.get("value", ""))
                continue
            self._substitute_tree(child, str(path))
            if child.tag == "include":
                target = Path(child.get("filename", ""))
                if not target.is_absolute():
                    target = path.parent / target
                self.depth += 1
                out.extend(self.expand(target))
                self.depth -= 1
            else:
                out.append(child)
        return out

    def _substitute_tree(self, el: ET.Element, file: str) -> None:
        for sub in el.iter():
            self.substitute(sub, file)


def _floats(text: str) -> list[float]:
    return [float(x) for x in re.split(r"[\s,]+", text.strip()) if x]


def _vector(el: ET.Element) -> np.ndarray:
    if "value" in el.attrib:
        v = _floats(el.attrib["value"])
        return np.array(v * 3 if len(v) == 1 else v, dtype=np.float64)
    return np.array([float(el.get(a, "0")) for a in "xyz"], dtype=np.float64)


def _rotation(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotation by ``angle_deg`` about ``axis`` (Rodrigues' formula)."""
    a = axis / np.linalg.norm(axis)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = c * np.eye(3) + s * k + (1 - c) * np.outer(a, a)
    return m


def lookat(origin: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Mitsuba's ``look_at``: columns (left = up x dir, dir x left, dir, origin)."""
    d = target - origin
    d = d / np.linalg.norm(d)
    left = np.cross(up, d)
    left = left / np.linalg.norm(left)
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, origin
    return m


def parse_transform(el: ET.Element) -> np.ndarray:
    """A ``<transform>`` element: its children applied in order (each one after the previous)."""
    m = np.eye(4)
    for op in el:
        t = np.eye(4)
        if op.tag == "translate":
            t[:3, 3] = _vector(op)
        elif op.tag == "scale":
            t[:3, :3] = np.diag(_vector(op) if "value" in op.attrib else [float(op.get(a, "1")) for a in "xyz"])
        elif op.tag == "rotate":
            axis = _vector(op) if "value" in op.attrib else np.array([float(op.get(a, "0")) for a in "xyz"])
            t = _rotation(axis, float(op.get("angle", "0")))
        elif op.tag == "matrix":
            t = np.array(_floats(op.get("value", "")), dtype=np.float64).reshape(4, 4)
        elif op.tag == "lookat":
            t = lookat(np.array(_floats(op.get("origin", "0,0,0"))), np.array(_floats(op.get("target", "0,0,1"))),
                       np.array(_floats(op.get("up", "0,1,0"))))
        else:
            raise BadInputError("transform", op.tag, "translate | scale | rotate | matrix | lookat")
        m = t @ m
    return m


def _value(el: ET.Element) -> Any:
    v = el.get("value", "")
    if el.tag == "float":
        return float(v)
    if el.tag == "integer":
        return int(v)
    if el.tag == "boolean":
        return v.strip().lower() == "true"
    return v


def _location(scene_dir: Path, where: tuple[str, int]) -> tuple[str, int]:
    f, line = where
    try:
        rel = os.path.relpath(f, scene_dir)
    except ValueError:
        rel = f
    return rel, line


def read_xml(path: str | Path, defines: dict[str, str] | None = None) -> XmlScene:
    """Resolve the Mitsuba 3 scene ``path`` (module docstring) without Mitsuba.

    Raises
    ------
    BadInputError
        For a file that cannot be read, malformed XML, an undefined ``$variable``, a ``<ref>`` to an
        unknown id.
    """
    scene_path = Path(path).resolve()
    res = _Resolver(defines or {})
    top = res.expand(scene_path)
    unused = sorted(set(defines or {}) - res.substituted)
    if unused:  # Mitsuba's parser rejects them too
        raise BadInputError("-D", ", ".join(f"{k}={(defines or {})[k]}" for k in unused),
                            f"names the scene uses as $name ({scene_path.name} never does)")
    scene_dir = scene_path.parent
    bsdfs: list[BSDFNode] = []
    ids: dict[str, ET.Element] = {}
    index_of: dict[int, int] = {}  # id(bsdf element) -> node index
    for el in top:
        for sub in el.iter():
            if "id" in sub.attrib and sub.tag not in ("ref",):
                ids[sub.attrib["id"]] = sub

    def deref(el: ET.Element) -> ET.Element:
        if el.tag != "ref":
            return el
        target = ids.get(el.get("id", ""))
        if target is None:
            raise BadInputError("ref", el.get("id"), f"an id defined in the scene "
                                f"({':'.join(map(str, _location(scene_dir, res.where[id(el)])))})")
        return target

    def visit_bsdf(el: ET.Element) -> int:
        if id(el) in index_of:
            return index_of[id(el)]
        file, line = _location(scene_dir, res.where[id(el)])
        node = BSDFNode(kind=el.get("type", ""), xml_id=el.get("id"), file=file, line=line, xml=el)
        index_of[id(el)] = len(bsdfs)
        bsdfs.append(node)
        for child in el:
            target = deref(child)
            if target.tag == "bsdf":
                node.children.append(visit_bsdf(target))
            elif target.tag in FLAT_TAGS:
                node.params[child.get("name", "")] = _value(target)
            elif target.tag == "texture" and target.get("type") == "bitmap":
                fname = next((s.get("value", "") for s in target if s.tag == "string" and s.get("name") == "filename"),
                             "")
                src = Path(res.where[id(target)][0]).parent
                node.textures[child.get("name", "")] = _resolve_file(fname, src, scene_dir)
                node.raw_textures[child.get("name", "")] = any(
                    s.tag == "boolean" and s.get("name") == "raw" and s.get("value", "").lower() == "true"
                    for s in target)
            else:
                node.flat = False
        return index_of[id(el)]

    # document order: every <bsdf> as it first appears (nested ones after their parent)
    for el in top:
        for sub in el.iter():
            if sub.tag == "bsdf":
                visit_bsdf(sub)
    shapes: list[ShapeNode] = []
    sensor: SensorNode | None = None
    notes: list[str] = []
    for el in top:
        if el.tag == "shape":
            shapes.append(_shape(el, deref, index_of, res, scene_dir))
        elif el.tag == "sensor" and sensor is None:
            sensor = _sensor(el)
        elif any(s.tag == "shape" for s in el.iter()):
            notes.append(f"<{el.tag}> shapes ignored by the fallback parser")
    return XmlScene(str(scene_path), bsdfs, shapes, sensor, notes)


def _resolve_file(name: str, *folders: Path) -> str:
    p = Path(name)
    if p.is_absolute():
        return str(p)
    for folder in folders:
        if (folder / p).exists():
            return str((folder / p).resolve())
    return str((folders[0] / p).resolve())


def _shape(el: ET.Element, deref, index_of: dict[int, int], res: _Resolver, scene_dir: Path) -> ShapeNode:
    file, line = _location(scene_dir, res.where[id(el)])
    shape = ShapeNode(kind=el.get("type", ""), xml_id=el.get("id"), file=file, line=line, bsdf=None)
    for child in el:
        target = deref(child)
        if target.tag == "bsdf" and shape.bsdf is None:
            shape.bsdf = index_of[id(target)]
        elif child.tag == "transform" and child.get("name") == "to_world":
            shape.to_world = parse_transform(child)
        elif child.tag in ("point", "vector"):
            shape.params[child.get("name", "")] = _vector(child)
        elif child.tag in FLAT_TAGS:
            shape.params[child.get("name", "")] = _value(child)
    if "filename" in shape.params:
        shape.params["filename"] = _resolve_file(str(shape.params["filename"]), Path(res.where[id(el)][0]).parent,
                                                 scene_dir)
    return shape


def _sensor(el: ET.Element) -> SensorNode:
    s = SensorNode(kind=el.get("type", ""), to_world=np.eye(4))
    for child in el:
        name = child.get("name")
        if child.tag == "transform" and name == "to_world":
            s.to_world = parse_transform(child)
        elif child.tag == "float" and name == "fov":
            s.fov = float(child.get("value", s.fov))
        elif child.tag == "string" and name == "fov_axis":
            s.fov_axis = child.get("value", "x")
        elif child.tag == "film":
            for f in child:
                if f.tag == "integer" and f.get("name") in ("width", "height"):
                    setattr(s, str(f.get("name")), int(f.get("value", "0")))
    return s


# ----------------------------------------------------------------------------------------------------
# materials and references
# ----------------------------------------------------------------------------------------------------
def _inline(el: ET.Element, ids: dict[str, ET.Element] | None = None) -> ET.Element:
    """A copy of ``el`` with every ``<ref>`` replaced by a copy of its target (named as the ref)."""
    out = ET.Element(el.tag, dict(el.attrib))
    for child in el:
        if child.tag == "ref" and ids is not None and child.get("id") in ids:
            target = _inline(ids[str(child.get("id"))], ids)
            if child.get("name"):
                target.set("name", str(child.get("name")))
            out.append(target)
        else:
            out.append(_inline(child, ids))
    return out


def material_of(node: BSDFNode, values: dict[str, float], scene_path: str,
                nodes: list[BSDFNode] | None = None) -> dict[str, Any]:
    """The case material of a leaf BSDF: ``mitsuba:PLUGIN,...`` when flat, else its XML element.

    ``values`` replace bitmap-textured parameters by one value each (the texture's levels).
    """
    if node.flat and set(node.textures) <= set(values):
        return {"model": "mitsuba", "plugin": node.kind, **node.params, **{k: float(v) for k, v in values.items()}}
    if node.xml is None:
        raise BadInputError("bsdf", node.kind, "a BSDF read from the scene's XML")
    ids = {n.xml_id: n.xml for n in (nodes or []) if n.xml_id and n.xml is not None}
    el = _inline(node.xml, ids)
    for child in list(el):
        if child.tag == "texture" and child.get("name") in values:
            idx = list(el).index(child)
            el.remove(child)
            el.insert(idx, ET.Element("float", {"name": str(child.get("name")), "value": repr(float(values[
                str(child.get("name"))]))}))
    el.set("version", "3.0.0")
    el.attrib.pop("id", None)
    return {"model": "mitsuba", "xml": ET.tostring(el, encoding="unicode"), "xml_path": scene_path}


def _ior(value: Any) -> float | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return NAMED_IORS.get(str(value).strip().lower())


def reference_of(kind: str, params: dict[str, Any], flat: bool) -> tuple[dict[str, Any] | None, str | None]:
    """The reference-model material of a Mitsuba BSDF for a ``diff`` case, or (None, why not).

    ``roughconductor`` with ``material = none`` (F = 1, or a scalar ``specular_reflectance``):
    ``{"model": distribution, "alpha_u", "alpha_v", "sampling", "convention": "mitsuba"}``;
    ``roughdielectric``: the same with ``bsdf = dielectric`` and numeric ``int_ior`` / ``ext_ior``.
    """
    if kind not in ("roughconductor", "roughdielectric"):
        return None, None
    if not flat:
        return None, f"{kind} with non-scalar parameters: no reference case"
    dist = str(params.get("distribution", DEFAULTS["distribution"]))
    alpha = float(params.get("alpha", DEFAULTS["alpha"]))
    ref: dict[str, Any] = {"model": dist, "alpha_u": float(params.get("alpha_u", alpha)),
                           "alpha_v": float(params.get("alpha_v", alpha)),
                           "sampling": "vndf" if params.get("sample_visible", DEFAULTS["sample_visible"]) else "ndf"}
    if kind == "roughconductor":
        if params.get("material") != "none" or "eta" in params or "k" in params:
            return None, ("roughconductor with a conductor Fresnel (material other than none): the reference has "
                          "only a constant Fresnel, no diff case")
        if "specular_reflectance" in params:
            ref["fresnel"] = float(params["specular_reflectance"])
    else:
        int_ior = _ior(params.get("int_ior", DEFAULTS["int_ior"]))
        ext_ior = _ior(params.get("ext_ior", DEFAULTS["ext_ior"]))
        if int_ior is None or ext_ior is None:
            return None, "roughdielectric with an unknown named IOR: no reference case"
        ref.update(bsdf="dielectric", int_ior=int_ior, ext_ior=ext_ior)
    ref["convention"] = "mitsuba"
    return ref, None


def texture_values(path: str, raw: bool = False) -> np.ndarray:
    """Every texel of a bitmap as Mitsuba reads it for a scalar parameter, flattened (OpenImageIO).

    8- and 16-bit images are sRGB-encoded unless ``raw`` (Mitsuba's ``bitmap`` decodes them with the
    sRGB curve, IEC 61966-2-1); several colour channels become luminance (Rec. 709 weights, as
    Mitsuba's ``eval_1`` of an RGB texture); an alpha channel is dropped.
    """
    import OpenImageIO as oiio  # noqa: N813 - the library's usual name

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise BadInputError("texture", path, f"an image OpenImageIO can read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        pixels = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, "float"), dtype=np.float64)
        integer = spec.format.basetype in (oiio.UINT8, oiio.UINT16)
    finally:
        inp.close()
    pixels = pixels.reshape(spec.height, spec.width, spec.nchannels)
    if spec.nchannels in (2, 4):
        pixels = pixels[..., :-1]
    if integer and not raw:
        # sRGB decoding, IEC 61966-2-1
        pixels = np.where(pixels <= 0.04045, pixels / 12.92, ((pixels + 0.055) / 1.055) ** 2.4)
    if pixels.shape[-1] >= 3:
        pixels = pixels[..., 0] * 0.2126 + pixels[..., 1] * 0.7152 + pixels[..., 2] * 0.0722
    return pixels.reshape(-1)


def texture_levels(values: np.ndarray) -> list[tuple[str, float]]:
    """The texture's values tested: :data:`TEXTURE_LEVELS` (min, median, max), duplicates dropped."""
    out: list[tuple[str, float]] = []
    for name, q in TEXTURE_LEVELS:
        v = float(np.quantile(values, q))
        if not any(abs(v - w) <= 1e-12 for _, w in out):
            out.append((name, v))
    return out


# ----------------------------------------------------------------------------------------------------
# the first-hit buffer without rendering
# ----------------------------------------------------------------------------------------------------
def primary_rays(sensor: SensorNode) -> tuple[np.ndarray, np.ndarray]:
    """World origins and unit directions (H*W, 3) through the pixel centres, row by row from the top.

    Mitsuba 3's ``perspective`` / ``orthographic`` sensors: camera space looks along +z, the image's
    left edge is camera +x (sample space x is mirrored), aspect = width / height; perspective
    ``fov`` spans the ``fov_axis`` (x, y, diagonal, smaller, larger); orthographic spans [-1, 1] in x
    before ``to_world`` (Mitsuba's plugin documentation).
    """
    w, h = sensor.width, sensor.height
    aspect = w / h
    xs = (np.arange(w) + 0.5) / w
    ys = (np.arange(h) + 0.5) / h
    sx, sy = np.meshgrid(xs, ys)
    cx, cy = -(2.0 * sx.ravel() - 1.0), -(2.0 * sy.ravel() - 1.0) / aspect
    if sensor.kind == "perspective":
        tan_x = _tan_half_fov_x(sensor.fov, sensor.fov_axis, aspect)
        d_cam = np.stack([cx * tan_x, cy * tan_x, np.ones_like(cx)], axis=-1)
        o = np.broadcast_to(raycast.transform_points(sensor.to_world, np.zeros((1, 3))), d_cam.shape)
        d = raycast.transform_vectors(sensor.to_world, d_cam)
    elif sensor.kind == "orthographic":
        o = raycast.transform_points(sensor.to_world, np.stack([cx, cy, np.zeros_like(cx)], axis=-1))
        d = np.broadcast_to(raycast.transform_vectors(sensor.to_world, np.array([[0.0, 0.0, 1.0]])), o.shape)
    else:
        raise BadInputError("sensor", sensor.kind, "perspective | orthographic for the fallback's rays")
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.ascontiguousarray(o, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64)


def _tan_half_fov_x(fov: float, axis: str, aspect: float) -> float:
    t = math.tan(math.radians(fov) / 2.0)
    axis = axis.lower()
    if axis == "smaller":
        axis = "x" if aspect <= 1 else "y"
    elif axis == "larger":
        axis = "y" if aspect <= 1 else "x"
    if axis == "x":
        return t
    if axis == "y":
        return t * aspect
    if axis == "diagonal":
        return t * aspect / math.sqrt(1.0 + aspect * aspect)
    raise BadInputError("fov_axis", axis, "x | y | diagonal | smaller | larger")


def _shape_matrix(shape: ShapeNode) -> np.ndarray:
    """to_world of a shape, with a sphere's ``center`` and ``radius`` folded in (Mitsuba's sphere)."""
    m = shape.to_world
    if shape.kind == "sphere" and ("center" in shape.params or "radius" in shape.params):
        c = np.asarray(shape.params.get("center", np.zeros(3)), dtype=np.float64)
        r = float(shape.params.get("radius", 1.0))
        s = np.diag([r, r, r, 1.0])
        s[:3, 3] = c
        m = m @ s
    return m


def _mesh(shape: ShapeNode) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (world) and triangles of a ``cube``, ``obj`` or ``ply`` shape; None for other kinds."""
    if shape.kind == "cube":
        v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    elif shape.kind == "obj":
        v, f = _read_obj(str(shape.params["filename"]))
    elif shape.kind == "ply":
        from plyfile import PlyData

        ply = PlyData.read(str(shape.params["filename"]))
        vert = ply["vertex"]
        v = np.stack([vert["x"], vert["y"], vert["z"]], axis=-1).astype(np.float64)
        faces = [np.asarray(p, dtype=np.int64) for p in ply["face"].data[ply["face"].data.dtype.names[0]]]
        f = np.array([(p[0], p[i], p[i + 1]) for p in faces for i in range(1, len(p) - 1)], dtype=np.int64)
    else:
        return None
    return raycast.transform_points(shape.to_world, v), f


def _read_obj(path: str) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[tuple[int, int, int]] = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces.extend((idx[0], idx[i], idx[i + 1]) for i in range(1, len(idx) - 1))
    return np.array(verts, dtype=np.float64).reshape(-1, 3), np.array(faces, dtype=np.int64).reshape(-1, 3)


def fallback_hits(xs: XmlScene) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The first-hit buffer by ray casting: per pixel the shape index (-1: miss) and ``wi`` (H*W, 3)
    in that shape's local shading frame (:func:`bsdfcheck.scenes.raycast.to_local`), plus notes."""
    if xs.sensor is None:
        raise BadInputError("sensor", None, "a <sensor> in the scene (the directions come from the camera)")
    o, d = primary_rays(xs.sensor)
    n_pix = len(o)
    best = np.full(n_pix, np.inf)
    hit_shape = np.full(n_pix, -1, dtype=np.int64)
    normal = np.zeros((n_pix, 3))
    dp_du = np.zeros((n_pix, 3))
    notes: list[str] = []
    for k, shape in enumerate(xs.shapes):
        m = _shape_matrix(shape)
        hits: raycast.Hits | None
        if shape.kind == "rectangle":
            hits = raycast.rectangle(m, o, d)
        elif shape.kind == "disk":
            hits = raycast.disk(m, o, d)
        elif shape.kind == "sphere":
            hits = raycast.sphere(m, o, d)
        else:
            mesh = _mesh(shape)
            hits = None if mesh is None else raycast.triangles(mesh[0], mesh[1], o, d)
        if hits is None:
            notes.append(f"shape {shape.kind} ({shape.file}:{shape.line}) is not ray cast by the fallback: "
                         "its pixels are missing and it may fail to occlude others")
            continue
        flip = -1.0 if shape.params.get("flip_normals") is True else 1.0
        best, (hit_shape, normal, dp_du) = raycast.keep_nearest(best, hits.t, (hit_shape, normal, dp_du),
                                                                (k, hits.n * flip, hits.dp_du))
    wi = np.zeros((n_pix, 3))
    hit = hit_shape >= 0
    if np.any(hit):
        wi[hit] = raycast.to_local(-d[hit], normal[hit], dp_du[hit])
    return hit_shape, wi, notes


# ----------------------------------------------------------------------------------------------------
# assembling the Scene (both readers)
# ----------------------------------------------------------------------------------------------------
def bsdf_ids(nodes: list[BSDFNode]) -> list[str]:
    """Each node's id: its XML id, else ``"<kind>#k"`` (k counts that kind's unnamed BSDFs from 1)."""
    count: dict[str, int] = {}
    out = []
    for n in nodes:
        if n.xml_id:
            out.append(n.xml_id)
        else:
            count[n.kind] = count.get(n.kind, 0) + 1
            out.append(f"{n.kind}#{count[n.kind]}")
    return out


def _weight_param(node: BSDFNode, key: str, default: float, notes: list[str]) -> float:
    value = node.params.get(key)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if key in node.textures or not node.flat:
        notes.append(f"{node.kind} {key} is not a scalar: pixels split with {key} = {default}")
    return default


def leaf_split(nodes: list[BSDFNode], k: int, wi: np.ndarray, w: np.ndarray,
               out: dict[int, list[tuple[np.ndarray, np.ndarray]]], notes: dict[int, list[str]]) -> None:
    """Hand the directions ``wi`` (M, 3) with weights ``w`` arriving at node ``k`` to the leaves inside.

    Mitsuba 3's containers: ``twosided`` evaluates its first BSDF on the front and its second (or the
    same) on the back with ``wi`` and ``wo`` mirrored (z -> -z); ``blendbsdf`` is ``(1 - w) f0 + w f1``;
    ``mask`` is ``opacity f + (1 - opacity)`` pass-through; ``bumpmap`` / ``normalmap`` perturb the
    shading frame (not modelled: the unperturbed frame's directions are used, and notes say so).
    """
    node = nodes[k]
    ch = node.children
    if node.kind in CONTAINERS and ch:
        own = notes.setdefault(k, [])
        if node.kind == "twosided":
            front = wi[:, 2] > 0
            mirrored = wi * np.array([1.0, 1.0, -1.0])
            if len(ch) == 1:
                leaf_split(nodes, ch[0], np.where(front[:, None], wi, mirrored), w, out, notes)
            else:
                leaf_split(nodes, ch[0], wi, w * front, out, notes)
                leaf_split(nodes, ch[1], mirrored, w * ~front, out, notes)
        elif node.kind == "blendbsdf":
            t = _weight_param(node, "weight", 0.5, own)
            leaf_split(nodes, ch[0], wi, w * (1.0 - t), out, notes)
            if len(ch) > 1:
                leaf_split(nodes, ch[1], wi, w * t, out, notes)
        elif node.kind == "mask":
            leaf_split(nodes, ch[0], wi, w * _weight_param(node, "opacity", 0.5, own), out, notes)
        else:
            leaf_split(nodes, ch[0], wi, w, out, notes)
        return
    keep = w > 0
    out.setdefault(k, []).append((wi[keep], w[keep]))


def _angles(wi: np.ndarray) -> np.ndarray:
    """(theta_deg, phi_deg) of unit directions, phi in [0, 360)."""
    theta = np.degrees(np.arccos(np.clip(wi[:, 2], -1.0, 1.0)))
    phi = np.degrees(np.arctan2(wi[:, 1], wi[:, 0])) % 360.0
    return np.stack([theta, phi], axis=-1)


def _parents(nodes: list[BSDFNode]) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for i, n in enumerate(nodes):
        for c in n.children:
            out.setdefault(c, []).append(i)
    return out


def assemble(scene_path: str, nodes: list[BSDFNode], shapes: list[ShapeNode], resolution: tuple[int, int],
             hit_shape: np.ndarray | None, wi: np.ndarray | None, texture_data: dict[tuple[int, str], np.ndarray],
             notes: list[str], render_note: str) -> Scene:
    """The :class:`Scene` of a resolved scene and its first-hit buffer (module docstring).

    ``hit_shape`` (H*W,) is the shape index per pixel (-1: miss) and ``wi`` (H*W, 3) the incident
    direction in that shape's local shading frame; None: no buffer (every BSDF gets coverage 0).
    ``texture_data`` gives the texel values of bitmap-textured parameters, (node, name) -> values.
    """
    nodes = list(nodes)
    ids = bsdf_ids(nodes)
    shape_bsdf = [s.bsdf for s in shapes]
    if any(b is None for b in shape_bsdf):
        nodes.append(BSDFNode(kind="diffuse", xml_id=DEFAULT_BSDF_ID, file="(Mitsuba's default BSDF)", line=0))
        ids.append(DEFAULT_BSDF_ID)
        shape_bsdf = [len(nodes) - 1 if b is None else b for b in shape_bsdf]
    used = np.zeros(len(nodes), dtype=bool)
    stack = [b for b in shape_bsdf if b is not None]
    while stack:
        k = stack.pop()
        if not used[k]:
            used[k] = True
            stack.extend(nodes[k].children)
    width, height = resolution
    n_pix = width * height
    out: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    split_notes: dict[int, list[str]] = {}
    dominant: dict[tuple[int, bool], int] = {}
    if hit_shape is not None and wi is not None:
        for s, top in enumerate(shape_bsdf):
            sel = hit_shape == s
            if top is not None and np.any(sel):
                leaf_split(nodes, top, wi[sel], np.ones(int(sel.sum())), out, split_notes)
        # the id image: per shape and side, the leaf carrying the largest weight
        for top in set(b for b in shape_bsdf if b is not None):
            for front in (True, False):
                probe: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
                leaf_split(nodes, top, np.array([[0.0, 0.0, 1.0 if front else -1.0]]), np.ones(1), probe, {})
                totals = {k: float(sum(w.sum() for _, w in v)) for k, v in probe.items()}
                if totals:
                    dominant[(top, front)] = max(totals, key=lambda k: totals[k])
    parents = _parents(nodes)
    records: list[SceneBSDF] = []
    first_record: dict[int, int] = {}
    for k, node in enumerate(nodes):
        if node.kind in CONTAINERS and node.children:
            continue
        parts = out.get(k, [])
        d = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3))
        wts = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0)
        coverage = float(wts.sum()) / n_pix if n_pix else 0.0
        bnotes = [render_note] if used[k] else ["unused: no shape refers to it"]
        for p in parents.get(k, []):
            parent = nodes[p]
            extra = ""
            if parent.kind == "blendbsdf":
                extra = f", weight {'1 - ' if parent.children and parent.children[0] == k else ''}" \
                        f"{parent.params.get('weight', 0.5)}"
            bnotes.append(f"inside {parent.kind} {ids[p]!r} ({parent.file}:{parent.line}){extra}")
            bnotes.extend(split_notes.get(p, []))
        if node.kind in ("bumpmap", "normalmap") or any(nodes[p].kind in ("bumpmap", "normalmap")
                                                        for p in parents.get(k, [])):
            bnotes.append("shading-frame perturbation of bumpmap/normalmap not applied to the directions")
        if node.kind in ONE_SIDED and len(d):
            back = d[:, 2] <= 0
            if np.any(back):
                bnotes.append(f"{int(back.sum())} first hits on its back side (black for a one-sided BSDF): "
                              "counted in the coverage, not in the directions")
                d, wts = d[~back], wts[~back]
        levels: list[tuple[str, dict[str, float]]] = [("", {})]
        if node.textures:
            per_name = {name: texture_levels(texture_data[(k, name)]) for name in node.textures}
            names = [lv for lv, _ in TEXTURE_LEVELS if all(any(n == lv for n, _ in per_name[x]) for x in per_name)]
            levels = [(lv, {x: dict(per_name[x])[lv] for x in per_name}) for lv in names]
            for x, vals in per_name.items():
                bnotes.append(f"{x} texture {os.path.basename(node.textures[x])}: "
                              + ", ".join(f"{n} {v:.6g}" for n, v in vals) + " (one case each)")
            if len(levels) > 1:
                bnotes.append(f"coverage split evenly across the {len(levels)} texture values")
        for level, values in levels:
            params = {**node.params, **values}
            ref, why = reference_of(node.kind, params, node.flat)
            bid = ids[k] if not level else f"{ids[k]}[{'+'.join(values)}={level}]"
            first_record.setdefault(k, len(records))
            records.append(SceneBSDF(
                id=bid, kind=node.kind, adapter="mitsuba",
                material=material_of(node, values, scene_path, nodes),
                source=f"{node.file}:{node.line}", coverage=coverage / len(levels),
                wi=_angles(d) if len(d) else np.zeros((0, 2)), weights=wts.astype(np.float64),
                used=bool(used[k]), notes=tuple(bnotes + ([why] if why else [])), reference=ref))
    id_image = None
    if hit_shape is not None:
        img = np.full(n_pix, -1, dtype=np.int32)
        for (top, front), leaf in dominant.items():
            side = wi[:, 2] > 0 if wi is not None else np.ones(n_pix, dtype=bool)
            for s, b in enumerate(shape_bsdf):
                if b == top:
                    img[(hit_shape == s) & (side if front else ~side)] = first_record[leaf]
        id_image = img.reshape(height, width)
    return Scene(path=scene_path, format="mitsuba", bsdfs=tuple(records), id_image=id_image,
                 resolution=(width, height), notes=tuple(notes))


def read_fallback(path: str | Path, defines: dict[str, str] | None = None) -> Scene:
    """The scene without Mitsuba: :func:`read_xml`, :func:`fallback_hits`, :func:`assemble`."""
    xs = read_xml(path, defines)
    notes = list(xs.notes) + ["fallback parser (Mitsuba not used): first hits by numpy ray casting, shading "
                              "normals and bump maps not modelled; no directions towards emitters"]
    hit_shape: np.ndarray | None = None
    wi: np.ndarray | None = None
    resolution = (0, 0)
    if xs.sensor is not None:
        hit_shape, wi, more = fallback_hits(xs)
        notes.extend(more)
        resolution = (xs.sensor.width, xs.sensor.height)
    else:
        notes.append("no sensor: no first-hit directions, coverage 0")
    textures = {(k, name): texture_values(f, n.raw_textures.get(name, False))
                for k, n in enumerate(xs.bsdfs) for name, f in n.textures.items()}
    return assemble(xs.path, xs.bsdfs, xs.shapes, resolution, hit_shape, wi, textures, notes,
                    "directions: fallback ray casting")
