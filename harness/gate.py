"""The CI gate: re-test statistical failures once, compare with a baseline, decide the exit code.

Flags of ``check`` and ``run`` (the ``gate`` sink, which runs before every other sink so that the
JSON, JUnit and database outputs see its findings):

- ``--retest-failures``: a *statistical* failure (a p-value at or below the corrected alpha, no
  hard failure) is run once more with a fresh seed; it counts as failed only when the re-test
  fails too. Both seeds and p-values go into ``result.details['retest']`` and are printed; a
  result that passed on re-test keeps ``details['retest']['outcome'] == 'passed_on_retest'``.
  This is an explicit trade: the false-failure rate of a check drops from alpha to about
  alpha^2, and its power drops from ``1 - beta`` to ``(1 - beta)^2``.
- ``--baseline previous.json`` or ``--baseline-db URL`` (the latest run recorded there, optionally
  on ``--baseline-branch``; a database without such a run means no baseline yet): each check
  (by :attr:`CheckResult.key`) becomes ``new_failure``,
  ``still_failing``, ``fixed``, ``passing`` or ``new_check`` (a check the baseline lacks that
  passes; one that fails is a ``new_failure``), stored in ``result.details['baseline']``.
- ``--fail-on new|any|none`` (default ``new``): which failures make the exit code non-zero.
  ``new`` counts new failures only (without a baseline every failure is new), ``any`` every
  failure, ``none`` nothing (report only). Adapter errors count like failures and give exit 3.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EXIT_ADAPTER, EXIT_FAILED, EXIT_OK, BadInputError
from .results import CheckResult, RunResult
from .safetext import say

NEW_FAILURE = "new_failure"
STILL_FAILING = "still_failing"
FIXED = "fixed"
PASSING = "passing"
NEW_CHECK = "new_check"
CLASSES = (NEW_FAILURE, STILL_FAILING, FIXED, PASSING, NEW_CHECK)
FAIL_ON = ("new", "any", "none")
RETEST_SALT = 0x5EED_0FF5


@dataclass
class BaselineEntry:
    """What a baseline says about one check."""

    key: str
    passed: bool
    p_value: float | None = None
    status: str = ""
    commit: str | None = None


@dataclass
class GateReport:
    """The gate's findings for one run (attached to the run as ``run.gate``)."""

    fail_on: str = "new"
    baseline_source: str | None = None
    counts: dict[str, int] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    retested: list[str] = field(default_factory=list)
    counted: list[str] = field(default_factory=list)
    exit_code: int = EXIT_OK

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {
            "fail_on": self.fail_on,
            "baseline": self.baseline_source,
            "counts": dict(self.counts),
            "missing_from_run": list(self.missing),
            "retested": list(self.retested),
            "counted_failures": list(self.counted),
            "exit_code": self.exit_code,
        }


