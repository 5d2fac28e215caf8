"""Run many checks through one ``concurrent.futures``-style executor.

A :class:`Task` is plain, picklable data; :func:`run_task` builds the adapter inside the worker,
so the same task list runs serially, on local processes, or on any executor with the
``concurrent.futures.Executor`` interface (a Dask ``distributed.Client.get_executor()`` works the
same way) without other changes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import signal
import time
import zlib
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import AdapterError
from .results import CheckResult, IncidentDirection, Status


@dataclass(frozen=True)
class Task:
    """One (adapter, material, incident direction, check) to run."""

    adapter_spec: str
    material: dict[str, Any]
    material_spec: str
    wi: tuple[float, float]
    check: str
    samples: int
    seed: int
    alpha: float
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """Identity of the task (used to derive its seed)."""
        m = self.material_spec or json.dumps(self.material, sort_keys=True)
        return f"{self.adapter_spec}|{m}|{self.wi[0]},{self.wi[1]}|{self.check}"


def task_seed(run_seed: int, key: str) -> int:
    """Seed of one task: stable under adding or reordering other tasks of a run."""
    ss = np.random.SeedSequence([int(run_seed) & 0xFFFFFFFF, zlib.crc32(key.encode())])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


_ADAPTERS: dict[str, Any] = {}


def _adapter_for(task: Task):
    from bsdfcheck.adapters.loader import load_adapter

    k = task.adapter_spec + "|" + json.dumps(task.material, sort_keys=True)
    if k not in _ADAPTERS:
        if len(_ADAPTERS) > 32:
            _ADAPTERS.clear()
        _ADAPTERS[k] = load_adapter(task.adapter_spec, task.material)
    return _ADAPTERS[k]


def run_task(task: Task, memo: dict[Any, Any] | None = None) -> CheckResult:
    """Run one task; adapter failures become a result with ``status == 'error'``.

    ``memo`` is handed to the check as :attr:`CheckContext.memo <bsdfcheck.checks.CheckContext>`
    (a dict shared across in-process tasks for work that does not depend on the seed).
    """
    from .checks import REGISTRY, CheckContext

    t0 = time.perf_counter()
    wi = IncidentDirection(*task.wi)
    try:
        adapter = _adapter_for(task)
        ctx = CheckContext(
            adapter=adapter,
            adapter_spec=task.adapter_spec,
            material=task.material,
            material_spec=task.material_spec,
            wi=wi,
            samples=task.samples,
            seed=task.seed,
            alpha=task.alpha,
            options=dict(task.options),
            memo=memo,
        )
        result = REGISTRY[task.check].fn(ctx)
        unused = adapter.unused_material_keys()  # read by the constructor or the calls so far
        return dataclasses.replace(result, unused_material_keys=unused) if unused else result
    except AdapterError as exc:
        return CheckResult(
            check=task.check,
            material=dict(task.material),
            material_spec=task.material_spec,
            wi=wi.to_dict(),
            status=Status.ERROR,
            p_value=None,
            statistic=None,
            dof=None,
            samples=task.samples,
            alpha=task.alpha,
            runtime_s=time.perf_counter() - t0,
            adapter=task.adapter_spec,
            seed=task.seed,
            reason=f"adapter error: {exc}",
        )


class SerialExecutor(Executor):
    """An in-process executor: ``submit`` runs the call at once (the default for ``--jobs 1``)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:  # noqa: D102
        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            fut.set_exception(exc)
        return fut


def ignore_sigint() -> None:
    """Worker initializer: ignore SIGINT. Ctrl-C reaches the whole process group; the parent alone
    handles it (it keeps what finished and stops the workers), so workers print no tracebacks."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def make_executor(jobs: int = 1) -> Executor:
    """``SerialExecutor`` for one job, else a process pool (spawned: safe with OpenCL) whose
    workers ignore SIGINT (:func:`ignore_sigint`)."""
    if jobs <= 1:
        return SerialExecutor()
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=ignore_sigint)


def run_tasks(
    tasks: Iterable[Task],
    executor: Executor | None = None,
    on_result: Callable[[CheckResult], None] | None = None,
    memo: dict[Any, Any] | None = None,
) -> list[CheckResult]:
    """Run tasks on ``executor`` (serial by default); results keep the order of ``tasks``.

    ``memo`` (see :func:`run_task`) is used by the in-process :class:`SerialExecutor` only: worker
    processes could not share it.
    """
    tasks = list(tasks)
    own = executor is None
    executor = executor or SerialExecutor()
    try:
        results = []
        futures: Iterable[Future[CheckResult]]
        if isinstance(executor, SerialExecutor):
            futures = (executor.submit(run_task, t, memo) for t in tasks)  # one at a time, for progress
        else:
            futures = [executor.submit(run_task, t) for t in tasks]
        for fut in futures:
            r = fut.result()
            if on_result is not None:
                on_result(r)
            results.append(r)
        return results
    finally:
        if own:
            executor.shutdown()
