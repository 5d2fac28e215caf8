"""Errors with documented exit codes.

Exit codes (the CLI contract, :data:`EXIT_CODES`; docs/exit-codes.md): 0 all checks passed, 1 a
check failed, 2 bad input (the message names the parameter and its allowed range), 3 adapter error
(the adapter could not be loaded, raised, or returned arrays of the wrong shape or type), 4 internal
error (a bug in bsdfcheck), 130 interrupted.
"""

from __future__ import annotations

import re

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

# userinfo of any URL (scheme://user:password@...): up to the last "@" of the token, so a raw "@"
# or "/" inside the password is masked too; and password=... in query strings or DSNs.
_URL_USERINFO = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.\-]*://)(?P<user>[^\s:@/'\"]*):(?P<pw>[^\s'\"]*)@")
_PASSWORD_PARAM = re.compile(r"(?i)\b(?P<k>password|passwd|pwd)=(?P<v>[^&\s'\";]*)")


def mask_credentials(text: str) -> str:
    """``text`` with every password in it replaced by ``***``; works on the raw text, so it also
    masks URLs that cannot be parsed (``postgresql://user:secret@host:notaport/db``)."""
    text = _URL_USERINFO.sub(lambda m: f"{m['scheme']}{m['user']}:***@", str(text))
    return _PASSWORD_PARAM.sub(lambda m: f"{m['k']}=***", text)


class BsdfcheckError(Exception):
    """Base class; ``exit_code`` is what the CLI returns. Its message never shows a password."""

    exit_code = EXIT_FAILED

    def __str__(self) -> str:
        return mask_credentials(super().__str__())


class BadInputError(BsdfcheckError, ValueError):
    """Invalid user input: names the parameter and its allowed range."""

    exit_code = EXIT_BAD_INPUT

    def __init__(self, parameter: str, value, allowed: str):
        self.parameter = parameter
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid {parameter} = {value!r}; allowed: {allowed}")


class BackendWarning(UserWarning):
    """A fast path could not run and a slower one ran instead, with the same results (a device whose
    OpenCL compiler refused the kernels). The CLI shows it as one line (:func:`show_backend_warnings`)."""


def show_backend_warnings() -> None:
    """Show :class:`BackendWarning` as one ``bsdfcheck: warning: MESSAGE`` line on stderr (the CLI and its
    workers call this); other warnings keep Python's format."""
    import sys
    import warnings

    shown = warnings.showwarning
    if getattr(shown, "bsdfcheck_backend", False):
        return

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001 - warnings' signature
        if issubclass(category, BackendWarning):
            print(f"bsdfcheck: warning: {message}", file=file or sys.stderr, flush=True)
        else:
            shown(message, category, filename, lineno, file, line)

    show.bsdfcheck_backend = True  # type: ignore[attr-defined]
    warnings.showwarning = show


class AdapterError(BsdfcheckError):
    """The BSDF under test could not be loaded or broke the adapter protocol."""

    exit_code = EXIT_ADAPTER
