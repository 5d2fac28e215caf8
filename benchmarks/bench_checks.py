"""In-process time of each check at 1e6 samples on the reference adapter, next to its goal.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python benchmarks/bench_checks.py [--samples 1e6]
[--repeat 3] [--material M ...] [--checks C,...] [--oracle] [--baseline REV [--rounds 3]]
[--json out.json]``. Each check runs through ``REGISTRY[check].fn`` on each
(material, wi = (45, 30) deg) after a warm-up run (adapter built, kernels compiled, imports done); the
median of ``--repeat`` runs is printed per material, and the slowest material's time next to the goal of
0.3 s for weight, reciprocity, furnace, stability and pdf-integral. The materials are those of the main
plan (plans/reference.toml: every reference model and sampling mode) unless ``--material`` names some.
``--oracle`` makes the adapter answer with the readable oracle (``ConductorBSDF``) instead of
``FastConductor``, for a before/after comparison in one run. The machine's load (``os.getloadavg``)
is printed with the figures: on a shared machine, compare numbers of one run only.

``--baseline REV`` is before/after in one command: the same figures of this tree and of git revision
``REV`` (its package exported as :func:`bench_jobs.export_revision` lays it out), each in its own process,
alternating for ``--rounds`` rounds so that a drift of the machine's speed hits both; each material's
figure is the median over the rounds, and the last row of a check is this tree's time over ``REV``'s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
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


def _row(label: str, times: list[float], goal: float | None) -> str:
    goal_s = f"{goal:9.2f}" if goal else f"{'-':>9s}"
    mark = "" if goal is None else ("  ok" if max(times) <= goal else "  over")
    return f"{label:14s} " + " ".join(f"{t:7.3f}" for t in times) + f" {max(times):8.3f} {goal_s}{mark}"


def measure(names: list[str], checks: list[str], n: int, repeat: int, oracle: bool) -> dict[str, list[float]]:
    """``{check: [median seconds per material]}`` (and ``"<check> oracle"`` with ``oracle``)."""
    out: dict[str, list[float]] = {}
    for check in checks:
        out[check] = [time_check(check, parse_material_string(m), n, repeat, oracle=False) for m in names]
        if oracle:
            out[f"{check} oracle"] = [time_check(check, parse_material_string(m), n, repeat, oracle=True)
                                      for m in names]
    return out


def against_baseline(args: argparse.Namespace, names: list[str], checks: list[str]) -> dict:
    """This tree and revision ``args.baseline`` in alternating processes (module docstring)."""
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_jobs import env_for, export_revision

    runs: dict[str, list[dict[str, list[float]]]] = {"this tree": [], args.baseline: []}
    with tempfile.TemporaryDirectory(prefix="bench_checks_") as tmp:
        src = export_revision(args.baseline, Path(tmp))
        cmd = [sys.executable, str(Path(__file__).resolve()), "--samples", str(args.samples), "--repeat",
               str(args.repeat), "--checks", ",".join(checks), *[a for m in names for a in ("--material", m)]]
        variants = (("this tree", env_for(src=None, cache=None)), (args.baseline, env_for(src=src, cache=None)))
        for _ in range(args.rounds):
            for label, env in variants:
                out = Path(tmp) / "round.json"
                subprocess.run([*cmd, "--json", str(out)], cwd=root, env=env, check=True, stdout=subprocess.DEVNULL)
                runs[label].append(json.loads(out.read_text())["seconds"])
    return {label: {c: [statistics.median(r[c][i] for r in rs) for i in range(len(names))] for c in checks}
            for label, rs in runs.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=float, default=1e6)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--material", action="append", default=None,
                    help="a material string (repeatable; default: every material of plans/reference.toml)")
    ap.add_argument("--checks", default=",".join(GOAL_S))
    ap.add_argument("--oracle", action="store_true", help="also time the oracle's protocol calls (before/after)")
    ap.add_argument("--baseline", metavar="REV", help="also time git revision REV, alternating (before/after)")
    ap.add_argument("--rounds", type=int, default=3, help="with --baseline: alternating rounds (default 3)")
    ap.add_argument("--json", type=Path, help="write the figures as JSON (written atomically)")
    args = ap.parse_args()
    names = args.material or main_plan_materials()
    checks = args.checks.split(",")
    n = int(args.samples)
    print(f"# wi (45, 30), N = {n:.3g}, median of {args.repeat}"
          + (f", {args.rounds} alternating rounds against {args.baseline}" if args.baseline else "")
          + f"; load {os.getloadavg()[0]:.2f}")
    for i, name in enumerate(names):
        print(f"# m{i}: {name}")
    cols = [f"m{i}" for i in range(len(names))]
    print(f"{'check':14s} " + " ".join(f"{c:>7s}" for c in cols) + f" {'slowest':>8s} {'goal (s)':>9s}")
    result: dict = {"samples": n, "materials": names}
    if args.baseline:
        both = against_baseline(args, names, checks)
        result["baseline"] = args.baseline
        result["seconds"], result["baseline_seconds"] = both["this tree"], both[args.baseline]
        for check in checks:
            this, base = both["this tree"][check], both[args.baseline][check]
            print(_row(check, this, GOAL_S.get(check)))
            print(_row(f"  at {args.baseline[:10]}", base, GOAL_S.get(check)))
            ratios = [a / b for a, b in zip(this, base, strict=True)]
            print(f"{'  ratio':14s} " + " ".join(f"{r:7.2f}" for r in ratios) + f" {max(this) / max(base):8.2f}")
    else:
        result["seconds"] = measure(names, checks, n, args.repeat, args.oracle)
        for check in checks:
            if args.oracle:
                print(f"{check + ' oracle':14s} " + " ".join(f"{t:7.3f}" for t in result["seconds"][f"{check} oracle"]))
            print(_row(check, result["seconds"][check], GOAL_S.get(check)))
    print(f"# load {os.getloadavg()[0]:.2f}")
    if args.json:
        from bsdfcheck.fileio import write_text_atomic

        write_text_atomic(args.json, json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
