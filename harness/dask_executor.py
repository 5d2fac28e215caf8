"""Run a plan's tasks on a Dask cluster: ``--executor dask`` and ``--executor dask://HOST:PORT``.

:class:`DaskExecutor` is a :class:`concurrent.futures.Executor` (the harness's executor seam,
:mod:`bsdfcheck.executor`) backed by a ``distributed.Client``; :func:`bsdfcheck.executor.run_tasks`
hands it the whole task list (:meth:`DaskExecutor.run_tasks`), so that it can

- split a chi2 task with option ``chunk_samples`` into one Dask task per chunk (each chunk is
  ``histogram(wi, n_chunk, chunk_seed, domain)``, :func:`bsdfcheck.checks.chi2.histogram_chunk`)
  and one task that adds them and computes the statistic once; the chunk seeds depend on the
  task seed and the chunk index only, so the numbers are those of the local executor with the
  same ``chunk_samples`` (docs/distributed.md);
- keep a memo per worker process (chi2's cell integrals, reused across ``calibrate``'s seeds);
- survive lost workers: Dask reschedules the tasks (and recomputes the chunk results) a dead
  worker held; a task that kills ``distributed.scheduler.allowed-failures`` workers
  (``KilledWorker``; Dask blames every task the dead worker held) is resubmitted once, alone,
  then reported as an adapter error like a task that crashes a
  :class:`~bsdfcheck.executor.WorkerPool` worker twice.

Tasks are deterministic functions of their seeds, so a retried or recomputed task gives the
same result. Dask is imported inside the functions (the optional extra ``bsdfcheck[dask]``).
"""

from __future__ import annotations

import itertools
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import BadInputError
from .executor import StopRequested, Task, error_result, run_task, usable_cpus, worker_memo
from .results import CheckResult

if TYPE_CHECKING:
    from threading import Event

#: How ``--executor`` may be spelled (the message of a bad value).
EXECUTOR_FORMS = "local | dask | dask://HOST:PORT"

#: Seconds to wait for a scheduler (and for its first worker) before giving up with exit 2.
CONNECT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class ExecutorChoice:
    """A parsed ``--executor``: ``kind`` is ``local`` or ``dask``; ``address`` is the scheduler's
    ``tcp://HOST:PORT`` (``None``: start a ``LocalCluster``)."""

    kind: str
    address: str | None = None

    def __str__(self) -> str:
        if self.kind == "dask" and self.address:
            return "dask://" + self.address.removeprefix("tcp://")
        return self.kind


def parse_executor(text: str) -> ExecutorChoice:
    """``local``, ``dask`` or ``dask://HOST:PORT`` (the port a number in 1..65535).

    Raises
    ------
    BadInputError
        Any other value, naming the allowed forms.
    """
    t = str(text).strip()
    if t.lower() in ("local", "dask"):
        return ExecutorChoice(t.lower())
    if t.lower().startswith("dask://"):
        host, sep, port = t[len("dask://"):].rpartition(":")
        host = host.strip("[]")
        if sep and host and port.isdigit() and 1 <= int(port) <= 65535 and "/" not in host:
            return ExecutorChoice("dask", f"tcp://{host}:{int(port)}" if ":" not in host else f"tcp://[{host}]:{port}")
    raise BadInputError("--executor", text, EXECUTOR_FORMS)


# --- what runs on the workers -------------------------------------------------------------------
# A worker's memo is :func:`bsdfcheck.executor.worker_memo`, the one a local pool's workers keep.


def dask_run_task(task: Task) -> CheckResult:
    """A whole task on a worker (:func:`bsdfcheck.executor.run_task` with the worker's memo)."""
    return run_task(task, worker_memo())


def _chunk_context(task: Task):
    """The check context and chi2 domain of ``task`` (as :func:`bsdfcheck.executor.run_task` builds them)."""
    from .checks import CheckContext
    from .checks.chi2 import select_domain
    from .executor import cached_adapter
    from .results import IncidentDirection

    ctx = CheckContext(adapter=cached_adapter(task.adapter_spec, task.material), adapter_spec=task.adapter_spec,
                       material=task.material, material_spec=task.material_spec, wi=IncidentDirection(*task.wi),
                       samples=task.samples, seed=task.seed, alpha=task.alpha, options=dict(task.options))
    return ctx, select_domain(ctx)


