"""Planted twins of Mitsuba 3 plugins: real float32 Mitsuba values with one defect each.

:class:`MitsubaNoEtaFactor` is Mitsuba's BSDF in importance transport (``TransportMode.Importance``:
no ``1 / eta^2`` radiance factor on refraction) declared as a radiance BSDF: a rough dielectric
missing the eta^2 factor. The reciprocity check must fail it despite its float32 rounding slack
(docs/math.md 10), as it fails the analytic ``tests/transmitters.py:NoEtaTransmitter``.
"""

from __future__ import annotations

from typing import Any

from bsdfcheck.adapters.mitsuba_adapter import MitsubaAdapter


class MitsubaNoEtaFactor(MitsubaAdapter):
    """Fails reciprocity: importance-mode values under a radiance declaration (module docstring)."""

    def __init__(self, material: dict[str, Any]):
        super().__init__({**material, "adjoint": "true"})
        self.adjoint = False
