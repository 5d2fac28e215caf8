"""Terminal output that survives a closed stdout (``bsdfcheck check ... | head -1``).

Once the reader of stdout has gone, a write raises ``BrokenPipeError`` (Python ignores SIGPIPE).
A run must not stop there: its JSON, JUnit and database outputs are still to be written, and its
exit code must be the one it would have had on a terminal. Following the note on SIGPIPE in the
Python documentation of :mod:`signal`, the first EPIPE points file descriptor 1 at ``os.devnull``
(so the interpreter's final flush cannot fail either) and every later write is dropped.

:func:`echo` is the one function the CLI prints its lines with; :func:`safe_stdout` wraps
``sys.stdout`` for a block so that prints elsewhere (outputs, progress bars) are covered too.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any, TextIO


def _silence(stream: Any) -> None:
    """Point ``stream``'s file descriptor (if it has one) at ``os.devnull``."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        return
    try:
        os.dup2(devnull, fd)
    except OSError:
        pass
    finally:
        os.close(devnull)


class PipeSafeStream:
    """A text stream that forwards to ``inner`` until a write or flush hits a closed pipe.

    After that it drops everything (``closed_pipe`` is ``True``); other errors propagate.
    """

    def __init__(self, inner: TextIO):
        self.inner = inner
        self.closed_pipe = False

    def _broken(self) -> None:
        self.closed_pipe = True
        _silence(self.inner)

    def write(self, text: str) -> int:  # noqa: D102
        if self.closed_pipe:
            return len(text)
        try:
            return self.inner.write(text)
        except BrokenPipeError:
            self._broken()
            return len(text)

    def flush(self) -> None:  # noqa: D102
        if self.closed_pipe:
            return
        try:
            self.inner.flush()
        except BrokenPipeError:
            self._broken()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@contextlib.contextmanager
def safe_stdout() -> Iterator[PipeSafeStream]:
    """Within the block, ``sys.stdout`` drops output once its reader has gone (see the module docs)."""
    previous = sys.stdout
    stream = previous if isinstance(previous, PipeSafeStream) else PipeSafeStream(previous)
    sys.stdout = stream
    try:
        yield stream
    finally:
        sys.stdout = previous


def echo(text: str = "", file: TextIO | None = None) -> None:
    """Print one line and flush; a closed stdout (EPIPE) silences stdout instead of raising."""
    stream = sys.stdout if file is None else file
    if isinstance(stream, PipeSafeStream) and stream.closed_pipe:
        return
    try:
        print(text, file=stream, flush=True)
    except BrokenPipeError:
        if isinstance(stream, PipeSafeStream):
            stream._broken()
        else:
            _silence(stream)
            if stream is sys.stdout:
                sys.stdout = PipeSafeStream(stream)
                sys.stdout.closed_pipe = True


class SampleProgress:
    """A progress bar in samples over the tasks of a run: it advances within a check and shows samples/s.

    ``bar`` is a tqdm-like object (``update``, ``set_postfix_str``, ``write``, ``close``, ``n``,
    ``refresh``) whose ``total`` is ``sum(planned)``; ``planned[i]`` is the sample count of task
    ``i``. :meth:`advance` (the checks' ``progress`` callback, through
    :attr:`bsdfcheck.checks.CheckContext.progress`) moves the bar by the samples drawn, never past
    the task's share (a check may draw more or fewer than planned); :meth:`finished` (each
    result, in task order) moves it to the end of that task's share and counts the check. With
    ``--jobs N`` several tasks draw at once: ``advance(m, task=i)`` names the task (default: the
    next one to finish, as in-process).
    """

    def __init__(self, bar: Any, planned: list[int]):
        self.bar = bar
        self.planned = [max(0, int(n)) for n in planned]
        self.done_tasks = 0
        self.base = 0  # samples of the finished tasks
        self.drawn: dict[int, int] = {}  # samples reported per unfinished task

    @property
    def within(self) -> int:
        """Samples reported for the next task to finish."""
        return self.drawn.get(self.done_tasks, 0)

    def advance(self, m: int, task: int | None = None) -> None:
        """``m`` more samples drawn by task ``task`` (default: the next one to finish)."""
        i = self.done_tasks if task is None else int(task)
        if not self.done_tasks <= i < len(self.planned):  # finished already, or past the last
            return
        got = self.drawn.get(i, 0)
        step = min(int(m), self.planned[i] - got)
        if step > 0:
            self.drawn[i] = got + step
            self.bar.update(step)

    def finished(self) -> None:
        """The next task has its result: the bar moves to the end of its share."""
        if self.done_tasks < len(self.planned):
            rest = self.planned[self.done_tasks] - self.drawn.pop(self.done_tasks, 0)
            if rest > 0:
                self.bar.update(rest)
            self.base += self.planned[self.done_tasks]
        self.done_tasks += 1
        self.bar.set_postfix_str(f"{self.done_tasks}/{len(self.planned)} checks", refresh=False)

    def write(self, line: str) -> None:
        """Print a line above the bar."""
        self.bar.write(line)

    def close(self) -> None:
        """Remove the bar."""
        self.bar.close()
