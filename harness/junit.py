"""JUnit XML output of ``check`` and ``run`` (``--junit PATH``), written with ``junitparser``.

One ``<testcase>`` per (material, incident direction, check): ``classname`` names the adapter and
the material, ``name`` the check and the incident direction, so the pair is unique in a run.
A statistical failure is a ``<failure>`` whose message carries the p-value, the corrected alpha
and the reason; an adapter error is an ``<error>``. Each testcase has ``<properties>`` with the
sample count N, the minimum detectable effect and the other figures a CI page can show.
GitLab, Jenkins and the GitHub test-report actions read this format.
"""

from __future__ import annotations

import argparse
import platform
import re
from pathlib import Path

import junitparser as ju

from .results import CheckResult, RunResult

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
    baseline = result.details.get("baseline", {}) if isinstance(result.details, dict) else {}
    if baseline.get("status"):
        parts.append(f"baseline: {baseline['status'].replace('_', ' ')}")
    return "; ".join(parts)


def _num(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _properties(result: CheckResult) -> ju.Properties:
    props = ju.Properties()
    values = {
        "key": result.key,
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
    baseline = result.details.get("baseline") if isinstance(result.details, dict) else None
    if baseline:
        values["baseline"] = baseline.get("status")
    retest = result.details.get("retest") if isinstance(result.details, dict) else None
    if retest:
        values["retest"] = "; ".join(
            f"{label} p={_num(retest[part].get('p_value'))} seed={retest[part].get('seed')}"
            for label, part in (("first", "first"), ("retest", "second"))
        )
    for name, value in values.items():
        if value is not None and value != "":
            props.add_property(ju.Property(name, f"{value:.6g}" if isinstance(value, float) else str(value)))
    return props


def build_junit(run: RunResult, suite_name: str | None = None) -> ju.JUnitXml:
    """The JUnit document of a run: one testsuite, one testcase per result."""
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
        if not r.passed:
            kind = ju.Error if r.status == "error" else ju.Failure
            outcome = kind(failure_message(r), "AdapterError" if r.status == "error" else "StatisticalFailure")
            body = [f"key: {r.key}", f"N = {r.samples}"]
            if r.statistic is not None:
                body.append(f"statistic = {r.statistic:.6g} on {r.dof} dof")
            if r.min_detectable_effect is not None:
                body.append(f"minimum detectable effect w = {r.min_detectable_effect:.3g} at power 0.8")
            body.extend(f"hard failure: {h}" for h in r.hard_failures)
            outcome.text = "\n".join(body)
            case.result = [outcome]
        suite.add_testcase(case)
    suite.update_statistics()
    suite.time = float(run.runtime_s)
    xml = ju.JUnitXml("bsdfcheck")
    xml.add_testsuite(suite)
    xml.update_statistics()
    return xml


def write_junit(run: RunResult, path: str | Path) -> Path:
    """Write :func:`build_junit` to ``path`` atomically (parent folders created)."""
    import io

    from .fileio import write_bytes_atomic

    buf = io.BytesIO()
    build_junit(run).write(buf, pretty=True)
    return write_bytes_atomic(path, buf.getvalue())


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--junit", metavar="PATH", help="write a JUnit XML file (one testcase per material x wi x check)")


def _handle(args: argparse.Namespace, run: RunResult) -> None:
    if getattr(args, "junit", None):
        write_junit(run, args.junit)


def register() -> None:
    """Append the ``junit`` sink to :data:`bsdfcheck.cli.SINKS` (once)."""
    from .cli import SINKS, Sink

    if not any(s.name == "junit" for s in SINKS):
        SINKS.append(Sink("junit", _args, _handle))


register()
