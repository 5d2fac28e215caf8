"""GitHub Actions output: ``::error`` annotations and a Markdown job summary.

Active when ``GITHUB_ACTIONS=true`` (GitHub sets it on every runner):

- failures become workflow-command annotations on stdout. GitHub shows at most 10 ``error`` and
  10 ``warning`` annotations per step, so at most 10 ``::error`` lines are written (an
  interrupted run's ``bsdfcheck interrupted`` error first, then counted failures, new failures
  before still-failing ones) and, when more failed, one ``::warning`` line says how many were
  left out. Failures that ``--fail-on`` does not count (e.g. still failing against the baseline)
  and ``inconclusive`` results (with the reason: why the harness could not decide, what would
  fix it) are warnings, within the same limit (the last one says how many more there were); an
  inconclusive result that ``--fail-on-inconclusive`` counts is an error. ``not_applicable``
  results are not annotated; they are listed in the summary only.
- a Markdown summary is appended to the file named by ``$GITHUB_STEP_SUMMARY``. It never marks an
  inconclusive or not-applicable result as passed, and an interrupted run says so in its title.

``--summary-md PATH`` writes the same Markdown anywhere (GitLab, Jenkins, a terminal).
The gate's findings, when the gate ran, come in as an explicit ``gate`` argument
(:class:`bsdfcheck.gate.GateReport`).
Escaping follows GitHub's workflow-command rules: in the message ``%``, CR and LF become
``%25``, ``%0D``, ``%0A``; in property values ``:`` and ``,`` become ``%3A`` and ``%2C`` too.

Every other line bsdfcheck prints goes through :func:`safe_line` (under ``GITHUB_ACTIONS=true``):
text from a plan, a material, an adapter or its stderr can then neither start a workflow command
(``::`` or the legacy ``##[`` at the start of a line) nor smuggle one in after a newline. Code
spans in the Markdown use :func:`code_span` (a backtick fence longer than any run inside).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .fileio import append_text, write_text_atomic
from .results import CheckResult, RunResult, Status
from .safetext import code_span, safe_line, say  # noqa: F401  (safe_line, say: re-exported)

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


def _error_annotation(r: CheckResult, plan_path: str | None) -> str:
    from .junit import failure_message, status_message

    if r.status is Status.INCONCLUSIVE:  # counted by --fail-on-inconclusive
        return workflow_command("error", f"{status_message(r)} [counted: --fail-on-inconclusive]",
                                title=f"bsdfcheck inconclusive: {_where(r)}", **_location(r, plan_path))
    title = f"bsdfcheck {'adapter error' if r.status is Status.ERROR else 'failure'}: {_where(r)}"
    tag = _status(r).replace("_", " ")
    return workflow_command("error", f"{failure_message(r)}" + (f" [{tag}]" if tag else ""),
                            title=title, **_location(r, plan_path))


def _warning_annotation(r: CheckResult, plan_path: str | None) -> str:
    from .junit import failure_message, status_message

    if r.status is Status.INCONCLUSIVE:
        return workflow_command("warning", status_message(r), title=f"bsdfcheck inconclusive: {_where(r)}",
                                **_location(r, plan_path))
    return workflow_command("warning", failure_message(r), title=f"bsdfcheck (not counted): {_where(r)}",
                            **_location(r, plan_path))


def annotations(run: RunResult, plan_path: str | None = None, gate: GateReport | None = None) -> list[str]:
    """The workflow-command lines for a run's failures, inconclusive results and interruption
    (within GitHub's per-step limits; see the module docstring)."""
    counted_keys = set(gate.counted) if gate is not None else {r.key for r in run.results if not r.passed}
    failed = [r for r in run.results if not r.passed]
    order = {"new_failure": 0, "": 1, "still_failing": 2}
    counted = sorted((r for r in run.results if r.key in counted_keys and (not r.passed or r.status is
                      Status.INCONCLUSIVE)), key=lambda r: order.get(_status(r), 1))
    other = [r for r in failed if r.key not in counted_keys]
    other += [r for r in run.results if r.status is Status.INCONCLUSIVE and r.key not in counted_keys]
    out = []
    if run.interrupted:
        out.append(workflow_command(
            "error", f"{run.interrupt_reason or 'run interrupted'}; the results of the {len(run.results)} checks "
                     "that finished were written; the run did not pass", title="bsdfcheck interrupted"))
    error_budget = MAX_ERRORS - len(out)
    for r in counted[:error_budget]:
        out.append(_error_annotation(r, plan_path))
    left = len(counted) - error_budget
    warn_budget = MAX_WARNINGS - (1 if left > 0 else 0)
    more_warnings = len(other) - warn_budget
    if more_warnings > 0:
        warn_budget -= 1
        more_warnings += 1
    for r in other[:warn_budget]:
        out.append(_warning_annotation(r, plan_path))
    if left > 0:
        out.append(workflow_command(
            "warning",
            f"{left} more counted failures are not annotated (GitHub shows at most {MAX_ERRORS} errors per step); "
            f"see the job summary and the JUnit report",
            title="bsdfcheck: more failures",
        ))
    if more_warnings > 0:
        out.append(workflow_command(
            "warning",
            f"{more_warnings} more warnings (failures not counted, inconclusive results) are not annotated "
            f"(GitHub shows at most {MAX_WARNINGS} warnings per step); see the job summary and the JUnit report",
            title="bsdfcheck: more warnings",
        ))
    return out


def _md(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ").replace("<", "&lt;").replace(">", "&gt;")


def _num(v: float | None, fmt: str = ".3g") -> str:
    return "" if v is None else format(v, fmt)


#: The mark of each status in the summary's tables (a re-tested pass is ``:repeat:``).
MARKS = {Status.PASSED: ":heavy_check_mark:", Status.FAILED: ":x:", Status.ERROR: ":x:",
         Status.INCONCLUSIVE: ":grey_question:", Status.NOT_APPLICABLE: ":heavy_minus_sign:"}


def _verdict(run: RunResult, gate: GateReport | None) -> tuple[str, str]:
    """``(icon, words)`` of the summary's title."""
    if run.interrupted:
        return ":stop_sign:", "INTERRUPTED"
    if not (gate.exit_code == 0 if gate is not None else run.passed):
        return ":x:", "FAILED"
    n_inc = run.counts()["inconclusive"]
    if n_inc:
        return ":warning:", f"passed with {n_inc} inconclusive"
    return ":white_check_mark:", "passed"


def markdown_summary(run: RunResult, report_path: str | None = None, gate: GateReport | None = None) -> str:
    """A Markdown job summary: verdict (or the interruption), gate counts, failures and fixes,
    inconclusive and not applicable checks with their reasons, re-tests, all results."""
    from .junit import status_message

    name = run.plan.get("name", "bsdfcheck")
    counts = run.counts()
    icon, verdict = _verdict(run, gate)
    others = "".join(f"; {counts[k]} {w}" for k, w in (("failed", "failed"), ("errors", "adapter errors"),
                                                      ("inconclusive", "inconclusive"),
                                                      ("not_applicable", "not applicable")) if counts[k])
    lines = [f"## {icon} bsdfcheck: {_md(name)} {verdict}", ""]
    if run.interrupted:
        lines += [f"**Interrupted**: {_md(run.interrupt_reason or 'run interrupted')}. Only the checks that "
                  "finished are listed; the run did not pass (exit 130).", ""]
    lines.append(f"{counts['passed']}/{len(run.results)} checks passed{others}; alpha = {run.alpha:g} "
                 f"Sidak-corrected over {run.n_tests} tests; {run.runtime_s:.1f} s; bsdfcheck {run.harness_version}.")
    if gate is not None:
        inc = " (inconclusive results count: `--fail-on-inconclusive`)" if gate.inconclusive_fails else ""
        lines.append(f"Gate: fail on **{gate.fail_on}**{inc}, {len(gate.counted)} counted failure(s)"
                     + (f", baseline {code_span(gate.baseline_source)}" if gate.baseline_source else ", no baseline")
                     + ".")
        if gate.baseline_source:
            lines += ["", "| new failure | still failing | fixed | passing | new check | inconclusive "
                          "| not applicable | missing |",
                      "|---:|---:|---:|---:|---:|---:|---:|---:|",
                      "| " + " | ".join(str(gate.counts.get(c, 0)) for c in
                                       ("new_failure", "still_failing", "fixed", "passing", "new_check",
                                        "inconclusive", "not_applicable"))
                      + f" | {len(gate.missing)} |"]
    if report_path:
        lines.append(f"Report: {code_span(report_path)}")
    header = ["", "| | check | material | wi | N | p | alpha | min. effect w | baseline | reason |",
              "|---|---|---|---|---:|---:|---:|---:|---|---|"]

    def row(r: CheckResult) -> str:
        mark = MARKS.get(r.status, ":x:")
        if r.status is Status.PASSED and r.details.get("retest"):
            mark = ":repeat:"
        wi = f"({r.wi.get('theta_deg'):g}, {r.wi.get('phi_deg'):g})"
        why = r.reason if r.status in (Status.PASSED, Status.FAILED, Status.ERROR) else status_message(r)
        return (f"| {mark} | {_md(r.check)} | {code_span(r.material_spec, table=True)} | {wi} | {r.samples:.3g} | "
                f"{_num(r.p_value)} | {_num(r.alpha)} | {_num(r.min_detectable_effect, '.2g')} | "
                f"{_md(_status(r).replace('_', ' '))} | {_md(why)} |")

    notable = [r for r in run.results if not r.passed or _status(r) == "fixed" or r.details.get("retest")]
    if notable:
        lines += ["", "### Failures, fixes and re-tests", *header[1:], *(row(r) for r in notable)]
    undecided = [r for r in run.results if r.status in (Status.INCONCLUSIVE, Status.NOT_APPLICABLE)]
    undecided.sort(key=lambda r: r.status is Status.NOT_APPLICABLE)  # inconclusive first
    if undecided:
        lines += ["", "### Inconclusive and not applicable (neither passed nor failed)", *header[1:],
                  *(row(r) for r in undecided)]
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
        write_text_atomic(summary_md, md)
    if env.get("GITHUB_ACTIONS") != "true":
        return md
    for line in annotations(run, plan_path, gate):
        print(line, flush=True)
    summary = env.get("GITHUB_STEP_SUMMARY")
    if summary:
        md = md or markdown_summary(run, report_path, gate)
        append_text(summary, md + "\n")
    return md
