"""A planted regression for demos and tests: a sampler that swaps the two roughness axes.

``SwappedAlphasAdapter`` samples with ``alpha_u`` and ``alpha_v`` (or the Blinn exponents)
exchanged while ``pdf`` and ``eval`` stay correct: the kind of bug a refactor introduces. Any
anisotropic material fails the chi2 check with it; an isotropic one is unaffected.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.params import parse_material

from .reference import ReferenceAdapter, numpy_histogram

_SWAPS = (("alpha_u", "alpha_v"), ("exponent_u", "exponent_v"))


def swapped(material: dict[str, Any]) -> dict[str, Any]:
    """The material with its u and v roughness parameters exchanged."""
    m = dict(material)
    for a, b in _SWAPS:
        if a in m or b in m:
            m[a], m[b] = material.get(b, material.get(a)), material.get(a, material.get(b))
    return m


class SwappedAlphasAdapter(ReferenceAdapter):
    """Reference pdf/eval, but ``sample`` (and the histogram fast path) with swapped roughness."""

    def __init__(self, material: dict[str, Any]):
        super().__init__(material)
        self.wrong = ConductorBSDF(parse_material(swapped(material)), shadowing=self.bsdf.shadowing)

    def sample(self, wi: np.ndarray, u: np.ndarray):
        """Sample with the swapped parameters (the planted bug)."""
        return self.wrong.sample(wi, u)

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Sample-and-bin with the swapped parameters (numpy)."""
        return numpy_histogram(self.wrong, wi, n, seed, domain)
