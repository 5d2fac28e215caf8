"""``--budget SECONDS`` on ``check`` and ``run``: choose the sample count that fits a time budget.

A short pilot runs each distinct (case, check) of the plan at 2e4 samples and then ten times more
until one run takes 1 s (or 5 % of the budget; the pilot as a whole stops growing at 25 % of the
budget), and fits ``t(N) = a + b N`` per check from its last two runs. The sample count ``N``
(one for the whole plan) is the largest with ``sum over tasks of a + b N <= 0.8 (budget - pilot
time)``, rounded down to two significant digits and kept within [1e3, 1e10]. Each result then
carries ``details.budget``: the budget, the chosen ``N``, the predicted and the spent seconds,
and what it bought (the check's ``detectable`` figures).

The budget is the first output and the only one that acts before the run: :func:`budget_plan`
returns a new plan with the chosen sample count and a :class:`BudgetRecord`; after the run,
:func:`annotate` returns a new run whose results carry what the budget bought.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .errors import BadInputError
from .executor import run_task
from .results import RunResult, with_details
from .safetext import say

if TYPE_CHECKING:
    from .plans import Plan

PILOT_START = 20_000
PILOT_MAX_N = 10**8
#: Each pilot series grows N tenfold until one run takes this long (or this share of the budget).
PILOT_TARGET_S = 1.0
PILOT_SHARE = 0.05
#: The pilot stops growing once it has used this share of the budget.
PILOT_MAX_SHARE = 0.25
MIN_SAMPLES = 1_000
#: Share of the remaining budget that is planned (the linear fit from a small pilot is optimistic).
SAFETY = 0.8


def parse_budget(value: Any) -> float:
    """A time budget in seconds, > 0 and finite."""
    try:
        b = float(value)
    except (TypeError, ValueError):
        raise BadInputError("--budget", value, "a number of seconds > 0") from None
    if not math.isfinite(b) or b <= 0.0:
        raise BadInputError("--budget", value, "a number of seconds > 0")
    return b


def _round_down(n: float) -> int:
    if n < 100:
        return int(n)
    e = 10 ** (int(math.floor(math.log10(n))) - 1)
    return int(math.floor(n / e) * e)


@dataclass(frozen=True)
class BudgetRecord:
    """What the pilot measured and chose.

    Attributes
    ----------
    budget_s : float
        The time budget.
    samples : int
        The chosen sample count (every case of the plan).
    pilot_s : float
        Seconds the pilot took.
    predicted_s : float
        Predicted seconds of the run at ``samples``.
    fits : dict
        Per ``case{i}:{check}``: the fitted ``fixed_s``, ``per_sample_s``, the task count and the
        pilot's ``(N, seconds)`` points.
    fits_budget : bool
        Whether even the minimum sample count fits the budget.
    """

    budget_s: float
    samples: int
    pilot_s: float
    predicted_s: float
    fits: dict[str, Any] = field(default_factory=dict)
    fits_budget: bool = True

    def summary(self, spent_s: float) -> dict[str, Any]:
        """The plain record stored in the results (``plan.budget``), with the seconds spent."""
        return {"budget_s": self.budget_s, "samples": self.samples, "pilot_s": self.pilot_s,
                "predicted_s": self.predicted_s, "fits_budget": self.fits_budget, "spent_s": spent_s}


def choose_samples(plan: Plan, budget_s: float) -> BudgetRecord:
    """Run the pilot and return the budget record (``samples`` is the chosen count)."""
    from .plans import MAX_SAMPLES

    t0 = time.perf_counter()
    tasks = plan.tasks()
    groups: dict[tuple[int, str], list] = {}
    case_of = []
    for ci, case in enumerate(plan.cases):
        per = len(case.materials) * len(case.wi) * len(case.checks)
        case_of += [ci] * per
    for t, ci in zip(tasks, case_of, strict=True):
        groups.setdefault((ci, t.check), []).append(t)
    fits = {}
    target = min(PILOT_SHARE * budget_s, PILOT_TARGET_S)
    for (ci, check), ts in groups.items():
        points: list[tuple[int, float]] = []
        n = PILOT_START
        while True:
            task = dataclasses.replace(ts[0], samples=n, seed=ts[0].seed ^ 0x5EED)
            s = time.perf_counter()
            run_task(task)
            points.append((n, time.perf_counter() - s))
            over = time.perf_counter() - t0 > PILOT_MAX_SHARE * budget_s
            if points[-1][1] >= target or n * 10 > PILOT_MAX_N or over:
                break
            n *= 10
        n2, t2 = points[-1]
        if len(points) > 1:
            n1, t1 = points[-2]
            # The slope of the last two runs, but never below half the average cost per sample of the
            # largest run (timer noise can make the slope ~0 when fixed costs dominate).
            b = max((t2 - t1) / (n2 - n1), 0.5 * t2 / n2)
        else:
            b = t2 / n2
        a = max(t2 - b * n2, 0.0)
        fits[f"case{ci}:{check}"] = {"fixed_s": a, "per_sample_s": b, "tasks": len(ts), "pilot": points}
    pilot_s = time.perf_counter() - t0
    left = SAFETY * (budget_s - pilot_s)
    fixed = sum(f["fixed_s"] * f["tasks"] for f in fits.values())
    per = sum(f["per_sample_s"] * f["tasks"] for f in fits.values())
    n = (left - fixed) / per if per > 0 else MAX_SAMPLES
    n = int(min(max(_round_down(max(n, 0.0)), MIN_SAMPLES), MAX_SAMPLES))
    return BudgetRecord(budget_s=budget_s, samples=n, pilot_s=pilot_s, predicted_s=fixed + per * n, fits=fits,
                        fits_budget=bool(fixed + per * MIN_SAMPLES <= left))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--budget`` on ``check`` and ``run``."""
    p.add_argument(
        "--budget",
        metavar="SECONDS",
        default=None,
        help="pick the sample count so the whole run fits this many seconds (a short pilot measures throughput)",
    )


def budget_plan(plan: Plan, budget_s: float, quiet: bool = False) -> tuple[Plan, BudgetRecord]:
    """Before the run: a copy of ``plan`` with every case at the budgeted sample count, and the record."""
    record = choose_samples(plan, budget_s)
    new = dataclasses.replace(plan, cases=[dataclasses.replace(c, samples=record.samples) for c in plan.cases])
    if not quiet:
        say(
            f"budget {budget_s:g}s: {record.samples:.3g} samples per check "
            f"(pilot {record.pilot_s:.1f}s, predicted {record.predicted_s:.1f}s)",
            flush=True,
        )
    return new, record


def annotate(run: RunResult, record: BudgetRecord, quiet: bool = False) -> RunResult:
    """After the run: a new run whose plan and results record what the budget bought and cost."""
    summary = record.summary(spent_s=run.runtime_s + record.pilot_s)
    results = [with_details(r, budget={**summary, "bought": dict(r.detectable), "cost_s": r.runtime_s})
               for r in run.results]
    if not quiet:
        bought = "; ".join(
            f"{r.check}: " + ", ".join(f"{k}={v:.3g}" for k, v in r.detectable.items() if isinstance(v, float))
            for r in run.results[:4]
        )
        say(f"budget {record.budget_s:g}s cost {summary['spent_s']:.1f}s and bought N={record.samples:.3g}: "
              f"{bought}")
    return dataclasses.replace(run, plan={**run.plan, "budget": summary}, results=results)
