"""The inline exp / expm1 / log / log1p(-u) / erfinv(2u - 1) / erfc of the OpenCL kernel (sampler_lanes.cl)
against numpy and scipy in float64, over the whole input range the kernel uses, tails included.

Bounds in ulps (eps = 2^-52 float64, 2^-23 float32) of the reference's magnitude; measured on pocl's
CPU device: exp, expm1, log, log1p(-u) <= 1.0 (float64) / 0.7 (float32); erfinv(2u - 1) <= 3.5
(float64, Wichura's AS 241) / 2.0 (float32, Giles 2010; relative to the float64 erfinv of the same
float32 input) (docs/math.md 8); erfc (float64, one polynomial: reference_impl/erfc_fit.py) <= ERFC_MP_ULPS of a
30-digit erfc (mpmath) over the range Lambda and the Beckmann VNDF slope solve use.
"""

from __future__ import annotations

import re

import mpmath
import numpy as np
import pytest
from scipy import special

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

EPS = {"float64": 2.0**-52, "float32": 2.0**-23}
ELEMENTARY_ULPS = 2.0
ERFINV_ULPS = {"float64": 6.0, "float32": 4.0}
#: erfc_i (float64: one polynomial, reference_impl/erfc_fit.py, with exp_i) in ulps of a 30-digit erfc (mpmath)
#: where the value is a normal number (measured 2.2 on the test's points, at x = 7.16; 2.4 on 1.6e5 random points of
#: [-6, 27] against 40 digits, where fdlibm's rationals before it gave 2.0)
ERFC_MP_ULPS = 3.0
#: its exp(-x^2) (float64: the exactly split x^2 through exp_i) in ulps of mpmath's: exp_i's ELEMENTARY_ULPS and
#: the roundings of 1 + el and of the product (measured 1.7, at x = 23.3)
EXP_SQ_ULPS = 3.0
#: the same on a dense grid against _erfc_ref, whose own error is up to 4.3 ulps (near x = 0.75, scipy's erfcx;
#: measured against mpmath), so this bound holds the kernel and the reference together (measured 4.1, at
#: x = 8.11); and the relative error against scipy.special.erfc itself, whose own error grows to ~260 ulps
#: (6e-14) in the far tail (Cephes' exp(-x*x) with x*x rounded; measured 5.7e-14)
ERFC_ULPS = 5.0
ERFC_SCIPY_RTOL = 1e-13
#: the domain where exp_i is accurate (EXP_LO, EXP_HI in sampler_lanes.cl)
EXP_RANGE = {"float64": (-708.0, 709.0), "float32": (-87.0, 88.0)}


def _sampler(precision: str):
    if precision == "float64" and not ob.device_has_fp64():
        pytest.skip("device has no float64")
    return ob.OpenCLSampler({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.3, "sampling": "vndf"}, precision)


def _in(precision: str, x: np.ndarray) -> np.ndarray:
    """x as the kernel sees it (rounded to the precision), back in float64."""
    return x.astype(np.float32).astype(np.float64) if precision == "float32" else x


def _ulps(got: np.ndarray, ref: np.ndarray, eps: float) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(got == ref, 0.0, np.abs(got - ref) / (eps * np.abs(ref)))


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_exp_and_expm1(precision: str) -> None:
    """exp_i within 2 ulps on [EXP_LO, EXP_HI] (0 below, inf above); expm1_neg_i within 2 ulps on [EXP_LO, 0]."""
    cl, eps = _sampler(precision), EPS[precision]
    lo, hi = EXP_RANGE[precision]
    x = _in(precision, np.concatenate([np.linspace(lo, hi, 200_001), -np.geomspace(1e-30, 1.0, 2001),
                                       np.geomspace(1e-30, 1.0, 2001), [0.0]]))
    out = cl.kernel_math(x)
    assert np.max(_ulps(out[:, 0], np.exp(x), eps)) <= ELEMENTARY_ULPS
    neg = x <= 0.0
    assert np.max(_ulps(out[neg, 1], np.expm1(x[neg]), eps)) <= ELEMENTARY_ULPS
    edge = cl.kernel_math(np.array([lo - 1.0, hi + 1.0, -np.inf, np.inf]))
    assert edge[0, 0] == 0.0 and edge[1, 0] == np.inf and edge[2, 0] == 0.0 and edge[3, 0] == np.inf
    assert edge[0, 1] == -1.0 and edge[2, 1] == -1.0


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_log(precision: str) -> None:
    """log_i within 2 ulps of |log x| over all positive numbers, subnormals and x near 1 included."""
    cl, eps = _sampler(precision), EPS[precision]
    tiny, big = (5e-324, 1e308) if precision == "float64" else (1.5e-45, 3e38)
    x = _in(precision, np.concatenate([np.geomspace(tiny, big, 400_001), np.linspace(0.5, 2.0, 200_001),
                                       1.0 + np.geomspace(eps, 1e-3, 1001), 1.0 - np.geomspace(eps, 1e-3, 1001)]))
    x = x[x > 0.0]
    out = cl.kernel_math(x)
    ref = np.log(x)
    err = np.where(ref == 0.0, np.abs(out[:, 2]), _ulps(out[:, 2], ref, eps))
    assert np.max(err) <= ELEMENTARY_ULPS, f"worst x {x[np.argmax(err)]}: {err.max():.3g} ulps"
    special_x = cl.kernel_math(np.array([0.0, np.inf, -1.0, np.nan]))[:, 2]
    assert special_x[0] == -np.inf and special_x[1] == np.inf and np.all(np.isnan(special_x[2:]))


