"""The column forms the checks use on their hot paths give bitwise the numpy expressions they replace."""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck import binning
from bsdfcheck.cell_directions import GuideSearch
from bsdfcheck.checks.common import finite_rows, row_dots, row_norms


def _rows(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    v = rng.standard_normal((n, 3)) * np.exp(rng.uniform(-300.0, 300.0, (n, 1)))
    v[:6] = [[0.0, -0.0, 0.0], [1e-300, 1e300, 1.0], [np.inf, 1.0, np.nan], [-np.inf, 0.0, 0.0],
             [1e-320, 5e-324, -1e-310], [0.6, 0.0, 0.8]]
    return v


def test_row_norms_is_numpys_norm_bit_for_bit():
    for n in (6, 1000, 1 << 18):
        v = _rows(n)
        with np.errstate(over="ignore", invalid="ignore"):
            assert np.array_equal(row_norms(v), np.linalg.norm(v, axis=1), equal_nan=True)


def test_row_norms_and_dots_of_stacked_vectors_are_numpys_bit_for_bit():
    """The (..., 3) shapes stability takes them of: a stencil's steps (M, 4, 3), a slice's jitter (S, R, 3),
    and the float32 map's dot products of two (N, 3) arrays."""
    v = _rows(4 * 4860).reshape(4860, 4, 3)
    with np.errstate(over="ignore", invalid="ignore"):
        assert np.array_equal(row_norms(v), np.linalg.norm(v, axis=-1), equal_nan=True)
        steps = np.diff(_rows(5 * 1000).reshape(1000, 5, 3), axis=1)
        assert np.array_equal(row_norms(steps), np.linalg.norm(steps, axis=-1), equal_nan=True)
        jitter = _rows(27 * 360).reshape(27, 360, 3)
        assert np.array_equal(row_norms(jitter), np.linalg.norm(jitter, axis=-1), equal_nan=True)
        a, b = _rows(1 << 16), _rows((1 << 16) + 1)[1:]
        assert np.array_equal(row_dots(a, b), np.sum(a * b, axis=1), equal_nan=True)


def test_finite_rows_is_all_isfinite():
    v = _rows(5000)
    v[100:200, 1] = np.nan
    v[300:310, 2] = -np.inf
    assert np.array_equal(finite_rows(v), np.all(np.isfinite(v), axis=1))


@pytest.mark.parametrize("n_cells,concentration", [(3, 1.0), (100, 1.0), (5000, 0.3), (20000, 0.05), (4000, 1e-3)])
def test_guide_search_is_searchsorted(n_cells: int, concentration: float) -> None:
    """GuideSearch gives np.searchsorted(cdf, x, side='right') for every x: random, at and next to the entries."""
    rng = np.random.default_rng(n_cells)
    q = 0.1 / n_cells + 0.9 * rng.dirichlet(np.full(n_cells, concentration))  # the furnace's defensive mixture
    cdf = np.cumsum(q / q.sum())
    cdf[n_cells // 2: n_cells // 2 + 2] = cdf[n_cells // 2]  # a zero-mass cell: a tie
    x = np.concatenate([rng.random(1 << 16) * cdf[-1], cdf, np.nextafter(cdf, 0.0), np.nextafter(cdf, 2.0),
                        [0.0, -1.0, cdf[-1], 2.0, np.nextafter(cdf[0], 0.0)]])
    search = GuideSearch(cdf)
    # and the table's own bucket edges, where rounding decides the bucket
    x = np.concatenate([x, search.edges, np.nextafter(search.edges, 0.0), np.nextafter(search.edges, 2.0)])
    assert np.array_equal(search(x), np.searchsorted(cdf, x, side="right"))
    # and the table answers most of them (not the searchsorted fallback), where the cdf is long enough
    if n_cells >= GuideSearch.MIN_ENTRIES and concentration >= 0.05:
        assert search.steps <= GuideSearch.MAX_STEPS


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape and the same bits in every element (-0.0 is not 0.0, NaN is NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a.view(np.uint8), b.view(np.uint8))


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(n + 1)
    b = rng.standard_normal(n) * np.exp(rng.uniform(-40.0, 40.0, n))
    a = b * (1.0 + rng.choice([0.0, 1e-12, 1e-6, 1e-3, 1.0], n) * rng.standard_normal(n))
    a[:12] = [0.0, -0.0, np.nan, np.inf, -np.inf, 1.0, 1e-300, 5e-324, 1.0, np.inf, 0.0, 2.0]
    b[:12] = [0.0, 0.0, 1.0, np.inf, 1.0, np.nan, 0.0, 0.0, -1.0, 1.0, 1e-310, 2.0]
    return a, b


@pytest.mark.parametrize("atol", ["scalar", "array"])
def test_relative_errors_is_both_functions_bit_for_bit(atol: str) -> None:
    from bsdfcheck.checks.tolerance import floored_relative_error, relative_errors
    from bsdfcheck.checks.weight import relative_error

    a, b = _pairs(1 << 16)
    floor = 1e-7 if atol == "scalar" else np.abs(b) * 1e-5 + 1e-30
    floored, raw = relative_errors(a, b, floor)
    assert _bits_equal(floored, floored_relative_error(a, b, floor))
    assert _bits_equal(raw, relative_error(a, b))


def test_finite_peak_is_the_max_of_the_finite_magnitudes() -> None:
    from bsdfcheck.checks.tolerance import finite_peak

    a, b = _pairs(5000)
    for arrays in ((a,), (a, b), (np.array([np.nan, np.inf]),), (np.zeros(0),), (np.array([-0.0]),)):
        expected = 0.0
        for x in arrays:
            x = np.abs(x)
            x = x[np.isfinite(x)]
            if x.size:
                expected = max(expected, float(x.max()))
        assert finite_peak(*arrays) == expected


def test_mirror_is_the_product_with_minus_one_minus_one_one() -> None:
    from bsdfcheck.checks.reciprocity import _mirror

    v = _rows(1 << 12)
    assert _bits_equal(_mirror(v), v * np.array([-1.0, -1.0, 1.0]))
    assert _bits_equal(_mirror(v[:1]), v[:1] * np.array([-1.0, -1.0, 1.0]))


def test_tensor_points_are_domain_points_bit_for_bit() -> None:
    """The integrator's axis-by-axis nodes of the (phi, s) grids are :meth:`Domain.points` at the
    nodes of :func:`_rule_on`: directions, measure and weights, bit for bit (rotated, plain, lobe)."""
    from bsdfcheck.domain import Domain, sphere_domain
    from bsdfcheck.integration import _quarters, _rule_on, _tensor_points
    from bsdfcheck.lobe_domain import lobe_domain, mirror_frame

    axis = np.array([-0.3, -0.2, 0.93]) / np.linalg.norm([-0.3, -0.2, 0.93])
    domains = [sphere_domain(100, 50),
               Domain(np.linspace(0.0, 2 * np.pi, 65), np.linspace(-1.0, 1.0, 33), frame=mirror_frame(axis)),
               lobe_domain(np.array([0.0, 0.0, 1.0]), 0.01, 0.03)]
    for domain in domains:
        regions = domain.integration_regions()[0]
        for r in (regions, _quarters(regions).reshape(-1, 5), _quarters(_quarters(regions[:50])).reshape(-1, 5)):
            for order in (3, 4):
                ux, vx, tags, ww = _rule_on(r, order)
                wo, jac = domain.points(ux.ravel(), vx.ravel(), tags.ravel())
                wo2, jac2, ww2 = _tensor_points(domain, r, order)
                assert _bits_equal(wo2, wo) and _bits_equal(ww2, ww)
                assert _bits_equal(jac2, jac.reshape(ww.shape))


def _plain_stratified_pairs(ctx, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """reciprocity.stratified_pairs as whole columns and one concatenation (the form the blocks replaced)."""
    import warnings

    from scipy.stats import qmc

    from bsdfcheck.checks.common import protocol_failed, row_norms, sample_dimension, spherical
    from bsdfcheck.checks.reciprocity import _cos_from, _side
    from bsdfcheck.checks.transmission import transmits, two_sided

    trans = transmits(ctx.adapter)
    sides = trans or two_sided(ctx.adapter)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        s = qmc.Sobol(d=8 if sides else 6, scramble=True, seed=seed).random(n)
    n_a = n // 2
    a_wi = spherical(_cos_from(s[:n_a, 0], s[:n_a, 4]), 2 * np.pi * s[:n_a, 1])
    a_wo = spherical(_cos_from(s[:n_a, 2], s[:n_a, 5]), 2 * np.pi * s[:n_a, 3])
    b = s[n_a:]
    b_wi = spherical(_cos_from(b[:, 0], b[:, 4]), 2 * np.pi * b[:, 1])
    if sides:
        side_i = _side(s[:n_a, 6])
        a_wi[:, 2] *= side_i
        a_wo[:, 2] *= _side(s[:n_a, 7]) if trans else side_i
        b_wi[:, 2] *= _side(b[:, 6])
    b_wi[: len(b) // 4] = ctx.wi_vector
    u = b[:, [5, 2, 3]] if sample_dimension(ctx) == 3 else b[:, 2:4]
    wo, pdf, weight = ctx.adapter.sample(b_wi.copy(), u.copy())
    keep = ~protocol_failed(pdf, weight) & finite_rows(wo)
    keep &= (wo[:, 2] != 0.0) if trans else (wo[:, 2] * np.sign(b_wi[:, 2]) > 0.0)
    wi, wo = b_wi[keep], wo[keep]
    return np.concatenate([a_wi, wi]), np.concatenate([a_wo, wo / row_norms(wo)[:, None]])


class _TwoSided:
    """An adapter declaring itself two-sided around the reference conductor (only what the pairs use)."""

    two_sided = True

    def __init__(self, inner):
        self.inner = inner
        self.sample_dimension = 2

    def sample(self, wi, u):
        flip = np.where(wi[:, 2] < 0.0, -1.0, 1.0)
        up = wi.copy()
        up[:, 2] *= flip
        wo, pdf, weight = self.inner.sample(up, u)
        wo = wo.copy()
        wo[:, 2] *= flip
        return wo, pdf, weight


@pytest.mark.parametrize("kind", ["conductor", "dielectric", "two-sided"])
def test_stratified_pairs_in_blocks_are_the_whole_column_form_bit_for_bit(kind: str, monkeypatch) -> None:
    """The reciprocity pairs written block by block into two arrays are the whole-column pairs and their
    concatenation, bit for bit: one-sided, transmitting (both sides, 3 random numbers) and two-sided,
    with blocks that do not divide the count and more than one sampling chunk (the chunk stays: the
    reference answers small calls in numpy, large ones in its kernel)."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks import CheckContext, reciprocity
    from bsdfcheck.results import IncidentDirection

    material = ({"model": "ggx", "bsdf": "dielectric", "alpha_u": 0.3, "alpha_v": 0.15} if kind == "dielectric"
                else {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05})
    adapter = load_adapter("reference", material)
    if kind == "two-sided":
        adapter = _TwoSided(adapter)
    for n, wi in ((300007, (45, 30)), (3, (80, 120)), (6000, (0, 0))):
        ctx = CheckContext(adapter, "reference", material, "", IncidentDirection(*wi), n, 1, 0.01,
                           {"reciprocity_directions": "numpy"})
        expected = _plain_stratified_pairs(ctx, n, 7)
        for block in (1000, reciprocity.BLOCK):
            monkeypatch.setattr(reciprocity, "BLOCK", block)
            got = reciprocity.stratified_pairs(ctx, n, 7)
            assert all(_bits_equal(g, e) for g, e in zip(got, expected, strict=True))
        # the directions' kernel (reciprocity_directions = opencl): the same pairs to a few ulps
        if binning.opencl_binning_available():
            ctx = CheckContext(adapter, "reference", material, "", IncidentDirection(*wi), n, 1, 0.01,
                               {"reciprocity_directions": "opencl"})
            got = reciprocity.stratified_pairs(ctx, n, 7)
            assert reciprocity.PairSource(ctx, n, 7).kernel is not None
            for g, e in zip(got, expected, strict=True):
                assert g.shape == e.shape and np.all(np.sign(g[:, 2]) == np.sign(e[:, 2]))
                assert np.max(np.abs(g - e), initial=0.0) <= 1e-12


@pytest.mark.parametrize("d,n", [(6, 300007), (8, 6000), (6, 2), (6, 1), (8, 0)])
def test_sobol_rows_are_scipys_random_bit_for_bit(d: int, n: int) -> None:
    """random(1) and then random(n - 1) (reciprocity._sobol_rows) are the points of one random(n), and
    _row_block gives any rows of their concatenation, the first block included."""
    import warnings

    from scipy.stats import qmc

    from bsdfcheck.checks.reciprocity import _row_block, _sobol_rows

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        expected = qmc.Sobol(d=d, scramble=True, seed=7).random(n)
    points = _sobol_rows(qmc.Sobol(d=d, scramble=True, seed=7), n)
    assert _bits_equal(np.concatenate(points), expected)
    for lo, hi in ((0, n), (0, 1), (0, 3), (1, 5), (n // 2, n), (n, n)):
        assert _bits_equal(_row_block(points, lo, hi), expected[lo:hi])


def test_pair_errors_are_relative_errors_of_the_larger_magnitude_bit_for_bit() -> None:
    """reciprocity._pair_errors (symmetric terms, in place) is tolerance.relative_errors(other, ref, floors)
    with ref the larger magnitude (f1 on ties): equal, signed-zero, inf, NaN, denormal and overflowing
    pairs, floors of either size."""
    from bsdfcheck.checks.reciprocity import _pair_errors
    from bsdfcheck.checks.tolerance import FLOAT32_TINY, relative_errors

    a, b = _pairs(1 << 16)
    special = [0.0, -0.0, 1e308, -1e308, np.inf, -np.inf, np.nan, 5e-324, -1e-310, 1.0, -1.0, 2.0]
    s1, s2 = np.meshgrid(special, special)
    f1, f2 = np.concatenate([a, b, s1.ravel()]), np.concatenate([b, a, s2.ravel()])
    rng = np.random.default_rng(3)
    for floors in (np.full(len(f1), FLOAT32_TINY), np.abs(f1) * 1e-5 + FLOAT32_TINY,
                   np.where(rng.random(len(f1)) < 0.5, 1e300, np.inf), np.full(len(f1), np.nan)):
        big = np.abs(f1) >= np.abs(f2)
        expected = relative_errors(np.where(big, f2, f1), np.where(big, f1, f2), floors)
        err, raw = np.empty(len(f1)), np.empty(len(f1))
        _pair_errors(f1, f2, floors, err, raw)
        assert _bits_equal(err, expected[0]) and _bits_equal(raw, expected[1])


def _plain_measured_precision(*arrays: np.ndarray) -> str:
    """tolerance.measured_precision over each whole array at once (the form before the leading values)."""
    from bsdfcheck.checks.tolerance import has_float64_value

    found = [has_float64_value(np.asarray(a, dtype=np.float64).ravel()) for a in arrays]
    if any(found):
        return "float64"
    return "float32" if any(f is not None for f in found) else "float64"


def test_measured_precision_with_the_leading_values_first_is_the_whole_array_test() -> None:
    from bsdfcheck.checks.tolerance import PRECISION_PREFIX, measured_precision

    n = 3 * PRECISION_PREFIX
    f32 = np.random.default_rng(5).random(n).astype(np.float32).astype(np.float64)
    late = f32.copy()
    late[-1] = 0.1  # the only float64 value after the leading ones
    empty_lead = f32.copy()
    empty_lead[:PRECISION_PREFIX] = 0.0
    special = np.array([np.nan, np.inf, 0.0, 1e39, -0.0])
    cases = [(f32,), (late,), (f32, late), (empty_lead,), (np.zeros(n),), (special,), (special, f32), (f32[:10],),
             (np.zeros(0),), (f32, np.zeros(0)), (empty_lead, late)]
    for arrays in cases:
        assert measured_precision(*arrays) == _plain_measured_precision(*arrays)
    assert measured_precision(late) == "float64" and measured_precision(empty_lead) == "float32"


def test_stability_repeat_rows_is_numpy_repeat():
    """stability's ``_repeat_rows`` (filled column by column) gives ``np.repeat``'s rows, C-ordered, counts of 0
    and no rows included."""
    from bsdfcheck.checks.stability import _repeat_rows

    rng = np.random.default_rng(5)
    rows = [rng.normal(size=3) for _ in range(6)]
    for counts in ([3, 0, 70_000, 1, 5, 2], [0] * 6, [1] * 6):
        got = _repeat_rows(rows, counts)
        want = np.repeat(np.array(rows).reshape(-1, 3), counts, axis=0)
        assert got.flags.c_contiguous and got.shape == want.shape and np.array_equal(got, want)
    assert _repeat_rows([], []).shape == (0, 3)


@pytest.mark.parametrize("case", ["blinn", "float32", "mismatched-pdf", "nan-at-grazing", "missing-cosine"])
def test_weight_in_blocks_of_rows_gives_the_whole_batch_result(case: str, monkeypatch) -> None:
    """weight's errors and counts block by block (weight.BLOCK rows) are those of whole batches: the same counts,
    maxima, floors and worst sample (the first of the largest score), for live samples gathered by index (Blinn,
    whose samples below the horizon fail), a float32 adapter (pdf slack), and planted bugs that violate."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.adapters.protocol import CheckedAdapter
    from bsdfcheck.checks import REGISTRY, CheckContext, weight
    from bsdfcheck.results import IncidentDirection
    from tests import planted_bugs
    from tests.float32_adapters import Float32Reference

    ggx = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
    if case == "blinn":
        material = {"model": "blinn", "exponent_u": 10.0, "exponent_v": 100.0}
        adapter = load_adapter("reference", material)
    else:
        material = ggx
        inner = {"float32": Float32Reference, "mismatched-pdf": planted_bugs.MismatchedPdf,
                 "nan-at-grazing": planted_bugs.NaNAtGrazing, "missing-cosine": planted_bugs.MissingCosineWeight}[case]
        adapter = CheckedAdapter(inner(material), case)

    def run(block: int) -> dict:
        monkeypatch.setattr(weight, "BLOCK", block)
        theta = 89.95 if case == "nan-at-grazing" else 80.0  # cos theta_i 8.7e-4: its eval is NaN
        ctx = CheckContext(adapter, "test", material, "", IncidentDirection(theta, 30.0), 300_007, 3, 0.01, {})
        out = REGISTRY["weight"].fn(ctx).to_dict()
        out.pop("runtime_s")
        return out

    whole = run(1 << 30)
    assert whole["details"]["checked_samples"] > 0
    if case in ("mismatched-pdf", "missing-cosine", "nan-at-grazing"):
        assert whole["status"] == "failed" and whole["details"]["violators"] > 0
    if case == "nan-at-grazing":
        assert whole["details"]["counts"]["non_finite"] > 0
    for block in (1000, 4096, weight.BLOCK):
        assert run(block) == whole
