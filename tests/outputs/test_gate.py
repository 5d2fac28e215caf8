"""CI gate: JUnit XML, GitHub annotations and summary, baselines, --fail-on, --retest-failures."""

from __future__ import annotations

import json
from pathlib import Path

import junitparser
import pytest
import xmlschema

from bsdfcheck.github import MAX_ERRORS, escape_data, escape_property, workflow_command
from tests.conftest import run_cli
from tests.gate_helpers import ANISO, FAST, ISO, adapter_file

SCHEMA = Path(__file__).parents[1] / "data" / "junit.xsd"


def _check(adapter: str, *extra: str, materials=(ANISO, ISO), thetas="0,45", env=None, cwd=None):
    args = ["check", "--adapter", adapter]
    for m in materials:
        args += ["--material", m]
    return run_cli(*args, "--wi-theta", thetas, *FAST, *extra, env=env, cwd=cwd)


def _props(case: junitparser.TestCase) -> dict[str, str]:
    return {p.name: p.value for props in case.iterchildren(junitparser.Properties) for p in props}


def _results(path: Path) -> dict[str, dict]:
    return {r["key"]: r for r in json.loads(path.read_text())["results"]}


# --- JUnit -------------------------------------------------------------------------------------
def test_junit_one_testcase_per_material_wi_check(tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    out = tmp_path / "junit.xml"
    p = _check(spec, "--junit", str(out), "--json", str(tmp_path / "r.json"))
    assert p.returncode == 1, p.stderr
    xmlschema.XMLSchema(str(SCHEMA)).validate(str(out))  # raises on any schema violation
    xml = junitparser.JUnitXml.fromfile(str(out))
    suites = list(xml)
    assert len(suites) == 1
    cases = list(suites[0])
    assert len(cases) == 4  # 2 materials x 2 wi x 1 check
    assert len({(c.classname, c.name) for c in cases}) == 4
    results = _results(tmp_path / "r.json")
    failed = [c for c in cases if not c.is_passed]
    assert len(failed) == sum(not r["passed"] for r in results.values()) == 2
    assert suites[0].failures == 2 and suites[0].tests == 4
    for c in cases:
        props = _props(c)
        r = results[props["key"]]
        assert int(props["samples"]) == r["samples"] == 20000
        assert abs(float(props["min_detectable_effect"]) - r["min_detectable_effect"]) < 1e-5 * r[
            "min_detectable_effect"]
        assert ("alpha_u=0_2" in c.classname) == (r["material_spec"] == ANISO)
        if not r["passed"]:
            msg = c.result[0].message
            assert isinstance(c.result[0], junitparser.Failure)
            assert f"p = {r['p_value']:.4g}" in msg and "alpha" in msg
            assert "do not follow pdf()" in msg


def test_junit_marks_adapter_errors_as_errors(tmp_path):
    bad = tmp_path / "broken.py"
    bad.write_text("import numpy as np\nclass A:\n    def __init__(self, m): pass\n"
                   "    def sample(self, wi, u): raise RuntimeError('boom')\n"
                   "    def pdf(self, wi, wo): return np.zeros(len(wi))\n"
                   "    def eval(self, wi, wo): return np.zeros(len(wi))\n")
    out = tmp_path / "j.xml"
    p = _check(f"{bad}:A", "--junit", str(out), materials=(ISO,), thetas="45")
    assert p.returncode == 3
    xmlschema.XMLSchema(str(SCHEMA)).validate(str(out))
    (case,) = list(next(iter(junitparser.JUnitXml.fromfile(str(out)))))
    assert isinstance(case.result[0], junitparser.Error)
    assert "boom" in case.result[0].message


# --- GitHub ------------------------------------------------------------------------------------
def test_workflow_command_escaping():
    assert escape_data("100% done\r\nnext") == "100%25 done%0D%0Anext"
    assert escape_property("a:b,c%\n") == "a%3Ab%2Cc%25%0A"
    line = workflow_command("error", "p = 1e-5\nsecond line", title="chi2 ggx:alpha_u=0.2,alpha_v=0.05", line=3)
    assert line == "::error title=chi2 ggx%3Aalpha_u=0.2%2Calpha_v=0.05,line=3::p = 1e-5%0Asecond line"


def test_github_annotations_respect_the_step_limit_and_summary(tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    summary = tmp_path / "summary.md"
    summary.write_text("previous step\n")
    materials = (ANISO, "ggx:alpha_u=0.05,alpha_v=0.3", "beckmann:alpha_u=0.3,alpha_v=0.1", ISO)
    env = {"GITHUB_ACTIONS": "true", "GITHUB_STEP_SUMMARY": str(summary)}
    p = _check(spec, "--json", str(tmp_path / "r.json"), materials=materials, thetas="0,30,50,70", env=env)
    assert p.returncode == 1, p.stderr
    n_failed = sum(not r["passed"] for r in _results(tmp_path / "r.json").values())
    assert n_failed == 12  # 3 anisotropic materials x 4 wi
    lines = p.stdout.splitlines()
    errors = [x for x in lines if x.startswith("::error")]
    warnings = [x for x in lines if x.startswith("::warning")]
    assert len(errors) == MAX_ERRORS
    assert len(warnings) == 1 and f"{n_failed - MAX_ERRORS} more counted failures" in warnings[0]
    for e in errors:  # one line each, escaped properties
        assert "title=bsdfcheck failure%3A chi2" in e and "%2C" in e
        assert "p = " in e.split("::", 2)[2]
    text = summary.read_text()
    assert text.startswith("previous step\n")  # appended, not overwritten
    assert "## :x: bsdfcheck: check FAILED" in text
    assert text.count("| :x: |") == 2 * n_failed  # failures table + all-results table
    assert f"{16 - n_failed}/16 checks passed" in text


def test_no_annotations_outside_github(tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    p = _check(spec, env={"GITHUB_ACTIONS": "", "GITHUB_STEP_SUMMARY": str(tmp_path / "s.md")})
    assert p.returncode == 1
    assert "::error" not in p.stdout and not (tmp_path / "s.md").exists()


# --- baselines ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_baseline_classes_and_fail_on(tmp_path):
    good = adapter_file(tmp_path, planted=False)
    base = tmp_path / "base.json"
    assert _check(good, "--json", str(base)).returncode == 0

    planted = adapter_file(tmp_path, planted=True)
    assert planted == good  # same spec, so the same check keys: the adapter "changed in a commit"
    r2 = tmp_path / "r2.json"
    extra_mat = (ANISO, ISO, "beckmann:alpha_u=0.2,alpha_v=0.2")
    p = _check(planted, "--baseline", str(base), "--json", str(r2), materials=extra_mat)
    assert p.returncode == 1, p.stdout + p.stderr
    classes = {k: v["details"]["baseline"]["status"] for k, v in _results(r2).items()}
    for key, cls in classes.items():
        if ANISO in key:
            assert cls == "new_failure"
        elif ISO in key:
            assert cls == "passing"
        else:
            assert cls == "new_check"
    assert "bsdfcheck gate: 2 new failure, 0 still failing, 0 fixed, 2 passing, 2 new check" in p.stdout

    # still failing: not counted by default, counted with --fail-on any, never with none
    r3 = tmp_path / "r3.json"
    p = _check(planted, "--baseline", str(r2), "--json", str(r3))
    assert p.returncode == 0, p.stdout
    assert {v["details"]["baseline"]["status"] for k, v in _results(r3).items() if ANISO in k} == {"still_failing"}
    assert _check(planted, "--baseline", str(r2), "--fail-on", "any").returncode == 1
    assert _check(planted, "--fail-on", "none").returncode == 0
    assert _check(planted).returncode == 1  # no baseline: every failure is new

    # fixed
    adapter_file(tmp_path, planted=False)
    r4 = tmp_path / "r4.json"
    p = _check(good, "--baseline", str(r3), "--json", str(r4), "--junit", str(tmp_path / "j.xml"))
    assert p.returncode == 0
    assert {v["details"]["baseline"]["status"] for k, v in _results(r4).items() if ANISO in k} == {"fixed"}
    cases = list(next(iter(junitparser.JUnitXml.fromfile(str(tmp_path / "j.xml")))))
    assert {_props(c)["key"]: _props(c)["baseline"] for c in cases} == {
        k: v["details"]["baseline"]["status"] for k, v in _results(r4).items()}


def test_baseline_bad_input(tmp_path):
    p = _check("reference", "--baseline", str(tmp_path / "missing.json"), materials=(ISO,), thetas="45")
    assert p.returncode == 2
    assert "--baseline" in p.stderr and "Traceback" not in p.stderr
    (tmp_path / "x.json").write_text("{\"nope\": 1}")
    p = _check("reference", "--baseline", str(tmp_path / "x.json"), materials=(ISO,), thetas="45")
    assert p.returncode == 2 and "results" in p.stderr


# --- re-test -----------------------------------------------------------------------------------
def test_retest_is_reported_and_uses_a_fresh_seed(tmp_path):
    # Family-wise alpha = 0.5 over 8 tests of a correct sampler: each test fails by chance with
    # probability 1 - 0.5^(1/8) = 0.083. The fixed seed 1 (after FAST's, so it wins) is one whose
    # first tries include such chance failures, which this test needs; it is deterministic.
    out = tmp_path / "r.json"
    p = _check("reference", "--alpha", "0.5", "--seed", "1", "--retest-failures", "--json", str(out),
               "--summary-md", str(tmp_path / "s.md"), materials=(ISO, ANISO), thetas="0,20,40,60", env=None)
    res = list(_results(out).values())
    retested = [r for r in res if "retest" in r["details"]]
    assert retested, p.stdout
    plain = _check("reference", "--alpha", "0.5", "--seed", "1", "--json", str(tmp_path / "plain.json"),
                   materials=(ISO, ANISO), thetas="0,20,40,60")
    first = _results(tmp_path / "plain.json")
    assert plain.returncode == 1  # without the re-test these chance failures count
    assert {r["key"] for r in retested} == {k for k, r in first.items() if not r["passed"]}
    for r in retested:
        rt = r["details"]["retest"]
        assert rt["first"]["p_value"] == first[r["key"]]["p_value"] <= r["alpha"]
        assert rt["first"]["seed"] == first[r["key"]]["seed"] != rt["second"]["seed"] == r["seed"]
        assert r["p_value"] == rt["second"]["p_value"]
        assert r["passed"] == (rt["second"]["p_value"] > r["alpha"])
        assert rt["outcome"] == ("passed_on_retest" if r["passed"] else "failed_again")
        assert f"first p={rt['first']['p_value']:.3g}" in p.stdout  # printed, never silent
    assert any(r["passed"] for r in retested)
    assert p.returncode == (0 if all(r["passed"] for r in res) else 1)
    assert "Re-tested with a fresh seed" in (tmp_path / "s.md").read_text()


def test_retest_does_not_rescue_a_real_bug(tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    out = tmp_path / "r.json"
    p = _check(spec, "--retest-failures", "--json", str(out), materials=(ANISO,), thetas="45")
    assert p.returncode == 1
    (r,) = _results(out).values()
    assert r["details"]["retest"]["outcome"] == "failed_again" and not r["passed"]
    assert "RETEST" in p.stdout


def test_run_plan_junit_and_annotation_location(tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    plan = tmp_path / "plan.toml"
    plan.write_text(f'name = "renderer"\nadapter = "{spec}"\nsamples = 20000\nchecks = ["chi2"]\n'
                    f'materials = [\n  "{ISO}",\n  "{ANISO}",\n]\nwi = [[45, 30]]\n[options]\ngrid = [20, 10]\n')
    out = tmp_path / "j.xml"
    p = run_cli("run", str(plan), "--junit", str(out), "--no-progress", cwd=tmp_path,
                env={"GITHUB_ACTIONS": "true", "GITHUB_WORKSPACE": str(tmp_path), "GITHUB_STEP_SUMMARY": ""})
    assert p.returncode == 1, p.stderr
    xmlschema.XMLSchema(str(SCHEMA)).validate(str(out))
    (suite,) = list(junitparser.JUnitXml.fromfile(str(out)))
    assert suite.name == "renderer" and suite.tests == 2 and suite.failures == 1
    (err,) = [x for x in p.stdout.splitlines() if x.startswith("::error")]
    assert ",file=plan.toml,line=7::" in err  # the line of the failing material in the plan
