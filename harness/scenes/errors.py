"""Errors of the scene readers: bad input (exit 2) naming the file and line."""

from __future__ import annotations

from typing import Any

from bsdfcheck.errors import BadInputError, BsdfcheckError


class SceneError(BadInputError):
    """A scene file that cannot be read: ``file:line: what is wrong`` (exit 2, no traceback)."""

    def __init__(self, where: str, message: str, value: Any = None):
        self.parameter = f"scene {where}"
        self.value = value
        self.allowed = message
        BsdfcheckError.__init__(self, f"{where}: {message}")
