"""``--jobs`` scaling: a 30-task plan, whole process, ``--jobs 1`` against ``--jobs N``.

Run from the repository root::

    PYTHONPATH=. python benchmarks/bench_jobs.py [--plan benchmarks/plans/jobs30.toml] [--jobs 2]
        [--repeat 3] [--oversubscribed] [--json out.json]

Each repeat runs ``bsdfcheck run PLAN --jobs 1`` and ``--jobs N`` back to back (alternating, so a
change of the machine's load hits both) and reports the median wall time of each and the speed-up
``t(1) / t(N)`` (goal: >= 1.6 for N = 2 on 2 cores). ``--oversubscribed`` adds the same run with
every worker allowed all the cores' threads (``POCL_MAX_PTHREAD_COUNT`` etc. set to the CPU count:
the behaviour before the per-worker thread limits of :mod:`bsdfcheck.worker_env`). The load average
(``os.getloadavg``) before and after is printed with the figures: on a shared machine a speed-up
is only meaningful when the cores are not taken by others.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "benchmarks" / "plans" / "jobs30.toml"
THREAD_VARS = ("POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_NUM", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "MKL_NUM_THREADS")


def bsdfcheck_cmd() -> list[str]:
    """``python -m bsdfcheck`` of this interpreter (the checkout on ``PYTHONPATH``)."""
    return [sys.executable, "-m", "bsdfcheck"]


def env_for(threads: int | None = None) -> dict[str, str]:
    """This checkout on ``PYTHONPATH``; with ``threads``, every thread variable set to it."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if threads is not None:
        env.update({k: str(threads) for k in THREAD_VARS})
    return env


def timed_run(plan: Path, jobs: int, env: dict[str, str], json_out: Path | None = None) -> float:
    """Wall seconds of ``bsdfcheck run PLAN --jobs JOBS`` (whole process)."""
    cmd = [*bsdfcheck_cmd(), "run", str(plan), "--jobs", str(jobs), "--quiet", "--no-progress"]
    if json_out is not None:
        cmd += ["--json", str(json_out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return dt


def measure(plan: Path = PLAN, jobs: int = 2, repeat: int = 3, oversubscribed: bool = False) -> dict:
    """Median wall times of ``--jobs 1`` and ``--jobs N`` (and the oversubscribed run) and the speed-ups."""
    cpus = os.cpu_count() or 1
    runs: dict[str, list[float]] = {"jobs1": [], f"jobs{jobs}": []}
    if oversubscribed:
        runs[f"jobs{jobs}_oversubscribed"] = []
    load_before = os.getloadavg()
    for _ in range(repeat):
        runs["jobs1"].append(timed_run(plan, 1, env_for()))
        runs[f"jobs{jobs}"].append(timed_run(plan, jobs, env_for()))
        if oversubscribed:
            runs[f"jobs{jobs}_oversubscribed"].append(timed_run(plan, jobs, env_for(cpus)))
    med = {k: statistics.median(v) for k, v in runs.items()}
    out = {"plan": str(plan.relative_to(ROOT) if plan.is_relative_to(ROOT) else plan), "jobs": jobs, "cpus": cpus,
           "repeat": repeat, "runs_s": runs, "median_s": med, "speedup": med["jobs1"] / med[f"jobs{jobs}"],
           "load_before": load_before, "load_after": os.getloadavg()}
    if oversubscribed:
        out["speedup_oversubscribed"] = med["jobs1"] / med[f"jobs{jobs}_oversubscribed"]
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the scaling figures (and write them as JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plan", type=Path, default=PLAN, help="plan file (default benchmarks/plans/jobs30.toml)")
    ap.add_argument("--jobs", type=int, default=2, help="workers to compare with --jobs 1 (default 2)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats; medians are reported (default 3)")
    ap.add_argument("--oversubscribed", action="store_true",
                    help="also run --jobs N with every worker allowed all the cores' threads")
    ap.add_argument("--json", help="write the figures as JSON")
    args = ap.parse_args(argv)
    res = measure(args.plan.resolve(), args.jobs, args.repeat, args.oversubscribed)
    print(f"plan {res['plan']}, {res['cpus']} CPUs, median of {res['repeat']}, load "
          f"{res['load_before'][0]:.2f} -> {res['load_after'][0]:.2f}")
    for k, v in res["median_s"].items():
        print(f"  {k:24s} {v:7.2f} s   (runs: {', '.join(f'{x:.2f}' for x in res['runs_s'][k])})")
    print(f"  speed-up --jobs {args.jobs}: {res['speedup']:.2f}x (goal >= 1.6x)")
    if "speedup_oversubscribed" in res:
        print(f"  speed-up --jobs {args.jobs}, oversubscribed threads: {res['speedup_oversubscribed']:.2f}x")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
