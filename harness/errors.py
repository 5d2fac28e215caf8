"""Errors with documented exit codes.

Exit codes (the CLI contract): 0 all checks passed, 1 a check failed, 2 bad input (the message
names the parameter and its allowed range), 3 adapter error (the adapter could not be loaded,
raised, or returned arrays of the wrong shape or type).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_ADAPTER = 3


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
