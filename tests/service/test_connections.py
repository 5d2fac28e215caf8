"""No request (and no job) of the service holds two database connections at once in one thread.

A thread that keeps a read transaction open on one connection while it waits on a second can
deadlock with a SQLite writer for the whole busy timeout (tests/service/test_jobs_responsive.py shows
the symptom; docs/service.md, "Jobs"). Here the application runs in-process and the engine's pool
events count the connections each thread has checked out, for every endpoint that reads the database.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import defaultdict

import httpx

from tests.service.conftest import CONFIG


def test_no_thread_checks_out_a_second_connection(tmp_path, results_json):
    from sqlalchemy import event

    from bsdfcheck import db
    from bsdfcheck.service.app import create_app
    from bsdfcheck.service.auth import create_token
    from bsdfcheck.service.config import load_config

    (tmp_path / "serve.toml").write_text(CONFIG)
    url = f"sqlite:///{tmp_path / 'results.sqlite'}"
    app = create_app(url, load_config(str(tmp_path / "serve.toml")))
    admin, _ = create_token(url, "alpha", "admin", name="admin")
    engine = db.get_engine(url)
    held: dict[int, int] = defaultdict(int)
    nested: list[str] = []
    lock = threading.Lock()

    def checkout(*_args: object) -> None:
        with lock:
            me = threading.get_ident()
            held[me] += 1
            if held[me] > 1:
                nested.append(threading.current_thread().name)

    def checkin(*_args: object) -> None:
        with lock:
            held[threading.get_ident()] -= 1

    event.listen(engine, "checkout", checkout)
    event.listen(engine, "checkin", checkin)
    nested_by_path: dict[str, int] = {}

    async def requests() -> None:
        transport = httpx.ASGITransport(app=app)
        headers = {"Authorization": f"Bearer {admin}"}
        async with httpx.AsyncClient(transport=transport, base_url="http://svc", headers=headers,
                                     timeout=60) as client:

            async def get(path: str, **kw: object) -> httpx.Response:
                before = len(nested)
                r = await client.get(path, **kw)
                nested_by_path[f"{path} {sorted(kw)}"] = len(nested) - before
                return r

            up = await client.post("/api/v1/runs", content=results_json, params={"run_id": "conn-1"},
                                   headers={"Content-Type": "application/json"})
            assert up.status_code == 201, up.text
            run_id = up.json()["id"]
            job = await client.post("/api/v1/jobs", json={"materials": ["ggx:alpha_u=0.3,alpha_v=0.3"],
                                                          "wi": [[30, 0]], "checks": ["chi2"], "samples": 5000,
                                                          "options": {"grid": "10x6"}})
            assert job.status_code == 202, job.text
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                j = (await get(f"/api/v1/jobs/{job.json()['id']}")).json()
                if j["status"] in ("done", "failed"):
                    break
                await asyncio.sleep(0.2)
            assert j["status"] == "done", j
            key = json.loads(results_json)["results"][0]["key"]
            check_id = (await get(f"/api/v1/checks/{key}/history")).json()["history"][0]["check_id"]
            for path in ("/api/v1/health", "/api/v1/runs", f"/api/v1/runs/{run_id}", "/api/v1/jobs/999999",
                         "/api/v1/runs/999999", "/", "/p/alpha/", f"/p/alpha/runs/{run_id}",
                         f"/p/alpha/checks/{check_id}"):
                r = await get(path)
                assert r.status_code == (404 if "999999" in path else 200), (path, r.status_code)
            unauthorized = await get(f"/api/v1/runs/{run_id}", headers={"Authorization": "Bearer nope"})
            assert unauthorized.status_code == 401

    asyncio.run(requests())
    assert len(nested_by_path) >= 12
    assert not nested, (nested, {p: n for p, n in nested_by_path.items() if n})
