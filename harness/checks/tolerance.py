"""Precision-aware tolerances shared by weight, reciprocity, diff and stability (docs/checks.md).

A value comparison fails when ``|a - b| > rtol |b| + abs_floor (+ slack)``. The absolute floor is
tied to the lobe's peak value and to float32: ``abs_floor = max(floor_rel * peak, FLOAT32_TINY)``
with ``floor_rel = FLOAT32_EPS`` (2^-23) by default. A value below ``eps32`` times the lobe's peak
is below the resolution of any float32 quantity of the lobe's scale (adding it to the peak does
not change the peak), and a value below the smallest normal float32 (2^-126 = 1.18e-38; the
denormal range reaches 2^-149 = 1.4e-45) has no relative precision at all: there, ``9e-42``
against ``0`` is float32 underflow, not a defect (IEEE 754-2008, section 3.4 for the formats).

The floor is the same for every adapter: a float64 renderer is not held to differences that a
float32 renderer of the same lobe could not even represent. The adapter's own precision
(:func:`adapter_precision`) scales what depends on it: the conditioning slack of ``weight`` and
the jump threshold of ``stability``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

FLOAT32_EPS = float(np.finfo(np.float32).eps)  # 2^-23 = 1.19e-7
FLOAT32_TINY = float(np.finfo(np.float32).tiny)  # 2^-126 = 1.18e-38, the smallest normal float32
FLOAT32_DENORM_MIN = float(np.float32(2.0) ** -149)  # 1.4e-45, the smallest denormal float32
FLOAT64_TINY = float(np.finfo(np.float64).tiny)  # 2^-1022 = 2.2250738585072014e-308
DEFAULT_FLOOR_REL = FLOAT32_EPS
EPS = {"float32": FLOAT32_EPS, "float64": float(np.finfo(np.float64).eps)}
PRECISIONS = ("float32", "float64")


def abs_floor(peak: float, floor_rel: float = DEFAULT_FLOOR_REL) -> float:
    """``max(floor_rel * peak, FLOAT32_TINY)``: the absolute floor for values of a lobe whose peak is ``peak``."""
    peak = float(peak) if np.isfinite(peak) else 0.0
    return max(floor_rel * abs(peak), FLOAT32_TINY)


def finite_peak(*arrays: np.ndarray) -> float:
    """The largest finite magnitude in ``arrays`` (0 if there is none)."""
    best = 0.0
    for a in arrays:
        a = np.abs(np.asarray(a, dtype=np.float64))
        if a.size:  # the max over the finite entries, without gathering them (max is exact: the same value)
            best = max(best, float(np.max(a, where=np.isfinite(a), initial=0.0)))
    return best


def floored_relative_error(a: np.ndarray, b: np.ndarray, atol, slack=0.0) -> np.ndarray:
    """``max(|a - b| - atol - slack, 0) / |b|``: the relative error beyond the floor.

    It exceeds ``rtol`` exactly when ``|a - b| > rtol |b| + atol + slack``. 0 where ``a == b`` or
    the difference is within the floor; inf where either value is not finite, or ``b`` is 0 and
    the difference is beyond the floor.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        excess = np.abs(a - b) - atol - slack
        e = np.where(excess > 0.0, excess / np.maximum(np.abs(b), 1e-300), 0.0)
    e = np.where(a == b, 0.0, e)
    return np.where(np.isfinite(a) & np.isfinite(b), e, np.inf)


