"""The ``bsdfcheck`` console script's entry point: answers ``--version`` before importing anything.

``bsdfcheck --version`` is what CI scripts and shells call most often, and it needs nothing but
:data:`bsdfcheck.__version__`; importing :mod:`bsdfcheck.cli` pulls in numpy and the command modules
(about ten times the interpreter's own start-up). Every other command line goes to
:func:`bsdfcheck.cli.main`, which builds the whole parser (and prints the same version line);
``bsdfcheck.cli:main`` stays a valid entry point. tests/test_import_graph.py asserts which modules
each command line loads.

Called as the process's entry (no ``argv``: the console script, ``python -m bsdfcheck``), it also
registers :func:`gc.freeze` to run at exit: the interpreter's shutdown then skips its last garbage
collections over the objects numpy, SciPy and pyopencl leave (~50 k; that walk took ~50-60 ms of a
~0.4 s ``check --checks chi2`` process, after the command had returned). The exit handlers still
run, the modules are still torn down (reference counts free what they hold) and the command's
outputs are closed before it returns; only objects in reference cycles are left to the operating
system, which reclaims the process's memory anyway. Called with ``argv`` (tests, other code in a
longer-lived process) it registers nothing.
"""

from __future__ import annotations

import atexit
import gc
import sys
from collections.abc import Sequence

from . import __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI: ``--version`` here, everything else through :func:`bsdfcheck.cli.main`."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["--version"]:
        print(f"bsdfcheck {__version__}")  # the line argparse's version action prints (bsdfcheck.cli.build_parser)
        return 0
    if argv is None:
        atexit.register(gc.freeze)  # the process ends after this call: a quick shutdown (module docstring)
    from .cli import main as cli_main

    return cli_main(argv)
