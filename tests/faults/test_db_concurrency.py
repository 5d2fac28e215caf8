"""Many CI jobs recording into one database at once: every run and every result is recorded.

Real ``bsdfcheck check --db URL`` processes, started together, against a real PostgreSQL 15
server (tests/pg_server.py) and against one SQLite file; all record the same check identities
(same adapter, materials, directions, check and settings; other seeds), so they race to create the
shared ``checks`` rows. Then concurrent ``bsdfcheck db upgrade`` on a fresh database of each kind.
"""

from __future__ import annotations

import pytest
from sqlalchemy import create_engine, text

from bsdfcheck import db
from tests.faults.helpers import FAST, ISO, cli_env, popen_cli
from tests.pg_server import backend_database, postgres_url  # noqa: F401  (postgres_url: a fixture)

ANISO = "ggx:alpha_u=0.2,alpha_v=0.05"
WRITERS = 8
UPGRADERS = 4
CHECKS_PER_RUN = 4  # 2 materials x 2 directions x chi2


@pytest.fixture(params=["postgresql", "sqlite"])
def fresh_db(request, tmp_path):
    """URL of a fresh, empty database (no schema yet) of each backend."""
    with backend_database(request, request.param, tmp_path / "shared.sqlite", "f") as url:
        yield url


def _wait_all(procs, timeout: float = 420):
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=timeout)
        out.append((p.returncode, stdout, stderr))
    return out


@pytest.mark.parametrize("schema", ["fresh", "at_head"])
def test_concurrent_writers_are_all_recorded(fresh_db, schema):
    """``fresh``: the writers also race to create the schema; ``at_head``: only the shared rows."""
    env = cli_env(GITHUB_SHA="", CI_COMMIT_SHA="")
    if schema == "at_head":
        eng = create_engine(fresh_db)
        db.upgrade(eng)
        eng.dispose()
    procs = [popen_cli("check", "--material", ISO, "--material", ANISO, "--wi-theta", "0,45", *FAST,
                       "--seed", str(i + 1), "--quiet", "--db", fresh_db, "--commit", f"c{i:03d}", "--branch", "main",
                       env=env)
             for i in range(WRITERS)]
    results = _wait_all(procs)
    bad = [(code, err) for code, _, err in results if code != 0]
    assert not bad, f"{len(bad)} of {WRITERS} writers failed: {bad[:2]}"
    assert all("recorded run #" in out for _, out, _ in results)
    assert db.count_rows(fresh_db) == {"runs": WRITERS, "checks": CHECKS_PER_RUN,
                                       "results": WRITERS * CHECKS_PER_RUN}
    hist = db.load_history(fresh_db)
    assert sorted(r["commit"] for r in hist["runs"]) == [f"c{i:03d}" for i in range(WRITERS)]
    per_run = {}
    for r in hist["results"]:
        per_run[r["run_id"]] = per_run.get(r["run_id"], 0) + 1
    assert sorted(per_run.values()) == [CHECKS_PER_RUN] * WRITERS


def test_concurrent_upgrades_of_a_fresh_database(fresh_db):
    procs = [popen_cli("db", "upgrade", "--db", fresh_db) for _ in range(UPGRADERS)]
    results = _wait_all(procs)
    assert [code for code, _, _ in results] == [0] * UPGRADERS, [err for _, _, err in results]
    assert all("at schema revision 0002" in out for _, out, _ in results)
    eng = create_engine(fresh_db)
    try:
        assert db.current_revision(eng) == "0002"
        with eng.connect() as c:
            assert c.execute(text("SELECT count(*) FROM alembic_version")).scalar() == 1
    finally:
        eng.dispose()
    assert db.count_rows(fresh_db) == {"runs": 0, "checks": 0, "results": 0}
