"""Mitsuba 3 XML scenes: the BSDFs a scene uses and the first-hit directions, with Mitsuba's own loader.

:func:`read_mitsuba_scene` is the entry point. With Mitsuba installed (and ``use_mitsuba`` not False)
the scene is read by Mitsuba 3's parser (``mitsuba.parser.parse_file`` with the ``-D`` defines as
keyword parameters, then the loader's own transformations and instantiation, as ``mi.load_file``
does; equivalent-node merging and mesh merging are switched off, so that every ``<bsdf>`` and
``<shape>`` stays one object): the BSDF tree, ids, kinds, parameters and which shape uses which BSDF
come from Mitsuba's scene graph, and the first-hit buffer is rendered by tracing one primary ray
through each pixel centre (``sensor.sample_ray``, ``scene.ray_intersect``; ``si.wi`` is already in
the local shading frame). The XML of each ``<bsdf>`` (for a case's XML material) comes from
:func:`bsdfcheck.scenes.mitsuba_xml.read_xml`, matched by file and line. Without Mitsuba the
fallback :func:`bsdfcheck.scenes.mitsuba_xml.read_fallback` gives the same BSDF list and ray-cast
directions for the shapes it supports. Directions towards the emitters are not sampled (notes say so).
"""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

from .mitsuba_xml import BSDFNode, ShapeNode, assemble, read_fallback, read_xml, texture_values
from .model import Scene

#: Property types whose values a ``mitsuba:PLUGIN,key=value`` material carries.
_FLAT_TYPES = ("Float", "Integer", "Bool", "String")
_LOCATION = re.compile(r"^(.*) \(line (\d+), col (\d+)\)$")


def mitsuba_available() -> bool:
    """Whether Mitsuba 3 imports and its LLVM variant starts here."""
    if importlib.util.find_spec("mitsuba") is None:
        return False
    from bsdfcheck.adapters.mitsuba_adapter import import_mitsuba

    try:
        import_mitsuba()
    except (AdapterError, BadInputError):
        return False
    return True


def read_mitsuba_scene(path: str | Path, defines: dict[str, str] | None = None,
                       use_mitsuba: bool | None = None) -> Scene:
    """Read a Mitsuba 3 XML scene (module docstring).

    Parameters
    ----------
    path
        The scene file.
    defines
        ``-D name=value`` parameters: they set ``$name`` and override ``<default name>``.
    use_mitsuba
        True: Mitsuba's loader (an AdapterError without it); False: the fallback parser; None:
        Mitsuba where it is importable, else the fallback.

    Raises
    ------
    BadInputError
        For a scene that cannot be read.
    AdapterError
        With ``use_mitsuba=True`` and no working Mitsuba.
    """
    defines = dict(defines or {})
    if use_mitsuba is None:
        use_mitsuba = mitsuba_available()
    if not use_mitsuba:
        return read_fallback(path, defines)
    return _read_with_mitsuba(Path(path).resolve(), defines)


def _location(state, node, mi, scene_dir: Path) -> tuple[str, int]:
    m = _LOCATION.match(str(mi.parser.file_location(state, node)))
    if not m:
        return "?", 0
    return os.path.relpath(m.group(1), scene_dir), int(m.group(2))


