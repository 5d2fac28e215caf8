"""JUnit XML output of ``check`` and ``run`` (``--junit PATH``), written with ``junitparser``.

One ``<testcase>`` per (material, incident direction, check): ``classname`` names the adapter and
the material, ``name`` the check and the incident direction, so the pair is unique in a run.
A statistical failure is a ``<failure>`` whose message carries the p-value, the corrected alpha
and the reason; an adapter error is an ``<error>``. An ``inconclusive`` result (the harness could
not reach its own accuracy) and a ``not_applicable`` one are ``<skipped message="...">`` with the
reason (an inconclusive result that ``--fail-on-inconclusive`` counted is a ``<failure
type="Inconclusive">`` instead, so the file agrees with the exit code). Each testcase has
``<properties>`` with the status, the sample count N, the minimum detectable effect and the other
figures a CI page can show. An interrupted run (SIGINT, SIGTERM) gets one more testcase,
``bsdfcheck.interrupted``, with an ``<error type="Interrupted">`` that says after how many
checks it stopped. GitLab, Jenkins and the GitHub test-report actions read this format.
"""

from __future__ import annotations

import argparse
import platform
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from .results import CheckResult, RunResult, Status

if TYPE_CHECKING:
    import junitparser as ju

_UNSAFE = re.compile(r"[^A-Za-z0-9_:=,\-]+")


def _component(text: str) -> str:
    """A classname component: dots (package separators for Jenkins) and odd characters become '_'."""
    return _UNSAFE.sub("_", text).strip("_") or "_"


def testcase_ids(result: CheckResult) -> tuple[str, str]:
    """``(classname, name)`` of a result's testcase (before de-duplication)."""
    target, sep, cls = result.adapter.rpartition(":")
    spec = f"{Path(target).name}:{cls}" if sep and target.endswith(".py") else result.adapter
    adapter = _component(spec)
    material = _component(result.material_spec or str(result.material.get("model", "material")))
    theta, phi = result.wi.get("theta_deg"), result.wi.get("phi_deg")
    return f"bsdfcheck.{adapter}.{material}", f"{result.check}[wi={theta:g},{phi:g}]"


def failure_message(result: CheckResult) -> str:
    """One-line failure message: p-value against the corrected alpha, then the reason."""
    parts = []
    if result.p_value is not None:
        parts.append(f"p = {result.p_value:.4g} <= alpha = {result.alpha:.4g}" if result.p_value <= result.alpha
                     else f"p = {result.p_value:.4g} (alpha = {result.alpha:.4g})")
    else:
        parts.append(f"p = n/a (alpha = {result.alpha:.4g})")
    if result.reason:
        parts.append(result.reason)
    baseline = result.details.get("baseline", {})
    if baseline.get("status"):
        parts.append(f"baseline: {baseline['status'].replace('_', ' ')}")
    return "; ".join(parts)


def status_message(result: CheckResult) -> str:
    """``inconclusive: <reason>`` / ``not applicable: <reason>``: why a result is neither a pass nor a
    failure (the status word is not repeated when the reason already starts with it)."""
    word = result.status.value.replace("_", " ")
    reason = result.reason.strip()
    if not reason:
        return f"{word} (no reason given)"
    return reason if reason.lower().startswith((word, result.status.value)) else f"{word}: {reason}"


