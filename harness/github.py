"""GitHub Actions output: ``::error`` annotations and a Markdown job summary.

Active when ``GITHUB_ACTIONS=true`` (GitHub sets it on every runner):

- failures become workflow-command annotations on stdout. GitHub shows at most 10 ``error`` and
  10 ``warning`` annotations per step, so at most 10 ``::error`` lines are written (counted
  failures first, new failures before still-failing ones) and, when more failed, one
  ``::warning`` line says how many were left out. Failures that ``--fail-on`` does not count
  (e.g. still failing against the baseline) are warnings, at most 9 of them.
- a Markdown summary is appended to the file named by ``$GITHUB_STEP_SUMMARY``.

``--summary-md PATH`` writes the same Markdown anywhere (GitLab, Jenkins, a terminal).
The gate's findings, when the gate ran, come in as an explicit ``gate`` argument
(:class:`bsdfcheck.gate.GateReport`).
Escaping follows GitHub's workflow-command rules: in the message ``%``, CR and LF become
``%25``, ``%0D``, ``%0A``; in property values ``:`` and ``,`` become ``%3A`` and ``%2C`` too.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .results import CheckResult, RunResult

if TYPE_CHECKING:
    from .gate import GateReport

MAX_ERRORS = 10
MAX_WARNINGS = 10
MAX_SUMMARY_ROWS = 300


def escape_data(text: str) -> str:
    """Escape an annotation message (GitHub's ``escapeData``)."""
    return str(text).replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def escape_property(text: str) -> str:
    """Escape an annotation property value (GitHub's ``escapeProperty``)."""
    return escape_data(text).replace(":", "%3A").replace(",", "%2C")


def workflow_command(kind: str, message: str, **props: str | int | None) -> str:
    """``::kind prop=value,...::message`` with GitHub's escaping."""
    ps = ",".join(f"{k}={escape_property(str(v))}" for k, v in props.items() if v is not None and v != "")
    return f"::{kind}{' ' + ps if ps else ''}::{escape_data(message)}"


def _where(r: CheckResult) -> str:
    wi = f"({r.wi.get('theta_deg'):g},{r.wi.get('phi_deg'):g})"
    return f"{r.check} {r.material_spec or r.material.get('model')} wi={wi}"


def _status(r: CheckResult) -> str:
    return r.details.get("baseline", {}).get("status", "")


def _location(r: CheckResult, plan_path: str | None) -> dict[str, str | int | None]:
    """``file``/``line`` of the material in the plan file, when the run came from one."""
    if not plan_path or not Path(plan_path).is_file():
        return {}
    lines = Path(plan_path).read_text().splitlines()
    line = next((i + 1 for i, t in enumerate(lines) if r.material_spec and r.material_spec in t), None)
    return {"file": os.path.relpath(plan_path, os.environ.get("GITHUB_WORKSPACE", os.getcwd())), "line": line}


def annotation_lines(run: RunResult, plan_path: str | None = None, gate: GateReport | None = None) -> list[str]:
    """The workflow-command lines for a run's failures (within GitHub's per-step limits)."""
    from .junit import failure_message

    counted_keys = set(gate.counted) if gate is not None else {r.key for r in run.results if not r.passed}
    failed = [r for r in run.results if not r.passed]
    order = {"new_failure": 0, "": 1, "still_failing": 2}
    counted = sorted((r for r in failed if r.key in counted_keys), key=lambda r: order.get(_status(r), 1))
    other = [r for r in failed if r.key not in counted_keys]
    out = []
    for r in counted[:MAX_ERRORS]:
        title = f"bsdfcheck {'adapter error' if r.status == 'error' else 'failure'}: {_where(r)}"
        tag = _status(r).replace("_", " ")
        out.append(workflow_command("error", f"{failure_message(r)}" + (f" [{tag}]" if tag else ""),
                                    title=title, **_location(r, plan_path)))
    left = len(counted) - MAX_ERRORS
    warn_budget = MAX_WARNINGS - (1 if left > 0 else 0)
    for r in other[:warn_budget]:
        out.append(workflow_command("warning", failure_message(r), title=f"bsdfcheck (not counted): {_where(r)}",
                                    **_location(r, plan_path)))
    if left > 0:
        out.append(workflow_command(
            "warning",
            f"{left} more counted failures are not annotated (GitHub shows at most {MAX_ERRORS} errors per step); "
            f"see the job summary and the JUnit report",
            title="bsdfcheck: more failures",
        ))
    return out


def _md(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ").replace("<", "&lt;").replace(">", "&gt;")


def _num(v: float | None, fmt: str = ".3g") -> str:
    return "" if v is None else format(v, fmt)


def markdown_summary(run: RunResult, report_path: str | None = None, gate: GateReport | None = None) -> str:
    """A Markdown job summary: verdict, gate counts, failures and fixes, re-tests, all results."""
    name = run.plan.get("name", "bsdfcheck")
    n_pass = sum(r.passed for r in run.results)
    verdict = "passed" if (gate.exit_code == 0 if gate is not None else run.passed) else "FAILED"
    icon = ":white_check_mark:" if verdict == "passed" else ":x:"
    lines = [f"## {icon} bsdfcheck: {_md(name)} {verdict}", "",
             f"{n_pass}/{len(run.results)} checks passed; alpha = {run.alpha:g} Sidak-corrected over "
             f"{run.n_tests} tests; {run.runtime_s:.1f} s; bsdfcheck {run.harness_version}."]
    if gate is not None:
        lines.append(f"Gate: fail on **{gate.fail_on}**, {len(gate.counted)} counted failure(s)"
                     + (f", baseline `{_md(gate.baseline_source)}`" if gate.baseline_source else ", no baseline")
                     + ".")
        if gate.baseline_source:
            lines += ["", "| new failure | still failing | fixed | passing | new check | missing |",
                      "|---:|---:|---:|---:|---:|---:|",
                      "| " + " | ".join(str(gate.counts.get(c, 0)) for c in
                                       ("new_failure", "still_failing", "fixed", "passing", "new_check"))
                      + f" | {len(gate.missing)} |"]
    if report_path:
        lines.append(f"Report: `{_md(report_path)}`")
    header = ["", "| | check | material | wi | N | p | alpha | min. effect w | baseline | reason |",
              "|---|---|---|---|---:|---:|---:|---:|---|---|"]

    def row(r: CheckResult) -> str:
        mark = ":x:" if not r.passed else (":repeat:" if r.details.get("retest") else ":heavy_check_mark:")
        wi = f"({r.wi.get('theta_deg'):g}, {r.wi.get('phi_deg'):g})"
        return (f"| {mark} | {_md(r.check)} | `{_md(r.material_spec)}` | {wi} | {r.samples:.3g} | "
                f"{_num(r.p_value)} | {_num(r.alpha)} | {_num(r.min_detectable_effect, '.2g')} | "
                f"{_md(_status(r).replace('_', ' '))} | {_md(r.reason)} |")

    notable = [r for r in run.results if not r.passed or _status(r) == "fixed" or r.details.get("retest")]
    if notable:
        lines += ["", "### Failures, fixes and re-tests", *header[1:], *(row(r) for r in notable)]
    retests = [r for r in run.results if r.details.get("retest")]
    if retests:
        lines += ["", "Re-tested with a fresh seed (`--retest-failures`):", ""]
        for r in retests:
            a, b = r.details["retest"]["first"], r.details["retest"]["second"]
            lines.append(f"- {_md(_where(r))}: seed {a['seed']} p = {_num(a['p_value'])} -> seed {b['seed']} "
                         f"p = {_num(b['p_value'])}: **{r.details['retest']['outcome'].replace('_', ' ')}**")
    lines += ["", "<details><summary>All results</summary>", *header,
              *(row(r) for r in run.results[:MAX_SUMMARY_ROWS])]
    if len(run.results) > MAX_SUMMARY_ROWS:
        lines.append(f"\n{len(run.results) - MAX_SUMMARY_ROWS} more results in the JSON/JUnit files.")
    lines += ["", "</details>", ""]
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--summary-md`` on ``check`` and ``run``."""
    p.add_argument("--summary-md", metavar="PATH", help="write a Markdown summary (GitHub Actions: also appended "
                                                        "to $GITHUB_STEP_SUMMARY)")


def write_github(
    run: RunResult,
    summary_md: str | None = None,
    report_path: str | None = None,
    plan_path: str | None = None,
    gate: GateReport | None = None,
    environ: dict[str, str] | None = None,
) -> str | None:
    """The GitHub output: ``--summary-md``, and on GitHub Actions the annotations and step summary.

    Returns the Markdown summary when one was written, else ``None``. ``environ`` defaults to
    ``os.environ`` (``GITHUB_ACTIONS``, ``GITHUB_STEP_SUMMARY``).
    """
    env = os.environ if environ is None else environ
    md = None
    if summary_md:
        md = markdown_summary(run, report_path, gate)
        Path(summary_md).parent.mkdir(parents=True, exist_ok=True)
        Path(summary_md).write_text(md)
    if env.get("GITHUB_ACTIONS") != "true":
        return md
    for line in annotation_lines(run, plan_path, gate):
        print(line, flush=True)
    summary = env.get("GITHUB_STEP_SUMMARY")
    if summary:
        md = md or markdown_summary(run, report_path, gate)
        with open(summary, "a", encoding="utf-8") as fh:
            fh.write(md + "\n")
    return md
