"""In-process time of each check at 1e6 samples on the reference adapter, next to its goal.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python benchmarks/bench_checks.py [--samples 1e6]
[--repeat 3] [--material ggx:alpha_u=0.2,alpha_v=0.05] [--oracle]``. Each check runs through
``REGISTRY[check].fn`` on one (material, wi = (45, 30) deg) after a warm-up run (adapter built, kernels
compiled, imports done); the median of ``--repeat`` runs is printed with the goal of 0.3 s for
weight, reciprocity, furnace, stability and pdf-integral. ``--oracle`` makes the adapter answer
with the readable oracle (``ConductorBSDF``) instead of ``FastConductor``, for a before/after
comparison in one run. The machine's load (``os.getloadavg``) is printed with the figures: on a
shared machine, compare numbers of one run only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.materials import parse_material_string
from bsdfcheck.results import IncidentDirection

GOAL_S = {"weight": 0.3, "reciprocity": 0.3, "furnace": 0.3, "stability": 0.3, "pdf-integral": 0.3, "chi2": None}


def time_check(check: str, material: dict, n: int, repeat: int, oracle: bool) -> float:
    """Median wall time of ``repeat`` runs of ``check`` (after one warm-up run)."""
    adapter = load_adapter("reference", material)
    if oracle:
        adapter.inner._calls = adapter.inner.bsdf
    times = []
    for k in range(repeat + 1):
        ctx = CheckContext(adapter, "reference", material, "", IncidentDirection(45, 30), n, 1, 0.01, {})
        t0 = time.perf_counter()
        REGISTRY[check].fn(ctx)
        if k:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=float, default=1e6)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--material", default="ggx:alpha_u=0.2,alpha_v=0.05")
    ap.add_argument("--checks", default=",".join(GOAL_S))
    ap.add_argument("--oracle", action="store_true", help="also time the oracle's protocol calls (before/after)")
    args = ap.parse_args()
    material = parse_material_string(args.material)
    n = int(args.samples)
    print(f"# {args.material}, wi (45, 30), N = {n:.3g}, median of {args.repeat}; load {os.getloadavg()[0]:.2f}")
    print(f"{'check':14s} {'fast (s)':>9s} {'oracle (s)':>11s} {'goal (s)':>9s}")
    for check in args.checks.split(","):
        fast = time_check(check, material, n, args.repeat, oracle=False)
        slow = f"{time_check(check, material, n, args.repeat, oracle=True):11.3f}" if args.oracle else f"{'-':>11s}"
        goal = GOAL_S.get(check)
        goal_s = f"{goal:9.2f}" if goal else f"{'-':>9s}"
        mark = "" if goal is None else ("  ok" if fast <= goal else "  over")
        print(f"{check:14s} {fast:9.3f} {slow} {goal_s}{mark}")
    print(f"# load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
