"""``--budget SECONDS`` on ``check`` and ``run``: choose the sample count that fits a time budget.

A short pilot runs each distinct (case, check) of the plan at 2e4 samples and then ten times more
until one run takes 1 s (or 5 % of the budget; the pilot as a whole stops growing at 25 % of the
budget), and fits ``t(N) = a + b N`` per check from its last two runs. The sample count ``N``
(one for the whole plan) is the largest with ``sum over tasks of a + b N <= 0.8 (budget - pilot
time)``, rounded down to two significant digits and kept within [1e3, 1e10]. Each result then
carries ``details.budget``: the budget, the chosen ``N``, the predicted and the spent seconds,
and what it bought (the check's ``detectable`` figures).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from typing import Any

from . import cli
from .errors import BadInputError
from .executor import run_task
from .plans import MAX_SAMPLES, Plan
from .results import RunResult
from .safetext import say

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


def choose_samples(plan: Plan, budget_s: float) -> dict[str, Any]:
    """Run the pilot and return the budget record (``samples`` is the chosen count)."""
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
    return {
        "budget_s": budget_s,
        "samples": n,
        "pilot_s": pilot_s,
        "predicted_s": fixed + per * n,
        "fits": fits,
        "fits_budget": bool(fixed + per * MIN_SAMPLES <= left),
    }


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--budget",
        metavar="SECONDS",
        default=None,
        help="pick the sample count so the whole run fits this many seconds (a short pilot measures throughput)",
    )


def apply_budget(args: argparse.Namespace, plan: Plan) -> None:
    """Plan hook: with ``--budget``, replace every case's sample count by the budgeted one."""
    if getattr(args, "budget", None) is None:
        return
    budget_s = parse_budget(args.budget)
    record = choose_samples(plan, budget_s)
    for case in plan.cases:
        case.samples = record["samples"]
    plan.source["budget"] = record
    args._budget_record = record
    if not getattr(args, "quiet", False):
        say(
            f"budget {budget_s:g}s: {record['samples']:.3g} samples per check "
            f"(pilot {record['pilot_s']:.1f}s, predicted {record['predicted_s']:.1f}s)",
            flush=True,
        )


def annotate(args: argparse.Namespace, run: RunResult) -> None:
    """Sink (runs before the JSON sink): record what the budget bought and cost in every result."""
    record = getattr(args, "_budget_record", None)
    if record is None:
        return None
    spent = run.runtime_s + record["pilot_s"]
    summary = {k: record[k] for k in ("budget_s", "samples", "pilot_s", "predicted_s", "fits_budget")}
    summary["spent_s"] = spent
    run.plan["budget"] = summary
    for r in run.results:
        r.details["budget"] = {**summary, "bought": dict(r.detectable), "cost_s": r.runtime_s}
    if not getattr(args, "quiet", False):
        bought = "; ".join(
            f"{r.check}: " + ", ".join(f"{k}={v:.3g}" for k, v in r.detectable.items() if isinstance(v, float))
            for r in run.results[:4]
        )
        say(f"budget {record['budget_s']:g}s cost {spent:.1f}s and bought N={record['samples']:.3g}: {bought}")
    return None


cli.SINKS.insert(0, cli.Sink("budget", _add_arguments, annotate))
cli.PLAN_HOOKS.append(apply_budget)
