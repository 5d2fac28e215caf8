"""The ``lib:`` adapter: a BSDF in a shared library that implements ``bsdfcheck.h``.

Spec: ``--adapter lib:path/to/libfoo.so``. The header is ``adapters/examples/bsdfcheck.h``
(ABI version :data:`ABI_VERSION`): ``bsdfcheck_abi_version``, ``bsdfcheck_init(material_json,
err, err_len)``, ``bsdfcheck_release``, ``bsdfcheck_last_error``, and the batched
``bsdfcheck_sample`` / ``bsdfcheck_eval`` / ``bsdfcheck_pdf`` on float64 arrays (n x 3 directions,
n x 2 random numbers). The library is loaded with :mod:`ctypes`; numpy arrays are passed by
pointer, without copies beyond making them contiguous float64.

Optional symbols (:data:`OPTIONAL`; docs/adapters.md, "C ABI") declare the protocol's extensions,
so a library that exports none of them behaves exactly as before (two random numbers, scalar
values, no delta components): ``bsdfcheck_sample_dimension(state)`` (2 or 3: ``u`` is n x 3, the
lobe-selection number first), ``bsdfcheck_channels(state)`` (C: ``f`` and ``weight`` are n x C),
``bsdfcheck_sample_delta`` (``bsdfcheck_sample`` plus an n-byte delta flag array),
``bsdfcheck_delta_probability``, ``bsdfcheck_delta_only``, ``bsdfcheck_transmits``,
``bsdfcheck_two_sided``, ``bsdfcheck_adjoint`` and ``bsdfcheck_ior``. The declarations become the
attributes the protocol names (``sample_dimension``, ``channels``, ``transmits``, ...), which
:class:`~bsdfcheck.adapters.protocol.CheckedAdapter` reads.

The library runs inside the harness's process: a crash in it takes the harness down. Use the
``exec:`` adapter (``docs/process-protocol.md``) when that isolation matters.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

ABI_VERSION = 1
REQUIRED = ("bsdfcheck_abi_version", "bsdfcheck_init", "bsdfcheck_release", "bsdfcheck_last_error",
            "bsdfcheck_eval", "bsdfcheck_pdf")
#: ``bsdfcheck_sample`` is required unless the library exports ``bsdfcheck_sample_delta``.
SAMPLE_SYMBOLS = ("bsdfcheck_sample", "bsdfcheck_sample_delta")
#: The optional symbols of the protocol extension (docs/adapters.md, "C ABI").
OPTIONAL = ("bsdfcheck_name", "bsdfcheck_sample_dimension", "bsdfcheck_channels", "bsdfcheck_sample_delta",
            "bsdfcheck_delta_probability", "bsdfcheck_delta_only", "bsdfcheck_transmits", "bsdfcheck_two_sided",
            "bsdfcheck_adjoint", "bsdfcheck_ior")
#: Flag symbols ``int f(const bsdfcheck_state *)`` -> the boolean attribute each declares.
FLAGS = {"bsdfcheck_delta_only": "delta_only", "bsdfcheck_transmits": "transmits",
         "bsdfcheck_two_sided": "two_sided", "bsdfcheck_adjoint": "adjoint"}
MAX_CHANNELS = 1024
_DP = ctypes.POINTER(ctypes.c_double)
_U8P = ctypes.POINTER(ctypes.c_uint8)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_DP)


class SharedLibraryAdapter:
    """Loads ``path`` with ctypes and calls its ``bsdfcheck.h`` entry points.

    Parameters
    ----------
    path : str
        The shared library (``.so``, ``.dylib`` or ``.dll``).
    material : dict
        Passed to ``bsdfcheck_init`` as JSON.

    Attributes
    ----------
    sample_dimension : int
        Random numbers per sample: 2, or what ``bsdfcheck_sample_dimension`` declares (2 or 3).
    channels : int
        Values per ``f`` and ``weight``: 1, or what ``bsdfcheck_channels`` declares.
    delta_only, transmits, two_sided, adjoint : bool
        Set only when the library exports the symbol (``bsdfcheck_delta_only``, ...).
    ior : tuple of float
        ``(ext_ior, int_ior)``, set only when ``bsdfcheck_ior`` declares them.
    delta_probability : callable
        ``delta_probability(wi) -> (N,)``, set only when the library exports it.
    """

    #: ``sample``, ``pdf`` and ``eval`` return new arrays on each call (np.empty, filled by the library), so the
    #: batch checks reduce a batch while the library works on the next (the call releases the GIL: ctypes.CDLL).
    fresh_outputs = True

    delta_only: bool
    transmits: bool
    two_sided: bool
    adjoint: bool
    ior: tuple[float, float]
    delta_probability: Callable[[np.ndarray], np.ndarray]

    def __init__(self, path: str, material: dict[str, Any]):
        if not path:
            raise BadInputError("adapter", "lib:", "lib:path/to/libfoo.so")
        p = Path(path).expanduser()
        if not p.is_file():
            raise BadInputError("adapter", f"lib:{path}", f"an existing shared library (no file at {p.resolve()})")
        self.path = str(p.resolve())
        try:
            lib = ctypes.CDLL(self.path)
        except OSError as exc:
            raise AdapterError(f"could not load shared library {self.path}: {exc}") from None
        missing = [s for s in REQUIRED if not hasattr(lib, s)]
        if not any(hasattr(lib, s) for s in SAMPLE_SYMBOLS):
            missing.append(" or ".join(SAMPLE_SYMBOLS))
        if missing:
            raise AdapterError(f"{self.path} does not implement bsdfcheck.h: missing {', '.join(missing)}")
        lib.bsdfcheck_abi_version.restype = ctypes.c_int
        lib.bsdfcheck_abi_version.argtypes = []
        version = lib.bsdfcheck_abi_version()
        if version != ABI_VERSION:
            raise AdapterError(f"{self.path} implements bsdfcheck ABI version {version}; bsdfcheck needs {ABI_VERSION}")
        lib.bsdfcheck_init.restype = ctypes.c_void_p
        lib.bsdfcheck_init.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t]
        lib.bsdfcheck_release.restype = None
        lib.bsdfcheck_release.argtypes = [ctypes.c_void_p]
        lib.bsdfcheck_last_error.restype = ctypes.c_char_p
        lib.bsdfcheck_last_error.argtypes = [ctypes.c_void_p]
        self._has_delta = hasattr(lib, "bsdfcheck_sample_delta")
        if self._has_delta:
            lib.bsdfcheck_sample_delta.restype = ctypes.c_int
            lib.bsdfcheck_sample_delta.argtypes = [ctypes.c_void_p, ctypes.c_int64, _DP, _DP, _DP, _DP, _DP, _U8P]
        else:
            lib.bsdfcheck_sample.restype = ctypes.c_int
            lib.bsdfcheck_sample.argtypes = [ctypes.c_void_p, ctypes.c_int64, _DP, _DP, _DP, _DP, _DP]
        for fn in (lib.bsdfcheck_eval, lib.bsdfcheck_pdf):
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_int64, _DP, _DP, _DP]
        self.name = os.path.basename(self.path)
        if hasattr(lib, "bsdfcheck_name"):
            lib.bsdfcheck_name.restype = ctypes.c_char_p
            lib.bsdfcheck_name.argtypes = []
            self.name = (lib.bsdfcheck_name() or b"").decode("utf-8", "replace") or self.name
        self.lib = lib
        err = ctypes.create_string_buffer(1024)
        try:
            text = json.dumps(dict(material), sort_keys=True, allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise BadInputError("material", dict(material), f"finite numbers and strings only ({exc})") from None
        state = lib.bsdfcheck_init(text, err, len(err))
        if not state:
            raise BadInputError("material", dict(material),
                                f"a material {self.name} accepts ({err.value.decode('utf-8', 'replace')})")
        self.state = ctypes.c_void_p(state)
        self._finalizer = weakref.finalize(self, lib.bsdfcheck_release, self.state)
        self.sample_dimension = 2
        self.channels = 1
        self._read_declarations()

    # --- the optional declarations ---------------------------------------------------
    def _int_query(self, symbol: str) -> int | None:
        """``int symbol(const bsdfcheck_state *)``, or None when the library does not export it."""
        if not hasattr(self.lib, symbol):
            return None
        fn = getattr(self.lib, symbol)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p]
        return int(fn(self.state))

    def _read_declarations(self) -> None:
        dim = self._int_query("bsdfcheck_sample_dimension")
        if dim is not None:
            if dim not in (2, 3):
                raise AdapterError(f"{self.name} ({self.path}): bsdfcheck_sample_dimension returned {dim}; "
                                   "allowed: 2 or 3")
            self.sample_dimension = dim
        channels = self._int_query("bsdfcheck_channels")
        if channels is not None:
            if not 1 <= channels <= MAX_CHANNELS:
                raise AdapterError(f"{self.name} ({self.path}): bsdfcheck_channels returned {channels}; "
                                   f"allowed: 1..{MAX_CHANNELS}")
            self.channels = channels
        for symbol, attr in FLAGS.items():
            flag = self._int_query(symbol)
            if flag is not None:
                setattr(self, attr, flag != 0)
        if hasattr(self.lib, "bsdfcheck_ior"):
            fn = self.lib.bsdfcheck_ior
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, _DP, _DP]
            ext, inner = ctypes.c_double(math.nan), ctypes.c_double(math.nan)
            if fn(self.state, ctypes.byref(ext), ctypes.byref(inner)) == 0:
                if not all(math.isfinite(v) and v > 0.0 for v in (ext.value, inner.value)):
                    raise AdapterError(f"{self.name} ({self.path}): bsdfcheck_ior declared ({ext.value}, "
                                       f"{inner.value}); allowed: finite and > 0")
                self.ior = (float(ext.value), float(inner.value))
        if hasattr(self.lib, "bsdfcheck_delta_probability"):
            fn = self.lib.bsdfcheck_delta_probability
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_int64, _DP, _DP]
            self.delta_probability = self._delta_probability

    # --- calls -------------------------------------------------------------------------
    def _check(self, rc: int, what: str) -> None:
        if rc != 0:
            msg = (self.lib.bsdfcheck_last_error(self.state) or b"").decode("utf-8", "replace")
            raise AdapterError(f"{self.name} ({self.path}): {what} returned {rc}: {msg}")

    @staticmethod
    def _in(a: np.ndarray, cols: int, n: int, what: str) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=np.float64)
        if a.shape != (n, cols):
            raise AdapterError(f"{what} has shape {a.shape}, expected {(n, cols)}")
        return a

    def _values(self, n: int) -> np.ndarray:
        """An output array for ``f`` or ``weight``: (n,) for one channel, else (n, C)."""
        return np.empty(n) if self.channels == 1 else np.empty((n, self.channels))

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """``bsdfcheck_sample`` on the batch: ``(wo, pdf, weight)``; with ``bsdfcheck_sample_delta``
        ``(wo, pdf, weight, delta)``, ``delta`` a bool array."""
        n = len(wi)
        wi = self._in(wi, 3, n, "wi")
        u = self._in(u, self.sample_dimension, n, "u")
        wo = np.empty((n, 3))
        pdf = np.empty(n)
        weight = self._values(n)
        if self._has_delta:
            delta = np.zeros(n, dtype=np.uint8)
            self._check(self.lib.bsdfcheck_sample_delta(self.state, n, _ptr(wi), _ptr(u), _ptr(wo), _ptr(pdf),
                                                        _ptr(weight), delta.ctypes.data_as(_U8P)),
                        "bsdfcheck_sample_delta")
            return wo, pdf, weight, delta != 0
        self._check(self.lib.bsdfcheck_sample(self.state, n, _ptr(wi), _ptr(u), _ptr(wo), _ptr(pdf), _ptr(weight)),
                    "bsdfcheck_sample")
        return wo, pdf, weight

    def _pair(self, fn, name: str, wi: np.ndarray, wo: np.ndarray, out: np.ndarray) -> np.ndarray:
        n = len(wi)
        wi = self._in(wi, 3, n, "wi")
        wo = self._in(wo, 3, n, "wo")
        self._check(fn(self.state, n, _ptr(wi), _ptr(wo), _ptr(out)), name)
        return out

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdfcheck_eval`` on the batch: ``(N,)``, or ``(N, C)`` for C declared channels."""
        return self._pair(self.lib.bsdfcheck_eval, "bsdfcheck_eval", wi, wo, self._values(len(wi)))

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdfcheck_pdf`` on the batch."""
        return self._pair(self.lib.bsdfcheck_pdf, "bsdfcheck_pdf", wi, wo, np.empty(len(wi)))

    def _delta_probability(self, wi: np.ndarray) -> np.ndarray:
        """``bsdfcheck_delta_probability`` on the batch (bound as :attr:`delta_probability`)."""
        n = len(wi)
        wi = self._in(wi, 3, n, "wi")
        out = np.empty(n)
        self._check(self.lib.bsdfcheck_delta_probability(self.state, n, _ptr(wi), _ptr(out)),
                    "bsdfcheck_delta_probability")
        return out
