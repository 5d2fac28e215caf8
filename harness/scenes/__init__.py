"""Test plans from scenes: the BSDFs a Mitsuba 3 or pbrt-v4 scene uses, from the directions it produces.

``bsdfcheck scene SCENE`` reads a scene (:mod:`bsdfcheck.scenes.pbrt`, :mod:`bsdfcheck.scenes.mitsuba_scene`),
returns a :class:`~bsdfcheck.scenes.model.Scene` of :class:`~bsdfcheck.scenes.model.SceneBSDF` records,
chooses each BSDF's incident directions and sample share and writes a plan (docs/scenes.md).
"""

from .model import Scene, SceneBSDF

__all__ = ["Scene", "SceneBSDF"]
