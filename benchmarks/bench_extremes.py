"""False failures of correct samplers on extreme lobes, and planted bugs caught there.

Runs chi2 and pdf-integral for the (correct) reference samplers over the extreme grid: GGX and
Beckmann with alpha in {1e-4, 1e-3, 1e-2, 0.1, 1, 2} x anisotropy {1, 10, 1000} (both orders,
alphas kept in [1e-4, 2]), NDF and VNDF sampling; Blinn with exponents {1, 10, 1e3, 1e5, 1e7}
x anisotropy {1, 10, 1000} (exponents up to 1e7); theta_i in {0, 45, 80, 89, 89.9}. Every
result is a test at ``--alpha`` (no Sidak correction: the false-failure rate is compared with the
nominal alpha, with a Clopper-Pearson interval). Then the planted bugs of tests/planted_bugs.py
that chi2 / pdf-integral are meant to catch run on a subset of the grid and must still fail.

Usage::

    .venv/bin/python benchmarks/bench_extremes.py --samples 1e5 --jobs 2
    .venv/bin/python benchmarks/bench_extremes.py --quick          # a small subset
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bsdfcheck.executor import Task, run_task  # noqa: E402
from bsdfcheck.materials import parse_material_string  # noqa: E402

ALPHAS = (1e-4, 1e-3, 1e-2, 0.1, 1.0, 2.0)
EXPONENTS = (1.0, 10.0, 1e3, 1e5, 1e7)
RATIOS = (1, 10, 1000)
THETAS = (0.0, 45.0, 80.0, 89.0, 89.9)
CHECKS = ("chi2", "pdf-integral")
PLANTED = ("SwappedAxes", "WrongQuadrant", "MissingJacobian", "SubtleLobeRotation", "CollapseTinyAlpha",
           "NegativePdfBelowHorizon")
PLANTED_MATERIALS = ("ggx:alpha_u=0.0001,alpha_v=0.1", "ggx:alpha_u=0.01,alpha_v=0.1", "ggx:alpha_u=0.1,alpha_v=1",
                     "beckmann:alpha_u=0.001,alpha_v=1", "ggx:alpha=0.0001")
PLANTED_THETAS = (45.0, 89.0)


def _pairs(values, lo, hi):
    out = []
    for v, r in itertools.product(values, RATIOS):
        other = v * r if v * r <= hi else v / r
        if not lo <= other <= hi:
            continue
        for pair in ((v, other), (other, v)):
            if pair not in out:
                out.append(pair)
    return out


def grid_materials(quick: bool = False) -> list[str]:
    """Material strings of the extreme grid (``quick``: a few of the hardest)."""
    if quick:
        return ["beckmann:alpha_u=0.0001,alpha_v=0.1", "ggx:alpha_u=0.001,alpha_v=0.05",
                "ggx:alpha_u=0.01,alpha_v=0.5,sampling=vndf", "blinn:exponent_u=1e6,exponent_v=1e3",
                "ggx:alpha_u=2,alpha_v=2,sampling=vndf"]
    mats = []
    for model, sampling in itertools.product(("ggx", "beckmann"), ("ndf", "vndf")):
        for a, b in _pairs(ALPHAS, 1e-4, 2.0):
            mats.append(f"{model}:alpha_u={a:g},alpha_v={b:g},sampling={sampling}")
    for a, b in _pairs(EXPONENTS, 1.0, 1e7):
        mats.append(f"blinn:exponent_u={a:g},exponent_v={b:g}")
    return mats


def _task(adapter: str, material: str, theta: float, check: str, samples: int, seed: int, alpha: float) -> Task:
    return Task(adapter, parse_material_string(material), material, (theta, 30.0), check, samples, seed, alpha, {})


def _run(task: Task):
    t0 = time.perf_counter()
    r = run_task(task)
    return task, r.status, r.p_value, time.perf_counter() - t0, r.reason, r.details.get("domain", {}).get("kind")


def clopper_pearson(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Exact binomial confidence interval (``scipy.stats.beta`` quantiles)."""
    from scipy import stats

    if n == 0:
        return 0.0, 1.0
    a = 1.0 - conf
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def run_all(tasks: list[Task], jobs: int):
    if jobs <= 1:
        return [_run(t) for t in tasks]
    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(_run, tasks, chunksize=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=float, default=1e5)
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="a few of the named failing cases only")
    ap.add_argument("--no-planted", action="store_true")
    ap.add_argument("--thetas", default=",".join(f"{t:g}" for t in THETAS))
    ap.add_argument("--shard", default="0/1", help="K/M: every M-th (material, theta_i) of the grid, from K")
    args = ap.parse_args(argv)
    n = int(args.samples)
    thetas = [float(t) for t in args.thetas.split(",")]
    k_shard, m_shard = (int(x) for x in args.shard.split("/"))
    mats = grid_materials(args.quick)
    cases = list(itertools.product(mats, thetas))[k_shard::m_shard]
    tasks = [_task("reference", m, t, c, n, args.seed + i, args.alpha)
             for i, ((m, t), c) in enumerate(itertools.product(cases, CHECKS))]
    t0 = time.perf_counter()
    res = run_all(tasks, args.jobs)
    wall = time.perf_counter() - t0
    print(f"correct reference samplers: {len(mats)} materials x {len(thetas)} theta_i x {len(CHECKS)} checks "
          f"(shard {args.shard}) = {len(tasks)} results at N = {n:g}, alpha = {args.alpha:g}, wall {wall:.0f} s")
    for check in CHECKS:
        sub = [r for r in res if r[0].check == check]
        cnt = Counter(r[1] for r in sub)
        k, tot = cnt.get("failed", 0), len(sub)
        lo, hi = clopper_pearson(k, tot)
        times = sorted(r[3] for r in sub)
        med = times[len(times) // 2] if times else 0.0
        print(f"  {check:13s} false failures {k}/{tot} = {k / max(tot, 1):.4f} (95% CI {lo:.4f}..{hi:.4f}; "
              f"alpha {args.alpha:g}), inconclusive {cnt.get('inconclusive', 0)}/{tot} = "
              f"{cnt.get('inconclusive', 0) / max(tot, 1):.4f}, errors {cnt.get('error', 0)}; runtime median "
              f"{med:.2f} s, max {times[-1] if times else 0:.1f} s, total {sum(times):.0f} s")
        kinds = Counter(r[5] for r in sub)
        print(f"    domains: {dict(kinds)}")
    for task, status, p, dt, reason, kind in res:
        if status not in ("passed",):
            print(f"    {status:12s} {task.check:12s} {task.material_spec} theta={task.wi[0]:g} p={p} [{kind}] "
                  f"{dt:.1f}s -- {reason[:200]}")
    if args.no_planted or args.quick or k_shard != 0:
        return 0
    ptasks = []
    from tests.planted_bugs import CATALOGUE

    for name in PLANTED:
        bug = CATALOGUE[name]
        for m, t in itertools.product(PLANTED_MATERIALS, PLANTED_THETAS):
            for c in set(bug.caught_by) & set(CHECKS):
                spec = f"tests/planted_bugs.py:{name}"
                ptasks.append(_task(spec, m, t, c, max(n, bug.samples), args.seed, args.alpha))
    t0 = time.perf_counter()
    pres = run_all(ptasks, args.jobs)
    print(f"planted bugs on {len(PLANTED_MATERIALS)} extreme materials x theta_i {PLANTED_THETAS} "
          f"({len(ptasks)} results, wall {time.perf_counter() - t0:.0f} s):")
    for name in PLANTED:
        sub = [r for r in pres if r[0].adapter_spec.endswith(name)]
        for c in CHECKS:
            s2 = [r for r in sub if r[0].check == c]
            if s2:
                cnt = Counter(r[1] for r in s2)
                missed = [f"{r[0].material_spec}@{r[0].wi[0]:g}:{r[1]}" for r in s2 if r[1] != "failed"]
                print(f"  {name:24s} {c:12s} caught {cnt.get('failed', 0)}/{len(s2)}"
                      f"{'  not caught: ' + ', '.join(missed) if missed else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
