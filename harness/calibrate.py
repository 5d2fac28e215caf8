"""``bsdfcheck calibrate``: the false-failure rate of a correct sampler over K seeds.

Runs the statistical checks (default ``chi2``) K times with independent seeds at the nominal
``alpha`` (no Sidak correction: each seed is one test) and reports, per check:

- the false-failure rate ``fails / K`` with its exact (Clopper-Pearson) 95 % interval
  (``scipy.stats.binomtest(...).proportion_ci``) and the two-sided binomial p-value of
  ``fails ~ Binomial(K, alpha)``;
- the Kolmogorov-Smirnov test of the K p-values against the uniform distribution
  (``scipy.stats.kstest``): under the null hypothesis p-values are uniform (docs/math.md 5).

The harness is *consistent* with the nominal alpha when the binomial p-value and the KS p-value
are both above ``--consistency-level`` (default 0.01). ``furnace`` has a composite null (albedo
<= 1), so its p-values are not expected to be uniform and only its rate is judged.
The integral of the pdf does not depend on the seed, so chi2's expected counts are computed once
per (material, wi, N) and reused across seeds when running in-process (``--jobs 1``): the run
gets a shared ``memo`` (:attr:`bsdfcheck.checks.CheckContext.memo`), nothing is patched; on
``--executor dask`` each worker process keeps one (:mod:`bsdfcheck.dask_executor`).

Exit code 0 when consistent, 1 when not, 2 bad input, 3 adapter error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import TYPE_CHECKING, Any

from .cli_args import (
    add_device_argument,
    add_executor_arguments,
    add_target_arguments,
    apply_chunk_samples,
    open_executor,
    target_wi,
)
from .errors import EXIT_ADAPTER, EXIT_FAILED, EXIT_OK, BadInputError
from .executor import Task, task_seed
from .safetext import say
from .scipy_modules import load_scipy

if TYPE_CHECKING:
    from .plans import Plan

UNIFORM_EXPECTED = {"chi2": True, "pdf-integral": True, "furnace": False}
MAX_SEEDS = 100_000


def parse_seeds(value: Any) -> int:
    """Number of seeds K in [2, 100000]."""
    try:
        k = int(str(value))
    except ValueError:
        raise BadInputError("--seeds", value, f"an integer in [2, {MAX_SEEDS}]") from None
    if not (2 <= k <= MAX_SEEDS):
        raise BadInputError("--seeds", value, f"an integer in [2, {MAX_SEEDS}]")
    return k


def seed_tasks(plan: Plan, k: int) -> list[Task]:
    """Each task of ``plan`` ``k`` times, with independent seeds, at the nominal (uncorrected) alpha."""
    return [dataclasses.replace(t, alpha=plan.alpha, seed=task_seed(plan.seed + i, t.seed_key))
            for t in plan.tasks() for i in range(k)]


def summarize(check: str, p_values: list[float | None], passed: list[bool], alpha: float, level: float) -> dict:
    """Rate, confidence interval, binomial and KS tests of one check's K runs."""
    import numpy as np
    stats = load_scipy("stats")

    k = len(passed)
    fails = int(sum(not p for p in passed))
    bt = stats.binomtest(fails, k, alpha)
    ci = bt.proportion_ci(confidence_level=0.95, method="exact")
    ps = np.array([p for p in p_values if p is not None], dtype=np.float64)
    ks = stats.kstest(ps, "uniform") if len(ps) >= 2 else None
    uniform_expected = UNIFORM_EXPECTED.get(check, True)
    rate_ok = bool(bt.pvalue > level)
    uniform_ok = bool(ks is None or not uniform_expected or ks.pvalue > level)
    return {
        "check": check,
        "seeds": k,
        "alpha": alpha,
        "failures": fails,
        "false_failure_rate": fails / k,
        "rate_ci95": [float(ci.low), float(ci.high)],
        "alpha_in_ci": bool(ci.low <= alpha <= ci.high),
        "binomial_p_value": float(bt.pvalue),
        "ks_statistic": None if ks is None else float(ks.statistic),
        "ks_p_value": None if ks is None else float(ks.pvalue),
        "uniformity_expected": uniform_expected,
        "consistent": rate_ok and uniform_ok,
        "p_values": ps.tolist(),
    }