def _lattice(precision: str) -> np.ndarray:
    bits = 53 if precision == "float64" else 24
    k = np.arange(1, bits + 1)
    u = np.concatenate([2.0**-k, np.linspace(0.0, 1.0, 200_001), 1.0 - 2.0**-k])
    return np.unique(np.round(u * 2.0**bits) / 2.0**bits)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_log1m_and_slope_y(precision: str) -> None:
    """On the generator's lattice, both tails down to 2^-53 (float 2^-24): log1p(-u) within 2 ulps;
    erfinv(2u - 1) within ERFINV_ULPS; u = 0 and 1 give -inf and inf; u = 1/2 gives 0."""
    cl, eps = _sampler(precision), EPS[precision]
    u = _lattice(precision)
    assert u[1] == EPS[precision] / 2.0 and u[-2] == 1.0 - EPS[precision] / 2.0  # both tails
    out = cl.kernel_math(u)
    inner = (u > 0.0) & (u < 1.0)
    with np.errstate(divide="ignore"):
        l1 = np.log1p(-u)
    assert np.max(_ulps(out[inner, 3], l1[inner], eps)) <= ELEMENTARY_ULPS
    assert out[u == 1.0, 3][0] == -np.inf and out[u == 0.0, 3][0] == 0.0
    y = special.erfinv(2.0 * u - 1.0)
    nz = inner & (y != 0.0)
    err = _ulps(out[nz, 4], y[nz], eps)
    assert np.max(err) <= ERFINV_ULPS[precision], f"worst u {u[nz][np.argmax(err)]}: {err.max():.3g} ulps"
    assert out[u == 0.0, 4][0] == -np.inf and out[u == 1.0, 4][0] == np.inf and out[u == 0.5, 4][0] == 0.0


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_log1m_on_the_lattice_is_the_log_of_one_minus_u(precision: str) -> None:
    """The histogram kernels take log1p(-u) of the generator's u as log(1 - u) (``log1m_u``): on the lattice
    1 - u is exact and log1m_i's correction is +0, so the two are the same bits (the counts with it are those
    without), both tails and u = 0, 1 included."""
    cl = _sampler(precision)
    u = _lattice(precision)
    dtype = np.float64 if precision == "float64" else np.float32
    w = (1.0 - u.astype(dtype)).astype(np.float64)
    assert np.array_equal(w + u, np.ones_like(u))  # 1 - u exact: the premise
    got = cl.kernel_math(u)[:, 3]
    via_log = cl.kernel_math(w)[:, 2]
    assert np.array_equal(got.view(np.uint64), via_log.view(np.uint64))


def _high_part(x: np.ndarray) -> np.ndarray:
    """x with its low 32 bits cleared: its square is exact, and x^2 = h^2 + (x - h)(x + h)."""
    return (x.view(np.uint64) & np.uint64(0xFFFFFFFF00000000)).view(np.float64)


def _erfc_ref(x: np.ndarray) -> np.ndarray:
    """erfc to within 4.3 ulps (measured against mpmath, the most near x = 0.75): scipy's erfc for x <= 1/2
    (values >= 0.47, from 1 - erf or its negative-side sum), else
    erfcx(x) exp(-x^2) with x^2 = h^2 + (x - h)(x + h), h = x with its low 32 bits cleared (h^2 exact)."""
    h = _high_part(x)
    with np.errstate(all="ignore"):
        tail = special.erfcx(x) * np.exp(-h * h) * np.exp(-(x - h) * (x + h))
    return np.where(x > 0.5, tail, special.erfc(x))


def test_erfc() -> None:
    """erfc_i (float64) within ERFC_ULPS of _erfc_ref and ERFC_SCIPY_RTOL of scipy.special.erfc on [-30, 30]
    (dense, both signs, the points where fdlibm's rationals met, tiny |x|: the range of Lambda's erfc(a)
    and (1 + Lambda) cos's erfc(-a)) where the value is a normal number; below, in [0, the value]; exact 0 from
    28 on, 2 below -6, 1 at 0, and 0 / 2 at +-inf."""
    cl, eps = _sampler("float64"), EPS["float64"]
    edges = np.array([0.25, 0.84375, 1.25, 2.857142857142857, 6.0, 26.5, 28.0])
    near = (edges[:, None] * (1.0 + np.array([-4, -1, 0, 1, 4])[None, :] * eps)).ravel()
    x = np.concatenate([np.linspace(-30.0, 30.0, 600_001), np.geomspace(1e-300, 30.0, 20_001), near])
    x = np.concatenate([x, -x])
    out = cl.kernel_math(x)[:, 5]
    ref = _erfc_ref(x)
    normal = ref > 2.2250738585072014e-308
    err = _ulps(out[normal], ref[normal], eps)
    assert np.max(err) <= ERFC_ULPS, f"worst x {x[normal][np.argmax(err)]}: {err.max():.3g} ulps"
    rel = np.abs(out[normal] / special.erfc(x[normal]) - 1.0)
    assert np.max(rel) <= ERFC_SCIPY_RTOL, f"against scipy: {rel.max():.3g}"
    assert np.all(out[~normal] >= 0.0) and np.all(out[~normal] <= ref[~normal] + 1e-300)
    edge = cl.kernel_math(np.array([0.0, 28.0, 40.0, -6.5, -40.0, np.inf, -np.inf]))[:, 5]
    assert list(edge) == [1.0, 0.0, 0.0, 2.0, 2.0, 0.0, 2.0]


