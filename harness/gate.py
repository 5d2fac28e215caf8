"""The CI gate: re-test statistical failures once, compare with a baseline, decide the exit code.

Flags of ``check`` and ``run`` (:func:`add_arguments`; the gate is the first output after the
budget, so that the JSON, database, GitHub and JUnit outputs see its findings):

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
  A result that is neither a pass nor a failure has a class of its own, whatever the baseline
  said: ``inconclusive`` (the harness could not reach its accuracy: neither a new failure nor a
  fix) and ``not_applicable``. ``details['baseline']`` keeps its keys (``status``, ``source``,
  ``previous_passed``, ``previous_p_value``); ``status`` may now also be one of these two.
- ``--fail-on new|any|none`` (default ``new``): which failures make the exit code non-zero.
  ``new`` counts new failures only (without a baseline every failure is new), ``any`` every
  failure, ``none`` nothing (report only). Adapter errors count like failures and give exit 3.
- ``--fail-on-inconclusive``: inconclusive results count as failures too (exit 1), with
  ``--fail-on new`` and ``any`` alike (a baseline does not excuse a check the harness could not
  decide); ``--fail-on none`` still counts nothing. Without it inconclusive results never fail
  the gate (they are still shown by every output). ``not_applicable`` never counts.

:func:`gate` returns a new :class:`RunResult` (the re-tested and classified results; the input
run is not changed) and the :class:`GateReport`. This module does not read databases: the CLI
reads a database baseline with :func:`bsdfcheck.db.baseline_rows` and passes it through
:func:`baseline_from_rows`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import EXIT_ADAPTER, EXIT_FAILED, EXIT_OK, BadInputError
from .results import CheckResult, RunResult, Status, with_details
from .safetext import say

NEW_FAILURE = "new_failure"
STILL_FAILING = "still_failing"
FIXED = "fixed"
PASSING = "passing"
NEW_CHECK = "new_check"
INCONCLUSIVE = "inconclusive"
NOT_APPLICABLE = "not_applicable"
CLASSES = (NEW_FAILURE, STILL_FAILING, FIXED, PASSING, NEW_CHECK, INCONCLUSIVE, NOT_APPLICABLE)
#: The classes the terminal line and the summaries always show (the others only when they occur).
MAIN_CLASSES = (NEW_FAILURE, STILL_FAILING, FIXED, PASSING, NEW_CHECK)
FAIL_ON = ("new", "any", "none")
RETEST_SALT = 0x5EED_0FF5


@dataclass(frozen=True)
class BaselineEntry:
    """What a baseline says about one check."""

    key: str
    passed: bool
    p_value: float | None = None
    status: str = ""
    commit: str | None = None


@dataclass(frozen=True)
class GateReport:
    """The gate's findings for one run (passed explicitly to the outputs after the gate)."""

    fail_on: str = "new"
    baseline_source: str | None = None
    counts: dict[str, int] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    retested: list[str] = field(default_factory=list)
    counted: list[str] = field(default_factory=list)
    exit_code: int = EXIT_OK
    inconclusive_fails: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {
            "fail_on": self.fail_on,
            "fail_on_inconclusive": self.inconclusive_fails,
            "baseline": self.baseline_source,
            "counts": dict(self.counts),
            "missing_from_run": list(self.missing),
            "retested": list(self.retested),
            "counted_failures": list(self.counted),
            "exit_code": self.exit_code,
        }


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The gate's flags on ``check`` and ``run``."""
    g = p.add_argument_group("gate")
    g.add_argument("--baseline", metavar="PATH", help="results JSON of an earlier run to compare with")
    g.add_argument("--baseline-db", metavar="URL", help="compare with the latest run recorded in this database")
    g.add_argument("--baseline-branch", metavar="NAME", help="with --baseline-db: the latest run of this branch")
    g.add_argument("--fail-on", choices=FAIL_ON, default="new",
                   help="which failures fail the command: new (default; every failure without a baseline), "
                        "any, none")
    g.add_argument("--retest-failures", action="store_true",
                   help="re-run each statistical failure once with a fresh seed before it counts (reported)")
    g.add_argument("--fail-on-inconclusive", action="store_true",
                   help="count inconclusive results (the harness could not reach its accuracy) as failures: exit 1")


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


