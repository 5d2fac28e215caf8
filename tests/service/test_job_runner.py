"""JobRunner.cancel against the job rows of a SQLite database, with the job's side played by the test.

The race these tests pin down: a running job's check can take ~0.02 s, less than the cancel's own status
read after it sets the job's flag, so the job may already be ``cancelled`` by that flag when the read
comes. That cancel was accepted (HTTP 202), not refused as "cancelled already" (409).
"""

from __future__ import annotations

import datetime as _dt
import threading

import pytest

from bsdfcheck import db
from bsdfcheck.service.config import ServiceConfig
from bsdfcheck.service.jobs import JobCancelError, JobRunner


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


@pytest.fixture
def runner(tmp_path):
    url = db.normalize_url(tmp_path / "jobs.sqlite")
    db.get_engine(url)  # creates the schema
    yield JobRunner(url, ServiceConfig())
    db.dispose_engines()


def _job(runner: JobRunner, status: str, started: bool) -> int:
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    engine = db.get_engine(runner.url)
    with engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
        if s.scalar(select(db.ProjectRow.id).where(db.ProjectRow.name == "alpha")) is None:
            s.add(db.ProjectRow(name="alpha", created=_now()))
            s.flush()
        project = s.scalar(select(db.ProjectRow.id).where(db.ProjectRow.name == "alpha"))
        row = db.JobRow(project_id=project, status=status, request={}, done=3, created=_now(),
                        started=_now() if started else None)
        s.add(row)
        s.flush()
        return row.id


class StopsAtOnce(threading.Event):
    """A running job's flag whose job reaches its check boundary the moment the flag is set, and
    records itself cancelled there (what JobRunner.run_job does on RunInterrupted)."""

    def __init__(self, runner: JobRunner, job_id: int) -> None:
        super().__init__()
        self.runner, self.job_id = runner, job_id

    def set(self) -> None:
        super().set()
        self.runner._update(self.job_id, status="cancelled", finished=_now(), error="cancelled after 3 of 9 checks")


def _status(runner: JobRunner, job_id: int) -> str:
    from sqlalchemy.orm import Session

    with Session(db.get_engine(runner.url)) as s:
        return s.get(db.JobRow, job_id).status


def test_a_running_job_that_stops_before_the_status_read_is_an_accepted_cancel(runner):
    job_id = _job(runner, "running", started=True)
    runner._stops[job_id] = StopsAtOnce(runner, job_id)
    assert runner.cancel(job_id) == "running"  # accepted (202), not "cancelled already" (409)
    assert _status(runner, job_id) == "cancelled" and runner._stops[job_id].is_set()


def test_a_running_job_keeps_running_until_its_boundary(runner):
    job_id = _job(runner, "running", started=True)
    runner._stops[job_id] = flag = threading.Event()
    assert runner.cancel(job_id) == "running" and flag.is_set() and job_id in runner.cancels_requested()
    assert _status(runner, job_id) == "running"


def test_a_queued_job_is_cancelled_at_once(runner):
    job_id = _job(runner, "queued", started=False)
    runner._stops[job_id] = threading.Event()
    assert runner.cancel(job_id) == "cancelled" and _status(runner, job_id) == "cancelled"


@pytest.mark.parametrize(("status", "started", "held"), [
    ("cancelled", False, True),  # cancelled while queued, by another request: not this call's stop
    ("cancelled", True, False),  # ended: its runner no longer holds it
    ("done", True, True),  # finished its last check as the flag was set: nothing was cancelled
    ("running", True, False),  # runs in another server process
])
def test_a_job_that_ended_or_runs_elsewhere_is_refused(runner, status, started, held):
    job_id = _job(runner, status, started=started)
    if held:
        runner._stops[job_id] = threading.Event()
    with pytest.raises(JobCancelError) as err:
        runner.cancel(job_id)
    word = "in another server process" if status == "running" else "already"
    assert f"job {job_id} is {status} {word}" in str(err.value)


def test_no_such_job(runner):
    with pytest.raises(KeyError):
        runner.cancel(12345)


def test_a_job_records_its_final_status_before_it_leaves_the_cancels_requested(runner):
    # The API shows cancel_requested = (row says running) and (job in a snapshot taken before the row
    # is read); that is consistent only if a job writes its final status while it is still in the set.
    from bsdfcheck.service.jobs import parse_job_request

    req = parse_job_request({"adapter": "reference", "materials": ["ggx:alpha=0.3"], "wi": [[30, 0], [45, 0]],
                             "checks": ["chi2"], "samples": 2000, "seed": 3, "options": {"grid": "8x4"}},
                            runner.cfg)
    job_id = _job(runner, "queued", started=False)
    runner._stops[job_id] = threading.Event()
    update, final = runner._update, []

    def update_and_watch(jid: int, **values) -> None:
        update(jid, **values)
        if "total" in values:  # the job has started: the cancel arrives now
            assert runner.cancel(jid) == "running"
        if values.get("status") in ("done", "failed", "cancelled"):
            final.append((values["status"], jid in runner.cancels_requested()))

    runner._update = update_and_watch  # type: ignore[method-assign]
    runner.run_job(job_id, 1, req)
    assert final == [("cancelled", True)]  # written while the job was still a requested cancel
    assert job_id not in runner.cancels_requested() and _status(runner, job_id) == "cancelled"
