"""The ``bsdfcheck`` console script's entry point: answers ``--version`` before importing anything.

``bsdfcheck --version`` is what CI scripts and shells call most often, and it needs nothing but
:data:`bsdfcheck.__version__`; importing :mod:`bsdfcheck.cli` pulls in numpy and the command modules
(about ten times the interpreter's own start-up). Every other command line goes to
:func:`bsdfcheck.cli.main`, which builds the whole parser (and prints the same version line);
``bsdfcheck.cli:main`` stays a valid entry point. tests/test_import_graph.py asserts which modules
each command line loads.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from . import __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI: ``--version`` here, everything else through :func:`bsdfcheck.cli.main`."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["--version"]:
        print(f"bsdfcheck {__version__}")  # the line argparse's version action prints (bsdfcheck.cli.build_parser)
        return 0
    from .cli import main as cli_main

    return cli_main(argv)
