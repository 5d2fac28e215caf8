"""``python -m harness`` runs the bsdfcheck CLI."""

import sys

from .cli import main

sys.exit(main())
