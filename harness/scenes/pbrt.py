"""pbrt-v4 scenes: a tokenizer, a parser of the scene format, and the first hits of the camera's rays.

What is read (docs/scenes.md, "pbrt-v4"):

- ``Include`` / ``Import`` (relative to the including file), ``AttributeBegin``/``AttributeEnd``
  (material, transform and orientation), ``TransformBegin``/``TransformEnd``, ``ObjectBegin`` /
  ``ObjectEnd`` / ``ObjectInstance``, ``CoordinateSystem`` / ``CoordSysTransform``;
- transforms ``Identity``, ``Translate``, ``Scale``, ``Rotate``, ``LookAt``, ``Transform``,
  ``ConcatTransform``, ``ReverseOrientation``; ``WorldBegin`` resets the transform;
- ``Camera "perspective"`` (``fov``, default 90 degrees, on the shorter image axis) and ``Film``
  (``xresolution``/``yresolution``, default 1280 x 720);
- ``Texture`` (``constant`` float textures are resolved), ``Material``, ``MakeNamedMaterial``,
  ``NamedMaterial``; materials conductor, dielectric, thindielectric, diffuse, diffusetransmission,
  coateddiffuse, coatedconductor, mix (any other type is listed, not tested);
- shapes ``sphere`` (radius, zmin, zmax, phimax), ``disk`` (height, radius, innerradius, phimax),
  ``trianglemesh`` (P, indices, N, uv, S) and ``plymesh`` (a PLY file, read with ``plyfile``); other
  shapes are ignored and the scene's notes say so.

Every other directive (lights, sampler, integrator, media, ...) is parsed and ignored. Directions:
:func:`first_hits` casts one ray through the centre of each pixel of a grid of at most
``max_rays`` pixels (every k-th pixel of the film), finds the nearest hit among the supported shapes
(that is the occlusion between them; shapes we do not read occlude nothing) and expresses the
direction towards the camera in the hit's shading frame: pbrt-v4's ``Frame::FromXZ(dpdu, ns)``
with ``dpdu`` from the shape's parametrization (spheres and disks: the azimuthal direction
``(-y, x, 0)``; triangles: from their uv, default ``(0,0), (1,0), (1,1)``, or the mesh's ``S``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SceneError
from .model import Scene, SceneBSDF
from .raycast import coordinate_system, keep_nearest

#: The material types read (each becomes a case, or for ``mix`` its components do).
MATERIALS = ("conductor", "dielectric", "thindielectric", "diffuse", "diffusetransmission", "coateddiffuse",
             "coatedconductor", "mix")
#: Types whose BxDF transmits: their directions keep theta > 90 (seen from the back side).
TRANSMITTING = ("dielectric", "thindielectric", "diffusetransmission")
#: pbrt-v4's TrowbridgeReitzDistribution::EffectivelySmooth: min(alpha_x, alpha_y) < 1e-3 is a mirror.
SMOOTH_ALPHA = 1e-3
#: Most rays cast (a grid of every k-th pixel centre).
MAX_RAYS = 20_000
_MAX_INCLUDE_DEPTH = 32

_TOKEN = re.compile(r'\s+|#[^\n]*|"(?P<str>[^"\n]*)"|(?P<open>\[)|(?P<close>\])|(?P<word>[^\s\[\]"#]+)|(?P<bad>")')


@dataclass(frozen=True)
class Token:
    """A token: ``kind`` is ``str``, ``num``, ``word``, ``[`` or ``]``."""

    kind: str
    value: Any
    file: str
    line: int

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def tokenize(text: str, file: str = "<scene>") -> list[Token]:
    """The tokens of a pbrt-v4 scene file: quoted strings, numbers, brackets, bare words; ``#`` comments."""
    out: list[Token] = []
    line = 1
    for m in _TOKEN.finditer(text):
        if m.group("bad") is not None:
            raise SceneError(f"{file}:{line}", "unterminated string")
        if m.group("str") is not None:
            out.append(Token("str", m.group("str"), file, line))
        elif m.group("open"):
            out.append(Token("[", "[", file, line))
        elif m.group("close"):
            out.append(Token("]", "]", file, line))
        elif m.group("word") is not None:
            w = m.group("word")
            try:
                out.append(Token("num", float(w), file, line))
            except ValueError:
                if w in ("true", "false"):
                    out.append(Token("str", w, file, line))
                else:
                    out.append(Token("word", w, file, line))
        line += m.group(0).count("\n")
    return out


