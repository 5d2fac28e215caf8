"""The server's jobs on a Dask cluster (``[jobs] executor`` in serve.toml): the same run as a local job."""

from __future__ import annotations

import time

import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")
pytest.importorskip("distributed")

from tests.service.conftest import CONFIG  # noqa: E402
from tests.service.server import Server  # noqa: E402

from .cluster import dask_cluster  # noqa: E402

REQ = {"adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.1"], "wi": [[0, 0], [40, 30]],
       "checks": ["chi2", "pdf-integral"], "samples": 20000, "seed": 7, "options": {"grid": "12x6"}}


def _job_results(server: Server, token: str) -> list[tuple]:
    headers = {"Authorization": f"Bearer {token}"}
    r = httpx.post(f"{server.url}/api/v1/jobs", json=REQ, headers=headers, timeout=30)
    assert r.status_code == 202, r.text
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        try:
            job = httpx.get(f"{server.url}/api/v1/jobs/{r.json()['id']}", headers=headers, timeout=30).json()
        except httpx.ReadTimeout:
            # The server may answer slowly while the job starts its Dask client on a loaded machine
            # (seen once in a full-suite run on 2 cores); the job's outcome is what this test checks.
            continue
        if job["status"] in ("done", "failed"):
            break
        time.sleep(0.3)
    assert job["status"] == "done", job
    run = httpx.get(f"{server.url}/api/v1/runs/{job['run']}", headers=headers, timeout=30).json()
    fields = ("key", "check", "status", "statistic", "p_value")
    assert all(f in x for x in run["results"] for f in fields), run["results"][:1]
    return sorted(tuple(x[f] for f in fields) for x in run["results"])


def test_a_job_on_a_dask_cluster_equals_the_local_job(tmp_path):
    from bsdfcheck.service.auth import create_token

    (tmp_path / "dask").mkdir()
    with dask_cluster(tmp_path / "dask", n_workers=1) as cluster:
        results = {}
        for name, executor in (("local", "local"), ("dask", cluster.url)):
            config = CONFIG.replace("[adapters]", f"[jobs]\nexecutor = \"{executor}\"\n\n[adapters]")
            server = Server(f"sqlite:///{tmp_path / (name + '.sqlite')}", tmp_path / name, config)
            try:
                token, _ = create_token(server.db_url, "alpha", "admin", name="ci")
                results[name] = _job_results(server, token)
            finally:
                server.stop()
    assert len(results["local"]) == 4 and results["dask"] == results["local"]


def test_a_bad_executor_in_the_server_config_is_refused():
    from bsdfcheck.errors import BadInputError
    from bsdfcheck.service.config import config_from_dict

    assert config_from_dict({"jobs": {"executor": "dask://127.0.0.1:8786"}}).job_executor == "dask://127.0.0.1:8786"
    with pytest.raises(BadInputError, match=r"serve.toml:jobs.executor.*dask://HOST:PORT"):
        config_from_dict({"jobs": {"executor": "ray://x"}})
