"""``python -m bsdfcheck`` runs the bsdfcheck CLI (through :mod:`bsdfcheck.entry`)."""

import sys

from .entry import main

sys.exit(main())
