"""Run many checks through one ``concurrent.futures``-style executor.

A :class:`Task` is plain, picklable data; :func:`run_task` builds the adapter inside the worker,
so the same task list runs serially, on local processes, or on any executor with the
``concurrent.futures.Executor`` interface (a Dask ``distributed.Client.get_executor()`` works the
same way) without other changes.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import itertools
import json
import math
import os
import re
import signal
import time
import zlib
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Executor, Future, wait
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .errors import AdapterError, show_backend_warnings
from .results import CheckResult, IncidentDirection, Status, worst_channel

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor
    from threading import Event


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
        """Identity of the task: adapter spec, material, wi and check."""
        return self._key(self.adapter_spec)

    @property
    def seed_key(self) -> str:
        """:attr:`key` with the folders of the paths in the adapter spec and in an ``@file.xml``
        material left out: what :func:`task_seed` derives the task's seed from, so that the same
        adapter or material file run from another checkout or a temporary copy
        (``/tmp/x/adapter.py:Cls`` and ``src/adapter.py:Cls``, ``@/tmp/x/bsdf.xml`` and ``@bsdf.xml``)
        draws the same streams."""
        m = self._material_key()
        return self._key(spec_without_folders(self.adapter_spec),
                         "@" + spec_without_folders(m[1:]) if m.startswith("@") else m)

    def _material_key(self) -> str:
        return self.material_spec or json.dumps(self.material, sort_keys=True)

    def _key(self, adapter_spec: str, material_key: str | None = None) -> str:
        m = self._material_key() if material_key is None else material_key
        return f"{adapter_spec}|{m}|{self.wi[0]},{self.wi[1]}|{self.check}"


def spec_without_folders(spec: str) -> str:
    """An adapter spec with each path's folders removed (``exec:/opt/r/prog`` -> ``exec:prog``,
    ``C:\\a\\b.py:Cls`` -> ``C:b.py:Cls``); specs without a path (``reference``, ``pkg.mod:Cls``) unchanged."""
    return re.sub(r"[^:\s]*[/\\]", "", spec)


#: The run seeds ``--seed`` and plans accept: the full unsigned 64-bit range.
SEED_MAX = 2**64 - 1


def task_seed(run_seed: int, key: str) -> int:
    """Seed of one task: stable under adding or reordering other tasks of a run.

    Every run seed in ``0 .. 2**64 - 1`` gives its own tasks' seeds: below ``2**32`` the entropy is
    ``[run_seed, crc32(key)]`` (the seeds of earlier releases, unchanged); above it the high word is
    appended as a third entry, so ``2**32 + 1`` no longer repeats the run of ``1`` (a 3-word entropy
    never equals a 2-word one: its last word is non-zero).
    """
    seed = int(run_seed)
    if not 0 <= seed <= SEED_MAX:
        raise ValueError(f"run seed {seed} outside 0..2**64-1")
    entropy = [seed & 0xFFFFFFFF, zlib.crc32(key.encode())]
    if seed >> 32:
        entropy.append(seed >> 32)
    import numpy as np  # here, not at the top: the CLI imports this module before a command needs numpy

    ss = np.random.SeedSequence(entropy)
    return int(ss.generate_state(1, dtype=np.uint32)[0])


_ADAPTERS: dict[str, Any] = {}


def cached_adapter(spec: str, material: dict[str, Any], device: str | int | None = None):
    """The adapter for ``(spec, material)`` on OpenCL device ``device`` (the ``device`` option),
    constructed once per process (the preflight's instance serves the in-process tasks; a worker
    builds its own)."""
    from bsdfcheck.adapters.loader import load_adapter

    k = spec + "|" + json.dumps(material, sort_keys=True) + "|" + str(device)
    if k not in _ADAPTERS:
        if len(_ADAPTERS) > 32:
            _ADAPTERS.clear()
        _ADAPTERS[k] = load_adapter(spec, material, device) if device is not None else load_adapter(spec, material)
    return _ADAPTERS[k]


def error_result(task: Task, reason: str, runtime_s: float = 0.0) -> CheckResult:
    """The ``status == 'error'`` result of ``task`` (an adapter error, a dead worker, a timeout)."""
    return status_result(task, Status.ERROR, reason, runtime_s)


def not_applicable_result(task: Task, reason: str, runtime_s: float = 0.0) -> CheckResult:
    """The ``status == 'not_applicable'`` result of ``task`` (the check raised ``NotApplicable``)."""
    return status_result(task, Status.NOT_APPLICABLE, reason, runtime_s)


def status_result(task: Task, status: Status, reason: str, runtime_s: float = 0.0) -> CheckResult:
    """A result of ``task`` with ``status`` and ``reason`` and no figures (nothing was measured)."""
    return CheckResult(
        check=task.check,
        material=dict(task.material),
        material_spec=task.material_spec,
        wi=IncidentDirection(*task.wi).to_dict(),
        status=status,
        p_value=None,
        statistic=None,
        dof=None,
        samples=task.samples,
        alpha=task.alpha,
        runtime_s=runtime_s,
        adapter=task.adapter_spec,
        seed=task.seed,
        reason=reason,
    )


def describe_task(task: Task) -> str:
    """``chi2 for ggx:alpha=0.3 wi=(45,30) (adapter 'x.py:Cls')``: a task, for messages."""
    m = task.material_spec or json.dumps(task.material, sort_keys=True)
    return f"{task.check} for {m} wi=({task.wi[0]:g},{task.wi[1]:g}) (adapter '{task.adapter_spec}')"


def run_task(task: Task, memo: dict[Any, Any] | None = None,
             progress: Callable[[int], None] | None = None) -> CheckResult:
    """Run one task; adapter failures become a result with ``status == 'error'``, a check that
    raises :class:`~bsdfcheck.checks.base.NotApplicable` one with ``status == 'not_applicable'``.

    ``memo`` is handed to the check as :attr:`CheckContext.memo <bsdfcheck.checks.CheckContext>`
    (a dict shared across in-process tasks for work that does not depend on the seed), ``progress``
    as :attr:`CheckContext.progress <bsdfcheck.checks.CheckContext>` (``progress(m)`` per chunk of
    ``m`` samples drawn).

    Adapter code is called through :class:`~bsdfcheck.adapters.protocol.CheckedAdapter`, which
    turns any exit from it (``SystemExit`` too) into an :class:`AdapterError`; a ``SystemExit``
    that escapes anyway (adapter code a check called directly, a callback) is caught here:
    a task never ends the run. ``KeyboardInterrupt`` is the user's and propagates.
    """
    from .checks import REGISTRY, CheckContext, NotApplicable
    from .checks.transmission import wi_not_applicable

    t0 = time.perf_counter()
    wi = IncidentDirection(*task.wi)
    try:
        adapter = cached_adapter(task.adapter_spec, task.material, task.options.get("device"))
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
            progress=progress,
        )
        below = wi_not_applicable(ctx)  # wi below the horizon of a one-sided BSDF (docs/math.md 10)
        if below is not None:
            raise NotApplicable(below)
        spec = REGISTRY[task.check]
        if spec.smooth and adapter.is_delta_only(wi.vector):
            raise NotApplicable("every sampled direction is a delta component: the smooth checks do not apply "
                                "(the delta check tests it)")
        channels = adapter.channels_at(ctx.wi_vector) if spec.per_channel and not spec.one_pass else 1
        if channels > 1:
            per = [spec.fn(dataclasses.replace(ctx, adapter=adapter.channel(c))) for c in range(channels)]
            result = worst_channel(per, channels)
        else:
            result = spec.fn(ctx)
        unused = adapter.unused_material_keys()  # read by the constructor or the calls so far
        return dataclasses.replace(result, unused_material_keys=unused) if unused else result
    except NotApplicable as exc:
        return not_applicable_result(task, exc.reason, time.perf_counter() - t0)
    except AdapterError as exc:
        return error_result(task, f"adapter error: {exc}", time.perf_counter() - t0)
    except SystemExit as exc:
        return error_result(task, f"adapter error: adapter '{task.adapter_spec}' called sys.exit({exc.code!r}) "
                                  f"during {task.check}", time.perf_counter() - t0)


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


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the platform has one)."""
    counter = getattr(os, "process_cpu_count", None)  # Python >= 3.13
    if counter is not None:
        return max(1, counter() or 1)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def cap_jobs(jobs: int, warn: Callable[[str], None] | None = None) -> int:
    """``jobs`` limited to :func:`usable_cpus` (more workers than CPUs only add memory and contention).

    ``warn(message)`` is called when the value is capped.
    """
    n = usable_cpus()
    if jobs > n:
        if warn is not None:
            warn(f"--jobs {jobs} is more than the {n} CPU(s) this process may use; using {n} worker(s)")
        return n
    return max(1, jobs)


