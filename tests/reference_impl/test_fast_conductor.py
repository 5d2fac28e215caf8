"""The reference adapter's fast protocol calls (reference_impl/fast_conductor.py) against the oracle.

:class:`FastConductor` evaluates the oracle's formulas once each, in the oracle's operation order:
its ``sample``, ``pdf`` and ``eval`` must equal :class:`ConductorBSDF`'s bit for bit, for every model,
sampling mode and shadowing form, on directions all over the sphere and at the special ones
(normal incidence, grazing, ``wo = -wi``, ``wo = wi``); and the checks must report the same
statistics through either (fixed seeds).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.distributions import Beckmann, WalterBeckmann, make_distribution
from bsdfcheck.reference_impl.fast_conductor import LAMBDA_ZERO_Q, FastConductor, supports
from bsdfcheck.reference_impl.geometry import spherical
from bsdfcheck.reference_impl.params import parse_material
from bsdfcheck.results import IncidentDirection

MATERIALS = [
    {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.6, "sampling": "vndf"},
    {"model": "ggx", "alpha_u": 0.001, "alpha_v": 0.001, "fresnel": 0.7},
    {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1},
    {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf"},
    {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
    {"model": "blinn", "exponent_u": 2000, "exponent_v": 3},
]


def _directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random directions on the whole sphere plus the special ones."""
    w = spherical(rng.uniform(-1.0, 1.0, n), rng.uniform(0.0, 2.0 * np.pi, n))
    special = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.0, 0.8], [0.0, 0.0, -1.0],
                        [np.sqrt(0.5), np.sqrt(0.5), 0.0], [1e-9, 0.0, 1.0]])
    special /= np.linalg.norm(special, axis=1, keepdims=True)
    return np.concatenate([w, special])


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("shadowing", ["correlated", "separable"])
@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: ",".join(f"{k}={v}" for k, v in m.items()))
def test_bitwise_the_oracle(material: dict, shadowing: str) -> None:
    oracle = ConductorBSDF(parse_material(material), shadowing=shadowing)
    fast = FastConductor(oracle)
    rng = np.random.default_rng(7)
    n = 20000
    wi = _directions(rng, n)
    m = len(wi)
    wo = np.concatenate([_directions(rng, n), -wi[:100], wi[100:200]])
    wi_pairs = np.concatenate([wi, wi[:100], wi[100:200]])
    u = rng.random((m, 2))
    u[:4] = [[0.0, 0.0], [0.25, 0.5], [0.5, 1.0 - 2.0**-53], [0.75, 1e-300]]
    wi_s = np.broadcast_to(wi[3], (m, 3)).copy()  # one wi, as the checks draw
    for w in (wi, wi_s):
        for a, b in zip(oracle.sample(w, u), fast.sample(w, u), strict=True):
            assert _same(a, b)
    assert _same(oracle.pdf(wi_pairs, wo), fast.pdf(wi_pairs, wo))
    assert _same(oracle.eval(wi_pairs, wo), fast.eval(wi_pairs, wo))
    assert _same(oracle.pdf(wo, wi_pairs), fast.pdf(wo, wi_pairs))
    assert _same(oracle.eval(wo, wi_pairs), fast.eval(wo, wi_pairs))


def test_beckmann_lambda_below_half_an_ulp_of_one_where_skipped() -> None:
    """The oracle's Beckmann Lambda is < 2^-53 for q <= LAMBDA_ZERO_Q, where FastConductor takes it as 0."""
    q = np.concatenate([np.linspace(0.0, LAMBDA_ZERO_Q, 200001)[1:], np.geomspace(1e-300, LAMBDA_ZERO_Q, 20000)])
    t = np.sqrt(q)  # unit roughness: q = tan^2 theta
    w = np.stack([t, np.zeros_like(t), np.ones_like(t)], axis=-1) / np.sqrt(1.0 + q)[:, None]
    lam = Beckmann(1.0, 1.0).Lambda(w)
    assert np.max(lam) < 2.0**-53
    assert 1.0 + np.max(lam) == 1.0
    # and the skip matters: just above the threshold Lambda is not 0
    w_above = np.array([[np.sqrt(0.05), 0.0, 1.0]]) / np.sqrt(1.05)
    assert Beckmann(1.0, 1.0).Lambda(w_above)[0] > 2.0**-53


def test_covers_only_the_exact_masking() -> None:
    mat = parse_material({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.3})
    walter = ConductorBSDF(mat)
    walter.dist = make_distribution(mat, g1="walter")
    assert isinstance(walter.dist, WalterBeckmann) and not supports(walter)
    with pytest.raises(ValueError):
        FastConductor(walter)
    assert supports(ConductorBSDF(mat))


def test_the_reference_adapter_answers_with_it() -> None:
    adapter = load_adapter("reference", {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05})
    assert isinstance(adapter.inner._calls, FastConductor)


def _ctx(adapter, material: dict, n: int) -> CheckContext:
    return CheckContext(adapter, "reference", material, "", IncidentDirection(45, 30), n, 11, 0.01, {})


def _comparable(result) -> dict:
    """The result without its timings (``runtime_s``, ``details.time_*_s``)."""
    d = dataclasses.asdict(result)
    d.pop("runtime_s")
    d["details"] = {k: v for k, v in d["details"].items() if not (k.startswith("time_") and k.endswith("_s"))}
    return d


@pytest.mark.parametrize("check", ["weight", "reciprocity", "furnace", "stability", "pdf-integral"])
@pytest.mark.parametrize("material", [MATERIALS[0], MATERIALS[4], MATERIALS[5]],
                         ids=lambda m: ",".join(f"{k}={v}" for k, v in m.items()))
