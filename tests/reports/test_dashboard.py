"""Regression dashboard: the demo end to end, the calibration monitor, headless Chromium."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from bsdfcheck import db
from bsdfcheck.reports.browser import nonblank_fraction, visit_page
from bsdfcheck.reports.dashboard import build_dashboard, calibration, rescaled_p_values
from tests.conftest import ROOT, run_cli
from tests.gate_helpers import FAST, ISO
from tests.pg_server import postgres_url  # noqa: F401  (fixture)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """Run the one-command demo once for this module."""
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, "-m", "bsdfcheck.demo", "-o", str(out)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc.stdout


@pytest.mark.slow
def test_demo_records_runs_with_a_planted_regression(demo):
    out, stdout = demo
    url = f"sqlite:///{out / 'results.sqlite'}"
    hist = db.load_history(url)
    assert [r["passed"] for r in hist["runs"]] == [True, True, True, False, True]
    assert "exit codes [0, 0, 0, 1, 0]" in stdout
    failed_run = hist["runs"][3]["id"]
    failing = [r for r in hist["results"] if r["run_id"] == failed_run and not r["passed"]]
    assert failing and {r["baseline_status"] for r in failing} == {"new_failure"}
    fixed = [r for r in hist["results"] if r["run_id"] == hist["runs"][4]["id"] and r["baseline_status"] == "fixed"]
    assert len(fixed) == len(failing)
    checks = {c["id"]: c for c in hist["checks"]}
    assert all("alpha_u=0.3,alpha_v=0.3" not in checks[r["check_id"]]["material"] for r in failing)  # isotropic


@pytest.mark.slow
def test_dashboard_page_in_headless_chromium(demo, tmp_path):
    out, _ = demo
    page = out / "site" / "index.html"
    text = page.read_text()
    assert "http://" not in text and "https://" not in text  # nothing to fetch: works offline
    # the matrix: 12 checks x 5 runs, exactly the failures of run 4 in red
    hist = db.load_history(f"sqlite:///{out / 'results.sqlite'}")
    n_fail = sum(not r["passed"] for r in hist["results"])
    assert text.count("class='cell' style='background:#d7301f'") == n_fail > 0
    assert text.count("class='cell' style='background:#2e9d4f'") == len(hist["results"]) - n_fail
    assert text.count("class='panel'") == len(hist["checks"])
    shot = tmp_path / "dashboard.png"
    visit = visit_page(page, screenshot=shot, width=1280, height=1400, settle_s=1.0)
    assert visit.console_errors == []
    assert visit.external_requests == []
    assert nonblank_fraction(shot) > 0.15
    assert nonblank_fraction(shot, (40, 390, 760, 650)) > 0.2  # the matrix region is drawn


@pytest.mark.slow
def test_calibration_monitor_matches_scipy(demo):
    out, _ = demo
    hist = db.load_history(f"sqlite:///{out / 'results.sqlite'}")
    checks = {c["id"]: c for c in hist["checks"]}
    cal = calibration(hist["results"], checks)
    passing = [r for r in hist["results"] if r["passed"]]
    u = np.array([(r["p_value"] - r["alpha"]) / (1 - r["alpha"]) for r in passing])
    ref = stats.kstest(u, "uniform")
    assert cal.n == len(passing) and abs(cal.ks_p_value - ref.pvalue) < 1e-12
    assert cal.observed_failures == sum(not r["passed"] for r in hist["results"])
    saved = json.loads((out / "site" / "calibration.json").read_text())
    assert saved["n"] == cal.n


def test_calibration_detects_non_uniform_p_values():
    rng = np.random.default_rng(3)
    alpha = 0.001
    fake = [{"check_id": 1, "status": "passed", "passed": True, "alpha": alpha, "p_value": float(p)}
            for p in alpha + (1 - alpha) * rng.random(400)]
    skew = [{**r, "p_value": alpha + (1 - alpha) * float(rng.random()) ** 3} for r in fake]
    checks = {1: {"check": "chi2"}}
    assert calibration(fake, checks).ks_p_value > 0.01
    assert calibration(skew, checks).ks_p_value < 1e-6
    assert np.all((rescaled_p_values(fake) >= 0) & (rescaled_p_values(fake) <= 1))


@pytest.mark.slow
def test_dashboard_command_on_postgresql(postgres_url, tmp_path):  # noqa: F811
    from sqlalchemy import create_engine, text

    admin = create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text('DROP DATABASE IF EXISTS "dash"'))
        c.execute(text('CREATE DATABASE "dash"'))
    admin.dispose()
    url = postgres_url.replace("/postgres?", "/dash?")
    for commit in ("aaaa111", "bbbb222"):
        p = run_cli("check", "--material", ISO, "--wi-theta", "0,60", *FAST, "--db", url, "--commit", commit)
        assert p.returncode == 0, p.stderr
    site = tmp_path / "site"
    p = run_cli("dashboard", "--db", url, "-o", str(site), "--title", "pg dash")
    assert p.returncode == 0, p.stderr
    html = (site / "index.html").read_text()
    assert "<title>pg dash</title>" in html and "aaaa111" in html and "bbbb222" in html
    assert len(re.findall(r"class='panel'", html)) == 2
    db.dispose_engines()


def test_dashboard_of_an_empty_database(tmp_path):
    url = f"sqlite:///{tmp_path / 'empty.sqlite'}"
    page = build_dashboard(url, tmp_path / "site")
    assert "No runs recorded yet" in page.read_text()
    db.dispose_engines()