# --- worker processes that may die -------------------------------------------------------------
_STARTS: Any = None  # in a worker of a WorkerPool: the queue of its reports to the parent (starts, progress)

#: Modules the fork server of a :class:`WorkerPool` imports once, before any worker exists: each
#: worker is forked from it with them loaded, instead of importing them itself (about 1 s of CPU per
#: worker). Only imports: no OpenCL platform is opened and no thread pool but OpenBLAS's is started
#: there (a worker limits OpenBLAS at run time, :func:`bsdfcheck.worker_env.init_worker`; pocl
#: reads its limits when a worker first opens the platform). A module missing here is skipped.
#: These are what every check's task imports; :data:`CHECK_PRELOAD` adds the modules of some checks.
#: ``bsdfcheck.scipy_preload`` is scipy.special imported as :func:`bsdfcheck.scipy_modules.load_scipy` does.
WORKER_PRELOAD = (
    "numpy", "bsdfcheck.scipy_preload", "pyopencl",
    "bsdfcheck.worker_env", "bsdfcheck.executor", "bsdfcheck.checks", "bsdfcheck.integration",
    "bsdfcheck.statistics", "bsdfcheck.lobe_domain", "bsdfcheck.slope_domain", "bsdfcheck.adapters.loader",
    "bsdfcheck.adapters.reference", "bsdfcheck.reference_impl.fast_conductor",
    "bsdfcheck.reference_impl.opencl_backend",
)

#: Modules the fork server imports as well when the run has one of these checks: ``scipy.stats``
#: (with the ``scipy.optimize``, ``scipy.integrate`` and ``scipy.linalg`` it loads: about 0.4 s, on
#: the path to the first task, since no worker exists before the server has imported everything) is
#: imported by these checks only (reciprocity's Sobol sequence, the binomial tests of pdf-integral and delta);
#: chi2, weight, furnace, stability and diff never load it (their normal and chi-square tails are
#: ``scipy.special``'s, :mod:`bsdfcheck.statistics`). A check missing here still runs: its worker imports
#: what it needs on its first task.
CHECK_PRELOAD: dict[str, tuple[str, ...]] = {
    "reciprocity": ("scipy.stats",), "pdf-integral": ("scipy.stats",), "delta": ("scipy.stats",),
}


def worker_preload(checks: Iterable[str] | None = None) -> list[str]:
    """The fork server's imports for a run of ``checks``: :data:`WORKER_PRELOAD` and the
    :data:`CHECK_PRELOAD` entries of ``checks`` (``None``: of every check, for a pool that does not
    know its tasks)."""
    wanted = CHECK_PRELOAD.keys() if checks is None else set(checks)
    extra = sorted({m for c in wanted for m in CHECK_PRELOAD.get(c, ())})
    return [*WORKER_PRELOAD, *(m for m in extra if m not in WORKER_PRELOAD)]


def worker_context(method: str | None = None, checks: Iterable[str] | None = None) -> Any:
    """The multiprocessing context of :class:`WorkerPool` workers.

    ``forkserver`` where the platform has it (Linux, macOS): a server process started once per
    parent imports :func:`worker_preload` of ``checks``, and every worker is forked from that clean
    process (never from the parent, whose OpenCL and thread state a fork would copy); else ``spawn``.
    ``method`` forces one of the two. The imports are fixed when the server starts: a server that
    runs already keeps its own.
    """
    import multiprocessing  # imported where used: a --jobs 1 run starts no pool (start-up)

    if method is None:
        method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    if method not in ("forkserver", "spawn"):
        raise ValueError(f"worker start method must be forkserver or spawn, not {method!r}")
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(worker_preload(checks))
    return ctx


