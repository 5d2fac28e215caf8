"""Run a plan: the one place that turns a :class:`~bsdfcheck.plans.Plan` into a :class:`RunResult`.

The CLI (``check``, ``run``), the pytest plugin (``bsdf_check``) and ``calibrate`` all call
:func:`run_plan`; it expands the plan into tasks, runs them on an executor, reports each result
through a callback, and returns the results with the run's provenance (alpha, Sidak k, plan,
version, runtime, creation time).
"""

from __future__ import annotations

import datetime as _dt
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import TYPE_CHECKING, Any

from . import __version__
from .errors import AdapterError
from .executor import Task, make_executor, run_tasks
from .results import CheckResult, RunResult

if TYPE_CHECKING:
    from .plans import Plan


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_plan`; ``partial`` holds the results finished before it."""

    def __init__(self, partial: RunResult) -> None:
        super().__init__("interrupted")
        self.partial = partial


def preflight(plan: Plan) -> list[AdapterError]:
    """Construct every adapter of the plan once: bad materials fail fast (exit 2).

    An adapter that cannot be imported or constructed (it raised, or called ``sys.exit``) does not
    stop the run here: its tasks become error results, so the outputs are still written and the
    run exits 3. The errors are returned.

    Raises
    ------
    BadInputError
        A material the adapter rejects, or an adapter spec that names nothing loadable.
    """
    from bsdfcheck.adapters.loader import load_adapter

    from .plans import check_sample_floor

    check_sample_floor(plan)
    errors = []
    for case in plan.cases:
        for mat in case.materials:
            try:
                load_adapter(case.adapter, mat)
            except AdapterError as exc:
                errors.append(exc)
    return errors


def run_plan(
    plan: Plan,
    *,
    executor: Executor | None = None,
    jobs: int = 1,
    on_start: Callable[[int], None] | None = None,
    on_result: Callable[[CheckResult], None] | None = None,
    tasks: Sequence[Task] | None = None,
    check_adapters: bool = True,
    memo: dict[Any, Any] | None = None,
    task_timeout: float | None = None,
) -> RunResult:
    """Run every task of ``plan`` and return the :class:`RunResult` (results in task order).

    Parameters
    ----------
    plan : Plan
        The validated plan.
    executor : concurrent.futures.Executor, optional
        Where the tasks run; the caller owns it. Default: :func:`bsdfcheck.executor.make_executor`
        for ``jobs`` (in-process for 1), shut down before returning.
    jobs : int
        Worker processes when no ``executor`` is given.
    on_start : callable, optional
        ``on_start(n_tasks)`` before the first task runs (e.g. to size a progress bar).
    on_result : callable, optional
        ``on_result(result)`` as each result arrives (progress, printing).
    tasks : sequence of Task, optional
        The tasks to run instead of ``plan.tasks()`` (``calibrate`` repeats each task over seeds).
    check_adapters : bool
        Run :func:`preflight` first (off when the caller already did).
    memo : dict, optional
        Shared by the in-process tasks for seed-independent work (see
        :attr:`bsdfcheck.checks.CheckContext.memo`); ignored by other executors.
    task_timeout : float, optional
        Seconds one task may run when no ``executor`` is given; the tasks then run in worker
        processes (even for ``jobs == 1``) and a task past its time is killed and reported as an
        error (:class:`bsdfcheck.executor.WorkerPool`).

    Raises
    ------
    RunInterrupted
        On Ctrl-C; it carries the partial run.
    """
    if check_adapters:
        preflight(plan)
    todo = list(plan.tasks() if tasks is None else tasks)
    if on_start is not None:
        on_start(len(todo))
    done: list[CheckResult] = []

    def collect(r: CheckResult) -> None:
        done.append(r)
        if on_result is not None:
            on_result(r)

    t0 = time.perf_counter()
    created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    own = executor is None
    ex = make_executor(jobs, task_timeout) if executor is None else executor

    def result() -> RunResult:
        return RunResult(results=list(done), alpha=plan.alpha, n_tests=plan.n_statistical, plan=plan.to_dict(),
                         harness_version=__version__, runtime_s=time.perf_counter() - t0, created=created)

    try:
        run_tasks(todo, ex, collect, memo=memo)
    except KeyboardInterrupt:
        raise RunInterrupted(result()) from None
    finally:
        if own:
            ex.shutdown(cancel_futures=True)
    return result()


def options_for_result(plan: dict[str, Any], r: CheckResult) -> dict[str, Any]:
    """The validated check options of the plan case that produced ``r`` (``{}`` when none matches).

    ``plan`` is ``Plan.to_dict()`` as stored in a :class:`RunResult` (the re-test of the gate and
    the database's check settings use it).
    """
    from .plans import validate_options

    wi = (float(r.wi.get("theta_deg")), float(r.wi.get("phi_deg")))
    for case in plan.get("cases", []):
        if case.get("adapter") != r.adapter or r.check not in case.get("checks", []):
            continue
        if r.material_spec and r.material_spec not in case.get("materials", []):
            continue
        if any(abs(float(w[0]) - wi[0]) < 1e-9 and abs(float(w[1]) - wi[1]) < 1e-9 for w in case.get("wi", [])):
            return validate_options(dict(case.get("options", {})))
    return {}
