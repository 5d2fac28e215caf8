"""The coefficients of the float64 kernels' ``erfc_i`` (reference_impl/kernels/sampler_lanes.cl), refitted.

For ``a >= 0``, ``(1 + 2a) exp(a^2) erfc(a) = 1 + P(q)`` with ``q = (a - 2) / (a + 2)`` (the form of
Shepherd and Laframboise, Math. Comp. 36 (1981) 249-253; docs/math.md 8), a smooth function of ``q`` on
``[-1, 13/15]``, the image of ``a`` in ``[0, 28]``. ``P`` is fitted here by least squares at ``4 DEGREE``
Chebyshev nodes of that interval, in ``DIGITS``-digit arithmetic (mpmath), and rounded to doubles. Run
``python -m bsdfcheck.reference_impl.erfc_fit`` to print the kernel's Horner steps and the fit's error;
tests/reference_impl/test_kernel_math.py checks that the kernel's coefficients are these.
"""

from __future__ import annotations

from typing import Any

#: Degree of P: 25 gives |error| < 1e-16 over the interval (24: 7.8e-17 but 2.5 ulps of erfc at most, 20: 2e-14).
DEGREE = 25
#: Working precision of the fit (decimal digits).
DIGITS = 60


def _mpmath() -> Any:
    import mpmath  # imported where used: a test and fitting dependency only (the test extra)

    return mpmath


def _interval(mp: Any) -> tuple[Any, Any]:
    """The interval of q, exact in mpmath's working precision: a = 0 -> -1, a = 28 (from where erfc_i returns 0)
    -> 13/15."""
    return mp.mpf(-1), mp.mpf(13) / 15


def target(q: Any) -> Any:
    """``(1 + 2a) exp(a^2) erfc(a) - 1`` at ``a = 2 (1 + q) / (1 - q)``, in mpmath's working precision."""
    mp = _mpmath()
    a = 2 * (1 + q) / (1 - q)
    return (1 + 2 * a) * mp.exp(a * a) * mp.erfc(a) - 1


def fit_coefficients(degree: int = DEGREE, digits: int = DIGITS) -> list[float]:
    """``P``'s coefficients, constant first, rounded to the nearest doubles."""
    mp = _mpmath()
    with mp.workdps(digits):
        lo, hi = _interval(mp)
        m = 4 * degree
        nodes = [(lo + hi) / 2 + (hi - lo) / 2 * mp.cos(mp.pi * (k + mp.mpf(1) / 2) / m) for k in range(m)]
        a = mp.matrix([[x**j for j in range(degree + 1)] for x in nodes])
        b = mp.matrix([target(x) for x in nodes])
        c = mp.qr_solve(a, b)[0]
        return [float(c[j]) for j in range(degree + 1)]


def fit_error(coefficients: list[float], points: int = 2001, digits: int = DIGITS) -> float:
    """The largest ``|P(q) - target(q)|`` of the rounded coefficients, on ``points`` equally spaced ``q``."""
    mp = _mpmath()
    with mp.workdps(digits):
        lo, hi = _interval(mp)
        qs = (lo + (hi - lo) * k / (points - 1) for k in range(points))
        return float(max(abs(mp.polyval(coefficients, q, asc=True) - target(q)) for q in qs))


def horner_lines(coefficients: list[float]) -> list[str]:
    """The kernel's Horner steps for ``coefficients``, two per line, as in sampler_lanes.cl."""
    steps = [f"p = p * q + R({c!r});" for c in reversed(coefficients[:-1])]
    pairs = ["    " + " ".join(steps[i:i + 2]) for i in range(0, len(steps), 2)]
    return [f"    T p = R({coefficients[-1]!r});", *pairs]


if __name__ == "__main__":
    coeffs = fit_coefficients()
    print("\n".join(horner_lines(coeffs)))
    print(f"# degree {DEGREE}, largest |P - target| on q in [-1, 13/15]: {fit_error(coeffs):.3g}")