def start_worker_server(method: str | None = None, checks: Iterable[str] | None = None) -> str:
    """Start the fork server of :class:`WorkerPool` workers now, without waiting for its imports
    (:func:`worker_preload` of ``checks``), so that they run while this process works on; returns
    the start method (``spawn``: nothing to start). One server serves every pool of this process; a
    call when it runs does nothing. The CLI calls this as soon as it has parsed ``--jobs N``."""
    ctx = worker_context(method, checks)
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()
    return ctx.get_start_method()


def stop_worker_server() -> bool:
    """Stop this process's fork server now, if one runs (SIGTERM, then reap it); returns whether one ran.

    The server shares this process's stdout and stderr and keeps them open until it exits. Left to
    itself it exits only once it notices that this process has gone: after its imports
    (:func:`worker_preload`, for a command that ended early on bad input found after
    :func:`start_worker_server`), and then through the interpreter's finalization with numpy, SciPy
    and pyopencl loaded (~0.1 s here). A pipe that reads the command's output stays open that long,
    so the CLI stops the server when a command is done (:func:`bsdfcheck.cli.main`; jobs30 with
    ``--jobs 2`` read through a pipe: 2.68 -> 2.54 s, medians of 6 alternating runs). SIGTERM ends it
    at once (it has no handler for it). A later pool starts a new server.
    """
    import sys

    server = getattr(sys.modules.get("multiprocessing.forkserver"), "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)
    stop = getattr(server, "_stop", None)  # closes its alive pipe, waits for it, forgets its address
    if pid is None or stop is None:
        return False
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    with contextlib.suppress(OSError):
        stop()
    return True


def _init_worker(starts: Any) -> None:
    """Initializer of a :class:`WorkerPool` worker: remember the report queue, ignore SIGINT
    (:func:`ignore_sigint`); on SIGTERM (sent by a timeout, by the pool when another worker died, or
    by the parent when it is interrupted) stop the ``exec:`` programs it started and exit."""
    global _STARTS
    _STARTS = starts
    ignore_sigint()
    show_backend_warnings()

    def on_term(_signum: int, _frame: Any) -> None:
        try:
            from bsdfcheck.adapters.process import kill_all_groups

            kill_all_groups()
        finally:  # die of the signal itself, so the exit code reads as SIGTERM (not as a crash)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            os._exit(128 + signal.SIGTERM)

    signal.signal(signal.SIGTERM, on_term)


#: A worker's memo (:attr:`bsdfcheck.checks.CheckContext.memo`): the seed-independent work of its tasks
#: (chi2's cell integrals, the weak furnace's integrals, stability's probe rows), kept across the tasks it
#: runs as the in-process run keeps its own; cleared past :data:`_WORKER_MEMO_MAX` entries.
_WORKER_MEMO: dict[Any, Any] = {}
_WORKER_MEMO_MAX = 256


def worker_memo() -> dict[Any, Any]:
    """This worker process's memo (:data:`_WORKER_MEMO`), bounded."""
    if len(_WORKER_MEMO) > _WORKER_MEMO_MAX:
        _WORKER_MEMO.clear()
    return _WORKER_MEMO


def _run_in_worker(task: Task, token: int, progress: bool = False) -> CheckResult:
    """Tell the parent that this worker starts ``token``, then run the task with this worker's memo
    (:func:`worker_memo`); with ``progress``, report each chunk of samples it draws (``(token, pid, m)``
    on the same queue)."""
    report = None
    if _STARTS is not None:
        starts = _STARTS
        starts.put((token, os.getpid()))
        if progress:
            pid = os.getpid()

            def report(m: int) -> None:
                starts.put((token, pid, int(m)))
    return run_task(task, worker_memo(), progress=report)


def exited_workers(procs: dict[int, Any]) -> set[int]:
    """The pids in ``procs`` (worker ``multiprocessing.Process`` objects by pid) of the processes that
    have exited, whether or not anything has reaped them: an exit code already read, or a sentinel
    that is ready (a spawned worker's sentinel is a pipe whose write end only the worker holds; a
    forked worker's is the pipe on which the fork server writes its exit status). Nothing is read
    from the sentinels (``connection.wait`` with no timeout only polls them): the pool's manager
    thread, which waits on them too and reads the status when it joins the workers, still gets it."""
    from multiprocessing.connection import wait as ready

    done, sentinels = set(), {}
    for pid, proc in list(procs.items()):
        popen = getattr(proc, "_popen", None)
        if popen is None:
            continue
        if popen.returncode is not None:
            done.add(pid)
            continue
        with contextlib.suppress(ValueError):  # a closed process object
            sentinels[proc.sentinel] = pid
    if sentinels:
        with contextlib.suppress(OSError, ValueError):
            done.update(sentinels[s] for s in ready(list(sentinels), timeout=0))
    return done


def _death(exitcode: int | None) -> str:
    if exitcode is None:
        return "worker process died"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown signal"
        return f"worker process died (signal {-exitcode}, {name})"
    return f"worker process exited with status {exitcode}"


class WorkerPool(Executor):
    """A process pool that :func:`run_tasks` can replace when a worker dies.

    Workers are forked from a fork server that has the heavy modules loaded
    (:func:`worker_context`; ``spawn`` where there is none); the server is started when the pool is
    made, so its imports overlap with the parent's own work (the preflight) before the first task.
    It knows which worker runs which task (each worker reports ``(token, pid)`` on a queue when it
    starts one, and ``(token, pid, samples)`` as a task draws samples), so a crash (a segfault,
    ``os._exit``, the OOM killer) or a timeout is charged to the task that caused it and the other
    tasks are resubmitted to a fresh pool.

    Parameters
    ----------
    workers : int
        Worker processes.
    task_timeout : float, optional
        Seconds one task may run in its worker before the worker is killed (SIGTERM, then SIGKILL
        after :attr:`grace_s`) and the task reported as an error.
    threads : int, optional
        Threads each worker's pocl, OpenMP and BLAS may use (default: the usable CPUs divided by
        ``workers``, at least 1), set in the worker before it loads them
        (:mod:`bsdfcheck.worker_env`); variables the user set are kept.
    start_method : str, optional
        ``forkserver`` or ``spawn`` (default: :func:`worker_context`'s choice).
    checks : iterable of str, optional
        The checks the pool will run, for the fork server's imports (:func:`worker_preload`;
        default: every check's) when this pool starts it.

    Workers see the parent's environment as it was when the pool was made (a forked worker gets it
    set over the fork server's older one: :func:`bsdfcheck.worker_env.init_forked_worker`), with
    the thread limits added.
    """

    grace_s = 2.0

    def __init__(self, workers: int, task_timeout: float | None = None, threads: int | None = None,
                 start_method: str | None = None, checks: Iterable[str] | None = None):
        from .worker_env import thread_limits, threads_per_worker

        self.workers = max(1, int(workers))
        self.task_timeout = task_timeout
        self.threads = threads_per_worker(usable_cpus(), self.workers) if threads is None else max(1, int(threads))
        self.thread_env = thread_limits(self.threads)
        self._environ = dict(os.environ)
        checks = None if checks is None else sorted(set(checks))
        self._ctx = worker_context(start_method, checks)
        # The fork server starts now (it does not wait for it): its imports run while the caller works on.
        self.start_method = start_worker_server(self._ctx.get_start_method(), checks)
        self._pool: ProcessPoolExecutor | None = None
        self._starts: Any = None
        self._procs: dict[int, Any] = {}
        self.generation = 0
        self._start()

    def _start(self) -> None:
        from concurrent.futures import ProcessPoolExecutor

        from .worker_env import init_forked_worker, init_worker

        self._starts = self._ctx.SimpleQueue()
        # init_worker sets the thread limits before _init_worker's module (and numpy) is imported.
        then = (f"{__name__}:_init_worker", self._starts)
        init: Any = init_worker  # a forked worker takes the environment first: two signatures
        args: tuple[Any, ...] = (self.thread_env, *then)
        if self.start_method == "forkserver":
            init, args = init_forked_worker, (self._environ, self.thread_env, *then)
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx, initializer=init,
                                         initargs=args)
        self._procs = {}
        self.generation += 1

    def submit(self, fn, /, *args, **kwargs) -> Future:  # noqa: D102
        assert self._pool is not None
        fut = self._pool.submit(fn, *args, **kwargs)
        self._procs.update(getattr(self._pool, "_processes", None) or {})
        return fut

    def reports(self) -> list[tuple[int, ...]]:
        """The reports received since the last call, in order: ``(token, pid)`` when a worker starts
        task ``token``, ``(token, pid, m)`` when it has drawn ``m`` more samples of it."""
        out = []
        try:
            while not self._starts.empty():
                out.append(self._starts.get())
        except (OSError, EOFError, ValueError):
            pass
        return out

    def started(self) -> list[tuple[int, int]]:
        """The ``(token, pid)`` start reports received since the last call (progress reports dropped)."""
        return [r for r in self.reports() if len(r) == 2]

    def exitcode(self, pid: int) -> int | None:
        """Exit code of worker ``pid`` (negative: the signal), ``None`` while it runs or if unknown."""
        proc = self._procs.get(pid)
        if proc is None:
            return None
        if self.start_method == "forkserver":
            # A forked worker's status is one message on a pipe from the fork server: polling it here
            # while the pool's manager thread joins the workers of a broken pool can lose it (the
            # thread that reads second gets EOF and stores 255). Read what that join stored instead.
            popen = getattr(proc, "_popen", None)
            return None if popen is None else popen.returncode
        try:
            return proc.exitcode
        except ValueError:
            return None

    def kill(self, pid: int) -> None:
        """Stop worker ``pid``: SIGTERM (it stops its ``exec:`` programs), SIGKILL after the grace time
        (:meth:`PoolParts.stop`, which sees the exit without reaping it; a pid this pool never ran is left alone)."""
        PoolParts({pid: self._procs[pid]} if pid in self._procs else {}).stop(grace_s=self.grace_s)

    def exited(self) -> set[int]:
        """The pids of this pool's workers that have exited, reaped or not (:func:`exited_workers`).
        Workers of the pools :meth:`replace` dropped are not included."""
        return exited_workers(getattr(self._pool, "_processes", None) or {})

    def broken(self) -> bool:
        """Whether the pool has reported itself broken (its manager thread saw a worker die)."""
        return bool(getattr(self._pool, "_broken", False))

    def stop_after_death(self, dead: Iterable[int]) -> tuple[set[int], bool]:
        """End a pool whose workers ``dead`` died without the pool noticing: stop the other workers
        (SIGTERM, so that they stop their ``exec:`` programs; SIGKILL after :attr:`grace_s`), then end
        the result reads (:meth:`PoolParts.end_result_reads`) so that the manager thread marks the pool
        broken and fails its futures. Returns the pids it stopped and whether the manager ended.

        A worker killed while it writes its result (a message over 16 KiB goes out as its length,
        then its bytes) leaves the manager thread reading bytes that never come; until every write
        end of the result pipe is closed it sees no end of file, and each live worker holds one (it
        may also wait for the queue's write lock, which the dead worker held). No worker is started
        meanwhile: the caller submits nothing, and the manager, blocked, adjusts nothing.
        """
        parts = PoolParts.of(self)
        dead = set(dead)
        stopped = parts.stop([pid for pid in parts.processes if pid not in dead], self.grace_s)
        return stopped, parts.end_result_reads()

    def replace(self) -> None:
        """Drop the (broken) pool and start a fresh one."""
        old, procs = self._pool, dict(self._procs)
        if old is not None:
            old.shutdown(wait=False, cancel_futures=True)
        for proc in procs.values():
            with contextlib.suppress(Exception):
                if proc.exitcode is None:
                    proc.kill()
        self._start()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:  # noqa: D102
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)


