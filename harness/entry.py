"""The ``bsdfcheck`` console script's entry point: answers ``--version`` before importing anything.

``bsdfcheck --version`` is what CI scripts and shells call most often, and it needs nothing but
:data:`bsdfcheck.__version__`; importing :mod:`bsdfcheck.cli` pulls in numpy and the command modules
(about ten times the interpreter's own start-up). Every other command line goes to
:func:`bsdfcheck.cli.main`, which builds the whole parser (and prints the same version line);
``bsdfcheck.cli:main`` stays a valid entry point. tests/test_import_graph.py asserts which modules
each command line loads.

:func:`console_main` (the console script and ``python -m bsdfcheck``) ends the process without the
interpreter's finalization where nothing needs it (:func:`exit_now`).
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

from . import __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI: ``--version`` here, everything else through :func:`bsdfcheck.cli.main`."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["--version"]:
        print(f"bsdfcheck {__version__}")  # the line argparse's version action prints (bsdfcheck.cli.build_parser)
        return 0
    from .cli import main as cli_main

    return cli_main(argv)


#: Modules holding resources that their own finalization closes in order (database connections, a
#: Dask cluster, sockets): where one is loaded, the process ends through the normal finalization.
ORDERLY_EXIT_MODULES = ("sqlalchemy", "distributed", "uvicorn")


def exit_now(code: int) -> NoReturn:
    """End the process with ``code``: the exit handlers, then ``os._exit`` instead of the finalization.

    After a command's outputs are written (atomically, closed: :mod:`bsdfcheck.fileio`) and its
    worker processes stopped, the interpreter's finalization only tears down modules and collects
    the objects of numpy, SciPy, pyopencl and pocl: 0.03-0.1 s of a 0.5 s chi2 run on the 2-core
    CI machine (docs/benchmarks.md, start-up). So this flushes stdout and stderr, runs the
    :mod:`atexit` handlers (multiprocessing's child clean-up, logging's flush, temporary
    directories' finalizers) and leaves with :func:`os._exit`. It falls back to ``sys.exit`` where
    the finalization has work to do: another non-daemon thread still runs (the normal exit would
    wait for it), or a module of :data:`ORDERLY_EXIT_MODULES` is loaded.
    """
    others = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]
    if others or any(m in sys.modules for m in ORDERLY_EXIT_MODULES):
        sys.exit(code)
    atexit._run_exitfuncs()  # the handlers the normal exit runs first (CPython: Py_FinalizeEx)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):  # a reader that went away, or a closed stream: as sys.exit
            code = code or 120
    os._exit(code)


def console_main() -> NoReturn:
    """The ``bsdfcheck`` console script and ``python -m bsdfcheck``: :func:`main`, then :func:`exit_now`."""
    try:
        code = main()
    except SystemExit as exc:  # argparse's --help and usage errors, sys.exit in a command
        if exc.code is None or isinstance(exc.code, int):
            exit_now(exc.code or 0)
        raise
    exit_now(code)
