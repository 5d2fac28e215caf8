"""The adapter protocol every BSDF under test speaks, and a wrapper that enforces it.

An adapter is a class constructed as ``Cls(material: dict)`` with three vectorized methods on
float64 numpy arrays in the local frame (z = normal, x = the ``alpha_u`` / ``exponent_u`` axis):

- ``sample(wi (N,3), u (N,2)) -> (wo (N,3), pdf (N,), weight (N,))`` with
  ``weight = f |cos_o| / pdf``; ``pdf == 0`` or ``weight == 0`` marks a failed sample;
- ``pdf(wi (N,3), wo (N,3)) -> (N,)``: solid-angle pdf of ``wo``;
- ``eval(wi (N,3), wo (N,3)) -> (N,)``: the BSDF value ``f`` without the cosine.

Optional fast paths an adapter may offer (the harness uses them when present):

- ``histogram(wi (3,), n, seed, domain) -> counts (n_cells + 1,)``: sample and bin in one go,
  the last entry counting failed samples.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from bsdfcheck.errors import AdapterError


def describe_exit(exc: BaseException, call: str) -> str:
    """How adapter code left ``call``: ``called sys.exit(0) in sample()``, ``raised in sample(): ValueError: ...``.

    Used for every call into adapter code (import, construction, each method): a ``SystemExit``
    or any other ``BaseException`` other than ``KeyboardInterrupt`` there is the adapter's error.
    """
    if isinstance(exc, SystemExit):
        return f"called sys.exit({exc.code!r}) in {call}"
    return f"raised in {call}: {type(exc).__name__}: {exc}"


@runtime_checkable
class BSDFAdapter(Protocol):
    """Structural type of an adapter (see the module docstring)."""

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...


def _as_array(value: Any, shape: tuple[int, ...], what: str, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"adapter '{name}': {what} is not a float array ({exc})") from None
    if arr.shape != shape:
        if arr.ndim == len(shape) + 1 and arr.shape[:-1] == shape and arr.shape[-1] == 1:
            arr = arr[..., 0]  # (N, 1) for (N,) is accepted
        else:
            raise AdapterError(f"adapter '{name}': {what} has shape {arr.shape}, expected {shape}")
    return arr


class CheckedAdapter:
    """Wraps an adapter: converts and validates shapes, turns exceptions into AdapterError.

    Non-finite *values* are passed through: they are findings about the BSDF, which the checks
    report (a NaN pdf fails a check), not protocol errors.
    """

    def __init__(self, inner: Any, name: str):
        self.inner = inner
        self.name = name
        for method in ("sample", "pdf", "eval"):
            if not callable(getattr(inner, method, None)):
                raise AdapterError(f"adapter '{name}' has no method '{method}' (see adapters/protocol.py)")

    def _call(self, method: str, *args):
        try:
            return getattr(self.inner, method)(*args)
        except (AdapterError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # noqa: BLE001 - any exit from the adapter (SystemExit too) is its error
            raise AdapterError(f"adapter '{self.name}' {describe_exit(exc, method + '()')}") from exc

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Call ``sample`` and validate the result."""
        n = len(wi)
        out = self._call("sample", wi, u)
        if not isinstance(out, (tuple, list)) or len(out) != 3:
            raise AdapterError(f"adapter '{self.name}': sample() must return (wo, pdf, weight)")
        wo = _as_array(out[0], (n, 3), "sample() wo", self.name)
        pdf = _as_array(out[1], (n,), "sample() pdf", self.name)
        weight = _as_array(out[2], (n,), "sample() weight", self.name)
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``pdf`` and validate the result."""
        return _as_array(self._call("pdf", wi, wo), (len(wi),), "pdf()", self.name)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``eval`` and validate the result."""
        return _as_array(self._call("eval", wi, wo), (len(wi),), "eval()", self.name)

    def has(self, method: str) -> bool:
        """Whether the wrapped adapter offers an optional fast path."""
        return callable(getattr(self.inner, method, None))

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Call the optional ``histogram`` fast path and validate its result."""
        out = self._call("histogram", wi, n, seed, domain)
        counts = np.asarray(out)
        if counts.shape != (domain.n_cells + 1,):
            raise AdapterError(f"adapter '{self.name}': histogram() has shape {counts.shape}")
        if int(counts.sum()) != n:
            raise AdapterError(f"adapter '{self.name}': histogram() counts sum to {int(counts.sum())}, expected {n}")
        return counts.astype(np.int64)
