"""Plans run on the server (``POST /api/v1/jobs``), through :func:`bsdfcheck.runner.run_plan`.

A request names an adapter from the server's configuration (``[adapters]`` of ``serve.toml``), never
a spec, code or a path; materials are material strings (``model:key=value,...``, not ``@file``);
options are the plan's check options (validated by :func:`bsdfcheck.plans.plan_from_dict`). Jobs
run in a thread pool of the server process (``[jobs] workers``), each with ``[jobs] jobs`` worker
processes; their state and progress are rows of ``jobs``, their runs are recorded like uploads.

A job is cancelled (:meth:`JobRunner.cancel`) by its stop flag, a :class:`threading.Event` that
:func:`~bsdfcheck.runner.run_plan` honours at the next check boundary (as Ctrl-C); the partial run is
not recorded (an interrupted run never is). Stopping the server (:meth:`JobRunner.shutdown`) sets the
flags of all its jobs and waits for the current checks only; those jobs are marked failed, as a job
still queued or running when the server stopped is marked failed when it starts again.
"""

from __future__ import annotations

import datetime as _dt
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from .config import ServiceConfig

#: A job's ``status``: ``queued`` -> ``running`` -> ``done`` | ``failed`` | ``cancelled``.
STATUSES = ("queued", "running", "done", "failed", "cancelled")
#: The statuses of a job that has ended.
FINISHED = ("done", "failed", "cancelled")
#: The ``error`` of a job the server stopped (at shutdown, or found abandoned on start).
SERVER_STOPPED = "the server stopped before the job finished"

JOB_KEYS = ("adapter", "materials", "wi", "checks", "samples", "seed", "alpha", "options", "branch", "name")


class JobRequestError(ValueError):
    """A job request the server refuses (HTTP 422)."""


class JobCancelError(Exception):
    """A cancel the server refuses (HTTP 409): the job has ended (``status``), or it runs in another server process."""

    def __init__(self, job_id: int, status: str) -> None:
        self.job_id = job_id
        self.status = status
        if status in FINISHED:
            msg = f"job {job_id} is {status} already: only a queued or running job can be cancelled"
        else:
            msg = f"job {job_id} is {status} in another server process: it cannot be cancelled from this one"
        super().__init__(msg)


def parse_job_request(body: Any, cfg: ServiceConfig) -> dict[str, Any]:
    """Check a job request; returns it as plain data (the plan itself is built when the job runs).

    Raises
    ------
    JobRequestError
        An unknown key or adapter name, a material file, too many samples, or a plan the harness refuses.
    """
    from ..errors import BsdfcheckError
    from ..plans import plan_from_dict

    if not isinstance(body, dict):
        raise JobRequestError("a JSON object")
    unknown = sorted(set(body) - set(JOB_KEYS))
    if unknown:
        raise JobRequestError(f"unknown keys {unknown}; allowed: {', '.join(JOB_KEYS)}")
    name = body.get("adapter", "reference")
    if not isinstance(name, str) or name not in cfg.adapters:
        raise JobRequestError(f"adapter {name!r}: one of the server's adapters {sorted(cfg.adapters)}")
    mats = body.get("materials")
    if not isinstance(mats, list) or not mats or not all(isinstance(m, str) and not m.strip().startswith("@")
                                                         for m in mats):
        raise JobRequestError("materials: a non-empty list of material strings (model:key=value,...; no @files)")
    options = body.get("options", {})
    if not isinstance(options, dict) or "progress" in options:
        raise JobRequestError("options: a table of check options")
    for key in ("branch", "name"):
        if body.get(key) is not None and not isinstance(body[key], str):
            raise JobRequestError(f"{key}: a string")
    try:
        plan = plan_from_dict(plan_dict(body, cfg))
    except BsdfcheckError as exc:
        raise JobRequestError(str(exc)) from None
    too_many = [c.samples for c in plan.cases if c.samples > cfg.max_job_samples]
    if too_many:
        raise JobRequestError(f"samples {max(too_many)}: at most {cfg.max_job_samples} per check on this server")
    return {k: body[k] for k in JOB_KEYS if k in body}


