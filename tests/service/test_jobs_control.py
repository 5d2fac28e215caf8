"""Jobs of a real ``bsdfcheck serve`` listed and cancelled, and stopped by the server's shutdown (SQLite, PostgreSQL).

A "long" job is many quick checks (pdf-integral at a few thousand samples, a fraction of a second each),
so a test that cancels it early takes a few seconds while the whole job would take a minute or more.
"""

from __future__ import annotations

import signal
import time

import httpx
import pytest

from tests.service.conftest import CONFIG
from tests.service.server import Server

#: 120 pdf-integral checks of about 0.2 s each here: about half a minute for the whole job (more when loaded).
#: A job whose remaining checks take seconds when it is stopped, several times a server's own exit (~0.5 s),
#: so that a prompt stop is told apart from finishing the job (a check here takes ~0.02 s).
LONG = {"adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3", "beckmann:alpha=0.4"],
        "wi": [[i % 80, 3 * i % 360] for i in range(240)], "checks": ["pdf-integral"], "samples": 2000, "seed": 11}
SHORT = {"adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3"], "wi": [[30, 0]],
         "checks": ["chi2"], "samples": 5000, "seed": 3, "options": {"grid": "8x4"}}
#: How long a cancelled (or shut down) job may take to stop: one check is a fraction of a second.
STOP_BOUND_S = 10.0
FINISHED = ("done", "failed", "cancelled")


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _get(server: Server, token: str, job_id: int) -> dict:
    r = httpx.get(f"{server.url}/api/v1/jobs/{job_id}", headers=_auth(token), timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


def _submit(server: Server, token: str, req: dict) -> int:
    r = httpx.post(f"{server.url}/api/v1/jobs", json=req, headers=_auth(token), timeout=30)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _wait(server: Server, token: str, job_id: int, until, timeout: float = 180.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = _get(server, token, job_id)
        if until(job):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id}: {job}")


def _per_check_s(server: Server, token: str, job_id: int) -> float:
    """Seconds per check of a running job, from its progress over two more checks."""
    first = _wait(server, token, job_id, lambda j: j["done"] >= 1)["done"]
    t0 = time.monotonic()
    _wait(server, token, job_id, lambda j: j["done"] >= first + 2)
    return (time.monotonic() - t0) / 2


def _cancel(server: Server, token: str, job_id: int) -> httpx.Response:
    return httpx.post(f"{server.url}/api/v1/jobs/{job_id}/cancel", headers=_auth(token), timeout=30)


def test_cancel_a_queued_and_a_running_job_and_list_them(server, tokens):
    admin, read = tokens["admin"], tokens["read"]
    long_id = _submit(server, admin, LONG)
    queued_id = _submit(server, admin, SHORT)  # one job at a time ([jobs] workers = 1): these two wait
    after_id = _submit(server, admin, SHORT)
    job = _wait(server, read, long_id, lambda j: j["status"] == "running" and j["done"] >= 1)
    assert job["total"] == len(LONG["materials"]) * len(LONG["wi"]) and job["cancel_requested"] is False
    per_check = _per_check_s(server, read, long_id)

    # a queued job: cancelled at once (200), never runs
    assert _cancel(server, read, queued_id).status_code == 403
    assert _cancel(server, tokens["beta"], queued_id).status_code == 404  # another project's job
    r = _cancel(server, admin, queued_id)
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "cancelled" and r.json()["started"] is None

    # the running job: accepted (202), stops at its next check boundary
    t0 = time.monotonic()
    r = _cancel(server, admin, long_id)
    assert r.status_code == 202, r.text
    accepted = r.json()  # read after the stop flag was set
    assert accepted["status"] in ("running", "cancelled") and accepted["cancel_requested"] is (
        accepted["status"] == "running")
    stopped = _wait(server, read, long_id, lambda j: j["status"] in FINISHED, timeout=60)
    latency = time.monotonic() - t0
    print(f"cancel: stopped {latency:.2f} s after the request; a check takes {per_check:.2f} s; "
          f"done {accepted['done']} when accepted, {stopped['done']} of {stopped['total']} at the end")
    assert stopped["status"] == "cancelled", stopped
    # only the check that was running when the flag was set finishes
    assert accepted["done"] <= stopped["done"] <= accepted["done"] + 1 < stopped["total"], (accepted, stopped)
    assert latency < min(STOP_BOUND_S, (stopped["total"] - stopped["done"]) * per_check / 4), latency
    assert stopped["run"] is None and "not recorded" in stopped["error"] and stopped["cancel_requested"] is False
    runs = httpx.get(f"{server.url}/api/v1/runs", headers=_auth(read), timeout=30).json()
    assert f"job #{long_id}" not in {r["commit_message"] for r in runs["runs"]}

    done = _wait(server, read, after_id, lambda j: j["status"] in FINISHED)
    assert done["status"] == "done", done
    never = _get(server, read, queued_id)
    assert never["status"] == "cancelled" and never["started"] is None and never["done"] == 0 and never["run"] is None
    assert never["error"] == "cancelled before it started" and never["cancel_requested"] is False

    # a finished job cannot be cancelled: 409 with the reason
    for job_id, status in ((after_id, "done"), (queued_id, "cancelled"), (long_id, "cancelled")):
        r = _cancel(server, admin, job_id)
        assert r.status_code == 409 and f"is {status} already" in r.json()["detail"], r.text
    assert _cancel(server, admin, 999999).status_code == 404

    # the list: newest first, the fields of GET /api/v1/jobs/{id}, a status filter, limit/offset
    def listed(token: str | None = read, **params: object) -> httpx.Response:
        return httpx.get(f"{server.url}/api/v1/jobs", params=params, headers=_auth(token) if token else {},
                         timeout=30)

    everything = listed().json()
    assert everything["project"] == "alpha" and everything["total"] == 3
    assert [j["id"] for j in everything["jobs"]] == [after_id, queued_id, long_id]
    assert everything["jobs"][0] == _get(server, read, after_id)
    cancelled = listed(status="cancelled").json()
    assert cancelled["total"] == 2 and [j["id"] for j in cancelled["jobs"]] == [queued_id, long_id]
    page = listed(status="cancelled", limit=1, offset=1).json()
    assert page["total"] == 2 and [j["id"] for j in page["jobs"]] == [long_id]
    assert [j["id"] for j in listed(status="done,queued").json()["jobs"]] == [after_id]
    assert listed(status="running").json() == {"project": "alpha", "total": 0, "jobs": []}
    assert listed(status="finished").status_code == 422
    assert listed(tokens["beta"]).json()["total"] == 0  # another project's jobs are not there for it
    assert listed(None).status_code == 401


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_shutdown_stops_a_running_job_promptly_and_marks_it_failed(backend_url, tmp_path, sig):
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session

    from bsdfcheck import db
    from bsdfcheck.service.auth import create_token

    server = Server(backend_url, tmp_path / "serve", CONFIG)
    latency = float("inf")
    try:
        admin, _ = create_token(server.db_url, "gamma", "admin", name="admin")
        long_id = _submit(server, admin, LONG)
        queued_id = _submit(server, admin, SHORT)
        _wait(server, admin, long_id, lambda j: j["status"] == "running" and j["done"] >= 1)
        per_check = _per_check_s(server, admin, long_id)
        t0 = time.monotonic()
        server.proc.send_signal(sig)  # Ctrl-C, or a service manager's stop
        server.proc.wait(timeout=60)
        latency = time.monotonic() - t0
    finally:
        server.stop()
    with Session(db.get_engine(db.normalize_url(backend_url))) as s:
        rows = {j.id: j for j in s.scalars(select(db.JobRow).where(db.JobRow.id.in_((long_id, queued_id))))}
        n_runs = s.scalar(select(func.count()).select_from(db.RunRow)
                          .where(db.RunRow.commit_message.in_((f"job #{long_id}", f"job #{queued_id}"))))
    for job_id in (long_id, queued_id):
        assert (rows[job_id].status, rows[job_id].error) == ("failed", "the server stopped before the job finished")
        assert rows[job_id].finished is not None
    left = rows[long_id].total - rows[long_id].done
    print(f"{sig.name}: the server exited {latency:.2f} s after the signal; a check takes {per_check:.2f} s; "
          f"{left} of {rows[long_id].total} checks were left")
    assert left > 0 and latency < min(STOP_BOUND_S, left * per_check / 4), (latency, left, per_check)
    assert rows[queued_id].started is None and rows[queued_id].done == 0
    assert n_runs == 0
