"""Registers the optional CLI sinks and commands (imported by :func:`harness.cli.main`).

Each feature module appends to :data:`harness.cli.SINKS` (outputs of ``check``/``run``) or
:data:`harness.cli.COMMAND_HOOKS` (new sub-commands) when imported here.
"""

from . import budget as _budget  # noqa: F401  --budget on check/run (issue 3)
from . import calibrate as _calibrate  # noqa: F401  the calibrate command (issue 3)