def baseline_from_rows(rows: Iterable[Mapping[str, Any]]) -> dict[str, BaselineEntry]:
    """``key -> BaselineEntry`` from plain rows with ``key``, ``passed``, ``p_value``, ``status``, ``commit``.

    :func:`bsdfcheck.db.baseline_rows` returns such rows for the latest recorded run.
    """
    out: dict[str, BaselineEntry] = {}
    for row in rows:
        key = str(row["key"])
        out[key] = BaselineEntry(key, bool(row["passed"]), row.get("p_value"), row.get("status") or "",
                                 row.get("commit"))
    return out


def classify(result: CheckResult, baseline: Mapping[str, BaselineEntry]) -> str:
    """The baseline class of one result (see the module docstring)."""
    if result.status is Status.INCONCLUSIVE:
        return INCONCLUSIVE
    if result.status is Status.NOT_APPLICABLE:
        return NOT_APPLICABLE
    prev = baseline.get(result.key)
    if prev is None:
        return NEW_CHECK if result.passed else NEW_FAILURE
    if result.passed:
        return PASSING if prev.passed else FIXED
    return STILL_FAILING if not prev.passed else NEW_FAILURE


def apply_baseline(
    run: RunResult, baseline: Mapping[str, BaselineEntry], source: str
) -> tuple[RunResult, dict[str, int], list[str]]:
    """Classify every result of ``run`` against ``baseline``.

    Returns
    -------
    run : RunResult
        A new run whose results carry ``details['baseline']`` (``run`` itself is unchanged).
    counts : dict
        Results per class (:data:`CLASSES`).
    missing : list of str
        Baseline keys this run lacks.
    """
    counts = dict.fromkeys(CLASSES, 0)
    results = []
    for r in run.results:
        cls = classify(r, baseline)
        prev = baseline.get(r.key)
        results.append(with_details(r, baseline={
            "status": cls,
            "source": source,
            "previous_passed": None if prev is None else prev.passed,
            "previous_p_value": None if prev is None else prev.p_value,
        }))
        counts[cls] += 1
    keys = {r.key for r in run.results}
    missing = sorted(k for k in baseline if k not in keys)
    return dataclasses.replace(run, results=results), counts, missing


# --- re-test -----------------------------------------------------------------------------------
def retest_seed(seed: int | None) -> int:
    """The fresh seed of a re-test: derived from the first seed, so a re-run repeats it."""
    import numpy as np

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


def retest(run: RunResult, r: CheckResult) -> CheckResult:
    """Run a failed check once more with a fresh seed; the returned result carries both tries."""
    from .executor import Task, run_task
    from .runner import options_for_result

    seed2 = retest_seed(r.seed)
    task = Task(
        adapter_spec=r.adapter,
        material=dict(r.material),
        material_spec=r.material_spec,
        wi=(float(r.wi["theta_deg"]), float(r.wi["phi_deg"])),
        check=r.check,
        samples=int(r.samples),
        seed=seed2,
        alpha=float(r.alpha),
        options=options_for_result(run.plan, r),
    )
    t0 = time.perf_counter()
    second = run_task(task)
    first_info = {"seed": r.seed, "p_value": r.p_value, "statistic": r.statistic, "dof": r.dof,
                  "passed": r.passed, "reason": r.reason}
    second_info = {"seed": second.seed, "p_value": second.p_value, "statistic": second.statistic,
                   "dof": second.dof, "passed": second.passed, "reason": second.reason,
                   "runtime_s": time.perf_counter() - t0}
    outcome = "passed_on_retest" if second.passed else "failed_again"
    if second.passed:
        reason = (f"passed on re-test with a fresh seed ({second.seed}, p = {second.p_value:.3g}); "
                  f"first try failed with seed {r.seed}, p = {r.p_value:.3g}")
    else:
        reason = f"failed again on re-test (seed {second.seed}): {second.reason}"
    second = with_details(second, retest={"first": first_info, "second": second_info, "outcome": outcome})
    return dataclasses.replace(second, runtime_s=r.runtime_s + second.runtime_s, reason=reason)


def retest_failures(run: RunResult) -> tuple[RunResult, list[str]]:
    """Re-test every statistical failure of ``run``.

    Returns a new run (each re-tested result replaced by its re-test) and the keys re-tested.
    """
    keys = []
    results = []
    for r in run.results:
        if not is_statistical_failure(r):
            results.append(r)
            continue
        new = retest(run, r)
        results.append(new)
        keys.append(r.key)
        first, second = new.details["retest"]["first"], new.details["retest"]["second"]
        verdict = "PASS" if new.passed else "FAIL"
        p2 = "n/a" if second["p_value"] is None else f"{second['p_value']:.3g}"
        say(f"RETEST {r.check:12s} {r.material_spec} wi=({r.wi.get('theta_deg'):g},{r.wi.get('phi_deg'):g}) "
              f"first p={first['p_value']:.3g} (seed {first['seed']}) -> retest p={p2} "
              f"(seed {second['seed']}): {verdict}", flush=True)
    return dataclasses.replace(run, results=results), keys