def cmd_calibrate(args: argparse.Namespace) -> int:
    """The ``calibrate`` command."""
    import numpy as np

    from .checks import REGISTRY
    from .plans import parse_alpha, parse_samples, plan_from_dict
    from .runner import run_plan

    k = parse_seeds(args.seeds)
    wi = target_wi(args)
    level = parse_alpha(args.consistency_level, "--consistency-level")
    plan = plan_from_dict(
        {
            "name": "calibrate",
            "adapter": args.adapter,
            "materials": args.material,
            "wi": wi,
            "checks": [c.strip() for c in args.checks.split(",") if c.strip()],
            "samples": parse_samples(args.samples, "--samples"),
            "seed": args.seed,
            "alpha": parse_alpha(args.alpha, "--alpha"),
        }
    )
    for case in plan.cases:
        for c in case.checks:
            if not REGISTRY[c].statistical:
                stat = " | ".join(sorted(n for n, s in REGISTRY.items() if s.statistical))
                raise BadInputError("--checks", c, f"statistical checks only: {stat}")
    if getattr(args, "device", None) is not None:
        from .plans import plan_with_device

        plan = plan_with_device(plan, args.device)
    plan = apply_chunk_samples(plan, args)
    tasks = seed_tasks(plan, k)
    t0 = time.perf_counter()
    jobs = args.jobs or 1
    with open_executor(args) as executor:
        run = run_plan(plan, tasks=tasks, executor=executor, jobs=jobs,
                       memo={} if executor is None and jobs <= 1 else None)
    results = run.results
    wall = time.perf_counter() - t0
    if any(r.status == "error" for r in results):
        err = next(r for r in results if r.status == "error")
        say(f"bsdfcheck: adapter error: {err.reason}")
        return EXIT_ADAPTER
    groups: dict[str, list] = {}
    for t, r in zip(tasks, results, strict=True):
        groups.setdefault(t.key, []).append(r)
    summaries = []
    for key, rs in groups.items():
        s = summarize(rs[0].check, [r.p_value for r in rs], [r.passed for r in rs], plan.alpha, level)
        s.update(
            key=key,
            material=rs[0].material_spec,
            wi=rs[0].wi,
            samples=rs[0].samples,
            mean_runtime_s=float(np.mean([r.runtime_s for r in rs])),
        )
        summaries.append(s)
        ci = s["rate_ci95"]
        ks = ""
        if s["ks_p_value"] is not None:
            ks = f"; KS uniformity D = {s['ks_statistic']:.3f}, p = {s['ks_p_value']:.3g}"
            if not s["uniformity_expected"]:
                ks += " (composite null: uniformity not expected, not judged)"
        say(
            f"{'OK  ' if s['consistent'] else 'BAD '} {s['check']:12s} {s['material']} wi=({s['wi']['theta_deg']:g},"
            f"{s['wi']['phi_deg']:g}) N={s['samples']:.3g}: {s['failures']}/{k} false failures at alpha={plan.alpha:g}"
            f" -> rate {s['false_failure_rate']:.3f} [95% CI {ci[0]:.3f}, {ci[1]:.3f}], binomial p = "
            f"{s['binomial_p_value']:.3g}{ks}",
            flush=True,
        )
    consistent = all(s["consistent"] for s in summaries)
    out = {
        "command": "calibrate",
        "passed": consistent,
        "consistent": consistent,
        "alpha": plan.alpha,
        "seeds": k,
        "consistency_level": level,
        "runtime_s": wall,
        "calibration": summaries,
    }
    if args.json:
        from .fileio import write_text_atomic

        write_text_atomic(args.json, json.dumps(out, indent=1))
    say(f"bsdfcheck calibrate: {'consistent' if consistent else 'NOT consistent'} with alpha={plan.alpha:g} "
          f"over {k} seeds in {wall:.1f}s")
    return EXIT_OK if consistent else EXIT_FAILED


def add_calibrate_command(sub: argparse._SubParsersAction) -> None:
    """The ``calibrate`` command."""
    p = sub.add_parser("calibrate", help="false-failure rate of a correct sampler over K seeds (calibration)")
    add_target_arguments(p, samples_help="samples per check and seed (default 1e6)",
                             alpha_help="nominal significance of each run (default 0.01)")
    p.add_argument("--seeds", default="100", help="number of seeds K (default 100)")
    p.add_argument("--consistency-level", default="0.01", help="level of the binomial and KS tests (default 0.01)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default 1; with --executor dask the LocalCluster's workers, default one "
                        "per CPU)")
    add_device_argument(p)
    add_executor_arguments(p)
    p.add_argument("--json", metavar="PATH", help="write the calibration as JSON")
    p.set_defaults(func=cmd_calibrate)