def relative_errors(a: np.ndarray, b: np.ndarray, atol) -> tuple[np.ndarray, np.ndarray]:
    """``(floored_relative_error(a, b, atol), weight.relative_error(a, b))`` from one pass over the pair.

    The shared parts (``|a - b|``, ``max(|b|, 1e-300)``, ``a == b``, finiteness) are computed once
    and each result is written in place; every element is the same operation on the same operands
    as in the two functions, so the same values (tests/checks/test_tolerances.py).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        diff = np.abs(a - b)
        denom = np.maximum(np.abs(b), 1e-300)
        raw = diff / denom
        excess = np.subtract(diff, atol, out=diff)
        pos = excess > 0.0
        floored = np.zeros_like(raw)
        np.divide(excess, denom, out=floored, where=pos)
    same = a == b
    bad = ~(np.isfinite(a) & np.isfinite(b))
    for e in (floored, raw):
        np.copyto(e, 0.0, where=same)
        np.copyto(e, np.inf, where=bad)
    return floored, raw


def rounding_slack(fn: Callable[[np.ndarray, np.ndarray], np.ndarray], a: np.ndarray, b: np.ndarray,
                   value: np.ndarray, rel_step: float) -> np.ndarray:
    """``sum_k |fn(a, b with component k scaled by 1 + rel_step) - value|`` over the six components of both arguments.

    The linearized bound on how much ``fn(a, b) = value`` moves when every input component is
    rounded by up to ``rel_step`` relative (docs/math.md 10, "Float32 rounding in reciprocity"):
    the backward error of a float32 evaluation, measured on the adapter itself, so that it grows
    wherever the adapter's value is ill-conditioned (``1 - F`` near the critical angle, the half
    vector of almost opposite directions) and steps across a discontinuity within rounding
    (total internal reflection, a microfacet's horizon) count in full. A perturbed value that is
    not finite adds nothing (a NaN is the check's to report, not to excuse).
    """
    value = np.asarray(value, dtype=np.float64)
    slack = np.zeros_like(value)
    for arg in (0, 1):
        for k in range(3):
            x = (a if arg == 0 else b).copy()
            x[:, k] *= 1.0 + rel_step
            with np.errstate(invalid="ignore", over="ignore"):
                d = np.abs(np.asarray(fn(x, b) if arg == 0 else fn(a, x), dtype=np.float64) - value)
            slack = slack + np.where(np.isfinite(d), d, 0.0)
    return slack


def declared_precision(adapter) -> tuple[str, str] | None:
    """The precision an adapter declares (``precision``, else ``input_precision``), with its source."""
    inner = getattr(adapter, "inner", adapter)
    for attr in ("precision", "input_precision"):
        value = getattr(inner, attr, None)
        if isinstance(value, str) and value.lower() in PRECISIONS:
            return value.lower(), f"declared ({attr})"
    return None


#: How many leading values :func:`measured_precision` tests before the rest of an array.
PRECISION_PREFIX = 4096


def measured_precision(*arrays: np.ndarray) -> str:
    """``float32`` when every finite non-zero value returned is a float32 number, else ``float64``.

    A float64 computation returns values that float32 cannot represent almost always; a float32
    one (converted to float64 by the protocol wrapper) never does.
    """
    seen = False
    for a in arrays:
        flat = np.asarray(a, dtype=np.float64).ravel()
        # The leading values first: a float64 adapter's answer is almost always there (the rest unread).
        for v in (flat[:PRECISION_PREFIX], flat[PRECISION_PREFIX:]):
            found = has_float64_value(v)
            if found:
                return "float64"
            seen = seen or found is not None
    return "float32" if seen else "float64"


def has_float64_value(values: np.ndarray) -> bool | None:
    """Whether a finite non-zero value of the float64 array ``values`` (below float32's largest) is not a
    float32 number; ``None`` when it has no such value."""
    v = values[np.isfinite(values) & (values != 0.0) & (np.abs(values) < 3.0e38)]
    if not v.size:
        return None
    with np.errstate(over="ignore", under="ignore"):
        return bool(np.any(v.astype(np.float32).astype(np.float64) != v))


def adapter_precision(adapter, *arrays: np.ndarray) -> tuple[str, str]:
    """``(precision, source)``: declared by the adapter, else measured from the values it returned."""
    declared = declared_precision(adapter)
    if declared is not None:
        return declared
    return measured_precision(*arrays), "measured (are the returned values float32 numbers?)"
