"""The host's x-slope table of the Beckmann VNDF kernel (reference_impl/slope_table.py; docs/math.md 8).

The table is held to the bound the kernel test states (tests/reference_impl/test_beckmann_vndf_kernel.py):
the accurate bisection (tests/slope_reference.py) to ``TABLE_ULPS * eps (1 + |x| + S(x) / N'(x))``,
``eps`` of the kernel's precision, at every stretched incident angle from normal incidence to exact
grazing and at ``u`` down to the generator's resolution at both ends and through the bulk (``u`` near
1/2 at normal incidence is where too few Newton steps once failed). Evaluated in numpy with the
kernel's index, local coordinate and Horner order (``slope_table.evaluate``); the kernel's own
evaluation is compared with it below, and held to the same bounds through ``beckmann_slopes`` in the
kernel test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from bsdfcheck.reference_impl import slope_table as st
from tests.slope_reference import EPS, bisect_slope, kernel_bound, u_grid

#: ulps of the conditioning bound the table may be off by (measured: 2.2 in float64, 0.7 in float32)
TABLE_ULPS = 4.0
#: theta_i (rad): exact normal incidence, near normal, moderate, near grazing and exact grazing
THETAS = [0.0, 1e-9, 1e-6, 1e-4, 0.01, 0.05, 0.2, 0.3, 0.5, np.pi / 4, 1.0, 1.3, 1.5, 1.57,
          np.pi / 2 - 1e-4, np.pi / 2 - 1e-6, np.pi / 2 - 1e-9, np.pi / 2]


def _angles(theta: float, precision: str) -> tuple[float, float]:
    cos_i, sin_i = float(np.cos(theta)), float(np.sin(theta))
    if precision == "float32":
        cos_i, sin_i = float(np.float32(cos_i)), float(np.float32(sin_i))
    return cos_i, sin_i


def _dense_u(precision: str) -> np.ndarray:
    """u_grid plus every interval's start and a dense sweep around 1/2 and at both ends."""
    bits = 53 if precision == "float64" else 24
    start, width = st.interval_starts(precision)
    v = np.concatenate([start, start + 0.5 * width, start + width * (1.0 - 2.0**-10)])
    lattice = 2.0**-bits
    near_half = 0.5 + lattice * np.arange(-200, 201) * (2.0**bits / 2.0**20)
    u = np.concatenate([u_grid(precision), v, 1.0 - v, near_half, [lattice, 0.5, 1.0 - lattice]])
    u = np.round(u / lattice) * lattice
    return np.unique(u[(u > 0.0) & (u < 1.0)])


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_table_matches_bisection(precision: str) -> None:
    """Every angle, both tails to 2^-53 (float32: 2^-24) and the bulk: within TABLE_ULPS of the bound."""
    u = _dense_u(precision)
    eps = EPS[precision]
    for theta in THETAS:
        cos_i, sin_i = _angles(theta, precision)
        x = st.evaluate(st.slope_table(cos_i, sin_i, precision), u, precision)
        assert np.all(np.isfinite(x)), f"theta {theta}"
        ref = bisect_slope(cos_i, sin_i, u)
        ratio = np.abs(x - ref) / (TABLE_ULPS * kernel_bound(cos_i, sin_i, u, ref, eps))
        worst = int(np.argmax(ratio))
        assert ratio[worst] <= 1.0, f"theta {theta}: u {u[worst]!r}, x {x[worst]!r} vs {ref[worst]!r}"


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_y_rows_match_erfinv(precision: str) -> None:
    """The y-slope rows: erfinv(2 u - 1) at both tails and through u = 1/2, within TABLE_ULPS of the
    kernel test's bound (the residual rounded at m = min(|b|, 1 - |b|), b = 2 u - 1 exact)."""
    u = _dense_u(precision)
    y = st.evaluate(st.slope_table(0.6, 0.8, precision), u, precision, "y")
    ref = special.erfinv(2.0 * u - 1.0)
    b = 2.0 * u - 1.0
    m = np.minimum(np.abs(b), 1.0 - np.abs(b))
    bound = TABLE_ULPS * EPS[precision] * (1.0 + np.abs(ref) + m * np.sqrt(np.pi) / 2.0 * np.exp(ref**2))
    ratio = np.abs(y - ref) / bound
    assert np.all(ratio <= 1.0), f"u {u[np.argmax(ratio)]!r}: ratio {ratio.max():.3g}"
    assert np.all(np.diff(y) >= -8.0 * EPS[precision] * (1.0 + np.abs(y[1:])))
    # odd about u = 1/2 exactly (the upper side is the mirror of the lower), -inf at u = 0
    lattice = 2.0 ** -(53 if precision == "float64" else 24)
    inner = u[(u >= 0.5 + lattice) & (u < 1.0)]
    mirror = st.evaluate(st.slope_table(0.6, 0.8, precision), 1.0 - inner, precision, "y")
    assert np.array_equal(st.evaluate(st.slope_table(0.6, 0.8, precision), inner, precision, "y"), -mirror)
    assert st.evaluate(st.slope_table(0.6, 0.8, precision), np.array([0.0]), precision, "y")[0] == -np.inf


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_table_ends_and_order(precision: str) -> None:
    """u = 0 is -inf; the smallest and largest u of the generator are finite, below resp. at most c;
    both sides meet at u = 1/2 and the table is increasing in u, to rounding."""
    bits = 53 if precision == "float64" else 24
    lattice = 2.0**-bits
    eps = EPS[precision]
    for theta in THETAS:
        cos_i, sin_i = _angles(theta, precision)
        table = st.slope_table(cos_i, sin_i, precision)
        assert table.shape == (3 * st.n_intervals(precision), st.LAYOUT[precision][2])
        c = st.cdf_terms(cos_i, sin_i)[0]
        lo, half, below_half, hi = st.evaluate(table, np.array([lattice, 0.5, 0.5 - lattice, 1.0 - lattice]), precision)
        assert st.evaluate(table, np.array([0.0]), precision)[0] == -np.inf
        assert np.isfinite(lo) and np.isfinite(hi) and lo < half < hi <= c * (1.0 + 4.0 * eps) + 4.0 * eps
        # x(1/2) from the upper side's last interval (v = 1/2 - lattice) and from the lower side's (v = 1/2): in
        # order to the rounding of the two sides' fits, the tolerance of the order below (their LAPACK and BLAS
        # round by the machine: 4e-16 out of order at theta 0, where x(1/2) = 0, with an AVX2 CPU's OpenBLAS)
        above_half = st.evaluate(table, np.array([0.5 + lattice]), precision)[0]
        tol = 8.0 * eps * (1.0 + abs(half))
        assert below_half <= half + tol and half <= above_half + tol
        u = _dense_u(precision)
        x = st.evaluate(table, u, precision)
        steps = np.diff(x)
        assert np.all(steps >= -8.0 * eps * (1.0 + np.abs(x[1:]))), f"theta {theta}: {steps.min():.3g}"


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_kernel_reads_table_as_numpy(precision: str) -> None:
    """The kernel's table path (slope_kernel, both slopes) is slope_table.evaluate to a few ulps (FMA contraction)."""
    ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
    if not ob.opencl_available():
        pytest.skip("no OpenCL device")
    if precision == "float64" and not ob.device_has_fp64():
        pytest.skip("device has no float64")
    cl = ob.OpenCLSampler({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.3, "sampling": "vndf"}, precision)
    u = _dense_u(precision)
    eps = EPS[precision]
    for theta in (0.0, 1e-6, 0.7, 1.5, np.pi / 2):
        cos_i, sin_i = _angles(theta, precision)
        k = cl.beckmann_slopes(cos_i, sin_i, np.stack([u, u], -1))
        table = st.slope_table(cos_i, sin_i, precision)
        for col, slope in ((0, "x"), (1, "y")):
            x = st.evaluate(table, u, precision, slope)
            err = np.abs(k[:, col] - x)
            assert np.all(err <= 4.0 * eps * (1.0 + np.abs(x))), f"theta {theta} {slope}: {err.max():.3g}"


def test_stretched_angles_match_the_kernel_direction() -> None:
    """The host builds the table for wi stretched as the kernel stretches it (stretch_wi)."""
    ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
    if not ob.opencl_available():
        pytest.skip("no OpenCL device")
    cl = ob.OpenCLSampler({"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}, "float64")
    wi = np.array([0.3, -0.4, np.sqrt(1.0 - 0.25)])
    cos_i, sin_i = cl.stretched_angles(wi)
    ws = np.array([0.2 * wi[0], 0.05 * wi[1], wi[2]])
    ws /= np.linalg.norm(ws)
    assert cos_i == pytest.approx(ws[2], rel=1e-15) and sin_i == pytest.approx(np.hypot(ws[0], ws[1]), rel=1e-15)
