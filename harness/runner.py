"""Run a plan: the one place that turns a :class:`~bsdfcheck.plans.Plan` into a :class:`RunResult`.

The CLI (``check``, ``run``), the pytest plugin (``bsdf_check``) and ``calibrate`` all call
:func:`run_plan`; it expands the plan into tasks, runs them on an executor, reports each result
through a callback, and returns the results with the run's provenance (alpha, Sidak k, plan,
version, runtime, creation time).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor
from typing import TYPE_CHECKING, Any

from . import __version__
from .errors import AdapterError
from .executor import PoolParts, Task, cached_adapter, make_executor, run_tasks
from .results import CheckResult, RunResult

if TYPE_CHECKING:
    from .plans import Plan


class SignalInterrupt(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM) asked the run to stop; raised by the handlers of
    :func:`interrupt_signals`. A ``KeyboardInterrupt``, so every place that handles Ctrl-C handles it."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        super().__init__(self.signal_name)


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) during :func:`run_plan`; ``partial`` holds the results finished before
    it, marked ``interrupted`` (its ``interrupt_reason`` names the signal and the count)."""

    def __init__(self, partial: RunResult) -> None:
        super().__init__("interrupted")
        self.partial = partial


@contextlib.contextmanager
def interrupt_signals(signums: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[None]:
    """While active, SIGINT and SIGTERM raise :class:`SignalInterrupt` in the main thread.

    A signal whose disposition is ``SIG_IGN`` (e.g. SIGINT of a background job) stays ignored, and
    outside the main thread nothing is installed. The previous handlers are restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: Any) -> None:
        raise SignalInterrupt(signum)

    previous: dict[int, Any] = {}
    try:
        for signum in signums:
            old = signal.getsignal(signum)
            if old is signal.SIG_IGN or old is None:  # ignored, or installed outside Python: leave it
                continue
            previous[signum] = old
            signal.signal(signum, handler)
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def _interrupt_reason(exc: BaseException, done: int, total: int) -> str:
    name = getattr(exc, "signal_name", "SIGINT")
    return f"run interrupted by {name} after {done} of {total} checks"


def stop_executor(ex: Executor, grace_s: float = 5.0) -> None:
    """Stop an executor at once after an interrupt: cancel the pending futures and terminate the
    worker processes (their running tasks are abandoned) instead of waiting for them; SIGKILL for a
    worker still running ``grace_s`` seconds after its SIGTERM. Then the pool's result reads are ended
    (:meth:`bsdfcheck.executor.PoolParts.end_result_reads`): a worker killed while it wrote its result
    would otherwise leave the pool's manager thread waiting for the rest of that message, and the
    process waiting for that thread at exit."""
    parts = PoolParts.of(ex)  # read before shutdown(), which forgets them
    with contextlib.suppress(Exception):
        ex.shutdown(wait=False, cancel_futures=True)
    parts.stop(grace_s=grace_s)
    parts.end_result_reads()


def check_devices(plan: Plan) -> None:
    """Every ``device`` a case names (``--device``) exists: ``gpu`` on a machine without one is a
    BadInputError (exit 2) before anything runs, naming ``--device`` and the devices that exist.

    ``auto`` and ``cpu`` always pass (without OpenCL the reference runs its numpy path on the CPU).
    """
    from .errors import BadInputError

    wanted = {c.options.get("device") for c in plan.cases} - {None, "auto", "cpu"}
    if not wanted:
        return
    try:
        from bsdfcheck.reference_impl.opencl_backend import DeviceError, resolve_device
    except ImportError:  # pragma: no cover - the backend module ships with bsdfcheck
        raise BadInputError("--device", sorted(map(str, wanted))[0], "auto | cpu (no OpenCL backend)") from None
    for device in sorted(wanted, key=str):
        try:
            resolve_device(device)
        except ImportError:
            raise BadInputError("--device", device, "auto | cpu (pyopencl is missing: no OpenCL device)") from None
        except (DeviceError, ValueError) as exc:
            raise BadInputError("--device", device, f"auto | cpu | an existing device: {exc}") from None
    _check_reference_kernels(plan, wanted)


def _check_reference_kernels(plan: Plan, devices: set[Any]) -> None:
    """The reference's kernels build on each of ``devices`` for the materials of the cases that name it:
    a device whose OpenCL compiler refuses them is a BadInputError (exit 2, naming ``--device``) before
    anything runs, not an error in every check (``auto`` and ``cpu`` fall back instead: docs/adapters.md,
    "The reference adapter's kernels"). One build per model, sampling mode and precision; a material the
    adapter refuses is left to :func:`preflight`."""
    from bsdfcheck.adapters.reference import ReferenceAdapter

    from .errors import BadInputError

    seen: set[tuple[str, str, Any, str]] = set()
    for case in plan.cases:
        device = case.options.get("device")
        if case.adapter != "reference" or device not in devices:
            continue
        for material in case.materials:
            try:
                adapter = ReferenceAdapter(material, device=device)
            except Exception:  # noqa: BLE001 - preflight reports the material
                continue
            key = (adapter.material.model, adapter.material.sampling, adapter.precision, str(device))
            if key in seen:
                continue
            seen.add(key)
            try:
                _ = adapter.fast_path  # builds the kernels (BadInputError where the device's compiler refuses them)
            except BadInputError:
                raise
            except Exception:  # noqa: BLE001 - anything else (float64 asked of a device without it) the check reports
                continue


def preflight(plan: Plan) -> list[str]:
    """Construct every adapter of the plan once: bad materials fail fast (exit 2 or 3).

    Returns the lines to show the user: an adapter that cannot be constructed (``adapter error:
    ...``; the run goes on and reports its checks as adapter errors) and the material keys an
    adapter's constructor did not read (``warning: ...``, one per (adapter, material); with
    ``plan.strict_material`` those are a BadInputError instead: docs/plans.md, "Material keys").

    Raises
    ------
    BadInputError
        A material the adapter rejects, or an adapter spec that names nothing loadable.
    """
    from bsdfcheck.adapters.protocol import did_you_mean

    from .errors import BadInputError
    from .plans import check_sample_floor

    check_sample_floor(plan)
    check_devices(plan)

    warnings: list[str] = []
    seen: set[tuple[str, str]] = set()
    for case in plan.cases:
        for mat, spec in zip(case.materials, case.material_specs, strict=True):
            try:
                adapter = cached_adapter(case.adapter, mat, case.options.get("device"))
            except AdapterError as exc:  # its tasks become error results: the outputs are still written
                warnings.append(f"adapter error: {exc} (its checks are reported as adapter errors; exit 3)")
                continue
            warning = adapter.unused_material_warning()
            if warning is None or (case.adapter, spec) in seen:
                continue
            seen.add((case.adapter, spec))
            if plan.strict_material:
                unread = adapter.unused_material_keys()
                raise BadInputError(f"material key(s) of {spec}", unread, f"keys adapter {case.adapter} reads "
                                    f"(--strict-material){did_you_mean(unread, adapter.unused_material_hints())}")
            warnings.append(f"warning: {warning}")
    return warnings


def run_plan(
    plan: Plan,
    *,
    executor: Executor | None = None,
    jobs: int = 1,
    on_start: Callable[[int], None] | None = None,
    on_result: Callable[[CheckResult], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
    on_task_progress: Callable[[int, int], None] | None = None,
    tasks: Sequence[Task] | None = None,
    check_adapters: bool = True,
    memo: dict[Any, Any] | None = None,
    task_timeout: float | None = None,
    stop: threading.Event | None = None,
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
    on_progress : callable, optional
        ``on_progress(m)`` per chunk of ``m`` samples a check draws, within the tasks (in-process
        and on worker pools: :func:`bsdfcheck.executor.run_tasks`).
    on_task_progress : callable, optional
        ``on_task_progress(i, m)``: the same with the index ``i`` of the task (several tasks run at
        once on a pool).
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
    stop : threading.Event, optional
        Set from another thread to stop the run at the next task boundary, as Ctrl-C does
        (:func:`bsdfcheck.executor.run_tasks`; the service's job cancel and shutdown).

    Raises
    ------
    RunInterrupted
        On Ctrl-C (or a :class:`SignalInterrupt`, or once ``stop`` is set); it carries the partial run,
        marked ``interrupted``. Worker processes of an executor made here are terminated, not waited for.
    """
    own = executor is None
    # Made before the preflight: a worker pool's fork server imports the modules meanwhile.
    checks = {t.check for t in tasks} if tasks is not None else plan_checks(plan)
    ex = make_executor(jobs, task_timeout, checks=checks) if executor is None else executor
    done: list[CheckResult] = []
    stopped = False
    try:
        if check_adapters:
            preflight(plan)
        todo = list(plan.tasks() if tasks is None else tasks)
        if on_start is not None:
            on_start(len(todo))

        def collect(r: CheckResult) -> None:
            done.append(r)
            if on_result is not None:
                on_result(r)

        t0 = time.perf_counter()
        created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")

        def result() -> RunResult:
            return RunResult(results=list(done), alpha=plan.alpha, n_tests=plan.n_statistical, plan=plan.to_dict(),
                             harness_version=__version__, runtime_s=time.perf_counter() - t0, created=created)

        try:
            run_tasks(todo, ex, collect, memo=memo, on_progress=on_progress, on_task_progress=on_task_progress,
                      stop=stop)
        except KeyboardInterrupt as exc:
            if own:
                stop_executor(ex)
                stopped = True
            partial = dataclasses.replace(result(), interrupted=True,
                                          interrupt_reason=_interrupt_reason(exc, len(done), len(todo)))
            raise RunInterrupted(partial) from None
    except BaseException:
        if own and not stopped:  # bad input in the preflight, an interrupt before the tasks: do not wait
            stop_executor(ex)
            stopped = True
        raise
    finally:
        if own and not stopped:
            ex.shutdown(cancel_futures=True)
    return result()


