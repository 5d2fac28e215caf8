"""Errors with documented exit codes.

Exit codes (the CLI contract, :data:`EXIT_CODES`; docs/exit-codes.md): 0 all checks passed, 1 a
check failed, 2 bad input (the message names the parameter and its allowed range), 3 adapter error
(the adapter could not be loaded, raised, or returned arrays of the wrong shape or type), 4 internal
error (a bug in bsdfcheck), 130 interrupted.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_ADAPTER = 3
EXIT_INTERNAL = 4
EXIT_INTERRUPTED = 130

#: Every exit code of the ``bsdfcheck`` command and its meaning (the CLI epilog, docs/exit-codes.md).
EXIT_CODES = {
    EXIT_OK: "every check passed",
    EXIT_FAILED: "a check failed",
    EXIT_BAD_INPUT: "bad input: the message names the parameter, its allowed values and the closest match",
    EXIT_ADAPTER: "adapter error: the adapter could not be loaded or constructed, raised, or broke the protocol",
    EXIT_INTERNAL: "internal error: a bug in bsdfcheck; rerun with BSDFCHECK_DEBUG=1 for the traceback",
    EXIT_INTERRUPTED: "interrupted (results finished so far are still written)",
}


class BsdfcheckError(Exception):
    """Base class; ``exit_code`` is what the CLI returns."""

    exit_code = EXIT_FAILED


class BadInputError(BsdfcheckError, ValueError):
    """Invalid user input: names the parameter and its allowed range."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, parameter: str, value, allowed: str):
        self.parameter = parameter
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid {parameter} = {value!r}; allowed: {allowed}")


class AdapterError(BsdfcheckError):
    """The BSDF under test could not be loaded or broke the adapter protocol."""

    exit_code = EXIT_ADAPTER
