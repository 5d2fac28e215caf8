"""Fixtures of the service tests: a database of each backend, a real server on it, tokens, a results JSON."""

from __future__ import annotations

import json

import pytest

from tests.pg_server import backend_database, postgres_url  # noqa: F401  (postgres_url: a fixture)
from tests.service.server import Server

#: Small limits, so the tests can exceed them cheaply.
CONFIG = """
[limits]
max_request_bytes = 2097152
max_archive_files = 20
max_archive_bytes = 200000
max_job_samples = 100000

[adapters]
reference = "reference"

[server]
reports_dir = "reports"
"""


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def backend_url(request, tmp_path_factory):
    """A fresh, empty database of each backend (for one test module)."""
    with backend_database(request, request.param, tmp_path_factory.mktemp("db") / "results.sqlite", "s") as url:
        yield url


@pytest.fixture(scope="module")
def server(backend_url, tmp_path_factory):
    """``bsdfcheck serve`` on the backend, with :data:`CONFIG`."""
    s = Server(backend_url, tmp_path_factory.mktemp("serve"), CONFIG)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def tokens(server):
    """Tokens: alpha read/write/admin, beta write, a revoked alpha write, pub (public) write."""
    from bsdfcheck.service.auth import create_token, revoke_token, set_public

    out = {}
    for key, project, role in (("read", "alpha", "read"), ("write", "alpha", "write"), ("admin", "alpha", "admin"),
                               ("beta", "beta", "write"), ("revoked", "alpha", "write"), ("pub", "pub", "write")):
        out[key], info = create_token(server.db_url, project, role, name=key)
        if key == "revoked":
            revoke_token(server.db_url, info["prefix"])
    set_public(server.db_url, "pub", True)
    return out


def small_run_dict(seed: int = 1, material: str = "ggx:alpha_u=0.3,alpha_v=0.3") -> dict:
    """A real run of the reference adapter (two checks), as --json writes it."""
    from bsdfcheck.executor import run_tasks
    from bsdfcheck.plans import plan_from_dict
    from bsdfcheck.results import RunResult

    plan = plan_from_dict({"name": "svc-test", "adapter": "reference", "materials": [material],
                           "wi": [[0, 0], [45, 30]], "checks": ["chi2"], "samples": 5000, "seed": seed,
                           "options": {"grid": "10x6"}})
    run = RunResult(results=run_tasks(plan.tasks()), alpha=plan.alpha, n_tests=plan.n_statistical,
                    plan=plan.to_dict(), harness_version="test", created="2026-01-01T00:00:00+00:00")
    return run.to_dict()


@pytest.fixture(scope="session")
def results_json() -> bytes:
    """:func:`small_run_dict` as the bytes --json writes."""
    return json.dumps(small_run_dict(), indent=1, allow_nan=False).encode()