@dataclass(frozen=True)
class PoolParts:
    """What stopping a process pool at once needs of it, read before its ``shutdown()`` forgets them:
    its worker processes, the manager threads that read their results, and this process's own write
    ends of the result pipes (:meth:`end_result_reads`). For a ``ProcessPoolExecutor`` or a
    :class:`WorkerPool` (the pool it wraps); empty for other executors."""

    processes: dict[int, Any] = field(default_factory=dict)
    managers: tuple[Any, ...] = ()
    writers: tuple[Any, ...] = ()

    @classmethod
    def of(cls, ex: Executor) -> PoolParts:
        """The parts of ``ex``'s process pool (call it before ``ex.shutdown()``)."""
        procs: dict[int, Any] = {}
        managers, writers = [], []
        for owner in (ex, getattr(ex, "_pool", None)):  # a ProcessPoolExecutor, or a pool that wraps one
            procs.update(getattr(owner, "_processes", None) or {})
            manager = getattr(owner, "_executor_manager_thread", None)
            writer = getattr(getattr(owner, "_result_queue", None), "_writer", None)
            if manager is not None:
                managers.append(manager)
            if writer is not None:
                writers.append(writer)
        return cls(procs, tuple(managers), tuple(writers))

    def stop(self, pids: Iterable[int] | None = None, grace_s: float = 5.0) -> set[int]:
        """SIGTERM the worker processes ``pids`` (default: all of them), SIGKILL those still running
        ``grace_s`` seconds later, and wait up to 1 s more for those; returns the pids.

        Their exits are seen without reaping them (:func:`exited_workers`): the pool's manager thread may
        still be alive and read a worker's exit status itself, and two readers of a fork server's status
        pipe would race for it. SIGTERM first, so that a worker stops its ``exec:`` adapter programs."""
        procs = {pid: self.processes[pid] for pid in (self.processes if pids is None else pids)
                 if pid in self.processes}
        for proc in procs.values():
            with contextlib.suppress(Exception):
                proc.terminate()
        for limit, last in ((grace_s, False), (1.0, True)):
            deadline = time.monotonic() + limit
            while set(procs) - exited_workers(procs) and time.monotonic() < deadline:
                time.sleep(0.05)
            if last:
                break
            for pid in set(procs) - exited_workers(procs):
                with contextlib.suppress(Exception):
                    procs[pid].kill()
        return set(procs)

    def end_result_reads(self, timeout: float = 5.0) -> bool:
        """After the workers are dead: close this process's write ends of the result pipes, then join
        the manager threads for at most ``timeout`` seconds; returns whether they all ended.

        A worker killed while it writes its result (SIGTERM on Ctrl-C between the two writes of a
        message over 16 KiB, or within a payload write that waits for room in the pipe; a chi2
        result is ~60 KB) leaves a message whose length was sent and whose bytes never come. The
        pool's manager thread, reading it, then waits for them forever: a pipe's read sees end of
        file only when every write end is closed, and this process holds one (the ``SimpleQueue``
        it made for the workers; it never writes to it). concurrent.futures joins that non-daemon
        thread at interpreter exit without a limit, so the run printed its summary and never ended.
        With the last write end closed, the read ends (EOF), the manager marks the pool broken,
        reaps the dead workers and returns. The join is bounded all the same: the manager may only
        reap dead processes by then, but a worker the kernel cannot kill would keep its write end.
        Nothing writes to the pipe after the workers are gone: the pool is shut down (no worker
        is started after ``shutdown()``), or, in the middle of a run
        (:meth:`WorkerPool.stop_after_death`), nothing is submitted to it and its manager thread,
        blocked in the read, starts none."""
        for writer in self.writers:
            with contextlib.suppress(OSError):
                writer.close()
        deadline = time.monotonic() + timeout
        for manager in self.managers:
            manager.join(max(0.0, deadline - time.monotonic()))
        return not any(m.is_alive() for m in self.managers)