# --- transforms (pbrt-v4 util/transform.cpp) -------------------------------------------------------
def _translate(d: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = d
    return m


def _scale(s: np.ndarray) -> np.ndarray:
    return np.diag([s[0], s[1], s[2], 1.0])


def _rotate(angle_deg: float, axis: np.ndarray) -> np.ndarray:
    """Rotation by ``angle_deg`` about ``axis`` (Rodrigues' formula, as pbrt-v4's Rotate)."""
    n = np.linalg.norm(axis)
    a = axis / n if n > 0 else np.array([0.0, 0.0, 1.0])
    t = math.radians(angle_deg)
    c, s = math.cos(t), math.sin(t)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = c * np.eye(3) + s * k + (1 - c) * np.outer(a, a)
    return m


def _look_at(pos: np.ndarray, look: np.ndarray, up: np.ndarray, where: str) -> np.ndarray:
    """pbrt-v4's LookAt: the camera-from-world matrix (columns of its inverse: right, up, dir, pos)."""
    d = look - pos
    if np.linalg.norm(d) == 0:
        raise SceneError(where, "LookAt: the camera position and the look-at point are the same")
    d = d / np.linalg.norm(d)
    right = np.cross(up / max(np.linalg.norm(up), 1e-300), d)
    if np.linalg.norm(right) == 0:
        raise SceneError(where, "LookAt: the up vector and the viewing direction are parallel")
    right = right / np.linalg.norm(right)
    new_up = np.cross(d, right)
    world_from_camera = np.eye(4)
    world_from_camera[:3, 0], world_from_camera[:3, 1], world_from_camera[:3, 2] = right, new_up, d
    world_from_camera[:3, 3] = pos
    return np.linalg.inv(world_from_camera)


# --- the parsed scene ------------------------------------------------------------------------------
@dataclass
class MaterialDef:
    """A material as the scene defines it."""

    id: str
    kind: str
    params: dict[str, Any]
    source: str
    named: bool


@dataclass
class ShapeDef:
    """A shape: its type, object-to-world matrix, parameters, material key and orientation."""

    kind: str
    world_from_object: np.ndarray
    params: dict[str, Any]
    material: str
    reverse: bool
    source: str
    base_dir: Path


@dataclass
class _State:
    ctm: np.ndarray
    material: str
    reverse: bool


@dataclass
class ParsedScene:
    """The pbrt-v4 scene as read: camera, film, materials (by key) and shapes."""

    path: str
    camera_from_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    fov_deg: float = 90.0
    resolution: tuple[int, int] = (1280, 720)
    materials: dict[str, MaterialDef] = field(default_factory=dict)
    shapes: list[ShapeDef] = field(default_factory=list)
    textures: dict[str, tuple[str, str, dict[str, Any]]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    material_refs: list[tuple[str, str]] = field(default_factory=list)


#: Directives and the number of leading positional arguments they take before any parameter list.
_POSITIONAL = {
    "Camera": 1, "Film": 1, "Sampler": 1, "Integrator": 1, "PixelFilter": 1, "Accelerator": 1,
    "LightSource": 1, "AreaLightSource": 1, "Shape": 1, "Material": 1, "MakeNamedMaterial": 1,
    "MakeNamedMedium": 1, "Texture": 3, "NamedMaterial": 1, "Include": 1, "Import": 1, "ObjectBegin": 1,
    "ObjectInstance": 1, "CoordinateSystem": 1, "CoordSysTransform": 1, "ColorSpace": 1, "Attribute": 1,
    "MediumInterface": -1, "Option": 0, "LookAt": 9, "Translate": 3, "Scale": 3, "Rotate": 4, "Transform": 16,
    "ConcatTransform": 16, "TransformTimes": 2, "ActiveTransform": 0, "WorldBegin": 0, "WorldEnd": 0,
    "AttributeBegin": 0, "AttributeEnd": 0, "TransformBegin": 0, "TransformEnd": 0, "ObjectEnd": 0,
    "ReverseOrientation": 0, "Identity": 0,
}
_NUMERIC_PARAMS = ("integer", "float", "point2", "vector2", "point3", "vector3", "normal", "normal3", "point",
                   "vector", "rgb", "blackbody")


def _items(tokens: list[Token], i: int) -> tuple[list[Any], int]:
    """The arguments after a directive up to the next directive: scalars and ``[...]`` lists (as lists)."""
    items: list[Any] = []
    while i < len(tokens) and tokens[i].kind != "word":
        t = tokens[i]
        if t.kind == "[":
            j = i + 1
            vals: list[Token] = []
            while j < len(tokens) and tokens[j].kind not in ("]", "[", "word"):
                vals.append(tokens[j])
                j += 1
            if j >= len(tokens) or tokens[j].kind != "]":
                raise SceneError(t.where, "unclosed '['")
            items.append(vals)
            i = j + 1
        elif t.kind == "]":
            raise SceneError(t.where, "']' without '['")
        else:
            items.append(t)
            i += 1
    return items, i


def _params(items: list[Any], where: str) -> dict[str, Any]:
    """``"type name" value`` pairs -> {name: (type, value)}; numbers as floats, lists kept."""
    out: dict[str, Any] = {}
    if len(items) % 2:
        raise SceneError(where, "a parameter list of \"type name\" value pairs")
    for k in range(0, len(items), 2):
        decl, value = items[k], items[k + 1]
        if not isinstance(decl, Token) or decl.kind != "str" or len(decl.value.split()) != 2:
            got = decl.value if isinstance(decl, Token) else "[...]"
            raise SceneError(decl.where if isinstance(decl, Token) else where,
                             f"a parameter declaration \"type name\", got {got!r}")
        ptype, name = decl.value.split()
        vals = value if isinstance(value, list) else [value]
        if ptype in _NUMERIC_PARAMS:
            bad = [v for v in vals if v.kind != "num"]
            if bad:
                raise SceneError(bad[0].where, f"parameter {name!r} ({ptype}) takes numbers, got {bad[0].value!r}")
            parsed: Any = [float(v.value) for v in vals]
        elif ptype == "bool":
            words = [str(v.value) for v in vals]
            if any(w not in ("true", "false") for w in words):
                raise SceneError(decl.where, f"parameter {name!r} (bool) takes true | false, got {words}")
            parsed = [w == "true" for w in words]
        else:
            parsed = [v.value for v in vals]
        out[name] = (ptype, parsed)
    return out


def _numbers(items: list[Any], n: int, directive: str, where: str) -> np.ndarray:
    flat: list[Token] = []
    for it in items:
        flat.extend(it if isinstance(it, list) else [it])
    if len(flat) != n or any(t.kind != "num" for t in flat):
        raise SceneError(where, f"{directive} takes {n} numbers")
    return np.array([float(t.value) for t in flat])


def _string(items: list[Any], k: int, directive: str, where: str) -> str:
    if len(items) <= k or not isinstance(items[k], Token) or items[k].kind != "str":
        raise SceneError(where, f"{directive} takes a quoted string as argument {k + 1}")
    return str(items[k].value)


def _read_tokens(path: Path, where: str) -> list[Token]:
    if not path.is_file():
        raise SceneError(where, f"no such file: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(where, f"cannot read {path}: {exc}") from None
    return tokenize(text, str(path))


def parse_pbrt(path: str | Path) -> ParsedScene:
    """Parse a pbrt-v4 scene file (and its includes) into a :class:`ParsedScene`.

    Raises
    ------
    SceneError
        A missing file, a malformed directive or an undefined named material, with ``file:line``.
    """
    root = Path(path)
    scene = ParsedScene(path=str(root))
    state = _State(np.eye(4), "", False)
    stack: list[_State] = []
    tstack: list[np.ndarray] = []
    coordsys: dict[str, np.ndarray] = {}
    objects: dict[str, list[ShapeDef]] = {}
    current_object: list[ShapeDef] | None = None
    anon: dict[tuple, str] = {}
    counts: dict[str, int] = {}
    ignored: dict[str, int] = {}

    def anon_material(kind: str, params: dict[str, Any], where: str) -> str:
        key = (kind, repr(sorted(params.items())))
        if key not in anon:
            k = counts.get(kind, 0)
            counts[kind] = k + 1
            mid = f"{kind}#{k}"
            anon[key] = mid
            scene.materials[mid] = MaterialDef(mid, kind, params, where, named=False)
        return anon[key]

    def run(tokens: list[Token], base: Path, depth: int) -> None:
        nonlocal state, current_object
        i = 0
        while i < len(tokens):
            tok = tokens[i]
            if tok.kind != "word":
                raise SceneError(tok.where, f"a directive, got {tok.value!r}")
            d, where = tok.value, tok.where
            if d not in _POSITIONAL:
                raise SceneError(where, f"unknown directive {d!r}")
            items, i = _items(tokens, i + 1)
            if d in ("Include", "Import"):
                name = _string(items, 0, d, where)
                if depth >= _MAX_INCLUDE_DEPTH:
                    raise SceneError(where, f"includes nested deeper than {_MAX_INCLUDE_DEPTH} (a cycle?)")
                inc = (base / name) if not Path(name).is_absolute() else Path(name)
                run(_read_tokens(inc, where), inc.parent, depth + 1)
            elif d == "LookAt":
                v = _numbers(items, 9, d, where)
                state.ctm = state.ctm @ _look_at(v[0:3], v[3:6], v[6:9], where)
            elif d == "Translate":
                state.ctm = state.ctm @ _translate(_numbers(items, 3, d, where))
            elif d == "Scale":
                state.ctm = state.ctm @ _scale(_numbers(items, 3, d, where))
            elif d == "Rotate":
                v = _numbers(items, 4, d, where)
                state.ctm = state.ctm @ _rotate(v[0], v[1:4])
            elif d in ("Transform", "ConcatTransform"):
                # pbrt-v4 reads the 16 numbers as a matrix and transposes it (column-major).
                m = _numbers(items, 16, d, where).reshape(4, 4).T
                state.ctm = m if d == "Transform" else state.ctm @ m
            elif d == "Identity":
                state.ctm = np.eye(4)
            elif d == "ReverseOrientation":
                state.reverse = not state.reverse
            elif d == "CoordinateSystem":
                coordsys[_string(items, 0, d, where)] = state.ctm.copy()
            elif d == "CoordSysTransform":
                name = _string(items, 0, d, where)
                if name not in coordsys:
                    raise SceneError(where, f"unknown coordinate system {name!r}")
                state.ctm = coordsys[name].copy()
            elif d == "Camera":
                kind = _string(items, 0, d, where)
                params = _params(items[1:], where)
                scene.camera_from_world = state.ctm.copy()
                coordsys["camera"] = np.linalg.inv(state.ctm)
                if kind != "perspective":
                    scene.notes.append(f"camera {kind!r} read as perspective ({where})")
                if "fov" in params:
                    scene.fov_deg = float(params["fov"][1][0])
            elif d == "Film":
                params = _params(items[1:], where)
                xr = int(params.get("xresolution", ("integer", [1280]))[1][0])
                yr = int(params.get("yresolution", ("integer", [720]))[1][0])
                if xr < 1 or yr < 1:
                    raise SceneError(where, "Film resolution must be >= 1")
                scene.resolution = (xr, yr)
            elif d == "WorldBegin":
                state.ctm = np.eye(4)
                coordsys["world"] = np.eye(4)
            elif d == "AttributeBegin":
                stack.append(_State(state.ctm.copy(), state.material, state.reverse))
            elif d == "AttributeEnd":
                if not stack:
                    raise SceneError(where, "AttributeEnd without AttributeBegin")
                state = stack.pop()
            elif d == "TransformBegin":
                tstack.append(state.ctm.copy())
            elif d == "TransformEnd":
                if not tstack:
                    raise SceneError(where, "TransformEnd without TransformBegin")
                state.ctm = tstack.pop()
            elif d == "Texture":
                name = _string(items, 0, d, where)
                ttype, tclass = _string(items, 1, d, where), _string(items, 2, d, where)
                scene.textures[name] = (ttype, tclass, _params(items[3:], where))
            elif d == "Material":
                kind = _string(items, 0, d, where)
                state.material = anon_material(kind, _params(items[1:], where), where)
            elif d == "MakeNamedMaterial":
                name = _string(items, 0, d, where)
                params = _params(items[1:], where)
                if "type" not in params:
                    raise SceneError(where, f"MakeNamedMaterial {name!r} needs a \"string type\" parameter")
                kind = str(params.pop("type")[1][0])
                if name in scene.materials:
                    raise SceneError(where, f"named material {name!r} defined twice "
                                            f"(first at {scene.materials[name].source})")
                scene.materials[name] = MaterialDef(name, kind, params, where, named=True)
            elif d == "NamedMaterial":
                name = _string(items, 0, d, where)
                scene.material_refs.append((name, where))
                state.material = name
            elif d == "ObjectBegin":
                current_object = objects.setdefault(_string(items, 0, d, where), [])
                stack.append(_State(state.ctm.copy(), state.material, state.reverse))
            elif d == "ObjectEnd":
                current_object = None
                if stack:
                    state = stack.pop()
            elif d == "ObjectInstance":
                name = _string(items, 0, d, where)
                if name not in objects:
                    raise SceneError(where, f"unknown object {name!r}")
                for s in objects[name]:
                    scene.shapes.append(ShapeDef(s.kind, state.ctm @ s.world_from_object, s.params, s.material,
                                                 s.reverse, s.source, s.base_dir))
            elif d == "Shape":
                kind = _string(items, 0, d, where)
                params = _params(items[1:], where)
                material = state.material or anon_material("diffuse", {}, "(pbrt-v4's default material)")
                shape = ShapeDef(kind, state.ctm.copy(), params, material, state.reverse, where, base)
                (current_object if current_object is not None else scene.shapes).append(shape)
            else:  # lights, sampler, integrator, media, options: parsed, not needed for the BSDFs
                ignored[d] = ignored.get(d, 0) + 1

    run(_read_tokens(root, "scene"), root.parent, 0)
    if stack:
        scene.notes.append(f"{len(stack)} AttributeBegin without AttributeEnd")
    for name, where in scene.material_refs:
        if name not in scene.materials:
            raise SceneError(where, f"NamedMaterial {name!r} is not defined (MakeNamedMaterial)")
    return scene


# --- geometry: first hits ------------------------------------------------------------------------
@dataclass
class Hits:
    """First hits of the rays: per ray the shape index (-1: miss) and the local direction towards the camera."""

    shape: np.ndarray      # (R,) int
    wi_local: np.ndarray   # (R, 3)
    shape_rows: int
    shape_cols: int


def _param(params: dict[str, Any], name: str, default: Any) -> Any:
    return params[name][1] if name in params else default


def _one(params: dict[str, Any], name: str, default: float) -> float:
    return float(params[name][1][0]) if name in params else default


def camera_rays(scene: ParsedScene, max_rays: int = MAX_RAYS) -> tuple[np.ndarray, np.ndarray, int, int, int]:
    """World-space origins and unit directions through pixel centres of every k-th pixel.

    Returns ``(origins (R,3), directions (R,3), rows, cols, k)``; pbrt-v4's perspective camera: the
    screen window is [-a, a] x [-1, 1] for an aspect a = x/y >= 1 (else [-1, 1] x [-1/a, 1/a]), scaled by
    tan(fov / 2), raster y pointing down.
    """
    xr, yr = scene.resolution
    k = max(1, math.ceil(math.sqrt(xr * yr / max_rays)))
    cols, rows = max(1, xr // k), max(1, yr // k)
    aspect = xr / yr
    sx, sy = (aspect, 1.0) if aspect >= 1 else (1.0, 1.0 / aspect)
    px = (np.arange(cols) * k + 0.5 * k) / xr
    py = (np.arange(rows) * k + 0.5 * k) / yr
    gx, gy = np.meshgrid(-sx + 2 * sx * px, sy - 2 * sy * py)
    t = math.tan(math.radians(scene.fov_deg) / 2)
    d_cam = np.stack([gx.ravel() * t, gy.ravel() * t, np.ones(gx.size)], axis=1)
    world_from_camera = np.linalg.inv(scene.camera_from_world)
    d = d_cam @ world_from_camera[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(world_from_camera[:3, 3], d.shape).copy()
    return o, d, rows, cols, k


def _azimuthal_tangent(p_obj: np.ndarray) -> np.ndarray:
    """pbrt-v4's dpdu of spheres and disks, (-phiMax y, phiMax x, 0), up to scale; (1, 0, 0) on the axis."""
    t = np.stack([-p_obj[:, 1], p_obj[:, 0], np.zeros(len(p_obj))], axis=1)
    on_axis = np.linalg.norm(t, axis=1) < 1e-12
    t[on_axis] = (1.0, 0.0, 0.0)
    return t


def _quadric_hits(kind: str, params: dict[str, Any], m: np.ndarray, o: np.ndarray, d: np.ndarray):
    """Nearest hit of a sphere or disk in object space: t (inf: miss), object-space point."""
    inv = np.linalg.inv(m)
    oo = o @ inv[:3, :3].T + inv[:3, 3]
    dd = d @ inv[:3, :3].T
    phimax = math.radians(min(max(_one(params, "phimax", 360.0), 0.0), 360.0))
    big = np.full(len(o), np.inf)

    def inside_phi(p: np.ndarray) -> np.ndarray:
        phi = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        return phi <= phimax + 1e-12

    if kind == "sphere":
        r = _one(params, "radius", 1.0)
        zmin, zmax = _one(params, "zmin", -r), _one(params, "zmax", r)
        zmin, zmax = max(min(zmin, zmax), -r), min(max(zmin, zmax), r)
        a = np.sum(dd * dd, axis=1)
        b = 2 * np.sum(oo * dd, axis=1)
        c = np.sum(oo * oo, axis=1) - r * r
        disc = b * b - 4 * a * c
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t_best = big.copy()
        for sign in (-1.0, 1.0):
            t = (-b + sign * sq) / (2 * a)
            p = oo + t[:, None] * dd
            good = ok & (t > 1e-9) & (p[:, 2] >= zmin) & (p[:, 2] <= zmax) & inside_phi(p) & (t < t_best)
            t_best = np.where(good, t, t_best)
        p = oo + np.where(np.isfinite(t_best), t_best, 0.0)[:, None] * dd
        return t_best, p, p.copy()
    # disk
    h = _one(params, "height", 0.0)
    r, ri = _one(params, "radius", 1.0), _one(params, "innerradius", 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (h - oo[:, 2]) / dd[:, 2]
    p = oo + np.where(np.isfinite(t), t, 0.0)[:, None] * dd
    r2 = p[:, 0] ** 2 + p[:, 1] ** 2
    good = np.isfinite(t) & (t > 1e-9) & (r2 <= r * r) & (r2 >= ri * ri) & inside_phi(p)
    n_obj = np.tile([0.0, 0.0, 1.0], (len(o), 1))
    return np.where(good, t, np.inf), p, n_obj


def _mesh(shape: ShapeDef) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Object-space vertices (V,3), triangles (T,3), normals, uv and tangents of a trianglemesh or plymesh."""
    if shape.kind == "trianglemesh":
        p = np.asarray(_param(shape.params, "P", []), dtype=np.float64)
        if p.size == 0 or p.size % 3:
            raise SceneError(shape.source, "trianglemesh needs \"point3 P\" with a multiple of 3 numbers")
        p = p.reshape(-1, 3)
        idx_raw = _param(shape.params, "indices", None)
        if idx_raw is None:
            if len(p) != 3:
                raise SceneError(shape.source, "trianglemesh without \"integer indices\" must have exactly 3 points")
            idx = np.array([[0, 1, 2]])
        else:
            idx = np.asarray(idx_raw, dtype=np.int64)
            if idx.size % 3 or idx.min(initial=0) < 0 or idx.max(initial=0) >= len(p):
                raise SceneError(shape.source, "trianglemesh indices: triples of indices into P")
            idx = idx.reshape(-1, 3)
        def per_vertex(name: str, width: int) -> np.ndarray | None:
            v = _param(shape.params, name, None)
            if v is None:
                return None
            a = np.asarray(v, dtype=np.float64)
            if a.size != len(p) * width:
                raise SceneError(shape.source, f"trianglemesh {name}: {width} numbers per point")
            return a.reshape(-1, width)
        return p, idx, per_vertex("N", 3), per_vertex("uv", 2), per_vertex("S", 3)
    # plymesh
    name = _param(shape.params, "filename", [None])[0]
    if not name:
        raise SceneError(shape.source, "plymesh needs \"string filename\"")
    path = Path(name) if Path(name).is_absolute() else shape.base_dir / name
    if not path.is_file():
        raise SceneError(shape.source, f"no such PLY file: {path}")
    try:
        from plyfile import PlyData
    except ImportError:
        raise SceneError(shape.source, "plymesh needs the plyfile package (pip install 'bsdfcheck[scene]')") from None
    try:
        ply = PlyData.read(str(path))
        v = ply["vertex"]
        p = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
        names = v.data.dtype.names or ()
        n = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float64) if "nx" in names else None
        uv = None
        for a, b in (("u", "v"), ("s", "t"), ("texture_u", "texture_v")):
            if a in names and b in names:
                uv = np.stack([v[a], v[b]], axis=1).astype(np.float64)
                break
        faces = ply["face"].data
        key = "vertex_indices" if "vertex_indices" in faces.dtype.names else faces.dtype.names[0]
        tris: list[list[int]] = []
        for f in faces[key]:
            f = list(f)
            tris += [[f[0], f[j], f[j + 1]] for j in range(1, len(f) - 1)]  # fan: quads -> two triangles
    except SceneError:
        raise
    except Exception as exc:  # noqa: BLE001 - any malformed PLY is bad input
        raise SceneError(shape.source, f"cannot read PLY file {path}: {exc}") from None
    idx = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return p, idx, n, uv, None


def _triangle_hits(p: np.ndarray, idx: np.ndarray, o: np.ndarray, d: np.ndarray, chunk: int = 2_000_000):
    """Nearest hit per ray over the triangles (Moller-Trumbore 1997): t (inf: miss), triangle index, b1, b2."""
    r = len(o)
    t_best = np.full(r, np.inf)
    tri_best = np.full(r, -1, dtype=np.int64)
    b1_best = np.zeros(r)
    b2_best = np.zeros(r)
    p0, p1, p2 = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    step = max(1, chunk // max(len(idx), 1))
    for s in range(0, r, step):
        oo, dd = o[s:s + step, None, :], d[s:s + step, None, :]
        pv = np.cross(dd, e2[None])
        det = np.sum(e1[None] * pv, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = oo - p0[None]
            u = np.sum(tv * pv, axis=2) * inv
            qv = np.cross(tv, e1[None])
            v = np.sum(dd * qv, axis=2) * inv
            t = np.sum(e2[None] * qv, axis=2) * inv
        ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        rows = np.arange(len(j))
        sl = slice(s, s + step)
        t_best[sl], (tri_best[sl], b1_best[sl], b2_best[sl]) = keep_nearest(
            t_best[sl], t[rows, j], (tri_best[sl], b1_best[sl], b2_best[sl]), (j, u[rows, j], v[rows, j]))
    return t_best, tri_best, b1_best, b2_best


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _local(w: np.ndarray, n: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``w`` in pbrt-v4's Frame::FromXZ(s, n): x = s (orthogonalized against n), y = n x s, z = n."""
    s = s - np.sum(s * n, axis=1, keepdims=True) * n
    bad = np.linalg.norm(s, axis=1) < 1e-12
    if bad.any():
        s[bad] = coordinate_system(n[bad])[0]  # pbrt-v4 CoordinateSystem(n) is Duff et al. 2017's basis too
    s = _normalize(s)
    t = np.cross(n, s)
    return np.stack([np.sum(w * s, axis=1), np.sum(w * t, axis=1), np.sum(w * n, axis=1)], axis=1)


def first_hits(scene: ParsedScene, max_rays: int = MAX_RAYS) -> tuple[Hits, int, list[str]]:
    """Cast the camera's rays; per ray the nearest supported shape and wi in its shading frame.

    Returns the hits, the pixel stride ``k`` and notes (ignored shapes).
    """
    o, d, rows, cols, k = camera_rays(scene, max_rays)
    r = len(o)
    t_best = np.full(r, np.inf)
    shape_best = np.full(r, -1, dtype=np.int64)
    n_best = np.zeros((r, 3))
    s_best = np.zeros((r, 3))
    notes: list[str] = []
    skipped: dict[str, int] = {}
    w = -d
    for si, shape in enumerate(scene.shapes):
        m = shape.world_from_object
        swaps = np.linalg.det(m[:3, :3]) < 0
        flip = shape.reverse ^ bool(swaps)
        if shape.kind in ("sphere", "disk"):
            t, p_obj, n_obj = _quadric_hits(shape.kind, shape.params, m, o, d)
            inv_t = np.linalg.inv(m[:3, :3]).T
            n = _normalize(n_obj @ inv_t.T)
            if flip:
                n = -n
            s = _azimuthal_tangent(p_obj) @ m[:3, :3].T
        elif shape.kind in ("trianglemesh", "plymesh"):
            pv, idx, nv, uv, sv = _mesh(shape)
            pw = pv @ m[:3, :3].T + m[:3, 3]
            t, tri, b1, b2 = _triangle_hits(pw, idx, o, d)
            hit = tri >= 0
            tri_c = np.where(hit, tri, 0)
            i0, i1, i2 = idx[tri_c, 0], idx[tri_c, 1], idx[tri_c, 2]
            p0, p1, p2 = pw[i0], pw[i1], pw[i2]
            dp02, dp12 = p0 - p2, p1 - p2
            n = _normalize(np.cross(dp02, dp12))  # pbrt-v4 Triangle: n = Normalize(Cross(dp02, dp12))
            b0 = 1 - b1 - b2
            if uv is not None:
                uv0, uv1, uv2 = uv[i0], uv[i1], uv[i2]
            else:
                uv0 = np.tile([0.0, 0.0], (r, 1))
                uv1 = np.tile([1.0, 0.0], (r, 1))
                uv2 = np.tile([1.0, 1.0], (r, 1))
            duv02, duv12 = uv0 - uv2, uv1 - uv2
            det = duv02[:, 0] * duv12[:, 1] - duv02[:, 1] * duv12[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                s = (duv12[:, 1:2] * dp02 - duv02[:, 1:2] * dp12) / det[:, None]
            s = np.where(np.isfinite(s).all(axis=1, keepdims=True) & (np.abs(det)[:, None] > 1e-12), s, 0.0)
            if nv is not None:
                nw = nv @ np.linalg.inv(m[:3, :3])  # normals transform by the inverse transpose
                ns = _normalize(b0[:, None] * nw[i0] + b1[:, None] * nw[i1] + b2[:, None] * nw[i2])
                n = np.where(np.sum(n * ns, axis=1, keepdims=True) < 0, -n, n)
                n = ns  # the shading frame rests on the shading normal
            elif flip:
                n = -n
            if sv is not None:
                sw = sv @ m[:3, :3].T
                s = b0[:, None] * sw[i0] + b1[:, None] * sw[i1] + b2[:, None] * sw[i2]
        else:
            skipped[shape.kind] = skipped.get(shape.kind, 0) + 1
            continue
        t_best, (shape_best, n_best, s_best) = keep_nearest(t_best, t, (shape_best, n_best, s_best), (si, n, s))
    for kind, count in sorted(skipped.items()):
        notes.append(f"{count} {kind!r} shape(s) not supported: ignored (they neither cover pixels nor occlude)")
    hit = shape_best >= 0
    wl = np.zeros((r, 3))
    if hit.any():
        wl[hit] = _local(w[hit], _normalize(n_best[hit]), s_best[hit])
    return Hits(shape_best, wl, rows, cols), k, notes


# --- materials -> SceneBSDF ---------------------------------------------------------------------
def _value(ptype: str, vals: list[Any]) -> Any:
    """A plan-material value: one number, a space-joined string of several, ``true``/``false`` for bools."""
    if ptype == "bool":
        return "true" if vals and vals[0] else "false"
    if len(vals) == 1:
        v = vals[0]
        return float(v) if isinstance(v, float) else str(v)
    return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in vals)


def _resolve(scene: ParsedScene, params: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Parameters with ``constant`` float textures replaced by their value; notes on the others."""
    out: dict[str, Any] = {}
    notes: list[str] = []
    for name, (ptype, vals) in params.items():
        if ptype == "texture":
            tex = scene.textures.get(str(vals[0]))
            if tex is None:
                notes.append(f"{name}: texture {vals[0]!r} is not defined")
                out[name] = ("string", [f"texture:{vals[0]}"])
                continue
            ttype, tclass, tparams = tex
            if tclass == "constant" and "value" in tparams:
                out[name] = tparams["value"]
                notes.append(f"{name}: constant texture {vals[0]!r}")
            else:
                out[name] = ("string", [f"texture:{vals[0]}"])
                notes.append(f"{name}: {tclass} texture {vals[0]!r} not resolved (its values are not tested)")
        else:
            out[name] = (ptype, vals)
    return out, notes


def _roughness(params: dict[str, Any], prefix: str = "") -> tuple[float | None, float | None, bool]:
    """pbrt-v4's uroughness/vroughness, each defaulting to roughness (default 0); remaproughness default true."""
    def get(name: str) -> float | None:
        v = params.get(prefix + name)
        if v is None:
            return None
        try:
            return float(v[1][0])
        except (TypeError, ValueError):
            return float("nan")  # a texture we could not resolve
    r = get("roughness")
    u, v = get("uroughness"), get("vroughness")
    u = u if u is not None else (r if r is not None else 0.0)
    v = v if v is not None else (r if r is not None else 0.0)
    remap = params.get("remaproughness", ("bool", [True]))[1][0]
    return u, v, bool(remap)


def _conductor(params: dict[str, Any], adapter: str | None) -> tuple[str, dict[str, Any], dict[str, Any] | None,
                                                                      list[str], str | None]:
    """A pbrt-v4 conductor: (adapter, material, reference, notes, why-not-tested)."""
    u, v, remap = _roughness(params)
    assert u is not None and v is not None
    if not (math.isfinite(u) and math.isfinite(v)):
        return (adapter or "reference", {"model": "conductor"}, None, [],
                "textured roughness: not resolved, no case")
    # pbrt-v4 ConductorMaterial::GetBxDF: alpha = TrowbridgeReitzDistribution::RoughnessToAlpha(r) = sqrt(r)
    # when remaproughness (util/scattering.h), else alpha = r; sampled from the visible normals.
    au, av = (math.sqrt(u), math.sqrt(v)) if remap else (u, v)
    rule = f"alpha = sqrt(roughness): ({au:.4g}, {av:.4g})" if remap else f"alpha = roughness: ({au:.4g}, {av:.4g})"
    notes = [f"pbrt-v4 remaproughness={'true' if remap else 'false'}: {rule}"]
    smooth = min(au, av) < SMOOTH_ALPHA
    reference = {"model": "ggx", "alpha_u": u, "alpha_v": v, "sampling": "vndf", "convention": "pbrt",
                 "remaproughness": "true" if remap else "false"}
    if adapter:
        material = {"model": "conductor", **{k: _value(*pv) for k, pv in params.items()}}
        if smooth:
            notes.append("effectively smooth (pbrt-v4: min(alpha) < 1e-3 is a perfect mirror): no diff case")
            return adapter, material, None, notes, None
        return adapter, material, reference, notes, None
    material = {"model": "ggx", "alpha_u": au, "alpha_v": av, "sampling": "vndf", "convention": "pbrt",
                "remaproughness": "false"}
    if smooth:
        return ("reference", material, None, notes,
                "effectively smooth (pbrt-v4: min(alpha) < 1e-3 is a perfect mirror): the reference GGX does not "
                "model it; name your renderer with --adapter")
    return "reference", material, None, notes, None


@dataclass(frozen=True)
class _Resolved:
    adapter: str
    material: dict[str, Any]
    reference: dict[str, Any] | None
    notes: tuple[str, ...]
    untested: str | None


def _resolve_material(scene: ParsedScene, mdef: MaterialDef, adapter: str | None) -> _Resolved:
    params, tex_notes = _resolve(scene, mdef.params)
    if mdef.kind == "conductor":
        a, mat, ref, notes, why = _conductor(params, adapter)
        return _Resolved(a, mat, ref, tuple(tex_notes + notes), why)
    material = {"model": mdef.kind, **{k: _value(*pv) for k, pv in params.items()}}
    if mdef.kind == "mix":
        return _Resolved(adapter or "", material, None, tuple(tex_notes),
                         "pbrt-v4 picks one of its two materials per shading point (materials[1] with probability "
                         "amount): its components carry its pixels")
    if mdef.kind not in MATERIALS:
        return _Resolved(adapter or "", material, None, tuple(tex_notes),
                         f"material type {mdef.kind!r} is not one bsdfcheck reads")
    if not adapter:
        return _Resolved("", material, None, tuple(tex_notes),
                         "not a reference model: name the renderer's adapter with --adapter to test it")
    return _Resolved(adapter, material, None, tuple(tex_notes), None)


def _mix_amount(scene: ParsedScene, mdef: MaterialDef) -> tuple[list[str], float]:
    params, _ = _resolve(scene, mdef.params)
    names = [str(x) for x in params.get("materials", ("string", []))[1]]
    if len(names) != 2:
        raise SceneError(mdef.source, "mix needs \"string materials\" [ \"a\" \"b\" ] (two named materials)")
    for nm in names:
        if nm not in scene.materials:
            raise SceneError(mdef.source, f"mix: material {nm!r} is not defined")
    try:
        amount = float(params.get("amount", ("float", [0.5]))[1][0])
    except (TypeError, ValueError):
        amount = 0.5
    return names, min(max(amount, 0.0), 1.0)


def _assign_mixes(scene: ParsedScene, keys: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Replace each mix material per ray by one of its components (pbrt-v4 MixMaterial::ChooseMaterial)."""
    out = keys.copy()
    for _ in range(_MAX_INCLUDE_DEPTH):
        changed = False
        for name, mdef in scene.materials.items():
            if mdef.kind != "mix":
                continue
            sel = out == name
            if not sel.any():
                continue
            (a, b), amount = _mix_amount(scene, mdef)
            pick_b = rng.random(int(sel.sum())) < amount
            out[np.flatnonzero(sel)] = np.where(pick_b, b, a)
            changed = True
        if not changed:
            break
    return out


def _referenced(scene: ParsedScene) -> set[str]:
    """Materials some shape refers to, directly or through a mix."""
    used = {s.material for s in scene.shapes}
    frontier = list(used)
    while frontier:
        m = scene.materials.get(frontier.pop())
        if m is not None and m.kind == "mix":
            for nm in [str(x) for x in m.params.get("materials", ("string", []))[1]]:
                if nm not in used:
                    used.add(nm)
                    frontier.append(nm)
    return used


def read_pbrt_scene(path: str | Path, adapter: str | None = None, max_rays: int = MAX_RAYS, seed: int = 0) -> Scene:
    """Read a pbrt-v4 scene: its materials as :class:`SceneBSDF` records with coverage and first-hit directions.

    Parameters
    ----------
    path
        The scene file.
    adapter
        The user's adapter spec (``--adapter``) for the materials that are not reference models; conductors
        get a case for it too, plus a ``diff`` against bsdfcheck's GGX. Without it, conductors are
        ``reference`` GGX cases and the other materials are listed, not tested.
    max_rays
        Most camera rays (every k-th pixel centre).
    seed
        Seed of the per-pixel choice inside ``mix`` materials.
    """
    parsed = parse_pbrt(path)
    hits, k, hit_notes = first_hits(parsed, max_rays)
    names = list(parsed.materials)
    shape_material = np.array([s.material for s in parsed.shapes] + [""], dtype=object)
    keys = np.where(hits.shape >= 0, shape_material[hits.shape], "")
    keys = _assign_mixes(parsed, keys.astype(object), np.random.default_rng(seed))
    index = {n: i for i, n in enumerate(names)}
    ids = np.array([index.get(str(kk), -1) for kk in keys], dtype=np.int32)
    id_image = ids.reshape(hits.shape_rows, hits.shape_cols)
    total = ids.size
    theta = np.degrees(np.arccos(np.clip(hits.wi_local[:, 2], -1.0, 1.0)))
    phi = np.mod(np.degrees(np.arctan2(hits.wi_local[:, 1], hits.wi_local[:, 0])), 360.0)
    used = _referenced(parsed)
    bsdfs: list[SceneBSDF] = []
    for i, name in enumerate(names):
        mdef = parsed.materials[name]
        res = _resolve_material(parsed, mdef, adapter)
        sel = ids == i
        th = theta[sel]
        notes = list(res.notes)
        if mdef.kind not in TRANSMITTING and mdef.kind != "mix":
            back = th > 90.0
            if back.any():
                notes.append(f"{int(back.sum())} of {th.size} directions seen from the back side, mirrored to the "
                             "front (pbrt-v4's reflection BxDFs treat both sides alike)")
                th = np.where(back, 180.0 - th, th)
        if res.untested:
            notes.append(f"not tested: {res.untested}")
        wi = np.stack([th, phi[sel]], axis=1) if th.size else np.zeros((0, 2))
        bsdfs.append(SceneBSDF(
            id=name, kind=mdef.kind, adapter=res.adapter if not res.untested else "", material=res.material,
            source=mdef.source, coverage=float(sel.sum()) / total if total else 0.0, wi=wi,
            weights=np.ones(len(wi)), used=name in used, notes=tuple(notes), reference=res.reference))
    every = "every pixel" if k == 1 else f"every {k}-th pixel in x and y"
    notes = [f"directions: one ray through the centre of {every} ({hits.shape_cols} x {hits.shape_rows} "
             f"rays of the {parsed.resolution[0]} x {parsed.resolution[1]} film)",
             "occlusion approximate: only spheres, disks and triangle meshes are intersected; textures "
             "(alpha, displacement, normal maps) and lights' own geometry are ignored"]
    notes += hit_notes + parsed.notes
    return Scene(path=str(path), format="pbrt", bsdfs=tuple(bsdfs), id_image=id_image,
                 resolution=parsed.resolution, notes=tuple(notes))
