"""The server keeps answering reads while a job runs and records its progress (SQLite and PostgreSQL).

A job writes a progress row after every check (and its run at the end) while clients poll. On SQLite a
read that held its transaction open while authenticating on a second connection could deadlock with
such a write for the whole busy timeout (30 s): the read's first connection kept the shared lock the
committing writer waited for, and its second connection waited for the writer (docs/service.md).
"""

from __future__ import annotations

import threading
import time

import httpx

#: A generous bound on one read: far above normal latency (tens of ms), far below the 30 s hang.
READ_BOUND_S = 5.0


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def _poll(url: str, token: str, stop: threading.Event, out: list[tuple[str, float, int | str]]) -> None:
    """GET ``url`` until ``stop`` is set; appends (url, seconds, status code or the exception's name)."""
    with httpx.Client(headers=_auth(token), timeout=READ_BOUND_S) as client:
        while not stop.is_set():
            start = time.monotonic()
            try:
                code: int | str = client.get(url).status_code
            except httpx.HTTPError as exc:
                code = type(exc).__name__
            out.append((url, time.monotonic() - start, code))


def test_reads_answer_while_a_job_records_its_progress(server, tokens, results_json):
    admin, read = tokens["admin"], tokens["read"]
    up = httpx.post(f"{server.url}/api/v1/runs", content=results_json, params={"run_id": "responsive-1"},
                    headers={**_auth(tokens["write"]), "Content-Type": "application/json"}, timeout=60)
    assert up.status_code == 201, up.text
    # 2 materials x 12 directions x 2 checks: 48 progress writes over several seconds.
    req = {"adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3", "beckmann:alpha=0.4"],
           "wi": [[5 * i, 15 * i] for i in range(12)], "checks": ["chi2", "pdf-integral"], "samples": 20000,
           "seed": 5, "options": {"grid": "12x6"}, "branch": "responsive"}
    r = httpx.post(f"{server.url}/api/v1/jobs", json=req, headers=_auth(admin), timeout=30)
    assert r.status_code == 202, r.text
    job_url = f"{server.url}/api/v1/jobs/{r.json()['id']}"
    stop, seen = threading.Event(), []
    pollers = [threading.Thread(target=_poll, args=(u, read, stop, seen), daemon=True)
               for u in (job_url, job_url, f"{server.url}/api/v1/runs/{up.json()['id']}", f"{server.url}/api/v1/runs")]
    for t in pollers:
        t.start()
    deadline, job = time.monotonic() + 240, {}
    try:
        with httpx.Client(headers=_auth(read), timeout=60) as client:
            while time.monotonic() < deadline:
                got = client.get(job_url)
                if got.status_code == 200:
                    job = got.json()
                    if job["status"] in ("done", "failed"):
                        break
                time.sleep(0.5)
    finally:
        stop.set()
        for t in pollers:
            t.join(timeout=2 * READ_BOUND_S)
    slow = [(u.removeprefix(server.url), round(s, 2), c) for u, s, c in seen if c != 200 or s >= READ_BOUND_S]
    assert len(seen) > 20 and not slow, (len(seen), slow[:10], job)
    assert job.get("status") == "done", job
    assert (job["done"], job["total"]) == (48, 48)
