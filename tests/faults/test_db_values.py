"""Values a database would refuse are refused before the run; a write that still fails loses
nothing else; no password appears in any message (also for a URL that cannot be parsed)."""

from __future__ import annotations

import json
import uuid

import pytest
from sqlalchemy import create_engine, text

from bsdfcheck import db
from bsdfcheck.errors import BadInputError
from bsdfcheck.results import RunResult
from tests.faults.helpers import FAST, ISO, run_cli
from tests.pg_server import postgres_url  # noqa: F401  (fixture)

BAD_URL = "postgresql+psycopg://user:secret@host:notaport/db"


def test_over_long_commit_is_refused_before_the_run(tmp_path):
    sqlite = tmp_path / "r.sqlite"
    p = run_cli("check", "--material", ISO, *FAST, "--db", str(sqlite), "--commit", "c" * 65, "--branch", "main")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--commit" in p.stderr and "at most 64 characters" in p.stderr and "has 65" in p.stderr
    assert "checks passed" not in p.stdout  # refused before anything ran
    assert not sqlite.exists()


def test_nul_in_a_plan_name_is_refused_before_the_run(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(f'name = "nightly\\u0000x"\nadapter = "reference"\nmaterials = ["{ISO}"]\n'
                    'wi = [[45, 30]]\nchecks = ["chi2"]\nsamples = 20000\n[options]\ngrid = "20x10"\n')
    p = run_cli("run", str(plan), "--no-progress", "--db", str(tmp_path / "r.sqlite"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert "plan name" in p.stderr and "NUL" in p.stderr and "checks passed" not in p.stdout


def test_validate_record_values_names_field_and_limit():
    db.validate_record_values(commit="a" * 64, branch="b" * 255, plan={"name": "n", "cases": [
        {"adapter": "reference", "materials": [ISO], "checks": ["chi2"], "options": {}}]})
    cases = [
        ({"branch": "b" * 256}, "--branch", "255"),
        ({"plan": {"name": "n" * 256}}, "plan name", "255"),
        ({"plan": {"cases": [{"adapter": "ref\x00", "materials": [], "checks": []}]}}, "adapter", "NUL"),
        ({"plan": {"cases": [{"adapter": "r", "materials": ["ggx:\x00"], "checks": []}]}}, "material", "NUL"),
        ({"plan": {"cases": [{"adapter": "r", "materials": [], "checks": ["c" * 65]}]}}, "check", "64"),
    ]
    for kwargs, field, limit in cases:
        with pytest.raises(BadInputError) as info:
            db.validate_record_values(**kwargs)
        assert info.value.parameter == field and limit in str(info.value)


@pytest.mark.parametrize("flag", ["--db", "--baseline-db"])
def test_password_of_an_unparseable_url_is_never_printed(flag, tmp_path):
    p = run_cli("check", "--material", ISO, *FAST, flag, BAD_URL, "--json", str(tmp_path / "r.json"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert "secret" not in p.stdout + p.stderr
    assert "user:***@host:notaport/db" in p.stderr and flag.lstrip("-").split("-")[-1] in p.stderr
    assert "checks passed" not in p.stdout  # refused up front, not after the run


def test_password_masking_of_raw_text():
    assert db.safe_url(BAD_URL) == "postgresql+psycopg://user:***@host:notaport/db"
    assert db.safe_url("postgresql://u:p@ss/w@h/db") == "postgresql://u:***@h/db"
    assert "s3cr3t" not in str(db.DatabaseError("x postgresql://a:s3cr3t@h/d password=s3cr3t y"))


def test_a_failing_write_loses_no_other_output_and_no_password(postgres_url, tmp_path):  # noqa: F811
    sock = postgres_url.split("host=")[1]
    url = f"postgresql+psycopg://postgres:hunter2@/nosuch_{uuid.uuid4().hex[:8]}?host={sock}"
    out, junit = tmp_path / "r.json", tmp_path / "j.xml"
    p = run_cli("check", "--material", ISO, *FAST, "--db", url, "--json", str(out), "--junit", str(junit))
    assert p.returncode == 2, p.stdout + p.stderr
    assert "hunter2" not in p.stdout + p.stderr
    assert "postgres:***@" in p.stderr and "does not exist" in p.stderr and "Traceback" not in p.stderr
    assert json.loads(out.read_text())["summary"]["total"] == 1 and junit.stat().st_size > 0


def test_a_refused_value_rolls_back_the_whole_run(postgres_url):  # noqa: F811
    name = f"v_{uuid.uuid4().hex[:12]}"
    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    url = postgres_url.replace("/postgres?", f"/{name}?")
    try:
        from bsdfcheck.executor import run_tasks
        from bsdfcheck.plans import plan_from_dict

        plan = plan_from_dict({"name": "ok", "adapter": "reference", "materials": [ISO], "wi": [[45, 30]],
                               "checks": ["chi2"], "samples": 20000, "options": {"grid": "20x10"}})
        run = RunResult(results=run_tasks(plan.tasks()), alpha=plan.alpha, n_tests=1, plan=plan.to_dict(),
                        harness_version="t")
        run.results[0].reason = "adapter said \x00 here"  # NUL in text: stored escaped, not refused
        db.record_run(url, run, commit="a")
        before = db.count_rows(url)
        run.plan["name"] = "n" * 300  # bypassing validate_record_values: PostgreSQL refuses the VARCHAR(255)
        with pytest.raises(db.DatabaseError) as info:
            db.record_run(url, run, commit="b")
        assert "record the run in" in str(info.value) and "too long" in str(info.value)
        assert db.count_rows(url) == before
        assert db.load_history(url)["results"][0]["reason"] == "adapter said \\0 here"
    finally:
        db.dispose_engines()
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE "{name}" WITH (FORCE)'))
        admin.dispose()