def _num(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _properties(result: CheckResult) -> ju.Properties:
    import junitparser as ju

    props = ju.Properties()
    values = {
        "key": result.key,
        "status": result.status.value,
        "adapter": result.adapter,
        "material": result.material_spec,
        "samples": result.samples,
        "min_detectable_effect": result.min_detectable_effect,
        "p_value": result.p_value,
        "alpha": result.alpha,
        "statistic": result.statistic,
        "dof": result.dof,
        "seed": result.seed,
    }
    baseline = result.details.get("baseline")
    if baseline:
        values["baseline"] = baseline.get("status")
    retest = result.details.get("retest")
    if retest:
        values["retest"] = "; ".join(
            f"{label} p={_num(retest[part].get('p_value'))} seed={retest[part].get('seed')}"
            for label, part in (("first", "first"), ("retest", "second"))
        )
    for name, value in values.items():
        if value is not None and value != "":
            props.add_property(ju.Property(name, f"{value:.6g}" if isinstance(value, float) else str(value)))
    return props


def _body(r: CheckResult) -> str:
    body = [f"key: {r.key}", f"status: {r.status.value}", f"N = {r.samples}"]
    if r.statistic is not None:
        body.append(f"statistic = {r.statistic:.6g} on {r.dof} dof")
    if r.min_detectable_effect is not None:
        body.append(f"minimum detectable effect w = {r.min_detectable_effect:.3g} at power 0.8")
    body.extend(f"hard failure: {h}" for h in r.hard_failures)
    return "\n".join(body)


def _outcome(r: CheckResult, counted: set[str] | None) -> list:
    """The testcase's result elements: none for a pass, else one failure, error or skipped."""
    import junitparser as ju

    if r.status is Status.PASSED:
        return []
    if r.status is Status.ERROR:
        out = ju.Error(failure_message(r), "AdapterError")
    elif r.status is Status.FAILED:
        out = ju.Failure(failure_message(r), "StatisticalFailure")
    elif r.status is Status.INCONCLUSIVE and counted is not None and r.key in counted:
        out = ju.Failure(f"{status_message(r)} (counted as a failure: --fail-on-inconclusive)", "Inconclusive")
    else:  # inconclusive, not applicable: neither passed nor failed
        out = ju.Skipped(status_message(r))
    out.text = _body(r)
    return [out]


def interrupted_testcase(run: RunResult) -> ju.TestCase:
    """The ``bsdfcheck.interrupted`` testcase of an interrupted run: an ``<error>`` saying why."""
    import junitparser as ju

    case = ju.TestCase("interrupted", "bsdfcheck", 0.0)
    reason = run.interrupt_reason or f"run interrupted after {len(run.results)} checks"
    err = ju.Error(reason, "Interrupted")
    err.text = (f"{reason}; the {len(run.results)} results of the checks that finished are in this file; "
                "the run did not pass")
    case.result = [err]
    return case


def build_junit(run: RunResult, suite_name: str | None = None, counted: Iterable[str] | None = None) -> ju.JUnitXml:
    """The JUnit document of a run: one testsuite, one testcase per result (plus
    ``bsdfcheck.interrupted`` when the run was interrupted).

    ``counted`` are the keys of the results the gate counted as failures (``GateReport.counted``);
    an inconclusive result among them becomes a ``<failure>`` instead of ``<skipped>``.
    """
    import junitparser as ju

    counted_keys = None if counted is None else set(counted)

    suite = ju.TestSuite(suite_name or str(run.plan.get("name", "bsdfcheck")))
    suite.hostname = platform.node()
    if run.created:
        suite.timestamp = run.created
    seen: dict[tuple[str, str], int] = {}
    for r in run.results:
        classname, name = testcase_ids(r)
        n = seen.get((classname, name), 0)
        seen[(classname, name)] = n + 1
        if n:  # two results that sanitize to the same ids stay distinct
            name = f"{name}#{n + 1}"
        case = ju.TestCase(name, classname, float(r.runtime_s))
        case.append(_properties(r))
        outcome = _outcome(r, counted_keys)
        if outcome:
            case.result = outcome
        suite.add_testcase(case)
    if run.interrupted:
        suite.add_testcase(interrupted_testcase(run))
    suite.update_statistics()
    suite.time = float(run.runtime_s)
    xml = ju.JUnitXml("bsdfcheck")
    xml.add_testsuite(suite)
    xml.update_statistics()
    return xml


def write_junit(run: RunResult, path: str | Path, counted: Iterable[str] | None = None) -> Path:
    """Write :func:`build_junit` to ``path`` atomically (parent folders created)."""
    import io

    from .fileio import write_bytes_atomic

    buf = io.BytesIO()
    build_junit(run, counted=counted).write(buf, pretty=True)
    return write_bytes_atomic(path, buf.getvalue())


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--junit`` on ``check`` and ``run``."""
    p.add_argument("--junit", metavar="PATH", help="write a JUnit XML file (one testcase per material x wi x check)")
