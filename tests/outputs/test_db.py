"""Results database on SQLite and on a real PostgreSQL server: schema, transactions, baselines."""

from __future__ import annotations

import json

import pytest
from sqlalchemy import create_engine, inspect, select
from sqlalchemy.orm import Session

from bsdfcheck import db
from bsdfcheck.executor import run_tasks
from bsdfcheck.plans import plan_from_dict
from bsdfcheck.results import RunResult
from tests.conftest import run_cli
from tests.gate_helpers import ANISO, FAST, ISO, adapter_file
from tests.pg_server import backend_database, postgres_url  # noqa: F401  (postgres_url: a fixture)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    """A fresh, empty database of each backend."""
    with backend_database(request, request.param, tmp_path / "results.sqlite", "t") as url:
        yield url


def _small_run(materials=(ISO, ANISO), adapter="reference", seed=1) -> RunResult:
    plan = plan_from_dict({"name": "db-test", "adapter": adapter, "materials": list(materials),
                           "wi": [[0, 0], [45, 30]], "checks": ["chi2"], "samples": 20000, "seed": seed,
                           "options": {"grid": "20x10"}})
    return RunResult(results=run_tasks(plan.tasks()), alpha=plan.alpha, n_tests=plan.n_statistical,
                     plan=plan.to_dict(), harness_version="test", created="2026-01-01T00:00:00+00:00")


def test_schema_is_versioned_and_has_the_three_tables(db_url):
    p = run_cli("db", "upgrade", "--db", db_url)
    assert p.returncode == 0, p.stderr
    assert "schema revision 0002" in p.stdout
    eng = create_engine(db_url)
    try:
        insp = inspect(eng)
        assert {"runs", "checks", "results", "alembic_version"} <= set(insp.get_table_names())
        cols = {t: {c["name"] for c in insp.get_columns(t)} for t in ("runs", "checks", "results")}
        assert {"commit", "branch", "created", "machine", "harness_version", "plan_hash"} <= cols["runs"]
        assert {"adapter", "material", "theta_deg", "phi_deg", "check", "settings"} <= cols["checks"]
        assert {"statistic", "dof", "p_value", "alpha", "passed", "samples", "min_detectable_effect",
                "runtime_s", "report_path"} <= cols["results"]
        assert db.current_revision(eng) == "0002"
    finally:
        eng.dispose()
    assert run_cli("db", "upgrade", "--db", db_url).returncode == 0  # idempotent


def test_record_via_cli_with_provenance(db_url, tmp_path):
    env = {"GITHUB_SHA": "", "CI_COMMIT_SHA": "", "GITHUB_REF_NAME": "", "GITHUB_HEAD_REF": ""}
    args = ("check", "--material", ISO, "--material", ANISO, "--wi-theta", "0,45", *FAST, "--db", db_url)
    p = run_cli(*args, "--commit", "c0ffee1", "--branch", "main", env=env)
    assert p.returncode == 0, p.stderr
    assert "recorded run #1" in p.stdout
    p = run_cli(*args, env={**env, "CI_COMMIT_SHA": "beef002", "CI_COMMIT_BRANCH": "feature"})
    assert p.returncode == 0, p.stderr
    assert db.count_rows(db_url) == {"runs": 2, "checks": 4, "results": 8}  # checks rows are reused
    hist = db.load_history(db_url)
    assert [(r["commit"], r["branch"]) for r in hist["runs"]] == [("c0ffee1", "main"), ("beef002", "feature")]
    assert len({r["plan_hash"] for r in hist["runs"]}) == 1
    r0 = hist["results"][0]
    assert r0["samples"] == 20000 and 0 < r0["alpha"] < 0.01 and r0["p_value"] is not None
    assert r0["min_detectable_effect"] > 0 and r0["statistic"] > 0 and r0["dof"] > 0
    assert {c["settings"]["grid"] == [20, 10] for c in hist["checks"]} == {True}


def test_write_is_one_transaction(db_url):
    run = _small_run()
    db.record_run(db_url, run, commit="good")
    before = db.count_rows(db_url)

    def interrupt(i: int) -> None:
        if i == 2:  # half-way: two result rows are already flushed to the server; Ctrl-C
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        db.record_run(db_url, _small_run(materials=(ISO, "beckmann:alpha_u=0.2,alpha_v=0.2")), commit="bad",
                      on_row=interrupt)
    assert db.count_rows(db_url) == before
    with Session(db.get_engine(db_url)) as s:
        assert s.scalars(select(db.RunRow.commit)).all() == ["good"]


@pytest.mark.slow
def test_baseline_from_the_database(db_url, tmp_path):
    spec = adapter_file(tmp_path, planted=False)
    common = ("check", "--adapter", spec, "--material", ANISO, "--material", ISO, "--wi-theta", "0,45", *FAST)
    p = run_cli(*common, "--db", db_url, "--commit", "a1", "--branch", "main")
    assert p.returncode == 0, p.stderr
    adapter_file(tmp_path, planted=True)
    out = tmp_path / "r.json"
    p = run_cli(*common, "--db", db_url, "--commit", "a2", "--branch", "main", "--baseline-db", db_url,
                "--json", str(out))
    assert p.returncode == 1, p.stdout + p.stderr
    res = json.loads(out.read_text())["results"]
    assert {r["details"]["baseline"]["status"] for r in res if ANISO in r["key"]} == {"new_failure"}
    assert {r["details"]["baseline"]["status"] for r in res if ISO in r["key"]} == {"passing"}
    assert "run #1 (a1 on main)" in res[0]["details"]["baseline"]["source"]
    # the recorded run carries the classes; the next run against it sees "still failing"
    hist = db.load_history(db_url)
    assert sorted(r["baseline_status"] for r in hist["results"] if r["run_id"] == 2) == \
        ["new_failure", "new_failure", "passing", "passing"]
    p = run_cli(*common, "--baseline-db", db_url, "--baseline-branch", "main")
    assert p.returncode == 0 and "2 still failing" in p.stdout
    p = run_cli(*common, "--baseline-db", db_url, "--baseline-branch", "nope")  # first job of a branch
    assert p.returncode == 1 and "no baseline run in the database on branch nope yet" in p.stdout


def test_bad_db_url_is_bad_input(tmp_path):
    p = run_cli("check", "--material", ISO, *FAST, "--db", "nosuchdriver://x/y")
    assert p.returncode == 2
    assert "--db" in p.stderr and "Traceback" not in p.stderr
    p = run_cli("dashboard", "--db", str(tmp_path / "missing.sqlite"), "-o", str(tmp_path / "site"))
    assert p.returncode == 2 and "--db" in p.stderr


def test_incomplete_run_is_not_recorded(tmp_path, capsys):
    import dataclasses

    from bsdfcheck import db_cli

    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    full = _small_run()
    run = dataclasses.replace(full, results=full.results[:2])  # as after Ctrl-C: 2 of the 4 planned checks
    assert db_cli.record(run, url, commit="x", branch="y") is None
    assert "run incomplete (2 of 4 checks): not recorded" in capsys.readouterr().out
    assert db.count_rows(url) == {"runs": 0, "checks": 0, "results": 0}
    db.dispose_engines()