def make_executor(jobs: int = 1, task_timeout: float | None = None,
                  warn: Callable[[str], None] | None = None, checks: Iterable[str] | None = None) -> Executor:
    """The executor for ``jobs`` workers.

    ``SerialExecutor`` (in-process) for one job without a timeout; otherwise a :class:`WorkerPool`
    of ``jobs`` spawned workers, capped to the usable CPUs (:func:`cap_jobs`, ``warn`` gets the
    message). With ``task_timeout`` even ``jobs == 1`` runs in a worker process: a hung task can
    only be stopped by killing the process it runs in. ``checks``: the checks the pool will run
    (its fork server's imports: :func:`worker_preload`).
    """
    if task_timeout is not None and not (task_timeout > 0):
        raise ValueError(f"task_timeout must be > 0 seconds, not {task_timeout!r}")
    jobs = cap_jobs(jobs, warn)
    if jobs <= 1 and task_timeout is None:
        return SerialExecutor()
    return WorkerPool(jobs, task_timeout=task_timeout, checks=checks)


#: Run time per sample of a check relative to the others, for the order in which a pool hands tasks
#: out: chi2 bins in the adapter's (kernel) histogram, the others call the protocol per sample; at 1e6
#: on the reference chi2 took 0.02-0.15 s, weight 0.16-0.5 s (benchmarks/plans/jobs30.toml, one worker
#: of two), reciprocity, furnace and stability 0.25-0.4 s (benchmarks/bench_checks.py).
CHECK_COST = {"chi2": 0.2}


def task_cost(task: Task) -> float:
    """The expected run time of ``task`` in arbitrary units: its samples times :data:`CHECK_COST`."""
    return float(task.samples) * CHECK_COST.get(task.check, 1.0)


def longest_first(tasks: list[Task]) -> list[int]:
    """The indexes of ``tasks`` by :func:`task_cost`, largest first, ties in task order (so the
    short tasks fill the workers at the end instead of one long task running alone)."""
    return sorted(range(len(tasks)), key=lambda i: -task_cost(tasks[i]))


#: How far into the queue (:func:`longest_first` order) a :class:`WorkerPool` run looks for a task that
#: suits the worker likely to take it (:func:`pick_warm`).
WARM_SCAN = 64


def warm_key(task: Task) -> str:
    """What a worker process sets up once and reuses across its tasks: the adapter spec, the material
    and the device (the adapter, its OpenCL programs, kernels and per-material tables: about 0.05 s of
    CPU per material on the reference, in each worker that runs one of its tasks)."""
    return f"{task.adapter_spec}|{task._material_key()}|{task.options.get('device')}"


def pick_warm(costs: list[float], keys: list[str], todo: Iterable[int], warm: set[str], claimed: set[str],
              scan: int = WARM_SCAN) -> int:
    """The position in ``todo`` (task indexes in :func:`longest_first` order) of the task to hand out next.

    Among the first ``scan`` tasks that cost (``costs``, :func:`task_cost`) what the first one costs, so
    that the order by cost holds: the first whose :func:`warm_key` (``keys``) is in ``warm`` (the keys the
    worker likely to take it has run), else the first whose key no worker has run and no task in flight
    has (not in ``claimed``), else the first. The tasks of one material thus go to one worker where the
    timing allows, instead of every worker setting up every material; which worker runs a task never
    changes its result.
    """
    fresh = None
    first_cost = None
    for pos, i in enumerate(itertools.islice(todo, scan)):
        if first_cost is None:
            first_cost = costs[i]
        elif costs[i] != first_cost:
            break
        if keys[i] in warm:
            return pos
        if fresh is None and keys[i] not in claimed:
            fresh = pos
    return 0 if fresh is None else fresh


