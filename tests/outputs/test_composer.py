"""The composer: ordered outputs, values passed on (never mutated), exit codes, one run_plan()."""

from __future__ import annotations

import argparse
import copy

import pytest

from bsdfcheck import budget, cli, gate
from bsdfcheck.errors import EXIT_ADAPTER, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, BadInputError
from bsdfcheck.plans import plan_from_dict
from bsdfcheck.results import CheckResult, RunResult, Status
from bsdfcheck.runner import RunInterrupted, run_plan
from tests.gate_helpers import ANISO, ISO


def _result(spec: str, passed: bool, p: float | None = 0.5, status: str = "") -> CheckResult:
    return CheckResult(check="chi2", material={"model": "ggx"}, material_spec=spec,
                       wi={"theta_deg": 45.0, "phi_deg": 30.0}, p_value=p, statistic=1.0,
                       dof=10, samples=1000, alpha=0.01, runtime_s=0.1, status=status or Status.from_passed(passed),
                       detectable={"w": 0.1}, details={"figure": 1.0})


def _run(*results: CheckResult) -> RunResult:
    return RunResult(results=list(results), alpha=0.01, n_tests=len(results), plan={"name": "t", "cases": []})


def test_outputs_run_in_the_documented_order():
    assert [o.name for o in cli.OUTPUTS] == ["budget", "gate", "json", "db", "github", "junit", "report",
                                           "upload"]
    p = argparse.ArgumentParser()
    cli._add_run_arguments(p)
    flags = [a.option_strings[-1] for a in p._actions if a.option_strings]
    order = ["--budget", "--retest-failures", "--json", "--branch", "--summary-md", "--junit", "--report", "--upload"]
    assert [flags.index(f) for f in order] == sorted(flags.index(f) for f in order)


def _unchanged(run: RunResult, before: RunResult) -> bool:
    """Whether ``run`` still equals its earlier deep copy ``before``, field by field, NaN included: on Python >= 3.13
    a dataclass's ``==`` compares each field with ``==`` (no longer as a tuple, which takes an identical object as
    equal), so a result with NaN details (Chi2Details' defaults) never equals its copy. Their reprs show every field
    but the details' record of the keys they lack, which their JSON (``to_dict``, NaN as ``None``) reflects."""
    return repr(run) == repr(before) and run.to_dict() == before.to_dict()


def test_gate_builds_a_new_run_and_leaves_the_input_alone():
    run = _run(_result(ANISO, False, p=1e-6), _result(ISO, True))
    before = copy.deepcopy(run)
    baseline = gate.baseline_from_rows([
        {"key": run.results[0].key, "passed": True, "p_value": 0.3, "status": "passed", "commit": "a1"},
        {"key": "gone", "passed": True, "p_value": 0.3, "status": "passed", "commit": "a1"},
    ])
    new, report = gate.gate(run, fail_on="new", baseline=baseline, baseline_source="base.json")
    assert _unchanged(run, before)  # nothing of the input changed
    assert [r.details["baseline"]["status"] for r in new.results] == ["new_failure", "new_check"]
    assert new.results[0].details["figure"] == 1.0  # the check's own details are kept
    assert report.counts["new_failure"] == 1 and report.missing == ["gone"]
    assert report.counted == [run.results[0].key] and report.exit_code == EXIT_FAILED
    _, none = gate.gate(run, fail_on="none")
    assert none.exit_code == EXIT_OK and none.baseline_source is None


def test_budget_annotates_a_new_run():
    run = _run(_result(ISO, True))
    before = copy.deepcopy(run)
    record = budget.BudgetRecord(budget_s=5.0, samples=1000, pilot_s=0.5, predicted_s=3.0)
    new = budget.annotate(run, record, quiet=True)
    assert _unchanged(run, before)
    assert new.plan["budget"]["spent_s"] == pytest.approx(run.runtime_s + 0.5)
    assert new.results[0].details["budget"]["bought"] == {"w": 0.1}


def _args(**kw) -> argparse.Namespace:
    return argparse.Namespace(quiet=True, **kw)


def test_failed_output_gives_exit_2_after_the_others_ran():
    seen: list[str] = []

    def broken(_f: cli.Finished) -> None:
        seen.append("broken")
        raise OSError("disk full")

    def bad_input(_f: cli.Finished) -> None:
        seen.append("bad")
        raise BadInputError("--x", "y", "z")

    def later(f: cli.Finished) -> None:
        seen.append("later")

    outs = [cli.Output("broken", lambda p: None, broken), cli.Output("later", lambda p: None, later)]
    assert cli.write_outputs(_run(_result(ISO, True)), _args(), outputs=outs) == EXIT_BAD_INPUT
    assert seen == ["broken", "later"]
    # a failed check (1) becomes 2 as well; an adapter error (3) stays 3
    assert cli.write_outputs(_run(_result(ISO, False)), _args(), outputs=outs) == EXIT_BAD_INPUT
    err = _run(_result(ISO, False, p=None, status="error"))
    assert cli.write_outputs(err, _args(), outputs=[cli.Output("bad", lambda p: None, bad_input)]) == EXIT_ADAPTER


def test_later_outputs_get_what_earlier_ones_returned():
    failing = _run(_result(ANISO, False, p=1e-6))
    got: list[cli.Finished] = []
    report = gate.GateReport(fail_on="none", exit_code=EXIT_OK)
    replaced = _run(_result(ISO, True))

    outs = [
        cli.Output("first", lambda p: None, lambda f: cli.Outcome(exit_code=EXIT_OK, run=replaced, gate=report)),
        cli.Output("second", lambda p: None, lambda f: got.append(f)),
    ]
    assert cli.write_outputs(failing, _args(), outputs=outs) == EXIT_OK  # the gate's code replaces 1
    assert got[0].run is replaced and got[0].gate is report and got[0].budget is None


def test_run_plan_reports_progress_and_reuses_seed_independent_work():
    plan = plan_from_dict({"name": "t", "materials": [ISO], "wi": [[45, 30]], "checks": ["chi2"],
                           "samples": 20000, "seed": 3, "options": {"grid": "20x10"}})
    started: list[int] = []
    seen: list[str] = []
    run = run_plan(plan, on_start=started.append, on_result=lambda r: seen.append(r.key))
    assert started == [1] and seen == [r.key for r in run.results] and run.passed
    assert run.n_tests == 1 and run.harness_version and run.created

    import dataclasses

    tasks = [dataclasses.replace(plan.tasks()[0], seed=s) for s in (11, 12)]
    memo: dict = {}
    cached = run_plan(plan, tasks=tasks, memo=memo)
    plain = run_plan(plan, tasks=tasks)
    assert len(memo) == 1  # one integral for two seeds
    assert [r.p_value for r in cached.results] == [r.p_value for r in plain.results]
    assert cached.results[0].p_value != cached.results[1].p_value  # the seeds did differ


def test_run_plan_hands_back_the_partial_run_on_ctrl_c():
    plan = plan_from_dict({"name": "t", "materials": [ISO, ANISO], "wi": [[45, 30]], "checks": ["weight"],
                           "samples": 2000, "seed": 3})

    def stop(_r: CheckResult) -> None:
        raise KeyboardInterrupt

    with pytest.raises(RunInterrupted) as exc:
        run_plan(plan, on_result=stop)
    assert len(exc.value.partial.results) == 1
