"""An adapter that misbehaves on request, for the process-fault tests (not a test module).

``$FAULT`` is ``WHERE-HOW``: ``WHERE`` is ``module``, ``init``, ``sample``, ``pdf``, ``eval`` or
``histogram``; ``HOW`` is ``exit0`` (``sys.exit(0)``), ``exit3``, ``base`` (a BaseException
subclass), ``segv`` (a NULL read through ctypes), ``oexit`` (``os._exit(1)``) or ``hang``.
``$FAULT_ALPHA`` restricts the fault to the material whose ``alpha`` has that value; elsewhere the
adapter is the reference (numpy backend, no histogram fast path).
"""

from __future__ import annotations

import ctypes
import os
import sys
import time

from bsdfcheck.adapters.reference import ReferenceAdapter

FAULT = os.environ.get("FAULT", "")
WHERE, _, HOW = FAULT.partition("-")


class Custom(BaseException):
    """Not an Exception: what a careless adapter might raise."""


def fault() -> None:
    """Misbehave as ``HOW`` says."""
    if HOW == "exit0":
        sys.exit(0)
    if HOW == "exit3":
        sys.exit(3)
    if HOW == "base":
        raise Custom("custom base exception")
    if HOW == "segv":
        ctypes.string_at(0)
    if HOW == "oexit":
        os._exit(1)
    if HOW == "hang":
        time.sleep(1000)


if WHERE == "module":
    fault()


class Faulty:
    """The reference, but faulting at ``WHERE`` for the material ``$FAULT_ALPHA`` names."""

    def __init__(self, material):
        alpha = os.environ.get("FAULT_ALPHA")
        self.on = alpha is None or float(material.get("alpha", -1)) == float(alpha)
        if WHERE == "init" and self.on:
            fault()
        self.inner = ReferenceAdapter({**material, "backend": "numpy"})

    def _maybe(self, where: str) -> None:
        if WHERE == where and self.on:
            fault()

    def sample(self, wi, u):
        self._maybe("sample")
        return self.inner.sample(wi, u)

    def pdf(self, wi, wo):
        self._maybe("pdf")
        return self.inner.pdf(wi, wo)

    def eval(self, wi, wo):
        self._maybe("eval")
        return self.inner.eval(wi, wo)
