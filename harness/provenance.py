"""Where a run came from: commit, branch, commit message and author (flags, CI variables, git).

Light (standard library only): the ``--db`` output (:mod:`bsdfcheck.db`) and the ``--upload``
client (:mod:`bsdfcheck.service.client`) both use it, and the client must not need SQLAlchemy.
"""

from __future__ import annotations

import os
import subprocess


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def detect_commit(flag: str | None = None) -> str | None:
    """The commit: ``--commit``, else ``GITHUB_SHA``/``CI_COMMIT_SHA``, else ``git rev-parse HEAD``."""
    return flag or os.environ.get("GITHUB_SHA") or os.environ.get("CI_COMMIT_SHA") or _git("rev-parse", "HEAD")


def detect_branch(flag: str | None = None) -> str | None:
    """The branch: ``--branch``, else the CI's variables, else ``git rev-parse --abbrev-ref HEAD``."""
    for v in (flag, os.environ.get("GITHUB_HEAD_REF"), os.environ.get("GITHUB_REF_NAME"),
              os.environ.get("CI_COMMIT_BRANCH"), os.environ.get("CI_COMMIT_REF_NAME")):
        if v:
            return v
    b = _git("rev-parse", "--abbrev-ref", "HEAD")
    return None if b == "HEAD" else b


def detect_commit_message(flag: str | None = None) -> str | None:
    """The commit's subject line: ``--commit-message``, else ``CI_COMMIT_TITLE`` (GitLab), else git."""
    return flag or os.environ.get("CI_COMMIT_TITLE") or _git("log", "-1", "--format=%s")


def detect_author(flag: str | None = None) -> str | None:
    """The commit's author name: ``--author``, else ``CI_COMMIT_AUTHOR`` (GitLab), else git."""
    return flag or os.environ.get("CI_COMMIT_AUTHOR") or _git("log", "-1", "--format=%an")
