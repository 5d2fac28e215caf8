"""In-process time of each check at 1e6 samples on the reference adapter, next to its goal.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python benchmarks/bench_checks.py [--samples 1e6]
[--repeat 3] [--material M ...] [--oracle]``. Each check runs through ``REGISTRY[check].fn`` on each
(material, wi = (45, 30) deg) after a warm-up run (adapter built, kernels compiled, imports done); the
median of ``--repeat`` runs is printed per material, and the slowest material's time next to the goal of
0.3 s for weight, reciprocity, furnace, stability and pdf-integral. The materials are those of the main
plan (plans/reference.toml: every reference model and sampling mode) unless ``--material`` names some.
``--oracle`` makes the adapter answer with the readable oracle (``ConductorBSDF``) instead of
``FastConductor``, for a before/after comparison in one run. The machine's load (``os.getloadavg``)
is printed with the figures: on a shared machine, compare numbers of one run only.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import tomllib
from pathlib import Path

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.materials import parse_material_string
from bsdfcheck.results import IncidentDirection

MAIN_PLAN = Path(__file__).resolve().parents[1] / "plans" / "reference.toml"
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


def main_plan_materials() -> list[str]:
    """The material strings of the main plan (plans/reference.toml)."""
    with open(MAIN_PLAN, "rb") as fh:
        return list(tomllib.load(fh)["materials"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=float, default=1e6)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--material", action="append", default=None,
                    help="a material string (repeatable; default: every material of plans/reference.toml)")
    ap.add_argument("--checks", default=",".join(GOAL_S))
    ap.add_argument("--oracle", action="store_true", help="also time the oracle's protocol calls (before/after)")
    args = ap.parse_args()
    names = args.material or main_plan_materials()
    n = int(args.samples)
    print(f"# wi (45, 30), N = {n:.3g}, median of {args.repeat}; load {os.getloadavg()[0]:.2f}")
    for i, name in enumerate(names):
        print(f"# m{i}: {name}")
    cols = [f"m{i}" for i in range(len(names))]
    print(f"{'check':14s} " + " ".join(f"{c:>7s}" for c in cols) + f" {'slowest':>8s} {'goal (s)':>9s}")
    for check in args.checks.split(","):
        times = [time_check(check, parse_material_string(m), n, args.repeat, oracle=False) for m in names]
        row = " ".join(f"{t:7.3f}" for t in times)
        if args.oracle:
            slow = [time_check(check, parse_material_string(m), n, args.repeat, oracle=True) for m in names]
            print(f"{check + ' oracle':14s} " + " ".join(f"{t:7.3f}" for t in slow))
        goal = GOAL_S.get(check)
        goal_s = f"{goal:9.2f}" if goal else f"{'-':>9s}"
        mark = "" if goal is None else ("  ok" if max(times) <= goal else "  over")
        print(f"{check:14s} {row} {max(times):8.3f} {goal_s}{mark}")
    print(f"# load {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