def _window_for(executor: Executor) -> int:
    """Twice the workers; on a :class:`WorkerPool` one more than its workers: one task waits for the
    first worker whose task ends, and each next one is chosen for the worker likely to take it
    (:func:`pick_warm`) when the one before is taken."""
    if isinstance(executor, WorkerPool):
        return executor.workers + 1
    workers = getattr(executor, "workers", None) or getattr(executor, "_max_workers", None) or usable_cpus()
    return 2 * int(workers)


class StopRequested(KeyboardInterrupt):
    """The ``stop`` event of :func:`run_tasks` was set: the run stops at a task boundary, as on Ctrl-C
    (:func:`bsdfcheck.runner.run_plan` raises :class:`~bsdfcheck.runner.RunInterrupted` with the partial run)."""

    #: How :func:`bsdfcheck.runner.run_plan` names the cause in ``interrupt_reason``.
    signal_name = "a stop request"

    def __init__(self) -> None:
        super().__init__("stop requested")


def run_tasks(
    tasks: Iterable[Task],
    executor: Executor | None = None,
    on_result: Callable[[CheckResult], None] | None = None,
    memo: dict[Any, Any] | None = None,
    window: int | None = None,
    on_progress: Callable[[int], None] | None = None,
    on_task_progress: Callable[[int, int], None] | None = None,
    stop: Event | None = None,
) -> list[CheckResult]:
    """Run tasks on ``executor`` (serial by default); results keep the order of ``tasks``.

    ``memo`` (see :func:`run_task`) is used by the in-process :class:`SerialExecutor` only: worker
    processes cannot share it; each worker of a :class:`WorkerPool` keeps a memo of its own
    (:func:`worker_memo`). ``on_progress(m)`` is called per chunk of ``m`` samples a check
    draws (:func:`run_task`'s ``progress``), and ``on_task_progress(i, m)`` with the index ``i`` of
    the task in ``tasks`` (several run at once on a pool): in-process, and from the workers of a
    :class:`WorkerPool` (reported on its queue, delivered while the loop polls, about every
    ``0.1 s``); other executors report whole tasks only.

    On other executors at most ``window`` tasks (default twice the workers) are submitted and not yet
    finished at any time, so memory does not grow with the plan; they are handed out longest first
    (:func:`longest_first`). ``on_result`` is called in task order. On a :class:`WorkerPool` a worker that
    dies (or a task that exceeds its timeout) turns only its own task into an error result; the pool is
    replaced and the unfinished tasks are resubmitted (a worker killed while it wrote its result, which the
    pool never reports, too: ``_Scheduler._check_deaths``). A worker death that cannot be charged to one task
    puts the tasks it may have hit on probation: they are retried one at a time, and a task that crashes its
    worker twice is reported as an error (no task is retried more than once). On a plain executor a broken
    pool turns each lost task into an error result. An executor with a ``run_tasks(tasks, on_result,
    window)`` method of its own (:class:`bsdfcheck.dask_executor.DaskExecutor`) runs the list itself, with
    the same order and result contract.

    ``stop``: once the event is set the loop raises :class:`StopRequested` (a ``KeyboardInterrupt``,
    handled as Ctrl-C is) at the next task boundary: in-process before the next task starts, on a
    pool or Dask at the next poll; the finished results are handed to ``on_result`` first and the
    pending tasks are dropped (the service's job cancel and shutdown: docs/service.md, "Jobs").
    """
    tasks = list(tasks)
    own = executor is None
    executor = executor or SerialExecutor()
    try:
        own_loop = getattr(executor, "run_tasks", None)
        if callable(own_loop):  # an executor with its own loop (bsdfcheck.dask_executor.DaskExecutor)
            return own_loop(tasks, on_result, window, stop=stop)
        if isinstance(executor, SerialExecutor):
            results = []
            for i, t in enumerate(tasks):  # one at a time, for progress
                if stop is not None and stop.is_set():
                    raise StopRequested()
                progress = on_progress
                if on_task_progress is not None:
                    progress = functools.partial(_both, on_progress, on_task_progress, i)
                r = executor.submit(run_task, t, memo, progress).result()
                if on_result is not None:
                    on_result(r)
                results.append(r)
            return results
        return _Scheduler(tasks, executor, on_result, window or _window_for(executor), on_progress,
                          on_task_progress, stop).run()
    finally:
        if own:
            executor.shutdown()


def _both(on_progress: Callable[[int], None] | None, on_task_progress: Callable[[int, int], None], i: int,
          m: int) -> None:
    if on_progress is not None:
        on_progress(m)
    on_task_progress(i, m)