# --- baselines ---------------------------------------------------------------------------------
def load_baseline_json(path: str | Path) -> dict[str, BaselineEntry]:
    """Read a results JSON of an earlier run into ``key -> BaselineEntry``.

    Raises
    ------
    BadInputError
        The file is missing or is not a bsdfcheck results JSON.
    """
    p = Path(path)
    if not p.is_file():
        raise BadInputError("--baseline", str(path), "an existing results JSON (written with --json)")
    try:
        d = json.loads(p.read_text())
        rows = d["results"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise BadInputError("--baseline", str(path), "a bsdfcheck results JSON with a 'results' list") from None
    out: dict[str, BaselineEntry] = {}
    for row in rows:
        key = row.get("key") or CheckResult.from_dict(row).key
        out[key] = BaselineEntry(key, bool(row.get("passed")), row.get("p_value"), row.get("status", ""))
    return out


def classify(result: CheckResult, baseline: dict[str, BaselineEntry]) -> str:
    """The baseline class of one result (see the module docstring)."""
    prev = baseline.get(result.key)
    if prev is None:
        return NEW_CHECK if result.passed else NEW_FAILURE
    if result.passed:
        return PASSING if prev.passed else FIXED
    return STILL_FAILING if not prev.passed else NEW_FAILURE


def apply_baseline(run: RunResult, baseline: dict[str, BaselineEntry], source: str) -> GateReport:
    """Classify every result of ``run`` against ``baseline`` (stored in ``details['baseline']``)."""
    report = GateReport(baseline_source=source, counts=dict.fromkeys(CLASSES, 0))
    for r in run.results:
        cls = classify(r, baseline)
        prev = baseline.get(r.key)
        r.details["baseline"] = {
            "status": cls,
            "source": source,
            "previous_passed": None if prev is None else prev.passed,
            "previous_p_value": None if prev is None else prev.p_value,
        }
        report.counts[cls] += 1
    keys = {r.key for r in run.results}
    report.missing = sorted(k for k in baseline if k not in keys)
    return report


# --- re-test -----------------------------------------------------------------------------------
def retest_seed(seed: int | None) -> int:
    """The fresh seed of a re-test: derived from the first seed, so a re-run repeats it."""
    ss = np.random.SeedSequence([int(seed or 0) & 0xFFFFFFFF, RETEST_SALT])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def is_statistical_failure(r: CheckResult) -> bool:
    """A failure decided by a p-value alone (no hard failure, no adapter error)."""
    from .checks import REGISTRY

    spec = REGISTRY.get(r.check)
    return (
        r.status == "failed"
        and not r.hard_failures
        and r.p_value is not None
        and spec is not None
        and spec.statistical
    )


def _options_for(run: RunResult, r: CheckResult) -> dict[str, Any]:
    from .plans import validate_options

    wi = (float(r.wi.get("theta_deg")), float(r.wi.get("phi_deg")))
    for case in run.plan.get("cases", []):
        if case.get("adapter") != r.adapter or r.check not in case.get("checks", []):
            continue
        if r.material_spec and r.material_spec not in case.get("materials", []):
            continue
        if any(abs(float(w[0]) - wi[0]) < 1e-9 and abs(float(w[1]) - wi[1]) < 1e-9 for w in case.get("wi", [])):
            return validate_options(dict(case.get("options", {})))
    return {}


def retest(run: RunResult, r: CheckResult) -> CheckResult:
    """Run a failed check once more with a fresh seed; the returned result carries both tries."""
    from .executor import Task, run_task

    seed2 = retest_seed(r.seed)
    task = Task(
        adapter_spec=r.adapter,
        material=dict(r.material),
        material_spec=r.material_spec,
        wi=(float(r.wi.get("theta_deg")), float(r.wi.get("phi_deg"))),
        check=r.check,
        samples=int(r.samples),
        seed=seed2,
        alpha=float(r.alpha),
        options=_options_for(run, r),
    )
    t0 = time.perf_counter()
    second = run_task(task)
    first_info = {"seed": r.seed, "p_value": r.p_value, "statistic": r.statistic, "dof": r.dof,
                  "passed": r.passed, "reason": r.reason}
    second_info = {"seed": second.seed, "p_value": second.p_value, "statistic": second.statistic,
                   "dof": second.dof, "passed": second.passed, "reason": second.reason,
                   "runtime_s": time.perf_counter() - t0}
    outcome = "passed_on_retest" if second.passed else "failed_again"
    second.details["retest"] = {"first": first_info, "second": second_info, "outcome": outcome}
    second.runtime_s = r.runtime_s + second.runtime_s
    if second.passed:
        second.reason = (f"passed on re-test with a fresh seed ({second.seed}, p = {second.p_value:.3g}); "
                         f"first try failed with seed {r.seed}, p = {r.p_value:.3g}")
    else:
        second.reason = f"failed again on re-test (seed {second.seed}): {second.reason}"
    return second


def retest_failures(run: RunResult) -> list[str]:
    """Re-test every statistical failure of ``run`` in place; returns the keys re-tested."""
    keys = []
    for i, r in enumerate(run.results):
        if not is_statistical_failure(r):
            continue
        new = retest(run, r)
        run.results[i] = new
        keys.append(r.key)
        first, second = new.details["retest"]["first"], new.details["retest"]["second"]
        verdict = "PASS" if new.passed else "FAIL"
        p2 = "n/a" if second["p_value"] is None else f"{second['p_value']:.3g}"
        say(f"RETEST {r.check:12s} {r.material_spec} wi=({r.wi.get('theta_deg'):g},{r.wi.get('phi_deg'):g}) "
              f"first p={first['p_value']:.3g} (seed {first['seed']}) -> retest p={p2} "
              f"(seed {second['seed']}): {verdict}", flush=True)
    return keys


# --- exit code ---------------------------------------------------------------------------------
def counted_failures(run: RunResult, fail_on: str) -> list[CheckResult]:
    """The failures that ``--fail-on`` makes count."""
    if fail_on == "none":
        return []
    bad = [r for r in run.results if not r.passed]
    if fail_on == "any":
        return bad
    return [r for r in bad if r.details.get("baseline", {}).get("status", NEW_FAILURE) == NEW_FAILURE]


def gate_exit_code(run: RunResult, fail_on: str) -> int:
    """0 when no counted failure, 3 when a counted one is an adapter error, else 1."""
    counted = counted_failures(run, fail_on)
    if not counted:
        return EXIT_OK
    return EXIT_ADAPTER if any(r.status == "error" for r in counted) else EXIT_FAILED


def summary_line(report: GateReport) -> str:
    """One line for the terminal."""
    if report.baseline_source is None:
        base = "no baseline"
    else:
        base = ", ".join(f"{report.counts.get(c, 0)} {c.replace('_', ' ')}" for c in CLASSES)
        if report.missing:
            base += f", {len(report.missing)} missing from this run"
    rt = f"; re-tested {len(report.retested)}" if report.retested else ""
    return f"bsdfcheck gate: {base}{rt}; fail-on {report.fail_on}: {len(report.counted)} counted -> exit " \
           f"{report.exit_code}"


# --- the sink ----------------------------------------------------------------------------------
def _args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("gate")
    g.add_argument("--baseline", metavar="PATH", help="results JSON of an earlier run to compare with")
    g.add_argument("--baseline-db", metavar="URL", help="compare with the latest run recorded in this database")
    g.add_argument("--baseline-branch", metavar="NAME", help="with --baseline-db: the latest run of this branch")
    g.add_argument("--fail-on", choices=FAIL_ON, default="new",
                   help="which failures fail the command: new (default; every failure without a baseline), "
                        "any, none")
    g.add_argument("--retest-failures", action="store_true",
                   help="re-run each statistical failure once with a fresh seed before it counts (reported)")


def _handle(args: argparse.Namespace, run: RunResult) -> int:
    fail_on = getattr(args, "fail_on", "new") or "new"
    if getattr(args, "baseline", None) and getattr(args, "baseline_db", None):
        raise BadInputError("--baseline/--baseline-db", (args.baseline, args.baseline_db), "one of them, not both")
    retested = retest_failures(run) if getattr(args, "retest_failures", False) else []
    report = GateReport(fail_on=fail_on)
    if getattr(args, "baseline", None):
        report = apply_baseline(run, load_baseline_json(args.baseline), str(args.baseline))
    elif getattr(args, "baseline_db", None):
        from .db import baseline_from_db

        branch = getattr(args, "baseline_branch", None)
        entries, source = baseline_from_db(args.baseline_db, branch=branch)
        if entries is None:
            say(f"bsdfcheck gate: no baseline run in the database{f' on branch {branch}' if branch else ''} "
                  "yet: every failure counts as new", flush=True)
        else:
            report = apply_baseline(run, entries, source)
    report.fail_on = fail_on
    report.retested = retested
    report.counted = [r.key for r in counted_failures(run, fail_on)]
    report.exit_code = gate_exit_code(run, fail_on)
    run.gate = report  # type: ignore[attr-defined]  # read by the summary sinks
    if report.baseline_source or report.retested or fail_on != "new":
        say(summary_line(report), flush=True)
    return report.exit_code


def register() -> None:
    """Insert the ``gate`` sink at the front of :data:`bsdfcheck.cli.SINKS` (once)."""
    from .cli import SINKS, Sink

    if not any(s.name == "gate" for s in SINKS):
        SINKS.insert(0, Sink("gate", _args, _handle))


register()
