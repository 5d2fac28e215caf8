"""``python -m bsdfcheck`` runs the bsdfcheck CLI (through :func:`bsdfcheck.entry.console_main`)."""

from .entry import console_main

console_main()
