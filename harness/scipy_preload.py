"""The fork server's import of ``scipy.special`` (``executor.WORKER_PRELOAD``): importing it is its job.

multiprocessing's fork server imports its preload modules by name and calls nothing, so this module
does at import what a call site does with :func:`bsdfcheck.scipy_modules.load_scipy`: it imports
``scipy.special`` without the numpy tooling SciPy touches (about 0.07 s less on the way to the first
worker), and the fork server's later SciPy imports (``scipy.stats``) skip that tooling as well.
Nothing but the fork server imports this module.
"""

from __future__ import annotations

from .scipy_modules import load_scipy

special = load_scipy("special")
