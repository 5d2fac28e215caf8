"""Seed-independent work shared through CheckContext.memo gives the same numbers as computing it again."""

from __future__ import annotations

import math

import numpy as np

from bsdfcheck.checks.furnace import weak_white_furnace
from bsdfcheck.materials import parse_material_string
from bsdfcheck.reference_impl.distributions import make_distribution
from bsdfcheck.reference_impl.params import parse_material


def _wi(theta_deg: float, phi_deg: float) -> np.ndarray:
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])


def test_weak_furnace_memo_reuses_the_fixed_directions_with_identical_rows():
    material = parse_material_string("ggx:alpha_u=0.3,alpha_v=0.1")
    dist = make_distribution(parse_material(material))
    memo: dict = {}
    key = ("reference", "ggx:alpha_u=0.3,alpha_v=0.1", None)
    first = weak_white_furnace(dist, material, _wi(45, 30), n_acc=10**4, memo=memo, memo_key=key)
    n_first = len(memo)
    assert n_first == len(first["directions"])
    second = weak_white_furnace(dist, material, _wi(80, 120), n_acc=10**4, memo=memo, memo_key=key)
    assert len(memo) == n_first + 1  # only the row at the new wi was integrated
    fresh = weak_white_furnace(dist, material, _wi(80, 120), n_acc=10**4)
    assert second == fresh
    other = weak_white_furnace(dist, material, _wi(45, 30), n_acc=10**4, memo=memo,
                               memo_key=("reference", "another material", None))
    assert len(memo) == n_first + 1 + len(other["directions"])  # keyed by the material too
