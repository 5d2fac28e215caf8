"""Plans run on the server (``POST /api/v1/jobs``), through :func:`bsdfcheck.runner.run_plan`.

A request names an adapter from the server's configuration (``[adapters]`` of ``serve.toml``), never
a spec, code or a path; materials are material strings (``model:key=value,...``, not ``@file``);
options are the plan's check options (validated by :func:`bsdfcheck.plans.plan_from_dict`). Jobs
run in a thread pool of the server process (``[jobs] workers``), each with ``[jobs] jobs`` worker
processes; their state and progress are rows of ``jobs``, their runs are recorded like uploads.
A job still queued or running when the server stops is marked failed when it starts again.
"""

from __future__ import annotations

import datetime as _dt
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from .config import ServiceConfig

JOB_KEYS = ("adapter", "materials", "wi", "checks", "samples", "seed", "alpha", "options", "branch", "name")


class JobRequestError(ValueError):
    """A job request the server refuses (HTTP 422)."""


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
    """The server's job queue: a thread pool running :func:`run_job` for each submitted job."""

    def __init__(self, url: str, cfg: ServiceConfig) -> None:
        self.url = url
        self.cfg = cfg
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def _update(self, job_id: int, **values: Any) -> None:
        from sqlalchemy.orm import Session

        from .. import db

        engine = db.get_engine(self.url)
        with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
            row = s.get(db.JobRow, job_id)
            if row is not None:
                for k, v in values.items():
                    setattr(row, k, v)

    def fail_abandoned(self) -> None:
        """Mark the jobs a previous server left queued or running as failed."""
        from sqlalchemy import update
        from sqlalchemy.orm import Session

        from .. import db

        engine = db.get_engine(self.url)
        with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
            s.execute(update(db.JobRow).where(db.JobRow.status.in_(("queued", "running")))
                      .values(status="failed", error="the server stopped before the job finished", finished=_now()))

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
            self._pool.submit(self.run_job, job_id, project_id, req)
        return job_id

    def run_job(self, job_id: int, project_id: int, req: dict[str, Any]) -> None:
        """Run a job's plan and record its run; the job row follows (running, progress, done or failed)."""
        from .. import db
        from ..plans import plan_from_dict
        from ..runner import run_plan

        done = [0]
        try:
            plan = plan_from_dict(plan_dict(req, self.cfg))
            self._update(job_id, status="running", started=_now())

            def on_start(total: int) -> None:
                self._update(job_id, total=total)

            def on_result(_r: Any) -> None:
                done[0] += 1
                self._update(job_id, done=done[0])

            if self.cfg.job_executor == "local":
                run = run_plan(plan, jobs=self.cfg.job_jobs, on_start=on_start, on_result=on_result)
            else:  # the same seam as --executor on the command line (docs/distributed.md)
                from ..dask_executor import make_dask_executor, parse_executor

                ex = make_dask_executor(parse_executor(self.cfg.job_executor), workers=self.cfg.job_jobs)
                try:
                    run = run_plan(plan, executor=ex, jobs=1, on_start=on_start, on_result=on_result)
                finally:
                    ex.shutdown()
            run_id = db.record_run(self.url, run, branch=req.get("branch"), project_id=project_id,
                                   commit_message=f"job #{job_id}", author="bsdfcheck serve")
            self._update(job_id, status="done", run_id=run_id, finished=_now())
        except BaseException as exc:  # noqa: BLE001 - the job's row says what went wrong
            self._update(job_id, status="failed", error=f"{type(exc).__name__}: {str(exc)[:2000]}", finished=_now())

    def shutdown(self) -> None:
        """Stop taking jobs; wait for the running ones."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
