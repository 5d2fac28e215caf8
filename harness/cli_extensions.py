"""Registers the optional CLI sinks and commands (imported by :func:`harness.cli.main`).

Each feature module appends to :data:`harness.cli.SINKS` (outputs of ``check``/``run``) or
:data:`harness.cli.COMMAND_HOOKS` (new sub-commands) when imported here.
"""

import reports.cli  # noqa: E402,F401 - `report` command and `--report` sink