def plan_checks(plan: Plan) -> set[str]:
    """The names of the checks ``plan`` runs (for a worker pool's imports:
    :func:`bsdfcheck.executor.worker_preload`)."""
    return {c for case in plan.cases for c in case.checks}


@contextlib.contextmanager
def local_pool(jobs: int, task_timeout: float | None = None,
               checks: Iterable[str] | None = None) -> Iterator[Executor | None]:
    """The worker pool of a local run of ``jobs`` workers (``--jobs``, ``--task-timeout``), made at
    once, so that its fork server imports while the caller does its own work (the preflight), and
    handed to :func:`run_plan` as its ``executor``; ``None`` where the run is in-process (one job
    and no timeout). On an exception (an interrupt, bad input) the workers are stopped at once
    (:func:`stop_executor`), else shut down; a caller that catches :class:`RunInterrupted` inside
    calls :func:`stop_executor` itself. ``checks``: the checks it will run (:func:`plan_checks`).
    """
    if jobs <= 1 and task_timeout is None:
        yield None
        return
    ex = make_executor(jobs, task_timeout, checks=checks)
    try:
        yield ex
    except BaseException:
        stop_executor(ex)
        raise
    ex.shutdown(cancel_futures=True)


def options_for_result(plan: dict[str, Any], r: CheckResult) -> dict[str, Any]:
    """The validated check options of the plan case that produced ``r`` (``{}`` when none matches).

    ``plan`` is ``Plan.to_dict()`` as stored in a :class:`RunResult` (the re-test of the gate and
    the database's check settings use it).
    """
    from .plans import validate_options

    wi = (float(r.wi["theta_deg"]), float(r.wi["phi_deg"]))
    for case in plan.get("cases", []):
        if case.get("adapter") != r.adapter or r.check not in case.get("checks", []):
            continue
        if r.material_spec and r.material_spec not in case.get("materials", []):
            continue
        if any(abs(float(w[0]) - wi[0]) < 1e-9 and abs(float(w[1]) - wi[1]) < 1e-9 for w in case.get("wi", [])):
            return validate_options(dict(case.get("options", {})))
    return {}