def test_erfc_against_a_30_digit_erfc() -> None:
    """erfc_i (float64) within ERFC_MP_ULPS of mpmath's erfc at 30 digits, where the value is a normal number:
    random points of [-6, 26.5] (denser on [0, 3], where P's q changes fastest), tiny |x|, and q = -1, 0."""
    cl, eps = _sampler("float64"), EPS["float64"]
    rng = np.random.default_rng(20261217)
    x = np.concatenate([rng.uniform(-6.0, 26.5, 30_000), rng.uniform(0.0, 3.0, 10_000),
                        np.geomspace(1e-300, 1.0, 301), -np.geomspace(1e-300, 1.0, 301), [0.0, 2.0, 6.0, -2.0]])
    with mpmath.workdps(30):
        ref = np.array([float(mpmath.erfc(mpmath.mpf(float(v)))) for v in x])
        ref_e = np.array([float(mpmath.exp(-mpmath.mpf(float(v)) ** 2)) for v in x])
    out = cl.kernel_math(x)
    normal = ref > 2.2250738585072014e-308
    err = _ulps(out[normal, 5], ref[normal], eps)
    assert np.max(err) <= ERFC_MP_ULPS, f"worst x {x[normal][np.argmax(err)]}: {err.max():.3g} ulps"
    normal_e = ref_e > 2.2250738585072014e-308
    err_e = _ulps(out[normal_e, 6], ref_e[normal_e], eps)
    assert np.max(err_e) <= EXP_SQ_ULPS, f"exp(-x^2): worst x {x[normal_e][np.argmax(err_e)]}: {err_e.max():.3g} ulps"


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_erfc_exp_gives_exp_of_minus_x_squared(precision: str) -> None:
    """erfc_exp_i's second value: exp(-x^2) with x^2 split exactly in float64, within EXP_SQ_ULPS (and the
    reference's 1.5) where x^2 <= 708, exp_i's range, in [0, the value] beyond, 0 from |x| = 28 on (where the
    split would give inf - inf) and at +-inf, NaN for NaN; exp_i(-x * x) itself in float32 (the bits callers
    took before)."""
    cl, eps = _sampler(precision), EPS[precision]
    x = _in(precision, np.concatenate([np.linspace(-30.0, 30.0, 60_001), np.geomspace(1e-30, 30.0, 2001)]))
    out = cl.kernel_math(x)
    if precision == "float32":
        x32 = x.astype(np.float32)
        same = cl.kernel_math((-(x32 * x32)).astype(np.float64))[:, 0]
        assert np.array_equal(out[:, 6], same)
        return
    h = _high_part(x)
    ref = np.exp(-h * h) * np.exp(-(x - h) * (x + h))  # h^2 exact: two exps and a product, within 1.5 ulps
    inside = x * x <= -EXP_RANGE["float64"][0]  # exp_i's range: 0 below (true values < 3.3e-308)
    assert np.max(_ulps(out[inside, 6], ref[inside], eps)) <= EXP_SQ_ULPS + 1.5
    assert np.all((out[~inside, 6] >= 0.0) & (out[~inside, 6] <= ref[~inside] + 1e-300))
    assert np.all(out[np.abs(x) >= 28.0, 6] == 0.0)
    edge = cl.kernel_math(np.array([np.inf, -np.inf, np.nan, 0.0]))[:, 6]
    assert edge[0] == 0.0 and edge[1] == 0.0 and np.isnan(edge[2]) and edge[3] == 1.0


def test_erfc_coefficients_are_the_fit() -> None:
    """The Horner steps of erfc_i in sampler_lanes.cl are reference_impl/erfc_fit.py's coefficients, as it
    prints them: the kernel's polynomial is the documented fit, refitted here."""
    from bsdfcheck.reference_impl import erfc_fit

    src = (ob.KERNEL_PATH.with_name("sampler_lanes.cl")).read_text()
    body = src[src.index("INLINE OVL T erfc_exp_i(T x, T *ex)"):]
    body = body[body.index("    T p = R("):body.index("    T zt =")]
    assert body.rstrip("\n").splitlines() == erfc_fit.horner_lines(erfc_fit.fit_coefficients())
    found = [float(v) for v in re.findall(r"R\(([^)]+)\)", body)]
    assert len(found) == erfc_fit.DEGREE + 1
    assert erfc_fit.fit_error(found[::-1], points=401) < 1e-16