def dask_chunk(task: Task, index: int) -> tuple[tuple, Any] | None:
    """Chunk ``index`` of a chunked chi2 task: ``(memo key, (counts, issues))``.

    ``None`` when the chunk cannot be drawn here (an adapter error, a check that does not apply):
    the finishing task then runs the whole check, which reports it exactly as a local run would.
    """
    from .checks.chi2 import chunk_key, histogram_chunk

    try:
        ctx, domain = _chunk_context(task)
        return chunk_key(ctx, domain, index), histogram_chunk(ctx, domain, index)
    except Exception:  # noqa: BLE001 - the finishing task reports it, as run_task would
        return None


def dask_finish(task: Task, *chunks: tuple[tuple, Any] | None) -> CheckResult:
    """Add the chunks and compute the statistic once: :func:`bsdfcheck.executor.run_task` with the
    chunks in the memo (chi2 reads them instead of sampling; :func:`bsdfcheck.checks.chi2.sample_counts`)."""
    memo = worker_memo()
    keys = []
    for part in chunks:
        if part is not None:
            memo[part[0]] = part[1]
            keys.append(part[0])
    try:
        return run_task(task, memo)
    finally:
        for k in keys:
            memo.pop(k, None)


def chunk_count(task: Task) -> int:
    """How many chunk tasks ``task`` becomes on Dask (0: it runs whole).

    Decided from the task alone (check ``chi2``, option ``chunk_samples`` below ``samples``); the
    check itself decides again on the worker (:func:`bsdfcheck.checks.chi2.chunk_samples`), and a
    check that turns out unchunked ignores the chunks (an adapter with fixed samples).
    """
    chunk = task.options.get("chunk_samples")
    if task.check != "chi2" or chunk is None or task.samples <= int(chunk):
        return 0
    return -(-int(task.samples) // int(chunk))


# --- the executor ---------------------------------------------------------------------------------
class DaskExecutor(Executor):
    """The harness's executor on a ``distributed.Client`` (see the module docstring).

    Parameters
    ----------
    client : distributed.Client
        A connected client; closed by :meth:`shutdown`, with ``cluster`` when one was started.
    cluster : distributed.LocalCluster, optional
        The cluster :func:`make_dask_executor` started for ``--executor dask``.
    """

    #: Resubmissions of a task after ``KilledWorker`` before it is reported as an error.
    resubmits = 1

    def __init__(self, client: Any, cluster: Any = None):
        self.client = client
        self.cluster = cluster
        self._run = uuid.uuid4().hex[:8]
        self._keys = itertools.count()

    @property
    def workers(self) -> int:
        """Workers the scheduler knows now (at least 1)."""
        try:
            return max(1, len(self.client.scheduler_info().get("workers", {})))
        except Exception:  # noqa: BLE001 - a scheduler that went away: size the window for one
            return 1

    def _key(self, name: str) -> str:
        return f"bsdfcheck-{name}-{self._run}-{next(self._keys)}"

    def submit(self, fn, /, *args, **kwargs) -> Future:  # noqa: D102
        from distributed import Future as DaskFuture

        fut: Future = Future()
        dfut: DaskFuture = self.client.submit(fn, *args, key=self._key(getattr(fn, "__name__", "call")), pure=False,
                                              **kwargs)

        def done(d: DaskFuture) -> None:
            try:
                fut.set_result(d.result())
            except BaseException as exc:  # noqa: BLE001 - delivered through the future
                fut.set_exception(exc)

        dfut.add_done_callback(done)
        return fut

    def _submit_task(self, task: Task) -> Any:
        """The Dask future of ``task``'s result: a whole task, or its chunks and the finishing task."""
        k = chunk_count(task)
        if k == 0:
            return self.client.submit(dask_run_task, task, key=self._key("task"), pure=False)
        parts = [self.client.submit(dask_chunk, task, i, key=self._key("chunk"), pure=False) for i in range(k)]
        return self.client.submit(dask_finish, task, *parts, key=self._key("finish"), pure=False)

    def run_tasks(self, tasks: Sequence[Task], on_result: Callable[[CheckResult], None] | None = None,
                  window: int | None = None, stop: Event | None = None) -> list[CheckResult]:
        """Run ``tasks``; results (and ``on_result`` calls) keep their order, as in
        :func:`bsdfcheck.executor.run_tasks`. At most ``window`` tasks (default 4 per worker) are
        submitted and unfinished at once; on Ctrl-C (or once ``stop`` is set, polled every 0.1 s:
        :class:`~bsdfcheck.executor.StopRequested`) the finished results are handed over in order
        and the outstanding ones are cancelled."""
        from distributed import KilledWorker, wait

        tasks = list(tasks)
        n = len(tasks)
        width = max(1, int(window or 4 * self.workers))
        todo = iter(range(n))
        inflight: dict[Any, int] = {}
        kills: dict[int, int] = {}
        probation: list[int] = []  # KilledWorker: Dask blames every task a dead worker held; retried alone
        results: dict[int, CheckResult] = {}
        emitted = 0

        def fill() -> None:
            if probation:
                if not inflight:
                    k = probation.pop(0)
                    inflight[self._submit_task(tasks[k])] = k
                return
            while len(inflight) < width:
                i = next(todo, None)
                if i is None:
                    return
                inflight[self._submit_task(tasks[i])] = i

        try:
            fill()
            while emitted < n:
                if not inflight:
                    raise RuntimeError("DaskExecutor.run_tasks: tasks without results and nothing to run")
                if stop is not None and stop.is_set():
                    raise StopRequested()
                try:
                    done, _ = wait(list(inflight), timeout=None if stop is None else 0.1,
                                   return_when="FIRST_COMPLETED")
                except TimeoutError:  # only with a stop event: poll it again
                    continue
                for fut in done:
                    i = inflight.pop(fut)
                    try:
                        results[i] = fut.result()
                    except KilledWorker as exc:
                        kills[i] = kills.get(i, 0) + 1
                        if kills[i] > self.resubmits:
                            results[i] = error_result(tasks[i], f"adapter error: Dask workers died while running "
                                                      f"this task ({exc}); the other results are kept")
                        else:
                            probation.append(i)
                fill()
                while emitted in results:
                    if on_result is not None:
                        on_result(results[emitted])
                    emitted += 1
        except KeyboardInterrupt:
            with_results = sorted(k for k in results if k >= emitted)
            for i in with_results:
                if on_result is not None:
                    on_result(results[i])
            self._cancel(list(inflight))
            raise
        return [results[i] for i in range(n)]

    def _cancel(self, futures: list[Any]) -> None:
        try:
            self.client.cancel(futures)
        except Exception:  # noqa: BLE001 - the client may be closing already
            pass

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:  # noqa: D102
        for closable in (self.client, self.cluster):
            if closable is None:
                continue
            try:
                closable.close()
            except Exception:  # noqa: BLE001 - best effort: the scheduler may be gone
                pass

    def __repr__(self) -> str:
        where = "LocalCluster" if self.cluster is not None else getattr(self.client, "scheduler", None)
        return f"DaskExecutor({where})"


def make_dask_executor(choice: ExecutorChoice, workers: int | None = None,
                       timeout: float = CONNECT_TIMEOUT_S) -> DaskExecutor:
    """Start a ``LocalCluster`` (``workers`` processes, default the usable CPUs, one thread each)
    or connect to the scheduler at ``choice.address`` and wait for its first worker.

    Raises
    ------
    BadInputError
        Dask is not installed, or no scheduler (or no worker) answered within ``timeout`` seconds.
    """
    try:
        import logging

        from distributed import Client, LocalCluster
    except ImportError:
        raise BadInputError("--executor", str(choice), "local (Dask is not installed: pip install "
                                                       "'bsdfcheck[dask]')") from None
    if choice.address is None:
        cluster = LocalCluster(n_workers=max(1, int(workers or usable_cpus())), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.CRITICAL)
        return DaskExecutor(Client(cluster), cluster)
    try:
        client = Client(choice.address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as exc:
        raise BadInputError("--executor", str(choice), f"the address of a running Dask scheduler (none answered at "
                            f"{choice.address} within {timeout:g} s: {exc})") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        client.close()
        raise BadInputError("--executor", str(choice), f"a Dask scheduler with workers (the one at {choice.address} "
                            f"had none for {timeout:g} s: {type(exc).__name__})") from None
    return DaskExecutor(client)