def _read_with_mitsuba(path: Path, defines: dict[str, str]) -> Scene:
    from bsdfcheck.adapters.mitsuba_adapter import DEFAULT_VARIANT, import_mitsuba

    mi, dr = import_mitsuba(DEFAULT_VARIANT)
    P = mi.parser
    cfg = P.ParserConfig(mi.variant())
    cfg.merge_equivalent = False
    cfg.merge_meshes = False
    try:
        state = P.parse_file(cfg, str(path), **defines)
    except Exception as exc:  # noqa: BLE001 - Mitsuba's parser errors name the file and line
        raise BadInputError("scene", str(path), f"a Mitsuba 3 scene Mitsuba can parse ({exc})") from None
    xs = read_xml(path, defines)  # the resolved XML of each <bsdf>, for XML materials
    by_line: dict[tuple[str, int], list[BSDFNode]] = {}
    for b in xs.bsdfs:
        by_line.setdefault((b.file, b.line), []).append(b)
    T, PT = mi.ObjectType, mi.Properties.Type
    scene_dir = path.parent

    def targets(props) -> list[tuple[str, int]]:
        out = []
        for key in props.keys():
            t = props.type(key)
            if t == PT.ResolvedReference:
                out.append((key, int(props.get(key).index())))
            elif t == PT.Reference:
                out.append((key, int(state.id_to_index[props.get(key).id()])))
        return out

    node_of: dict[int, int] = {}
    bsdfs: list[BSDFNode] = []
    for i, n in enumerate(state.nodes):
        if n.type == T.BSDF:
            node_of[i] = len(bsdfs)
            file, line = _location(state, n, mi, scene_dir)
            same = by_line.get((file, line), [])
            twin = same.pop(0) if same else None
            bsdfs.append(BSDFNode(kind=n.props.plugin_name(), xml_id=n.props.id() or None, file=file, line=line,
                                  xml=None if twin is None else twin.xml))
    for i, n in enumerate(state.nodes):
        if n.type != T.BSDF:
            continue
        node = bsdfs[node_of[i]]
        refs = dict(targets(n.props))
        for key in n.props.keys():
            t = n.props.type(key)
            if key in refs:
                target = state.nodes[refs[key]]
                if target.type == T.BSDF:
                    node.children.append(node_of[refs[key]])
                elif target.type == T.Texture and target.props.plugin_name() == "bitmap":
                    tfile = _LOCATION.match(str(P.file_location(state, target)))
                    src = Path(tfile.group(1)).parent if tfile else scene_dir
                    fname = str(target.props.get("filename"))
                    node.textures[key] = str((src / fname).resolve()) if not Path(fname).is_absolute() else fname
                    if not (src / fname).exists() and (scene_dir / fname).exists():
                        node.textures[key] = str((scene_dir / fname).resolve())
                    node.raw_textures[key] = bool(target.props.get("raw")) if "raw" in target.props.keys() else False
                else:
                    node.flat = False
            elif t.name in _FLAT_TYPES:
                node.params[key] = n.props.get(key)
            else:
                node.flat = False
    shapes: list[ShapeNode] = []
    shape_of_id: dict[str, int] = {}
    for i, n in enumerate(state.nodes):
        if n.type != T.Shape:
            continue
        file, line = _location(state, n, mi, scene_dir)
        top = next((node_of[j] for _, j in targets(n.props) if state.nodes[j].type == T.BSDF), None)
        if not n.props.id():
            n.props.set_id(f"__bsdfcheck_shape_{i}")
        shape_of_id[n.props.id()] = len(shapes)
        shapes.append(ShapeNode(kind=n.props.plugin_name(), xml_id=n.props.id(), file=file, line=line, bsdf=top))
    resolver = mi.file_resolver()
    saved = [str(p) for p in resolver]
    resolver.prepend(str(scene_dir))  # as mi.load_file does: files named in the scene are found next to it
    try:
        P.transform_all(cfg, state)
        scene = P.instantiate(cfg, state)
    except Exception as exc:  # noqa: BLE001
        raise BadInputError("scene", str(path), f"a Mitsuba 3 scene Mitsuba can load ({exc})") from None
    finally:  # Mitsuba's resolver is process-wide: leave it as it was
        resolver.clear()
        for folder in saved:
            resolver.append(folder)
    notes = ["directions towards the emitters are not sampled (first-hit directions only)"]
    hit_shape = wi = None
    resolution = (0, 0)
    sensors = scene.sensors()
    if sensors:
        hit_shape, wi, resolution = _first_hits(mi, dr, scene, sensors[0], shape_of_id)
        if len(sensors) > 1:
            notes.append(f"{len(sensors)} sensors: the first one's image is used")
    else:
        notes.append("no sensor: no first-hit directions, coverage 0")
    textures = {(k, name): texture_values(f, b.raw_textures.get(name, False))
                for k, b in enumerate(bsdfs) for name, f in b.textures.items()}
    return assemble(str(path), bsdfs, shapes, resolution, hit_shape, wi, textures, notes,
                    "directions: first hits rendered by Mitsuba (one primary ray per pixel centre)")


def _first_hits(mi, dr, scene, sensor, shape_of_id: dict[str, int]
                ) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Per pixel (row by row from the top) the index of the shape hit (-1: miss) and ``si.wi``."""
    width, height = (int(v) for v in sensor.film().crop_size())
    idx = dr.arange(mi.UInt32, width * height)
    x = mi.Float(idx % width) + 0.5
    y = mi.Float(idx // width) + 0.5
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x / width, y / height), mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(ray)
    valid = np.asarray(si.is_valid(), dtype=bool).reshape(-1)
    ptr = np.asarray(dr.reinterpret_array(mi.UInt32, si.shape), dtype=np.int64).reshape(-1)
    lut = {int(np.asarray(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(sh))).reshape(-1)[0]):
           shape_of_id.get(sh.id(), -1) for sh in scene.shapes()}
    hit = np.array([lut.get(int(p), -1) for p in np.unique(ptr)], dtype=np.int64)
    hit_shape = hit[np.searchsorted(np.unique(ptr), ptr)]
    hit_shape = np.where(valid, hit_shape, -1)
    wi = np.stack([np.asarray(si.wi.x, dtype=np.float64).reshape(-1), np.asarray(si.wi.y, dtype=np.float64).reshape(-1),
                   np.asarray(si.wi.z, dtype=np.float64).reshape(-1)], axis=-1)
    wi = np.where(valid[:, None], wi, 0.0)
    return hit_shape, wi, (width, height)
