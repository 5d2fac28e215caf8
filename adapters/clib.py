"""The ``lib:`` adapter: a BSDF in a shared library that implements ``bsdfcheck.h``.

Spec: ``--adapter lib:path/to/libfoo.so``. The header is ``adapters/examples/bsdfcheck.h``
(ABI version :data:`ABI_VERSION`): ``bsdfcheck_abi_version``, ``bsdfcheck_init(material_json,
err, err_len)``, ``bsdfcheck_release``, ``bsdfcheck_last_error``, and the batched
``bsdfcheck_sample`` / ``bsdfcheck_eval`` / ``bsdfcheck_pdf`` on float64 arrays (n x 3 directions,
n x 2 random numbers). The library is loaded with :mod:`ctypes`; numpy arrays are passed by
pointer, without copies beyond making them contiguous float64.

The library runs inside the harness's process: a crash in it takes the harness down. Use the
``exec:`` adapter (``docs/process-protocol.md``) when that isolation matters.
"""

from __future__ import annotations

import ctypes
import json
import os
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

ABI_VERSION = 1
REQUIRED = ("bsdfcheck_abi_version", "bsdfcheck_init", "bsdfcheck_release", "bsdfcheck_last_error",
            "bsdfcheck_sample", "bsdfcheck_eval", "bsdfcheck_pdf")
_DP = ctypes.POINTER(ctypes.c_double)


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
    """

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

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``bsdfcheck_sample`` on the batch."""
        n = len(wi)
        wi = self._in(wi, 3, n, "wi")
        u = self._in(u, 2, n, "u")
        wo = np.empty((n, 3))
        pdf = np.empty(n)
        weight = np.empty(n)
        self._check(self.lib.bsdfcheck_sample(self.state, n, _ptr(wi), _ptr(u), _ptr(wo), _ptr(pdf), _ptr(weight)),
                    "bsdfcheck_sample")
        return wo, pdf, weight

    def _pair(self, fn, name: str, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        n = len(wi)
        wi = self._in(wi, 3, n, "wi")
        wo = self._in(wo, 3, n, "wo")
        out = np.empty(n)
        self._check(fn(self.state, n, _ptr(wi), _ptr(wo), _ptr(out)), name)
        return out

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdfcheck_eval`` on the batch."""
        return self._pair(self.lib.bsdfcheck_eval, "bsdfcheck_eval", wi, wo)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdfcheck_pdf`` on the batch."""
        return self._pair(self.lib.bsdfcheck_pdf, "bsdfcheck_pdf", wi, wo)