def plan_dict(req: dict[str, Any], cfg: ServiceConfig) -> dict[str, Any]:
    """The plan of a job request: its keys, with the adapter's name replaced by the configured spec."""
    d: dict[str, Any] = {k: req[k] for k in ("materials", "wi", "checks", "samples", "seed", "alpha", "options")
                         if k in req}
    d["name"] = req.get("name") or "job"
    d["adapter"] = cfg.adapters[req.get("adapter", "reference")]
    return d


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


class JobRunner:
    """The server's job queue: a thread pool running :meth:`run_job` for each submitted job.

    Each job it holds (queued or running) has a stop flag; :meth:`cancel` and :meth:`shutdown` set it.
    """

    def __init__(self, url: str, cfg: ServiceConfig) -> None:
        self.url = url
        self.cfg = cfg
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()
        self._stops: dict[int, threading.Event] = {}  # the jobs this runner holds, queued or running
        self._why: dict[int, str] = {}  # job id -> "cancel" | "shutdown": who set its flag first

    def _update(self, job_id: int, **values: Any) -> None:
        from sqlalchemy.orm import Session

        from .. import db

        engine = db.get_engine(self.url)
        with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
            row = s.get(db.JobRow, job_id)
            if row is not None:
                for k, v in values.items():
                    setattr(row, k, v)

    def _transition(self, job_ids: list[int] | None, before: tuple[str, ...], **values: Any) -> int:
        """Set ``values`` on those of ``job_ids`` (``None``: every job) whose status is one of ``before``,
        atomically; returns how many."""
        from sqlalchemy import update
        from sqlalchemy.orm import Session

        from .. import db

        if job_ids is not None and not job_ids:
            return 0
        where = [db.JobRow.status.in_(before)]
        if job_ids is not None:
            where.append(db.JobRow.id.in_(job_ids))
        engine = db.get_engine(self.url)
        with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
            res = s.execute(update(db.JobRow).where(*where).values(**values))
            return int(res.rowcount or 0)  # type: ignore[attr-defined]

    def fail_abandoned(self) -> None:
        """Mark the jobs a previous server left queued or running as failed."""
        self._transition(None, ("queued", "running"), status="failed", error=SERVER_STOPPED, finished=_now())

    def submit(self, project_id: int, req: dict[str, Any]) -> int:
        """Queue a checked request (:func:`parse_job_request`); returns the job's id."""
        from sqlalchemy.orm import Session

        from .. import db

        engine = db.get_engine(self.url)
        with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
            row = db.JobRow(project_id=project_id, status="queued", request=req, done=0, created=_now())
            s.add(row)
            s.flush()
            job_id = row.id
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.cfg.job_workers, thread_name_prefix="bsdfcheck-job")
            self._stops[job_id] = threading.Event()
            self._pool.submit(self.run_job, job_id, project_id, req)
        return job_id

    def cancels_requested(self) -> frozenset[int]:
        """The jobs (held by this runner) whose cancel was accepted and that have not ended yet, as one snapshot.

        Take it before reading the job rows it is shown with (a job's ``cancel_requested`` is its row's
        ``running`` and its id here): :meth:`run_job` records a job's final status before the job leaves
        this set, so a row read after the snapshot that still says ``running`` is of a job that has not
        ended, and one that has ended shows its final status. Checked per row after the read instead, a
        job that ended in between showed ``running`` with no cancel requested.
        """
        with self._lock:
            return frozenset(j for j, why in self._why.items() if why == "cancel" and j in self._stops)

    def cancel(self, job_id: int) -> str:
        """Cancel a job: a queued one becomes ``cancelled`` at once (and never runs); a running one gets
        its stop flag and becomes ``cancelled`` at its next check boundary. Returns ``cancelled`` for a
        job cancelled while queued, ``running`` for a running job whose flag this call set: that job
        may have reached its boundary and become ``cancelled`` already (a check can take ~0.02 s, less
        than the status read after the flag), and the cancel was accepted all the same.

        Raises
        ------
        JobCancelError
            The job has ended (done, failed, cancelled), or it runs in another server process.
        KeyError
            No such job.
        """
        from sqlalchemy.orm import Session

        from .. import db

        with self._lock:
            stop = self._stops.get(job_id)
            if stop is not None:  # before the row's update: a job that starts meanwhile stops at once
                self._why.setdefault(job_id, "cancel")
                stop.set()
        if self._transition([job_id], ("queued",), status="cancelled", finished=_now(),
                            error="cancelled before it started"):
            return "cancelled"
        with Session(db.get_engine(self.url)) as s:
            row = s.get(db.JobRow, job_id)
            status = None if row is None else row.status
            started = None if row is None else row.started
        if status is None:
            raise KeyError(job_id)
        # A job that ran and is cancelled now, whose flag this runner held: stopped by this call's flag
        # (or a concurrent cancel's), between the flag and the read above.
        stopped_by_flag = status == "cancelled" and started is not None
        if stop is None or not (status == "running" or stopped_by_flag):
            raise JobCancelError(job_id, status)
        return "running"

    def run_job(self, job_id: int, project_id: int, req: dict[str, Any]) -> None:
        """Run a job's plan and record its run; the job row follows (running, progress, then done,
        failed or cancelled). A job cancelled while queued does not run."""
        from .. import db
        from ..plans import plan_from_dict
        from ..runner import RunInterrupted, run_plan

        with self._lock:
            stop = self._stops.setdefault(job_id, threading.Event())
        done, total = [0], [0]
        try:
            plan = plan_from_dict(plan_dict(req, self.cfg))
            if not self._transition([job_id], ("queued",), status="running", started=_now()):
                return  # cancelled while it was queued

            def on_start(n: int) -> None:
                total[0] = n
                self._update(job_id, total=n)

            def on_result(_r: Any) -> None:
                done[0] += 1
                self._update(job_id, done=done[0])

            if self.cfg.job_executor == "local":
                run = run_plan(plan, jobs=self.cfg.job_jobs, on_start=on_start, on_result=on_result, stop=stop)
            else:  # the same seam as --executor on the command line (docs/distributed.md)
                from ..dask_executor import make_dask_executor, parse_executor

                ex = make_dask_executor(parse_executor(self.cfg.job_executor), workers=self.cfg.job_jobs)
                try:
                    run = run_plan(plan, executor=ex, jobs=1, on_start=on_start, on_result=on_result, stop=stop)
                finally:
                    ex.shutdown()
            run_id = db.record_run(self.url, run, branch=req.get("branch"), project_id=project_id,
                                   commit_message=f"job #{job_id}", author="bsdfcheck serve")
            self._update(job_id, status="done", run_id=run_id, finished=_now())
        except RunInterrupted as exc:
            # Stopped at a check boundary by its flag; the partial run is not recorded (as with --db).
            with self._lock:
                why = self._why.get(job_id)
            if why is None:
                self._update(job_id, status="failed", error=f"interrupted: {exc.partial.interrupt_reason}",
                             finished=_now())
            elif why == "cancel":
                self._update(job_id, status="cancelled", finished=_now(),
                             error=f"cancelled after {done[0]} of {total[0]} checks; the partial run is not recorded")
            else:
                self._update(job_id, status="failed", error=SERVER_STOPPED, finished=_now())
        except BaseException as exc:  # noqa: BLE001 - the job's row says what went wrong
            self._update(job_id, status="failed", error=f"{type(exc).__name__}: {str(exc)[:2000]}", finished=_now())
        finally:
            with self._lock:
                self._stops.pop(job_id, None)
                self._why.pop(job_id, None)

    def shutdown(self) -> None:
        """Stop taking jobs and stop the ones held: the queued ones are dropped, the running ones stop
        at their next check boundary (this waits for their current checks only); all of them are
        marked failed (:data:`SERVER_STOPPED`), except those cancelled before."""
        import time

        from ..safetext import say

        t0 = time.perf_counter()
        with self._lock:
            pool, self._pool = self._pool, None
            held = list(self._stops)
            for job_id in held:
                self._why.setdefault(job_id, "shutdown")
                self._stops[job_id].set()
        if held:
            say(f"bsdfcheck serve: stopping job(s) {', '.join(f'#{j}' for j in held)} (the current checks finish)",
                file=sys.stderr, flush=True)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        self._transition(held, ("queued", "running"), status="failed", error=SERVER_STOPPED, finished=_now())
        if held:
            say(f"bsdfcheck serve: job(s) stopped in {time.perf_counter() - t0:.2f} s", file=sys.stderr, flush=True)
