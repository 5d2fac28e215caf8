"""Registers the optional CLI sinks and commands (imported by :func:`bsdfcheck.cli.main`).

Each feature module appends to :data:`bsdfcheck.cli.SINKS` (outputs of ``check``/``run``) or
:data:`bsdfcheck.cli.COMMAND_HOOKS` (new sub-commands) when imported here.
"""

import bsdfcheck.db  # noqa: E402,F401  - --db URL, --commit, --branch; `bsdfcheck db upgrade`
import bsdfcheck.gate  # noqa: E402,F401  - --baseline, --baseline-db, --fail-on, --retest-failures (runs first)
import bsdfcheck.github  # noqa: E402,F401  - GitHub annotations, $GITHUB_STEP_SUMMARY, --summary-md
import bsdfcheck.junit  # noqa: E402,F401  - --junit PATH
import bsdfcheck.reports.cli  # noqa: E402,F401 - `report` command and `--report` sink
import bsdfcheck.reports.dashboard  # noqa: E402,F401  - `bsdfcheck dashboard --db URL -o SITE`

from . import budget as _budget  # noqa: F401  --budget on check/run (issue 3)
from . import calibrate as _calibrate  # noqa: F401  the calibrate command (issue 3)
