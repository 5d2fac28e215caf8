"""SciPy's modules, imported without the numpy tooling they touch but never run.

SciPy's array-API layer (``scipy._lib.array_api_compat.numpy``, loaded by ``scipy.special``,
``scipy.stats`` and ``scipy.optimize``) copies numpy's namespace with ``hasattr`` over
``dir(numpy)``. That touches numpy's lazily imported submodules, so the first SciPy import of a
process also imports ``numpy.f2py`` (the Fortran wrapper generator, whose regular expressions alone
take ~75 ms) and ``numpy.testing``: about half of ``scipy.special``'s import (upstream behaviour,
docs/benchmarks.md "Start-up of a chi2 run").

:func:`load_scipy` registers those two as :class:`importlib.util.LazyLoader` modules first: each
is found (its spec, so a missing one is left alone) but executed only on its first attribute
access. Code that uses them gets the real module then, unchanged; a process that never does skips
them. ``numpy.ma`` is left as numpy loads it (``scipy.stats`` uses it, and a lazy module is not
thread-safe on Python 3.11 at its first access). A process that already imported them (a test
session) keeps them as they are.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
from types import ModuleType

#: numpy's submodules that SciPy's import touches and no run uses: numpy's build and test tooling.
DEFERRED_NUMPY = ("f2py", "testing")

_lock = threading.Lock()


def defer_numpy_tooling() -> None:
    """Register :data:`DEFERRED_NUMPY` as lazily executed modules, unless numpy already has them.

    Imports numpy. Each module is put in ``sys.modules`` and set on ``numpy`` as the import system
    does for a loaded submodule (numpy's own ``__getattr__`` imports it by name and reads it back
    from the package).
    """
    import numpy

    with _lock:
        for name in DEFERRED_NUMPY:
            full = f"numpy.{name}"
            if full in sys.modules or name in vars(numpy):
                continue
            spec = importlib.util.find_spec(full)
            if spec is None or spec.loader is None:
                continue
            spec.loader = importlib.util.LazyLoader(spec.loader)
            module = importlib.util.module_from_spec(spec)
            sys.modules[full] = module
            spec.loader.exec_module(module)  # LazyLoader: only arms the load on first attribute access
            setattr(numpy, name, module)


def load_scipy(name: str) -> ModuleType:
    """``scipy.NAME`` (e.g. ``"special"``, ``"stats"``), imported after :func:`defer_numpy_tooling`.

    A module already imported is returned as it is: the formulas that call this (a Beckmann Lambda, a
    p-value) run many times a check, and the deferral matters only before SciPy's first import."""
    loaded = sys.modules.get(f"scipy.{name}")
    if loaded is not None:
        return loaded
    defer_numpy_tooling()
    return importlib.import_module(f"scipy.{name}")
