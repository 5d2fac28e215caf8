"""The record every scene reader returns: the scene's BSDFs with their coverage and first-hit directions.

Both readers (pbrt-v4 in :mod:`bsdfcheck.scenes.pbrt`, Mitsuba 3 in :mod:`bsdfcheck.scenes.mitsuba_scene`)
return a :class:`Scene`; the plan writer, the budget split and the report's scene view read only this.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _empty_wi() -> np.ndarray:
    return np.zeros((0, 2), dtype=np.float64)


def _empty_weights() -> np.ndarray:
    return np.zeros(0, dtype=np.float64)


@dataclass(frozen=True)
class SceneBSDF:
    """One distinct BSDF of a scene.

    Attributes
    ----------
    id
        The scene's name for it (Mitsuba id / pbrt NamedMaterial; else ``"<kind>#k"``).
    kind
        The plugin / pbrt material type (``"roughconductor"``, ``"coateddiffuse"``, ...).
    adapter
        Adapter spec of its case (``"mitsuba"``, ``"reference"``, or the user's ``--adapter``).
    material
        The case's material dict (a plan material table).
    source
        ``"file.xml:12"``: where it was defined.
    coverage
        Share of the image's pixels whose first hit rests on it (0..1).
    wi
        (M, 2) first-hit incident directions in the local shading frame: theta_deg, phi_deg.
    weights
        (M,) weight of each direction (pixel weight; 1 each by default).
    used
        False: no shape refers to it (listed, skipped).
    notes
        ``"occlusion approximate"``, ``"roughness texture: min/median/max"``, ...
    reference
        A reference-model material for a ``diff`` case, where it is one; else None.
    """

    id: str
    kind: str
    adapter: str
    material: dict[str, Any]
    source: str
    coverage: float
    wi: np.ndarray = field(default_factory=_empty_wi)
    weights: np.ndarray = field(default_factory=_empty_weights)
    used: bool = True
    notes: tuple[str, ...] = ()
    reference: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (the directions as lists)."""
        return {
            "id": self.id,
            "kind": self.kind,
            "adapter": self.adapter,
            "material": dict(self.material),
            "source": self.source,
            "coverage": float(self.coverage),
            "wi": np.asarray(self.wi, dtype=np.float64).reshape(-1, 2).tolist(),
            "weights": np.asarray(self.weights, dtype=np.float64).reshape(-1).tolist(),
            "used": bool(self.used),
            "notes": list(self.notes),
            "reference": None if self.reference is None else dict(self.reference),
        }


@dataclass(frozen=True)
class Scene:
    """A scene read by one of the readers.

    Attributes
    ----------
    path
        The scene file.
    format
        ``"mitsuba"`` or ``"pbrt"``.
    bsdfs
        Every distinct BSDF, used or not.
    id_image
        (H, W) int32 index into ``bsdfs`` per pixel, -1 = background/miss; None without a first-hit buffer.
    resolution
        (width, height) of the film.
    notes
        Scene-wide notes (what is approximate).
    """

    path: str
    format: str
    bsdfs: tuple[SceneBSDF, ...]
    id_image: np.ndarray | None
    resolution: tuple[int, int]
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (without the id image, which is summarised by each BSDF's coverage)."""
        return {
            "path": self.path,
            "format": self.format,
            "bsdfs": [b.to_dict() for b in self.bsdfs],
            "resolution": list(self.resolution),
            "notes": list(self.notes),
            "id_image_shape": None if self.id_image is None else list(self.id_image.shape),
        }
