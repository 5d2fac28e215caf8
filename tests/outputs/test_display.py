"""Inconclusive and not-applicable results are shown wherever a failure is, and never as a pass.

One run with a pass, a failure, an inconclusive result and a not-applicable one (with reasons)
goes through each output: the terminal lines, the gate (``--fail-on-inconclusive``, baseline
classes), JUnit, GitHub annotations and summary, the HTML/Markdown report and the dashboard.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import junitparser
import pytest
import xmlschema

from bsdfcheck import cli, db, gate, github, junit
from bsdfcheck.errors import EXIT_FAILED, EXIT_OK
from bsdfcheck.reports.dashboard import COLORS, build_dashboard
from bsdfcheck.reports.report import write_report
from bsdfcheck.results import CheckResult, RunResult, Status

SCHEMA = Path(__file__).parents[1] / "data" / "junit.xsd"
INC_REASON = ("inconclusive: the integration error bound 0.31 (target 0.1, stopped by max_level) could explain "
              "p = 0.004 (fix: a finer integration_tau or max_level, or option domain=slope)")
NA_REASON = "the adapter has no eval() for this transmissive material"


def _result(spec: str, status: Status, p: float | None = 0.5, reason: str = "", theta: float = 45.0) -> CheckResult:
    return CheckResult(check="chi2", material={"model": "ggx"}, material_spec=spec,
                       wi={"theta_deg": theta, "phi_deg": 30.0}, status=status, p_value=p, statistic=100.0,
                       dof=90, samples=100000, alpha=0.01, runtime_s=0.2, seed=7, reason=reason)


PASS = _result("ggx:alpha_u=0.3,alpha_v=0.3", Status.PASSED)
FAIL = _result("ggx:alpha_u=0.2,alpha_v=0.05", Status.FAILED, p=1e-9, reason="sampled directions do not follow pdf()")
INC = _result("ggx:alpha_u=0.001,alpha_v=0.05", Status.INCONCLUSIVE, p=0.004, reason=INC_REASON)
NA = _result("ggx:alpha_u=0.5,alpha_v=0.5", Status.NOT_APPLICABLE, p=None, reason=NA_REASON)


def _run(*results: CheckResult) -> RunResult:
    return RunResult(results=list(results), alpha=0.01, n_tests=len(results), plan={"name": "display", "cases": []},
                     harness_version="test", created="2024-01-02T03:04:05+00:00")


# --- terminal ----------------------------------------------------------------------------------
def test_terminal_lines_tag_and_explain_inconclusive_and_not_applicable():
    assert cli._fmt(PASS).startswith("PASS ")
    inc, na = cli._fmt(INC), cli._fmt(NA)
    assert inc.startswith("INCONC ") and inc.endswith(f"-- {INC_REASON}") and "PASS" not in inc
    assert na.startswith("N/A ") and na.endswith(f"-- {NA_REASON}")
    line = cli.summary_line(_run(PASS, FAIL, INC, NA), 0.01, 3)
    assert line.startswith("bsdfcheck: 1/4 checks passed, 1 failed, 1 inconclusive, 1 not applicable in ")
    assert "interrupted" not in line
    only_inc = cli.summary_line(_run(PASS, INC), 0.01, 2)
    assert "1/2 checks passed, 1 inconclusive" in only_inc  # an inconclusive result is not counted as passed


# --- gate --------------------------------------------------------------------------------------
def test_gate_counts_inconclusive_only_when_asked():
    run = _run(PASS, INC, NA)
    assert run.passed  # inconclusive and not applicable do not fail a run by default
    _, report = gate.gate(run)
    assert report.exit_code == EXIT_OK and report.counted == []
    _, strict = gate.gate(run, inconclusive_fails=True)
    assert strict.exit_code == EXIT_FAILED and strict.counted == [INC.key]
    assert strict.to_dict()["fail_on_inconclusive"] is True
    _, any_ = gate.gate(run, fail_on="any", inconclusive_fails=True)
    assert any_.counted == [INC.key]
    _, none = gate.gate(run, fail_on="none", inconclusive_fails=True)
    assert none.exit_code == EXIT_OK  # report only
    assert gate.counted_failures(_run(PASS, FAIL, INC), "new") == [FAIL]
    assert gate.counted_failures(_run(PASS, FAIL, INC), "new", inconclusive_fails=True) == [FAIL, INC]


def test_baseline_class_of_inconclusive_is_neither_new_failure_nor_fixed():
    run = _run(INC, NA, PASS)
    for previously_passed in (True, False):
        baseline = gate.baseline_from_rows([{"key": r.key, "passed": previously_passed, "p_value": 0.5,
                                             "status": "passed" if previously_passed else "failed"}
                                            for r in run.results])
        new, report = gate.gate(run, baseline=baseline, baseline_source="base.json")
        classes = [r.details["baseline"]["status"] for r in new.results]
        assert classes == ["inconclusive", "not_applicable", "passing" if previously_passed else "fixed"]
        assert set(new.results[0].details["baseline"]) == {"status", "source", "previous_passed",
                                                           "previous_p_value"}  # the keys it always had
        assert report.counts["inconclusive"] == 1 and report.counts["not_applicable"] == 1
        assert report.exit_code == EXIT_OK
        line = gate.summary_line(report)
        assert "1 inconclusive, 1 not applicable" in line and "0 new failure" in line
        _, strict = gate.gate(run, baseline=baseline, baseline_source="base.json", inconclusive_fails=True)
        assert strict.counted == [INC.key] and strict.exit_code == EXIT_FAILED


def _args(tmp_path: Path, *flags: str) -> argparse.Namespace:
    args = cli.build_parser().parse_args(["check", "--material", "ggx:alpha=0.3", "--quiet",
                                          "--junit", str(tmp_path / "j.xml"), "--json", str(tmp_path / "r.json"),
                                          "--summary-md", str(tmp_path / "s.md"), *flags])
    return args


def test_cli_exit_code_with_and_without_fail_on_inconclusive(tmp_path, monkeypatch):
    monkeypatch.setenv("GITHUB_ACTIONS", "")
    run = _run(PASS, INC, NA)
    assert cli.write_outputs(run, _args(tmp_path)) == EXIT_OK
    (case,) = [c for c in next(iter(junitparser.JUnitXml.fromfile(str(tmp_path / "j.xml")))) if "0_001" in
               c.classname]
    assert isinstance(case.result[0], junitparser.Skipped)
    assert cli.write_outputs(run, _args(tmp_path, "--fail-on-inconclusive")) == EXIT_FAILED
    (case,) = [c for c in next(iter(junitparser.JUnitXml.fromfile(str(tmp_path / "j.xml")))) if "0_001" in
               c.classname]
    assert isinstance(case.result[0], junitparser.Failure) and case.result[0].type == "Inconclusive"
    assert "--fail-on-inconclusive" in (tmp_path / "s.md").read_text()
    assert cli.write_outputs(run, _args(tmp_path, "--fail-on-inconclusive", "--fail-on", "none")) == EXIT_OK


# --- JUnit -------------------------------------------------------------------------------------
def test_junit_marks_inconclusive_and_not_applicable_as_skipped_with_the_reason(tmp_path):
    path = junit.write_junit(_run(PASS, FAIL, INC, NA), tmp_path / "j.xml")
    xmlschema.XMLSchema(str(SCHEMA)).validate(str(path))
    (suite,) = list(junitparser.JUnitXml.fromfile(str(path)))
    assert suite.tests == 4 and suite.failures == 1 and suite.skipped == 2 and suite.errors == 0
    by_spec = {c.classname.rsplit(".", 1)[1]: c for c in suite}
    inc, na = by_spec["ggx:alpha_u=0_001,alpha_v=0_05"], by_spec["ggx:alpha_u=0_5,alpha_v=0_5"]
    assert isinstance(inc.result[0], junitparser.Skipped) and inc.result[0].message == INC_REASON
    assert isinstance(na.result[0], junitparser.Skipped) and na.result[0].message == f"not applicable: {NA_REASON}"
    props = {p.name: p.value for ps in inc.iterchildren(junitparser.Properties) for p in ps}
    assert props["status"] == "inconclusive"
    assert by_spec["ggx:alpha_u=0_3,alpha_v=0_3"].is_passed


# --- GitHub ------------------------------------------------------------------------------------
def test_github_warns_about_inconclusive_and_lists_not_applicable_in_the_summary(tmp_path, capsys):
    summary = tmp_path / "step.md"
    run = _run(PASS, INC, NA)
    _, report = gate.gate(run)
    capsys.readouterr()
    github.write_github(run, gate=report, environ={"GITHUB_ACTIONS": "true", "GITHUB_STEP_SUMMARY": str(summary)})
    lines = capsys.readouterr().out.splitlines()
    (warning,) = [x for x in lines if x.startswith("::warning")]
    assert "title=bsdfcheck inconclusive%3A chi2 ggx%3Aalpha_u=0.001%2Calpha_v=0.05" in warning
    assert warning.endswith("::" + github.escape_data(INC_REASON))
    assert not [x for x in lines if x.startswith("::error")]
    assert not any(NA_REASON in x for x in lines)  # not applicable: the summary only
    md = summary.read_text()
    assert md.startswith("## :warning: bsdfcheck: display passed with 1 inconclusive")
    assert "1/3 checks passed; 1 inconclusive; 1 not applicable" in md
    section = md.split("### Inconclusive and not applicable", 1)[1].split("<details>", 1)[0]
    rows = [x for x in section.splitlines() if x.startswith("| :")]
    assert [x.split(" | ")[0] for x in rows] == ["| :grey_question:", "| :heavy_minus_sign:"]
    assert "integration error bound 0.31" in rows[0] and NA_REASON in rows[1]
    table = md.split("<details>", 1)[1]
    assert table.count(":heavy_check_mark:") == 1  # only the real pass


def test_github_counted_inconclusive_is_an_error(capsys):
    run = _run(PASS, INC)
    _, report = gate.gate(run, inconclusive_fails=True)
    lines = github.annotations(run, gate=report)
    (err,) = lines
    assert err.startswith("::error title=bsdfcheck inconclusive%3A") and "--fail-on-inconclusive" in err
    assert github.markdown_summary(run, gate=report).startswith("## :x: bsdfcheck: display FAILED")


def test_github_interrupted_run_is_an_error_annotation():
    run = RunResult(results=[PASS], alpha=0.01, n_tests=4, plan={"name": "display"}, interrupted=True,
                    interrupt_reason="run interrupted by SIGTERM after 1 of 4 checks")
    (line,) = github.annotations(run)
    assert line.startswith("::error title=bsdfcheck interrupted::run interrupted by SIGTERM after 1 of 4 checks")
    md = github.markdown_summary(run)
    assert md.startswith("## :stop_sign: bsdfcheck: display INTERRUPTED") and "**Interrupted**" in md


# --- report ------------------------------------------------------------------------------------
def test_report_shows_labels_reasons_and_orders_after_failures(tmp_path):
    out = write_report(_run(PASS, NA, INC, FAIL).to_dict(), tmp_path / "report", with_views=False)
    pages = [p.read_text() for p in out.pages]
    index = pages[0]
    assert "FAILED: 1 of 4 checks failed, 1 inconclusive, 1 not applicable" in index
    detail = "\n".join(pages)
    cards = re.findall(r'<section class="card (\w+)" id="[^"]+">\n<h3><span class="badge (\w+)">([^<]+)</span> chi2 '
                       r'&mdash; ([^ ]+) ', detail)
    assert sorted(cards) == sorted([
        ("failed", "failed", "FAIL", FAIL.material_spec),
        ("inconclusive", "inconclusive", "INCONCLUSIVE", INC.material_spec),
        ("not_applicable", "not_applicable", "N/A", NA.material_spec),
        ("passed", "passed", "PASS", PASS.material_spec)])
    assert '<span class="badge inconclusive">INCONCLUSIVE</span>' in detail
    assert '<span class="badge not_applicable">N/A</span>' in detail
    assert "id='inconclusive'" in index and "id='not_applicable'" in index
    assert "integration error bound 0.31" in index and NA_REASON in index
    # report order on the index's summary table: failure, inconclusive, not applicable, pass
    table = index.split("<table class=\"summary\">", 1)[1]
    order = [table.index(f"<tr class=\"{s}\">") for s in ("failed", "inconclusive", "not_applicable", "passed")]
    assert order == sorted(order)
    md = out.markdown.read_text()
    assert md.startswith("## bsdfcheck: FAILED (1/4 checks passed, 1 inconclusive, 1 not applicable)")
    assert md.index("**Failures**") < md.index("**Inconclusive") < md.index("**Not applicable**") < md.index("| status")
    assert "- **INCONCLUSIVE** `chi2`" in md and "- **N/A** `chi2`" in md


def test_report_of_a_run_with_only_inconclusive_is_not_passed(tmp_path):
    out = write_report(_run(PASS, INC).to_dict(), tmp_path / "r", with_views=False)
    html = out.index.read_text()
    assert "class='banner inconclusive'" in html and "PASSED" not in html
    assert "INCONCLUSIVE: 1 of 2 checks inconclusive" in html
    assert out.markdown.read_text().startswith("## bsdfcheck: INCONCLUSIVE (1/2 checks passed, 1 inconclusive)")
    na_only = write_report(_run(PASS, NA).to_dict(), tmp_path / "n", with_views=False)
    assert "PASSED: all 1 applicable checks passed, 1 of 2 not applicable" in na_only.index.read_text()


def test_report_of_an_interrupted_run(tmp_path):
    run = RunResult(results=[PASS], alpha=0.01, n_tests=4, plan={"name": "display"}, interrupted=True,
                    interrupt_reason="run interrupted by SIGINT after 1 of 4 checks")
    out = write_report(run.to_dict(), tmp_path / "r", with_views=False)
    assert "class='banner interrupted'" in out.index.read_text()
    assert "INTERRUPTED: run interrupted by SIGINT after 1 of 4 checks" in out.index.read_text()
    assert out.markdown.read_text().startswith("## bsdfcheck: INTERRUPTED")


# --- dashboard ---------------------------------------------------------------------------------
def test_dashboard_matrix_and_history_show_inconclusive_and_not_applicable(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    try:
        db.record_run(url, _run(PASS, FAIL, INC, NA), commit="aaaa1111")
        db.record_run(url, _run(PASS, FAIL, _result(INC.material_spec, Status.PASSED, p=0.3), NA), commit="bbbb2222")
        hist = db.load_history(url)
        assert sorted(r["status"] for r in hist["results"] if r["run_id"] == hist["runs"][0]["id"]) == [
            "failed", "inconclusive", "not_applicable", "passed"]
        html = build_dashboard(url, tmp_path / "site").read_text()
    finally:
        db.dispose_engines()
    cells = re.findall(r"<td class='cell' style='background:(#[0-9a-f]+)' data-status='(\w+)' data-tip='([^']*)'",
                       html)
    assert len(cells) == 8
    for colour, status, tip in cells:
        assert colour == COLORS[status]
        if status in ("inconclusive", "not_applicable"):
            assert tip.startswith(("aaaa1111", "bbbb2222")) and status in tip
    (inc_tip,) = [t for _c, s, t in cells if s == "inconclusive"]
    assert "integration error bound 0.31" in inc_tip
    assert len({c for c, _s, _t in cells}) == 4  # four states, four colours
    assert "id='latest-inconclusive'" not in html  # the latest run has none
    # its point on the -log10 p, statistic / dof and runtime charts (it has no detectable effect to draw)
    assert html.count('class="pt inc"') == 3
    legend = html.split("class='legend'", 1)[1].split("</span></div>", 1)[0]
    assert "inconclusive" in legend and "not applicable" in legend
    # checks passed in the latest run: only the real passes (the not applicable one is not a failure)
    assert re.search(r"checks passed<b class='bad'>2 / 4</b>", html)


def test_dashboard_latest_card_counts_inconclusive(tmp_path):
    url = f"sqlite:///{tmp_path / 'r.sqlite'}"
    try:
        db.record_run(url, _run(PASS, INC), commit="cccc3333")
        html = build_dashboard(url, tmp_path / "site").read_text()
    finally:
        db.dispose_engines()
    assert "id='latest-inconclusive'" in html and "checks passed<b class='bad'>1 / 2</b>" in html


@pytest.mark.parametrize("status", [Status.INCONCLUSIVE, Status.NOT_APPLICABLE])
def test_calibration_ignores_undecided_p_values(status):
    from bsdfcheck.reports.dashboard import calibration

    rows = [{"check_id": 1, "status": "passed", "passed": True, "alpha": 0.01, "p_value": p} for p in (0.2, 0.6)]
    rows.append({"check_id": 1, "status": status.value, "passed": True, "alpha": 0.01, "p_value": 0.011})
    assert calibration(rows, {1: {"check": "chi2"}}).n == 2
