"""Thread limits of worker processes: no oversubscription when ``--jobs N`` runs N workers.

pocl's CPU device starts one thread per core for every kernel launch, and OpenBLAS (numpy, scipy)
one per core for every BLAS call; N workers each doing so put ``N x cores`` busy threads on the
cores. Each worker therefore gets ``cores // N`` threads of each kind (at least one). The limits
must be in a worker's environment before it loads those libraries: OpenBLAS reads them when it is
loaded, pocl when the first OpenCL call initializes the platform.

This module imports nothing heavy on purpose: :func:`init_worker` is the process pool's
initializer, and unpickling it in a freshly spawned worker imports only this module, so the
limits are set before numpy or pyopencl load there. A worker forked from the pool's fork server
(:func:`init_forked_worker`) has numpy and pyopencl imported already, but pocl reads its limits
only when the worker first opens the OpenCL platform, after the initializer. A library that the spawn bootstrap already
loaded (a parent ``__main__`` that imports numpy at its top is re-imported in the child) is
limited at run time where it has an entry point for it (OpenBLAS's ``*_set_num_threads``).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Mapping
from typing import Any

#: The variables :func:`thread_limits` sets: pocl (``POCL_MAX_PTHREAD_COUNT``; pocl >= 4 reads
#: ``POCL_CPU_MAX_CU_NUM``), OpenMP, OpenBLAS, MKL, numexpr-style ``*_NUM_THREADS`` readers.
THREAD_VARS = ("POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_NUM", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "MKL_NUM_THREADS")


def threads_per_worker(cpus: int, workers: int) -> int:
    """``cpus // workers``, at least 1: the threads each of ``workers`` processes may use."""
    return max(1, int(cpus) // max(1, int(workers)))


def thread_limits(threads: int, environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The thread variables for a worker limited to ``threads`` threads.

    A variable already set in ``environ`` (default ``os.environ``: the user's own choice) is kept
    as it is and left out of the result.
    """
    env = os.environ if environ is None else environ
    return {k: str(max(1, int(threads))) for k in THREAD_VARS if k not in env}


def init_worker(limits: Mapping[str, str], then: str | None = None, *args: Any) -> None:
    """Process-pool initializer: set ``limits`` in this worker's environment, then call ``then``.

    ``then`` is named ``"module:function"`` rather than passed as a function, so that unpickling
    this initializer does not import ``then``'s module (and numpy with it) before the limits are
    set. ``args`` go to ``then``.
    """
    os.environ.update(limits)
    blas = limits.get("OPENBLAS_NUM_THREADS")
    if blas is not None and "numpy" in sys.modules:  # loaded before us: limit it at run time
        set_blas_threads(int(blas))
    if then is not None:
        module, _, name = then.partition(":")
        getattr(importlib.import_module(module), name)(*args)


def init_forked_worker(environ: Mapping[str, str], limits: Mapping[str, str], then: str | None = None,
                       *args: Any) -> None:
    """Process-pool initializer of a worker forked from a fork server: set ``environ`` (the
    parent's environment when it made the pool) over this process's one, then :func:`init_worker`
    (``limits``, ``then``, ``args``).

    The server's environment dates from when it was started, plus what its imports set there
    (pyopencl sets ``PYOPENCL_HOME``, which its OpenCL loader needs): those are kept, and every
    variable the parent has now wins. The server has numpy loaded already, so :func:`init_worker`
    limits its OpenBLAS at run time.
    """
    os.environ.update(environ)
    init_worker(limits, then, *args)


def _openblas_libs() -> list[str]:
    """Paths of the OpenBLAS libraries mapped into this process (Linux ``/proc/self/maps``)."""
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and "/" in line}
    except OSError:
        return []
    return sorted(paths)


_BLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
                 "openblas_set_num_threads")
_BLAS_GETTERS = tuple(s.replace("set_", "get_") for s in _BLAS_SETTERS)


def _blas_functions(names: tuple[str, ...]) -> list[Any]:
    """The first of ``names`` that each loaded OpenBLAS exports (ctypes functions)."""
    import ctypes

    out = []
    for path in _openblas_libs():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        fn = next((getattr(lib, n) for n in names if hasattr(lib, n)), None)
        if fn is not None:
            out.append(fn)
    return out


def set_blas_threads(threads: int) -> None:
    """Limit every loaded OpenBLAS to ``threads`` threads (no-op where none is loaded)."""
    for fn in _blas_functions(_BLAS_SETTERS):
        fn.restype = None
        fn(int(threads))


def blas_threads() -> list[int]:
    """Threads of each loaded OpenBLAS (empty where none is loaded)."""
    return [int(fn()) for fn in _blas_functions(_BLAS_GETTERS)]


def report() -> dict[str, Any]:
    """This process's thread variables and loaded OpenBLAS threads (what a worker runs with)."""
    return {"env": {k: os.environ.get(k) for k in THREAD_VARS}, "blas_threads": blas_threads(), "pid": os.getpid()}
