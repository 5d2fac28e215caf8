"""An adapter that misbehaves on request, for the process-fault tests (not a test module).

``$FAULT`` is ``WHERE-HOW``: ``WHERE`` is ``module``, ``init``, ``sample``, ``pdf``, ``eval`` or
``histogram``; ``HOW`` is ``exit0`` (``sys.exit(0)``), ``exit3``, ``base`` (a BaseException
subclass), ``segv`` (a NULL read through ctypes), ``oexit`` (``os._exit(1)``), ``hang`` or ``torn``
(in a worker process only: :func:`tear_results`, the marker file ``$FAULT_MARKER``).
``$FAULT_ALPHA`` restricts the fault to the material whose ``alpha`` has that value; elsewhere the
adapter is the reference (numpy backend, no histogram fast path).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import struct
import sys
import time
from multiprocessing import connection
from pathlib import Path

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
    if HOW == "torn" and multiprocessing.parent_process() is not None:  # the parent's preflight: nothing
        tear_results(os.environ["FAULT_MARKER"])


#: Messages longer than this go out in two writes, their length and then their bytes
#: (``multiprocessing.connection.Connection._send_bytes``); a check's result is about 60 KB.
SPLIT_MESSAGE = 16384


def tear_results(marker: str) -> None:
    """From now on this process writes the first message of over :data:`SPLIT_MESSAGE` bytes (its
    task's result, on the pool's result queue) in part: its length and half its bytes, then it
    creates the file ``marker`` (holding this process's pid) and sleeps. That is the pipe a worker
    killed between or within those writes leaves (SIGTERM from the parent on Ctrl-C, a task timeout,
    the OOM killer): a reader of the message waits for the rest."""
    send = connection.Connection._send_bytes

    def torn(self, buf):
        data = bytes(buf)
        if len(data) > SPLIT_MESSAGE:
            self._send(struct.pack("!i", len(data)))
            self._send(data[: len(data) // 2])
            tmp = Path(f"{marker}.{os.getpid()}")
            tmp.write_text(str(os.getpid()))
            tmp.replace(marker)  # whole: a reader never sees an empty file
            time.sleep(1000)  # a signal (the parent's, the test's) ends this worker here
        return send(self, buf)

    connection.Connection._send_bytes = torn


def torn_result(marker: str) -> bytes:
    """A task for a worker pool: a result of 60 KB that :func:`tear_results` tears."""
    tear_results(marker)
    return b"r" * 60000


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
