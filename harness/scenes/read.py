"""Read a scene file of either format: ``.xml`` (or an XML document) is Mitsuba 3, anything else pbrt-v4."""

from __future__ import annotations

import importlib
from pathlib import Path

from .errors import SceneError
from .model import Scene


def scene_format(path: str | Path) -> str:
    """``"mitsuba"`` or ``"pbrt"``: by extension (``.xml``, ``.pbrt``), else by the first non-blank character."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(str(path), "no such scene file")
    ext = p.suffix.lower()
    if ext == ".xml":
        return "mitsuba"
    if ext == ".pbrt":
        return "pbrt"
    try:
        head = p.read_bytes()[:4096].decode("utf-8", errors="replace").lstrip()
    except OSError as exc:
        raise SceneError(str(path), f"cannot read: {exc}") from None
    return "mitsuba" if head.startswith("<") else "pbrt"


def read_scene(path: str | Path, defines: dict[str, str] | None = None, adapter: str | None = None) -> Scene:
    """Read ``path`` as a Mitsuba 3 or pbrt-v4 scene (:func:`scene_format`).

    ``defines`` (``-D name=value``) are Mitsuba's ``$variables``; ``adapter`` (``--adapter``) is the user's
    adapter for pbrt-v4 materials that are not reference models.
    """
    fmt = scene_format(path)
    if fmt == "pbrt":
        if defines:
            raise SceneError(str(path), "-D name=value defines Mitsuba $variables; a pbrt-v4 scene has none")
        from .pbrt import read_pbrt_scene

        return read_pbrt_scene(path, adapter=adapter)
    try:
        module = importlib.import_module("bsdfcheck.scenes.mitsuba_scene")
    except ModuleNotFoundError as exc:
        if exc.name != "bsdfcheck.scenes.mitsuba_scene":
            raise
        raise SceneError(str(path), "Mitsuba scenes: not available in this version of bsdfcheck") from None
    scene = module.read_mitsuba_scene(str(path), dict(defines or {}))
    assert isinstance(scene, Scene)
    return scene
