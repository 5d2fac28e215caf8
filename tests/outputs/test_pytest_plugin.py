"""The pytest plugin: ``bsdf_check`` inside another project's test suite (driven with pytester)."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

# Imported here so that they are in pytester's sys.modules snapshot: numpy's C extension cannot be
# loaded twice in one process, and in-process pytester runs restore sys.modules after each run.
import bsdfcheck.adapters.reference  # noqa: F401
import bsdfcheck.checks  # noqa: F401
import bsdfcheck.pytest_plugin  # noqa: F401
import tests.planted_bugs  # noqa: F401
from tests.conftest import ROOT

pytest_plugins = ["pytester"]

# "-p no:bsdfcheck" drops the entry-point copy where the package is installed, so the explicit
# "-p bsdfcheck.pytest_plugin" loads it exactly once on any machine.
PLUGIN_ARGS = ("-p", "no:bsdfcheck", "-p", "bsdfcheck.pytest_plugin", "-p", "no:cacheprovider")

PLANTED_SPEC = f"{ROOT / 'tests' / 'planted_bugs.py'}:SwappedAlphasAdapter"

RENDERER_TESTS = '''
from bsdfcheck.adapters.reference import ReferenceAdapter

FAST = dict(samples=20000, options={"grid": "20x10"})


class MyGGX(ReferenceAdapter):
    """A renderer's adapter class, passed as a class."""


def test_reference_passes(bsdf_check):
    run = bsdf_check("reference", "ggx:alpha_u=0.2,alpha_v=0.05", checks=["chi2"], wi=[(0, 0), (45, 30)], **FAST)
    assert run.passed and len(run.results) == 2


def test_class_adapter(bsdf_check):
    run = bsdf_check(MyGGX, "beckmann:alpha_u=0.3,alpha_v=0.1", wi=(60, 10), seed=2, **FAST)
    assert run.results[0].adapter.endswith(":MyGGX")


def test_planted_bug(bsdf_check):
    bsdf_check("PLANTED_SPEC", "ggx:alpha_u=0.2,alpha_v=0.05", wi=[(45, 30)], **FAST)


def test_bad_material(bsdf_check):
    bsdf_check("reference", "ggx:alpha_u=0.2,alpha_v=-1", **FAST)
'''


@pytest.mark.slow
def test_bsdf_check_gives_ordinary_pytest_failures(pytester):
    # the planted adapter is test code (tests/planted_bugs.py), loaded by file path
    pytester.makepyfile(test_renderer=RENDERER_TESTS.replace("PLANTED_SPEC", PLANTED_SPEC))
    report_dir = pytester.path / "bsdf-reports"
    result = pytester.runpytest_subprocess(*PLUGIN_ARGS, f"--bsdfcheck-report-dir={report_dir}")
    result.assert_outcomes(passed=2, failed=2)
    out = result.stdout.str()
    assert "FAILED test_renderer.py::test_planted_bug" in out
    assert "FAILED test_renderer.py::test_bad_material" in out
    # the failure names the check, p-value, alpha and reason, and points to the report
    assert re.search(r"FAILED chi2 wi=\(45,30\) N=20000 p = \S+ alpha = \S+: sampled directions do not follow pdf",
                     out)
    assert "bsdf_check: bad input: invalid alpha_v = -1" in out
    m = re.search(r"report: (\S+index\.html)", out)
    assert m, out
    assert Path(m.group(1)).exists() and "<html" in Path(m.group(1)).read_text().lower()
    saved = json.loads((report_dir / "test_planted_bug" / "results.json").read_text())
    assert saved["passed"] is False and saved["results"][0]["check"] == "chi2"
    assert not (report_dir / "test_reference_passes").exists()  # passing checks write nothing
    assert "Traceback" not in out


def test_sample_override_option(pytester):
    pytester.makepyfile(test_n='''
def test_n(bsdf_check):
    run = bsdf_check("reference", "ggx:alpha_u=0.3,alpha_v=0.3", samples=10**9, options={"grid": "20x10"})
    assert run.results[0].samples == 5000
''')
    pytester.runpytest(*PLUGIN_ARGS, "--bsdfcheck-samples=5000").assert_outcomes(passed=1)


def test_entry_point_is_declared():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["entry-points"]["pytest11"] == {"bsdfcheck": "bsdfcheck.pytest_plugin"}


def test_missing_postgres_fails_in_ci_and_skips_elsewhere(pytester, monkeypatch):
    pytester.makepyfile(test_pg='''
from tests.pg_server import postgres_url  # noqa: F401

def test_needs_pg(postgres_url):
    assert postgres_url
''')
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.setenv("BSDFCHECK_PG_BIN", str(pytester.path / "no-such-postgres"))
    monkeypatch.setenv("CI", "true")
    ci = pytester.runpytest(*PLUGIN_ARGS)
    ci.assert_outcomes(errors=1)
    assert "PostgreSQL server binaries (initdb, pg_ctl) not found" in ci.stdout.str()
    monkeypatch.delenv("CI")
    pytester.runpytest(*PLUGIN_ARGS).assert_outcomes(skipped=1)
