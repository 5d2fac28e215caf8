"""``python -m bsdfcheck`` runs the bsdfcheck CLI."""

import sys

from .cli import main

sys.exit(main())