class _Scheduler:
    """The bounded-window loop of :func:`run_tasks` on a non-serial executor."""

    poll_s = 0.1
    #: Seconds a worker of a :class:`WorkerPool` may lie dead before its pool reports itself broken;
    #: past them the run treats it as the crash it is (:meth:`_check_deaths`). A pool's manager thread
    #: wakes on a worker's exit at once (it waits on the workers' sentinels) and marks the pool broken
    #: first thing: milliseconds, a few hundred on a loaded machine where the thread waits for a CPU
    #: and the GIL. The only exits a healthy pool does not report are a worker that ends after its
    #: ``max_tasks_per_child`` (not used here; its manager drops it from the pool as it reads the
    #: worker's last message, equally fast) and the exits at shutdown (after this loop). 3 s is ten
    #: times the slow case, and what a dead worker the pool cannot see costs the run once (the
    #: ``_recover`` wait for exit codes allows the same).
    death_grace_s = 3.0

    def __init__(self, tasks: list[Task], executor: Executor, on_result: Callable[[CheckResult], None] | None,
                 window: int, on_progress: Callable[[int], None] | None = None,
                 on_task_progress: Callable[[int, int], None] | None = None,
                 stop: Event | None = None):
        self.tasks = tasks
        self.stop = stop
        self.ex = executor
        self.pool = executor if isinstance(executor, WorkerPool) else None
        self.on_result = on_result
        self.on_progress = on_progress
        self.on_task_progress = on_task_progress
        self.window = max(1, int(window))
        self.todo: collections.deque[int] = collections.deque(longest_first(tasks))
        self.costs = [task_cost(t) for t in tasks]
        self.keys = [warm_key(t) for t in tasks] if self.pool is not None else []
        self.warm: dict[int, set[str]] = {}  # worker pid -> the warm_key of each task it started
        self.last_start: dict[int, float] = {}  # worker pid -> when it started its latest task
        self.seen_runtime: dict[tuple[str, str], tuple[float, int]] = {}  # (warm_key, check) -> (total s, count)
        self.total_runtime = 0.0
        self.total_cost = 0.0
        self.probation: collections.deque[int] = collections.deque()  # retried alone after an unattributed crash
        self.strikes: dict[int, int] = {}
        self.inflight: dict[Future, tuple[int, int]] = {}  # future -> (task index, token)
        self.index_of: dict[int, int] = {}  # token -> task index, while it is in flight
        self.running: dict[int, tuple[int, float]] = {}  # token -> (worker pid, start time)
        self.timed_out: set[int] = set()
        self.dead_since: dict[int, float] = {}  # worker pid -> when first seen dead, its pool not broken
        self.unreported: set[int] = set()  # the pids of those dead longer than death_grace_s (the crash to charge)
        self.stopped: set[int] = set()  # the pids of the other workers this loop stopped because of them
        #: How often a dead worker that its pool did not report ended the pool (for tests).
        self.unreported_deaths = 0
        self.results: dict[int, CheckResult] = {}
        self.emitted = 0
        self.tokens = itertools.count()
        #: The most futures submitted and unfinished at once (for tests of the window).
        self.max_inflight = 0

    # --- submitting ---------------------------------------------------------------------------
    def _submit(self, i: int) -> bool:
        token = next(self.tokens)
        try:
            if self.pool is not None:
                progress = self.on_progress is not None or self.on_task_progress is not None
                fut = self.pool.submit(_run_in_worker, self.tasks[i], token, progress)
            else:
                fut = self.ex.submit(run_task, self.tasks[i])
        except BrokenExecutor:
            return False
        self.inflight[fut] = (i, token)
        self.index_of[token] = i
        self.max_inflight = max(self.max_inflight, len(self.inflight))
        return True

    def _fill(self) -> bool:
        """Submit up to the window (one probation task runs alone); ``False`` if the pool broke."""
        while True:
            if self.probation:
                if self.inflight:
                    return True
                if not self._submit(self.probation[0]):
                    return False
                self.probation.popleft()
                return True
            if not self.todo or len(self.inflight) >= self.window:
                return True
            pos = self._pick()
            if not self._submit(self.todo[pos]):
                return False
            del self.todo[pos]

    def _pick(self) -> int:
        """The position in :attr:`todo` of the next task to submit: on a :class:`WorkerPool` one for the
        worker likely to take it (:func:`pick_warm`), else the first."""
        if self.pool is None:
            return 0
        taker = self._taker()
        warm = self.warm.get(taker, set()) if taker is not None else set()
        claimed = set().union(*self.warm.values(), (self.keys[i] for i in self.index_of.values()))
        return pick_warm(self.costs, self.keys, self.todo, warm, claimed)

    def _taker(self) -> int | None:
        """The worker likely to start the next submitted task (``None`` until every worker has started one).

        The workers take the queued tasks in turn as their tasks end: each running task is expected to end
        :meth:`_expected` seconds after it started (a worker whose task has ended, or whose next start was
        not reported yet, is free now), each queued task goes to the worker free first and keeps it busy for
        its expected time, and the next task to the worker free first after them.
        """
        assert self.pool is not None
        if len(self.last_start) < self.pool.workers:
            return None
        now = time.monotonic()
        free_at = dict.fromkeys(self.last_start, now)
        for token, (pid, t0) in self.running.items():
            i = self.index_of.get(token)
            if i is not None and pid in free_at:
                free_at[pid] = max(now, t0 + self._expected(i))
        for token in sorted(t for t in self.index_of if t not in self.running):  # queued, in submission order
            pid = min(free_at, key=free_at.__getitem__)
            free_at[pid] += self._expected(self.index_of[token])
        return min(free_at, key=free_at.__getitem__)

    def _expected(self, i: int) -> float:
        """Expected run time of task ``i`` in seconds: the mean of the finished tasks of its check and
        :func:`warm_key`, else its :func:`task_cost` at the seconds per cost unit of the finished tasks
        (0.3 s per 1e6 before any has finished)."""
        same = self.seen_runtime.get((self.keys[i], self.tasks[i].check))
        if same is not None:
            return same[0] / same[1]
        rate = self.total_runtime / self.total_cost if self.total_cost > 0 else 0.3e-6
        return self.costs[i] * rate

    def _learn(self, i: int, runtime_s: float) -> None:
        """Note the run time of finished task ``i`` (for :meth:`_expected`)."""
        if self.pool is None or not math.isfinite(runtime_s) or runtime_s < 0:
            return
        k = (self.keys[i], self.tasks[i].check)
        total, count = self.seen_runtime.get(k, (0.0, 0))
        self.seen_runtime[k] = (total + runtime_s, count + 1)
        self.total_runtime += runtime_s
        self.total_cost += self.costs[i]

    # --- results ------------------------------------------------------------------------------
    def _emit(self) -> None:
        while self.emitted in self.results:
            if self.on_result is not None:
                self.on_result(self.results[self.emitted])
            self.emitted += 1

    def _note_starts(self) -> None:
        if self.pool is None:
            return
        now = time.monotonic()
        for report in self.pool.reports():
            if len(report) == 2:
                token, pid = report
                self.running[token] = (pid, now)
                i = self.index_of.get(token)
                if i is not None:
                    self.warm.setdefault(pid, set()).add(self.keys[i])
                    self.last_start[pid] = now
                continue
            token, _pid, m = report
            i = self.index_of.get(token)
            if i is None:  # a late report of a task that has its result
                continue
            if self.on_progress is not None:
                self.on_progress(m)
            if self.on_task_progress is not None:
                self.on_task_progress(i, m)

    def _check_timeouts(self) -> None:
        pool = self.pool
        limit = pool.task_timeout if pool is not None else None
        if pool is None or limit is None or self.dead_since:
            # With a dead worker the pool has not reported, the others may wait for the result queue's
            # lock it held: their tasks run again on the next pool (with a fresh time limit).
            return
        now = time.monotonic()
        for token, (pid, t0) in list(self.running.items()):
            if token not in self.timed_out and now - t0 > limit:
                self.timed_out.add(token)
                pool.kill(pid)

    def _collect(self, done: Iterable[Future]) -> list[tuple[int, int]]:
        """Store the results of ``done``; return the ``(index, token)`` of tasks a broken pool lost."""
        lost = []
        for fut in done:
            i, token = self.inflight.pop(fut)
            self.index_of.pop(token, None)
            try:
                r = fut.result()
            except BrokenExecutor:
                lost.append((i, token))
                continue
            self.running.pop(token, None)
            self.results[i] = r
            self._learn(i, r.runtime_s)
        return lost

    def _check_deaths(self) -> bool:
        """Watch for a worker that died without its pool noticing; ``True`` if one ended the pool.

        A worker killed while it writes its result (a ``--task-timeout`` kill as the task ends, the
        OOM killer, a segfault in an adapter's thread, a user's SIGKILL) leaves the pool's manager
        thread reading the rest of a message that never comes (:meth:`WorkerPool.stop_after_death`):
        no future completes and the pool never breaks. A worker dead for :attr:`death_grace_s` while
        its pool is not broken is that crash: the pool is ended, the task the worker ran is charged
        with its death (:meth:`_recover`, as any crash's) and the other lost tasks run again on a new
        pool, with their own seeds (the same results).
        """
        pool = self.pool
        if pool is None or pool.broken():
            self.dead_since.clear()
            return False
        now = time.monotonic()
        self.dead_since = {pid: self.dead_since.get(pid, now) for pid in pool.exited()}
        if not any(now - t >= self.death_grace_s for t in self.dead_since.values()):
            return False
        self.unreported = set(self.dead_since)
        self.unreported_deaths += 1
        self.stopped, ended = pool.stop_after_death(self.unreported)
        self._recover([] if ended else self._abandon())
        return True

    def _abandon(self) -> list[tuple[int, int]]:
        """The manager thread of an ended pool is still blocked (a worker the kernel did not kill keeps
        its write end): keep the results that came, and count the other tasks in flight as lost."""
        lost = self._collect([f for f in self.inflight if f.done()])
        for fut, (i, token) in list(self.inflight.items()):
            del self.inflight[fut]
            self.index_of.pop(token, None)
            lost.append((i, token))
        return lost

    def _recover(self, lost: list[tuple[int, int]]) -> None:
        """The pool broke: charge the crash, resubmit the rest, replace the pool."""
        # Every future of a broken pool completes (with a result or BrokenProcessPool) promptly.
        if self.inflight:
            done, _ = wait(list(self.inflight))
            lost += self._collect(done)
        self._note_starts()
        if self.pool is None:  # a plain executor cannot be replaced: report what it lost
            for i, _token in lost:
                self.results[i] = error_result(self.tasks[i], "adapter error: the executor's worker died while "
                                               f"running {describe_task(self.tasks[i])}; the other results are kept")
            return
        # A broken pool stops all its workers; wait for their exit codes (the pool's own thread may
        # be reaping a worker at this moment, and until it has, its exit code reads as unknown).
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(self.pool.exitcode(pid) is None for pid, _ in self.running.values()):
            time.sleep(0.05)
        # The workers that died (a SIGTERM is the pool's stop of the others, unless the worker died of it
        # unnoticed) and the workers that timed out; not the ones this loop stopped after a death.
        dead = {}
        for token, (pid, _t0) in self.running.items():
            code = self.pool.exitcode(pid)
            if (token in self.timed_out or pid in self.unreported
                    or (code is not None and code != -signal.SIGTERM and pid not in self.stopped)):
                dead[token] = code
        alone = len(lost) == 1
        retry = []
        for i, token in lost:
            task = self.tasks[i]
            if token in self.timed_out:
                self.results[i] = error_result(
                    task, f"adapter error: {describe_task(task)} exceeded --task-timeout "
                          f"{self.pool.task_timeout:g} s; its worker process was killed; the other results are kept",
                    self.pool.task_timeout or 0.0)
            elif token in dead or (alone and not dead):
                self.results[i] = error_result(
                    task, f"adapter error: {_death(dead.get(token))} while running {describe_task(task)}; "
                          "the other results are kept")
            else:
                retry.append(i)
        if not dead and not alone:  # nobody to blame: each task that was running gets a strike
            for i in retry:
                self.strikes[i] = self.strikes.get(i, 0) + 1
            again = [i for i in retry if self.strikes[i] < 2]
            for i in retry:
                if self.strikes[i] >= 2:
                    self.results[i] = error_result(
                        self.tasks[i], f"adapter error: a worker process died twice while running "
                                       f"{describe_task(self.tasks[i])}; the other results are kept")
            self.probation.extend(sorted(again))
        else:
            self.todo.extendleft(sorted(retry, reverse=True))
        self.running.clear()
        self.timed_out.clear()
        self.dead_since.clear()
        self.unreported.clear()
        self.stopped.clear()
        self.warm.clear()  # the new pool's workers have set up nothing
        self.last_start.clear()
        self.pool.replace()

    def run(self) -> list[CheckResult]:
        n = len(self.tasks)
        try:
            while self.emitted < n:
                if self.stop is not None and self.stop.is_set():
                    raise StopRequested()
                if not self._fill():
                    self._recover([])
                    continue
                if not self.inflight:  # nothing could be submitted: everything left has a result
                    self._emit()
                    if self.emitted < n and not self.todo and not self.probation:
                        raise RuntimeError("run_tasks: tasks without results and nothing to run")
                    continue
                done, _ = wait(list(self.inflight), timeout=self.poll_s, return_when=FIRST_COMPLETED)
                self._note_starts()
                lost = self._collect(done)
                ended = not lost and self._check_deaths()  # a dead worker the pool did not report
                if not ended:
                    self._check_timeouts()
                if lost:
                    self._recover(lost)
                self._emit()
        except KeyboardInterrupt:
            # Hand over what finished (in task order, skipping the unfinished), then stop.
            for i in sorted(k for k in self.results if k >= self.emitted):
                if self.on_result is not None:
                    self.on_result(self.results[i])
            raise
        return [self.results[i] for i in range(n)]