def test_checks_report_the_same_through_either(check: str, material: dict) -> None:
    """Same seeds, same statistics: each check through the fast calls and through the oracle's."""
    fast = load_adapter("reference", dict(material, backend="numpy"))
    slow = load_adapter("reference", dict(material, backend="numpy"))
    slow.inner._calls = slow.inner.bsdf
    n = 4000 if material.get("sampling") == "vndf" else 20000
    a = REGISTRY[check].fn(_ctx(fast, material, n))
    b = REGISTRY[check].fn(_ctx(slow, material, n))
    assert a.status == b.status
    assert _comparable(a) == _comparable(b)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: ",".join(f"{k}={v}" for k, v in m.items()))
def test_blocks_do_not_change_a_bit(material: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """The calls run in blocks of ``BLOCK`` rows (cache-sized): with blocks of 997 rows (not a divisor
    of the batch) the results are still bitwise the oracle's on the whole batch."""
    import bsdfcheck.reference_impl.fast_conductor as fc_mod

    monkeypatch.setattr(fc_mod, "BLOCK", 997)
    oracle = ConductorBSDF(parse_material(material))
    fast = FastConductor(oracle)
    rng = np.random.default_rng(11)
    n = 3000 if material.get("sampling") == "vndf" and material["model"] == "beckmann" else 12000
    wi = _directions(rng, n)
    wo = _directions(rng, n)
    u = rng.random((len(wi), 2))
    wi_s = np.broadcast_to(wi[3], wi.shape).copy()
    for w in (wi, wi_s):
        for a, b in zip(oracle.sample(w, u), fast.sample(w, u), strict=True):
            assert _same(a, b)
    assert _same(oracle.pdf(wi, wo), fast.pdf(wi, wo))
    assert _same(oracle.eval(wi, wo), fast.eval(wi, wo))
    assert _same(fast.pdf(wi[:5], wo[:5]), oracle.pdf(wi[:5], wo[:5]))  # below one block


@pytest.mark.parametrize("shadowing", ["correlated", "separable"])
@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: ",".join(f"{k}={v}" for k, v in m.items()))
def test_one_wi_terms_once_do_not_change_a_bit(material: dict, shadowing: str) -> None:
    """Where every row holds the same ``wi`` (weight, furnace) its ``Lambda`` and ``(1 + Lambda) cos``
    are evaluated once and broadcast: sample, pdf and eval stay bitwise the oracle's, for the special
    directions (normal, grazing, below the horizon) and random ones."""
    oracle = ConductorBSDF(parse_material(material), shadowing=shadowing)
    fast = FastConductor(oracle)
    rng = np.random.default_rng(5)
    wo = _directions(rng, 3000)
    u = rng.random((len(wo), 2))
    for w1 in np.concatenate([_directions(rng, 6)[-7:], _directions(rng, 6)[:6]]):
        wi = np.broadcast_to(w1, wo.shape).copy()
        assert _same(oracle.pdf(wi, wo), fast.pdf(wi, wo))
        assert _same(oracle.eval(wi, wo), fast.eval(wi, wo))
        for a, b in zip(oracle.sample(wi, u), fast.sample(wi, u), strict=True):
            assert _same(a, b)


def test_one_row_only_where_every_row_is_the_same_bits() -> None:
    from bsdfcheck.reference_impl.fast_conductor import _one_row

    c = (np.zeros(5), np.zeros(5), np.ones(5))
    one = _one_row(c)
    assert one is not None and [a.tolist() for a in one] == [[0.0], [0.0], [1.0]]
    signed = (np.array([0.0, 0.0, -0.0, 0.0, 0.0]), np.zeros(5), np.ones(5))  # -0.0 == 0.0, not the same bits
    assert _one_row(signed) is None
    assert _one_row((np.array([np.nan] * 3), np.zeros(3), np.ones(3))) is not None  # the same NaN bits
    assert _one_row((np.zeros(1), np.zeros(1), np.ones(1))) is None  # one row: nothing to share


def test_reference_adapter_one_wi_is_the_first_row_only_where_every_row_has_its_bits() -> None:
    """``adapters.reference._one_wi``: ``wi[:1]`` exactly where every row equals the first bit for bit
    (the rows-against-the-first-row test it replaced), else ``wi`` itself."""
    from bsdfcheck.adapters.reference import _one_wi

    def rows_against_first(w: np.ndarray) -> bool:
        b = w.view(np.uint64)
        return bool((b == b[0]).all())

    w1 = np.array([0.6123724356957945, 0.3535533905932737, 0.7071067811865476])
    same = np.broadcast_to(w1, (1000, 3)).copy()
    cases = [same, same[:2], np.broadcast_to([np.nan, 0.0, 1.0], (7, 3)).copy(), np.zeros((5, 3)), np.zeros((4, 0)),
             np.broadcast_to(np.append(w1, 0.5), (9, 4)).copy()]
    for k, value in ((0, np.nextafter(w1[2], 2.0)), (999, -0.0), (500, np.nan), (1, w1[1] * (1 + 2**-52))):
        w = same.copy()
        w[k, k % 3] = value
        cases.append(w)
    w = np.zeros((6, 3))
    w[3, 1] = -0.0  # -0.0 == 0.0 as numbers, not as bits
    cases.append(w)
    for w in cases:
        got = _one_wi(w)
        if rows_against_first(w):
            assert got.shape == (1,) + w.shape[1:] and np.array_equal(got.view(np.uint64), w[:1].view(np.uint64))
        else:
            assert got is w
    strided = np.broadcast_to(w1, (8, 3)).copy()[::2]  # not contiguous: no shortcut (as before)
    assert _one_wi(strided) is strided
    assert _one_wi(same[:1]) is not None and _one_wi(w1).shape == (3,)