# --- exit code ---------------------------------------------------------------------------------
def counted_failures(run: RunResult, fail_on: str, inconclusive_fails: bool = False) -> list[CheckResult]:
    """The failures that ``--fail-on`` makes count (in run order).

    Failures and adapter errors count as ``fail_on`` says; with ``inconclusive_fails``
    (``--fail-on-inconclusive``) every inconclusive result counts too, unless ``fail_on`` is
    ``none`` (see :meth:`Status.fails_gate`).
    """
    if fail_on == "none":
        return []
    out = []
    for r in run.results:
        if not r.status.fails_gate(inconclusive_fails):
            continue
        if r.status is Status.INCONCLUSIVE or fail_on == "any":
            out.append(r)
        elif r.details.get("baseline", {}).get("status", NEW_FAILURE) == NEW_FAILURE:
            out.append(r)
    return out


def gate_exit_code(run: RunResult, fail_on: str, inconclusive_fails: bool = False) -> int:
    """0 when no counted failure, 3 when a counted one is an adapter error, else 1."""
    counted = counted_failures(run, fail_on, inconclusive_fails)
    if not counted:
        return EXIT_OK
    return EXIT_ADAPTER if any(r.status.is_error for r in counted) else EXIT_FAILED


def summary_line(report: GateReport) -> str:
    """One line for the terminal."""
    if report.baseline_source is None:
        base = "no baseline"
    else:
        shown = MAIN_CLASSES + tuple(c for c in CLASSES if c not in MAIN_CLASSES and report.counts.get(c))
        base = ", ".join(f"{report.counts.get(c, 0)} {c.replace('_', ' ')}" for c in shown)
        if report.missing:
            base += f", {len(report.missing)} missing from this run"
    rt = f"; re-tested {len(report.retested)}" if report.retested else ""
    inc = " (inconclusive results count)" if report.inconclusive_fails else ""
    return f"bsdfcheck gate: {base}{rt}; fail-on {report.fail_on}{inc}: {len(report.counted)} counted -> exit " \
           f"{report.exit_code}"


# --- the output --------------------------------------------------------------------------------
def gate(
    run: RunResult,
    fail_on: str = "new",
    baseline: Mapping[str, BaselineEntry] | None = None,
    baseline_source: str | None = None,
    retest_failed: bool = False,
    inconclusive_fails: bool = False,
) -> tuple[RunResult, GateReport]:
    """Re-test (optionally), classify against ``baseline`` (optionally) and decide the exit code.

    Parameters
    ----------
    run : RunResult
        The finished run (not changed).
    fail_on : {'new', 'any', 'none'}
        Which failures count.
    baseline : mapping, optional
        ``key -> BaselineEntry`` (:func:`load_baseline_json`, :func:`baseline_from_rows`); ``None``:
        no baseline, every failure is new.
    baseline_source : str, optional
        Where the baseline came from (stored in each result and the report).
    retest_failed : bool
        Re-test statistical failures with a fresh seed first (``--retest-failures``).
    inconclusive_fails : bool
        Count inconclusive results as failures (``--fail-on-inconclusive``).

    Returns
    -------
    run : RunResult
        The run the later outputs write: re-tested results, ``details['retest']`` and
        ``details['baseline']`` added.
    report : GateReport
        Counts, counted failures and the exit code (which replaces the run's default one).
    """
    if fail_on not in FAIL_ON:
        raise BadInputError("--fail-on", fail_on, " | ".join(FAIL_ON))
    retested: list[str] = []
    if retest_failed:
        run, retested = retest_failures(run)
    counts: dict[str, int] = {}
    missing: list[str] = []
    source = None
    if baseline is not None:
        source = baseline_source or "baseline"
        run, counts, missing = apply_baseline(run, baseline, source)
    report = GateReport(
        fail_on=fail_on,
        baseline_source=source,
        counts=counts,
        missing=missing,
        retested=retested,
        counted=[r.key for r in counted_failures(run, fail_on, inconclusive_fails)],
        exit_code=gate_exit_code(run, fail_on, inconclusive_fails),
        inconclusive_fails=inconclusive_fails,
    )
    if report.baseline_source or report.retested or fail_on != "new" or inconclusive_fails:
        say(summary_line(report), flush=True)
    return run, report
