"""Text that is safe to print and to put in Markdown (no bsdfcheck imports, no side effects).

:func:`safe_line` neutralises GitHub workflow commands in every line bsdfcheck prints under
``GITHUB_ACTIONS=true``; :func:`say` prints through it; :func:`code_span` makes a Markdown code
span that no backtick inside can end. :mod:`bsdfcheck.github` re-exports the three.
"""

from __future__ import annotations

import os
import re
import sys

_BACKTICKS = re.compile(r"`+")
_COMMAND_START = re.compile(r"^\s*(::|##\[)")


def safe_line(text: object, github_actions: bool | None = None) -> str:
    """A line that cannot start a GitHub workflow command, for every line bsdfcheck prints.

    Under ``GITHUB_ACTIONS=true`` (or ``github_actions=True``): CR and LF become ``%0D`` and
    ``%0A`` (GitHub's encoding of workflow-command data), so the text stays one line, and a line
    that would start with ``::`` or ``##[`` (after blanks; the runner trims them) gets a leading
    backslash. Elsewhere the text is returned unchanged. bsdfcheck's own annotations are built by
    :func:`workflow_command` and printed as they are.
    """
    text = str(text)
    if github_actions is None:
        github_actions = os.environ.get("GITHUB_ACTIONS") == "true"
    if not github_actions:
        return text
    text = text.replace("\r", "%0D").replace("\n", "%0A")
    return "\\" + text if _COMMAND_START.match(text) else text


def say(text: object, file=None, flush: bool = True) -> None:
    """``print`` through :func:`safe_line` (stdout unless ``file``), passwords masked.

    Every line also goes through :func:`bsdfcheck.errors.mask_credentials`, so an exception text
    that quotes a database URL (from a driver, say) never shows its password.
    """
    from .errors import mask_credentials

    print(safe_line(mask_credentials(str(text))), file=file if file is not None else sys.stdout, flush=flush)


def code_span(text: object, table: bool = False) -> str:
    """A Markdown code span of ``text`` that no backtick inside can end (CommonMark 6.1).

    The fence is one backtick longer than the longest run of backticks in the text; the text is
    padded with a space on each side when it starts or ends with a backtick or a space (CommonMark
    strips one space from each side). Newlines become spaces; in a table cell (``table=True``)
    ``|`` is escaped as GFM tables require even inside code spans.
    """
    s = str(text).replace("\r", " ").replace("\n", " ")
    if table:
        s = s.replace("|", "\\|")
    if not s:
        return ""
    fence = "`" * (max((len(m) for m in _BACKTICKS.findall(s)), default=0) + 1)
    if s[0] in "` " or s[-1] in "` ":
        s = f" {s} "
    return f"{fence}{s}{fence}"
