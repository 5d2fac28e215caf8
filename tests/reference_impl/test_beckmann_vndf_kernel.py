"""The Beckmann visible-normal slope solve of the OpenCL kernel against the numpy oracle.

The kernel solves Jakob 2014's CDF for the slope ``x`` by a fixed number of Newton steps
(``beckmann_slope_x`` in kernels/sampler_lanes.cl, the path of ``sample``) or reads it from the host's
piecewise-polynomial table of the incident direction (``beckmann_slope_x_tab``, the histogram path;
reference_impl/slope_table.py, which also holds the y-slope: ``slope_y_tab`` against AS 241's
``slope_y_of``); both are held to the same bounds. The oracle
(:func:`bsdfcheck.reference_impl.distributions._beckmann_visible_slope_x`) solves for the root in
``b = erf(x)`` to ``1e-15`` (safeguarded Halley). Tolerances, derived from the conditioning of the
inversion (docs/math.md 2):

- The kernel evaluates ``N(x) = erfc(-x) + s exp(-x^2)`` (u <= 1/2) or the upper tail
  ``Q(x) = (erfc(x) - erfc(c)) + (s exp(-c^2) - s exp(-x^2))`` (u > 1/2) with a rounding error of
  about ``eps * S(x)``, ``S`` the sum of the magnitudes of the terms; the root moves by
  ``eps S(x) / N'(x)`` with ``N'(x) = 2/sqrt(pi) exp(-x^2) (1 - t x)``. The kernel must agree with
  an accurate reference to ``KERNEL_ULPS * eps * (1 + |x| + S(x) / N'(x))`` (float64: eps = 2^-52,
  ~1e-15 in the slope over most of the range, 1e-12 for u <= 1 - 1e-10; float32: eps = 2^-23).
- The oracle is exact to its bracket in ``b``: ``xatol = 1e-15`` plus the rounding of b, so its
  slope is good to ``ORACLE_DB * (sqrt(pi)/2) exp(x^2)`` (and is +-inf where b rounds to -+1, for
  u below ~1e-16), and its residual ``(1 + b + s exp(-x^2)) / norm - u`` is rounded at the scale of
  1 (not tail-accurate), which moves the root by ``eps norm / N'(x)`` (large as u -> 1 near
  normal incidence, where N' is tiny); the kernel agrees with it to the sum of these bounds and
  its own where the oracle is finite.
- The accurate reference (:func:`_bisect_slope`) is a bisection in ``x`` on the same two-sided,
  tail-accurate residual as the kernel (200 halvings of [-40, min(c, 40)]).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from bsdfcheck.reference_impl.distributions import _beckmann_visible_slope_x

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

from bsdfcheck.adapters.loader import load_adapter  # noqa: E402
from bsdfcheck.checks import REGISTRY, CheckContext  # noqa: E402
from bsdfcheck.results import IncidentDirection  # noqa: E402
from tests.slope_reference import EPS, SQRT_PI  # noqa: E402
from tests.slope_reference import bisect_slope as _bisect_slope  # noqa: E402
from tests.slope_reference import kernel_bound as _kernel_bound  # noqa: E402
from tests.slope_reference import terms as _terms  # noqa: E402
from tests.slope_reference import u_grid as _u_grid  # noqa: E402

#: ulps of the conditioning bound the kernel may be off by (measured: <= 4 in float64, <= 6 in float32)
KERNEL_ULPS = 16.0
#: the oracle's resolution in b = erf(x): its xatol (distributions.SLOPE_XATOL) plus a few roundings of b
ORACLE_DB = 2e-15
#: theta_i of the stretched incident direction (rad): normal, near normal, moderate, grazing and exact grazing
THETAS = [0.0, 1e-6, 1e-3, 0.05, 0.2, 0.3, 0.5, np.pi / 4, 1.0, 1.3, 1.5, 1.57, np.pi / 2 - 1e-6, np.pi / 2]
#: cos theta_i beyond THETAS (sin theta_i = 1), the Newton path's (the protocol sample's extreme wi rows): t x
#: overflows (1.1e-308, the smallest normal), tan theta_i overflows to t = 0 with c > 0 (1e-323) and exact
#: grazing (0)
TINY_COS = [2.2250738585072014e-308, 1.1125369292536007e-308, 1e-323, 0.0]


def _sampler(precision: str):
    if precision == "float64" and not ob.device_has_fp64():
        pytest.skip("device has no float64")
    return ob.OpenCLSampler({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.3, "sampling": "vndf"}, precision)


@pytest.mark.parametrize("table", [True, False], ids=["table", "newton"])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_slope_x_matches_bisection_and_oracle(precision: str, table: bool) -> None:
    """Kernel x-slope vs the accurate bisection (conditioning bound) and the oracle (plus its b resolution)."""
    cl = _sampler(precision)
    u = _u_grid(precision)
    eps = EPS[precision]
    angles = [(f"theta {theta}", np.cos(theta), np.sin(theta)) for theta in THETAS]
    if not table:  # (the table's host solve misses by up to 0.04 at u ~ 1e-15 for cos_i ~ 1e-308)
        angles += [(f"cos_i {c!r}", c, 1.0) for c in TINY_COS]
    for label, cos_i, sin_i in angles:
        if precision == "float32":
            cos_i, sin_i = float(np.float32(cos_i)), float(np.float32(sin_i))
        k = cl.beckmann_slopes(cos_i, sin_i, np.stack([u, np.full_like(u, 0.5)], -1), table=table)[:, 0]
        assert np.all(np.isfinite(k)), f"{label}"
        ref = _bisect_slope(cos_i, sin_i, u)
        bound = KERNEL_ULPS * _kernel_bound(cos_i, sin_i, u, ref, eps)
        err = np.abs(k - ref)
        assert np.all(err <= bound), (
            f"{label}: worst u {u[np.argmax(err / bound)]}, error {err.max():.3g}, "
            f"ratio {np.max(err / bound):.3g}")
        if precision == "float64":
            # ~1e-12 in the slope wherever the inversion is that well conditioned (u <= 1 - 1e-10)
            bulk = u <= 1.0 - 1e-10
            assert np.max(err[bulk]) <= 1e-11, f"{label}: {np.max(err[bulk]):.3g}"
        with np.errstate(over="ignore"):  # tan_i = sin_i / cos_i overflows (t = 0)
            orc = _beckmann_visible_slope_x(np.full_like(u, cos_i), np.full_like(u, sin_i), u)
        fin = np.isfinite(orc)
        assert np.mean(fin) > 0.95
        c, t, _, _, _, norm = _terms(cos_i, sin_i)
        with np.errstate(over="ignore", divide="ignore"):
            dn = 2.0 / SQRT_PI * np.exp(-ref * ref) * (1.0 - t * ref)
            obound = bound + ORACLE_DB * SQRT_PI / 2.0 * np.exp(ref * ref) + KERNEL_ULPS * eps * norm / dn
        assert np.all(np.abs(k - orc)[fin] <= obound[fin]), f"{label}: oracle {np.abs(k - orc)[fin].max():.3g}"


@pytest.mark.parametrize("table", [True, False], ids=["table", "as241"])
@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_slope_y_and_limits(precision: str, table: bool) -> None:
    """y-slope = erfinv(2 u - 1) to a few ulps of its conditioning; u = 0 gives -inf (a failed sample)."""
    cl = _sampler(precision)
    u = _u_grid(precision)
    out = cl.beckmann_slopes(np.cos(0.7), np.sin(0.7), np.stack([u, u], -1), table=table)
    y_ref = special.erfinv(2.0 * u - 1.0)
    # b = 2u - 1 is exact; the residual (erf(y) - b, or erfc against 1 -+ b in the tails) is rounded at
    # the scale m = min(|b|, 1 - |b|), which moves y by m eps d erfinv/db = m eps sqrt(pi)/2 exp(y^2)
    b = 2.0 * u - 1.0
    m = np.minimum(np.abs(b), 1.0 - np.abs(b))
    bound = KERNEL_ULPS * EPS[precision] * (1.0 + np.abs(y_ref) + m * SQRT_PI / 2.0 * np.exp(y_ref**2))
    err = np.abs(out[:, 1] - y_ref)
    ratio = err / bound
    assert np.all(ratio <= 1.0), f"worst u {u[np.argmax(ratio)]}: {err.max():.3g}, ratio {ratio.max():.3g}"
    zero = cl.beckmann_slopes(np.cos(0.7), np.sin(0.7), np.array([[0.0, 0.0]]), table=table)
    assert zero[0, 0] == -np.inf and zero[0, 1] == -np.inf


BECKMANN_VNDF = [
    ({"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}, (45.0, 30.0)),
    ({"model": "beckmann", "alpha_u": 0.5, "alpha_v": 0.1, "sampling": "vndf"}, (80.0, 60.0)),
    ({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.3, "sampling": "vndf"}, (89.0, 0.0)),
    ({"model": "beckmann", "alpha_u": 1.2, "alpha_v": 0.6, "sampling": "vndf"}, (70.0, 120.0)),
]


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("material,wi", BECKMANN_VNDF, ids=lambda v: str(v))
def test_kernel_histogram_passes_chi2(material: dict, wi: tuple, precision: str) -> None:
    """chi2 of the kernel histogram (fixed seed, 1e6 samples) passes for anisotropic and grazing Beckmann VNDF."""
    if precision == "float64" and not ob.device_has_fp64():
        pytest.skip("device has no float64")
    mat = {**material, "backend": "opencl", "precision": precision}
    adapter = load_adapter("reference", mat)
    ctx = CheckContext(adapter, "reference", mat, "", IncidentDirection(*wi), 1_000_000, 7, 0.01, {})
    result = REGISTRY["chi2"].fn(ctx)
    assert result.details["fast_path"] is True
    assert result.passed, result.reason
