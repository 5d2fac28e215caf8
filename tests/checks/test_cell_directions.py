"""bsdfcheck.cell_directions: the furnace's Monte Carlo directions from a cell proposal, in OpenCL and numpy.

The kernel's cells must equal numpy's exactly (``np.searchsorted(cdf, x cdf[-1], "right")`` clipped to
the last cell), also for values exactly on and one ulp next to the cdf's entries, for empty cells, and
where the guide table needs its binary-search fallback; its directions must be within a few ulps of
numpy's (its cos and sin are fdlibm's polynomials), on the sphere grid, a lobe grid and a rotated grid, for row
counts that are not a multiple of the vector width. The furnace gives the same estimate along both paths
to the last digits, the same bits in every run of one path, and ``auto`` decides from the sample count.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck import binning, cell_directions
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.cell_directions import CellDirections, CellTable, GuideSearch, backend_for, numpy_directions
from bsdfcheck.checks import REGISTRY
from bsdfcheck.checks.base import CheckContext
from bsdfcheck.domain import Domain, sphere_domain
from bsdfcheck.lobe_domain import lobe_domain, mirror_frame
from bsdfcheck.results import IncidentDirection
from bsdfcheck.slope_domain import slope_domain

if not binning.opencl_binning_available():
    pytest.skip("no float64 OpenCL device", allow_module_level=True)

WI = IncidentDirection(40.0, 25.0).vector
#: Largest difference of a direction component between the kernel and numpy (fdlibm's polynomials against
#: libm's sin and cos, each within an ulp; measured: 1 eps, 1.25 eps with a rotated frame, at 2^20 rows).
ULPS = 4 * np.finfo(np.float64).eps


def _domains() -> list[Domain]:
    sphere = sphere_domain(100, 50)
    lobe = lobe_domain(WI, 0.02, 0.05)
    rotated = Domain(sphere.phi_edges, sphere.z_edges, kind="grid", frame=mirror_frame(WI))
    return [sphere, lobe, rotated]


def _proposal(n_cells: int, rng: np.random.Generator, kind: str) -> np.ndarray:
    """Cell probabilities: a peaked mixture (the furnace's shape), one with empty cells, or a few heavy cells
    among many tiny ones (the guide table's steps exceed its limit: the fallback search answers)."""
    if kind == "peaked":
        v = rng.random(n_cells) ** 8
        q = 0.1 / n_cells + 0.9 * v / v.sum()
    elif kind == "empty cells":
        q = rng.random(n_cells)
        q[rng.random(n_cells) < 0.3] = 0.0
        q[-5:] = 0.0  # the last cells empty: clipped to the last cell, as numpy
    else:
        q = np.full(n_cells, 1e-12)
        q[rng.integers(0, n_cells, 3)] = 1.0
    return q / q.sum()


def _rows(table: CellTable, m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform rows plus, in front, x whose scaled value lands exactly on a cdf entry and one ulp either side."""
    x = rng.random(m)
    total = table.cdf[-1]
    k = min(m // 3, len(table.cdf))
    on = table.cdf[rng.integers(0, len(table.cdf), k)] / total
    x[:k] = on
    x[k:2 * k] = np.nextafter(on, 0.0)
    x[2 * k:3 * k] = np.minimum(np.nextafter(on, 1.0), np.nextafter(1.0, 0.0))
    if m >= 2:
        x[0], x[1] = 0.0, np.nextafter(1.0, 0.0)
    return x, rng.random((m, 2))


@pytest.mark.parametrize("dom", _domains(), ids=["sphere", "lobe", "rotated"])
@pytest.mark.parametrize("kind", ["peaked", "empty cells", "heavy cells"])
@pytest.mark.parametrize("m", [0, 5, 8, 4099, 65_536])
def test_the_kernel_gives_numpys_cells_exactly_and_its_directions_within_a_few_ulps(dom: Domain, kind: str,
                                                                                    m: int) -> None:
    rng = np.random.default_rng(m + len(kind))
    q = _proposal(dom.n_cells, rng, kind)
    table = CellTable(dom, q)
    if kind == "heavy cells":
        assert table.search.steps > GuideSearch.MAX_STEPS  # the kernel's guide steps cannot reach: fallback
    x, r = _rows(table, m, rng)
    kernel = CellDirections(table, "opencl")
    assert kernel.backend == "opencl"
    c_np, wo_np = np.empty(m, dtype=np.int64), np.empty((m, 3))
    c_cl, wo_cl = np.full(m, -1, dtype=np.int64), np.full((m, 3), np.nan)
    x_cl = x.copy()
    numpy_directions(table, x.copy(), r, c_np, wo_np)
    kernel(x_cl, r, c_cl, wo_cl)
    assert np.array_equal(c_cl, c_np)
    assert np.array_equal(c_np, np.minimum(np.searchsorted(table.cdf, x * table.cdf[-1], side="right"),
                                           dom.n_cells - 1))
    assert np.all(np.abs(wo_cl - wo_np) <= ULPS)
    assert np.array_equal(x_cl, x)  # the kernel leaves its inputs as they were
    if m:
        # no cell of probability 0 is drawn, but for the clip to the last cell (numpy's, at x cdf[-1] = cdf[-1])
        assert np.all((q[c_cl] > 0.0) | (c_cl == dom.n_cells - 1))
        # every direction lies in its cell's (phi, z) rectangle, as numpy's (the same z exactly)
        z_local = dom.to_local(wo_cl)[:, 2]
        assert np.all((z_local >= table.z0[c_cl] - ULPS) & (z_local <= table.z0[c_cl] + table.dz[c_cl] + ULPS))


def test_the_slope_chart_takes_numpy_and_auto_decides_from_the_sample_count() -> None:
    sphere = sphere_domain(100, 50)
    chart = slope_domain(WI, 0.1, 0.1)
    assert not cell_directions.kernel_serves(chart) and cell_directions.kernel_serves(sphere)
    big = cell_directions.KERNEL_MIN_SAMPLES
    assert backend_for(chart, big, "opencl") == "numpy"
    assert backend_for(sphere, big - 1, "auto") == "numpy"
    assert backend_for(sphere, big, "auto") == "opencl"
    assert backend_for(sphere, 10, "opencl") == "opencl"
    assert backend_for(sphere, 10**9, "numpy") == "numpy"


def _furnace(mode: str, n: int = 700_001) -> dict:
    mat = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
    ctx = CheckContext(load_adapter("reference", mat), "reference", mat, "", IncidentDirection(50.0, 20.0), n, 3, 0.01,
                       {"furnace_directions": mode})
    return REGISTRY["furnace"].fn(ctx).to_dict()


def test_the_furnace_estimate_is_the_same_along_both_paths_to_the_last_digits() -> None:
    a, b, again = _furnace("numpy"), _furnace("opencl"), _furnace("opencl")
    da, db = a["details"], b["details"]
    assert a["status"] == b["status"] == "passed"
    assert da["albedo_mc"] == pytest.approx(db["albedo_mc"], rel=1e-12, abs=0.0)
    assert da["albedo_mc_se"] == pytest.approx(db["albedo_mc_se"], rel=1e-9, abs=0.0)
    # one path: the same bits in every run
    assert again["details"] == db


def test_a_device_that_refuses_the_kernel_gets_numpys_directions(monkeypatch: pytest.MonkeyPatch) -> None:
    from bsdfcheck.reference_impl import opencl_backend, program_cache
    from bsdfcheck.reference_impl.program_cache import KernelBuildError

    def refuse(cl, ctx, device, source, options):
        raise KernelBuildError("the OpenCL compiler of device 'x' refused the kernels: planted")

    monkeypatch.setattr(opencl_backend, "_file_programs", {})
    monkeypatch.setattr(program_cache, "build_program", refuse)
    dom = sphere_domain(100, 50)
    rng = np.random.default_rng(8)
    table = CellTable(dom, _proposal(dom.n_cells, rng, "peaked"))
    x, r = _rows(table, 1000, rng)
    fallback = CellDirections(table, "opencl")
    assert fallback.backend == "numpy"
    c, wo, c_np, wo_np = np.empty(1000, np.int64), np.empty((1000, 3)), np.empty(1000, np.int64), np.empty((1000, 3))
    fallback(x.copy(), r, c, wo)
    numpy_directions(table, x.copy(), r, c_np, wo_np)
    assert np.array_equal(c, c_np) and np.array_equal(wo, wo_np)


def _sobol_like_rows(m: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform rows with the edges in front: x = 0 and the largest double below 1, the hemisphere and
    uniform/log-uniform switches exactly at 1/2 and one ulp below, phi's 0."""
    s = rng.random((m, d))
    edges = np.array([0.0, np.nextafter(1.0, 0.0), 0.5, np.nextafter(0.5, 0.0)])
    for j in range(min(m, 16)):
        s[j] = edges[(j + np.arange(d)) % len(edges)]
    return s


@pytest.mark.parametrize("m", [0, 1, 7, 8, 9, 4099, 65_536])
@pytest.mark.parametrize("target", [((0, 1, 4), None), ((2, 3, 5), 7), ((0, 1, 4), 6)],
                         ids=["one-sided", "flip", "flip-wi"])
def test_the_stratified_kernel_gives_reciprocitys_directions_within_a_few_ulps(m: int, target) -> None:
    """reciprocity's directions (checks.reciprocity._directions_into) from the kernel: z exactly where cos theta
    is the uniform coordinate, within 2 ulps of numpy's where it is exp's (OpenCL's exp against libm's, each
    within an ulp), x and y within 4 eps plus what sin theta = sqrt(1 - cos^2) makes of z's difference; the
    hemisphere signs the same; the rows read, not written."""
    from bsdfcheck.cell_directions import StratifiedDirections
    from bsdfcheck.checks.reciprocity import MIN_COS, _directions_into

    cols, flip = target
    s = _sobol_like_rows(m, 8, np.random.default_rng(m + 3))
    s_in = s.copy()
    kernel = StratifiedDirections(MIN_COS)
    assert kernel.backend == "opencl"
    expected, got = np.empty((m, 3)), np.full((m, 3), np.nan)
    _directions_into([(expected, cols, flip)], (s[:0], s), 0)
    kernel(s, cols, flip, got)
    assert np.array_equal(s, s_in)
    eps = np.finfo(np.float64).eps
    uniform = s[:, cols[2]] < 0.5
    assert np.array_equal(got[uniform, 2], expected[uniform, 2])
    dz = np.abs(got[:, 2] - expected[:, 2])
    assert np.all(dz <= 2 * eps * np.abs(expected[:, 2]))
    assert np.array_equal(np.signbit(got[:, 2]), np.signbit(expected[:, 2]))
    sin_t = np.hypot(expected[:, 0], expected[:, 1])
    with np.errstate(divide="ignore"):
        spread = np.where(sin_t > 0.0, dz * np.abs(expected[:, 2]) / sin_t, 0.0)
    assert np.all(np.abs(got[:, :2] - expected[:, :2]) <= (4 * eps + spread)[:, None])


def test_reciprocity_gives_the_same_result_along_both_direction_paths_and_auto_decides_from_the_pairs() -> None:
    from bsdfcheck.cell_directions import kernel_backend
    from bsdfcheck.checks import reciprocity

    big = cell_directions.KERNEL_MIN_SAMPLES
    assert kernel_backend(big - 1, "auto") == "numpy" and kernel_backend(big, "auto") == "opencl"
    assert kernel_backend(10, "opencl") == "opencl" and kernel_backend(10**9, "numpy") == "numpy"
    mat = {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1}
    adapter = load_adapter("reference", mat)
    results = {}
    for mode in ("numpy", "opencl"):
        ctx = CheckContext(adapter, "reference", mat, "", IncidentDirection(60.0, 20.0), 200_000, 5, 0.01,
                           {"reciprocity_directions": mode})
        assert (reciprocity.PairSource(ctx, ctx.samples, ctx.seed).kernel is None) == (mode == "numpy")
        results[mode] = REGISTRY["reciprocity"].fn(ctx).to_dict()
    a, b = results["numpy"]["details"], results["opencl"]["details"]
    assert results["numpy"]["status"] == results["opencl"]["status"] == "passed"
    for key in ("pairs", "violators", "non_finite_pairs", "floored_pairs", "slack_pairs", "precision"):
        assert a[key] == b[key], key
    assert b["max_relative_error_unfloored"] == pytest.approx(a["max_relative_error_unfloored"], abs=1e-13)
    ctx = CheckContext(adapter, "reference", mat, "", IncidentDirection(60.0, 20.0), big, 5, 0.01, {})
    assert reciprocity.PairSource(ctx, big, 5).kernel is not None  # auto at 2^19 pairs: the kernel


def test_a_device_that_refuses_the_kernel_gets_numpys_stratified_directions(monkeypatch: pytest.MonkeyPatch) -> None:
    from bsdfcheck.checks import reciprocity
    from bsdfcheck.reference_impl import opencl_backend, program_cache
    from bsdfcheck.reference_impl.program_cache import KernelBuildError

    def refuse(cl, ctx, device, source, options):
        raise KernelBuildError("the OpenCL compiler of device 'x' refused the kernels: planted")

    monkeypatch.setattr(opencl_backend, "_file_programs", {})
    monkeypatch.setattr(program_cache, "build_program", refuse)
    mat = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
    ctx = CheckContext(load_adapter("reference", mat), "reference", mat, "", IncidentDirection(30.0, 0.0), 4000, 2,
                       0.01, {"reciprocity_directions": "opencl"})
    assert reciprocity.PairSource(ctx, 4000, 2).kernel is None
    assert REGISTRY["reciprocity"].fn(ctx).passed
