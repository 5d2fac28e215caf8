"""``--jobs`` scaling: a 30-task plan, whole process, ``--jobs 1`` against ``--jobs N``.

Run from the repository root::

    PYTHONPATH=. python benchmarks/bench_jobs.py [--plan benchmarks/plans/jobs30.toml] [--jobs 2]
        [--repeat 3] [--oversubscribed] [--baseline REV] [--json out.json]

Each repeat runs ``bsdfcheck run PLAN --jobs 1`` and ``--jobs N`` back to back (alternating, so a
change of the machine's load hits both) and reports the median wall time of each and the speed-up
``t(1) / t(N)`` (goal: >= 1.6 for N = 2 on 2 cores). ``--oversubscribed`` adds the same run with
every worker allowed all the cores' threads (``POCL_MAX_PTHREAD_COUNT`` etc. set to the CPU count:
the behaviour before the per-worker thread limits of :mod:`bsdfcheck.worker_env`). The load average
(``os.getloadavg``) before and after is printed with the figures: on a shared machine a speed-up
is only meaningful when the cores are not taken by others. Each run's CPU seconds (user + system of
the process and its workers) are printed too: ``cpu(N) - cpu(1)`` is what the workers cost on top of
the checks (start-up, imports, kernel builds), a figure the other sessions' load disturbs less.

Python bytecode as an installed package has it: every run gets one bytecode cache
(``PYTHONPYCACHEPREFIX`` in the temporary directory, ``PYTHONDONTWRITEBYTECODE`` dropped) and each
variant one untimed warm-up run, as in benchmarks/run_all.py (its module docstring says why). Without
it, a checkout run with ``PYTHONDONTWRITEBYTECODE=1`` compiles every bsdfcheck module from source in
the parent and again in the fork server, which weighs on ``--jobs N`` more than on ``--jobs 1``
(~0.35 s of CPU per run here). ``--no-bytecode-cache`` keeps the caller's environment as it is.

``--baseline REV`` times the same plan on the code of git revision ``REV`` as well, in the same
repeats (its package tree is exported to a temporary directory, laid out as pyproject.toml's
``package-dir`` says, and put first on ``PYTHONPATH``): before/after in one command.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "benchmarks" / "plans" / "jobs30.toml"
THREAD_VARS = ("POCL_MAX_PTHREAD_COUNT", "POCL_CPU_MAX_CU_NUM", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "MKL_NUM_THREADS")


def bsdfcheck_cmd() -> list[str]:
    """``python -m bsdfcheck`` of this interpreter (the checkout on ``PYTHONPATH``)."""
    return [sys.executable, "-m", "bsdfcheck"]


#: The bytecode cache of the whole-process runs of this and benchmarks/run_all.py (module docstring).
BYTECODE_CACHE: str = os.path.join(tempfile.gettempdir(), "bsdfcheck-bench-pycache")


def with_bytecode_cache(env: dict[str, str], cache: str | None) -> dict[str, str]:
    """``env`` with the bytecode cache ``cache`` (``PYTHONPYCACHEPREFIX``, ``PYTHONDONTWRITEBYTECODE``
    dropped); ``None``: ``env`` as it is."""
    if cache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = cache
    return env


def env_for(threads: int | None = None, src: Path | None = None,
            cache: str | None = BYTECODE_CACHE) -> dict[str, str]:
    """This checkout (or the package tree ``src``) first on ``PYTHONPATH``, with the bytecode cache
    ``cache`` (:func:`with_bytecode_cache`); with ``threads``, every thread variable set to it."""
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env["PYTHONPATH"] = str(src or ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    if threads is not None:
        env.update({k: str(threads) for k in THREAD_VARS})
    return with_bytecode_cache(env, cache)


def export_revision(rev: str, dest: Path) -> Path:
    """The ``bsdfcheck`` package of git revision ``rev`` under ``dest`` (the layout of
    pyproject.toml's ``package-dir``), for :func:`env_for`'s ``src``."""
    import tomllib

    tar = subprocess.run(["git", "archive", "--format=tar", rev], cwd=ROOT, capture_output=True, check=True).stdout
    tree = dest / "tree"
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(tree, filter="data")
    dirs = tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    pkg = dest / "src"
    for name, folder in sorted(dirs.items()):  # "bsdfcheck" first, then its subpackages
        shutil.copytree(tree / folder, pkg / Path(*name.split(".")), dirs_exist_ok=True)
    return pkg


def _become_subreaper() -> bool:
    """Adopt this process's orphaned descendants (Linux ``PR_SET_CHILD_SUBREAPER``), so that the
    CPU time of a fork server (it outlives the run, and its workers are its children, not the run's)
    counts in ``RUSAGE_CHILDREN`` once :func:`_reap_orphans` has waited for it."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):
        return False


def _reap_orphans(timeout: float = 10.0) -> None:
    """Wait (up to ``timeout`` seconds) for the adopted descendants of a finished run to exit."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.02)


def timed_run(plan: Path, jobs: int, env: dict[str, str], json_out: Path | None = None) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, with the workers and the fork server where this
    process can adopt them: :func:`_become_subreaper`) of ``bsdfcheck run PLAN --jobs JOBS`` (whole
    process)."""
    cmd = [*bsdfcheck_cmd(), "run", str(plan), "--jobs", str(jobs), "--quiet", "--no-progress"]
    if json_out is not None:
        cmd += ["--json", str(json_out)]
    _become_subreaper()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    _reap_orphans()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return dt, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def measure(plan: Path = PLAN, jobs: int = 2, repeat: int = 3, oversubscribed: bool = False,
            baseline: str | None = None, cache: str | None = BYTECODE_CACHE) -> dict:
    """Median wall times of ``--jobs 1`` and ``--jobs N`` (and the oversubscribed run, and the
    same two on the code of git revision ``baseline``) and the speed-ups; ``cache``: the bytecode
    cache of every run, each variant run once untimed first (``None``: the environment as it is)."""
    cpus = os.cpu_count() or 1
    tmp = tempfile.TemporaryDirectory(prefix="bench_jobs_") if baseline else None
    variants: list[tuple[str, int, dict[str, str]]] = [("jobs1", 1, env_for(cache=cache)),
                                                       (f"jobs{jobs}", jobs, env_for(cache=cache))]
    if oversubscribed:
        variants.append((f"jobs{jobs}_oversubscribed", jobs, env_for(cpus, cache=cache)))
    if tmp is not None:
        src = export_revision(baseline, Path(tmp.name))
        variants += [("baseline_jobs1", 1, env_for(src=src, cache=cache)),
                     (f"baseline_jobs{jobs}", jobs, env_for(src=src, cache=cache))]
    runs: dict[str, list[float]] = {k: [] for k, _, _ in variants}
    cpu: dict[str, list[float]] = {k: [] for k, _, _ in variants}
    if cache is not None:
        for _key, j, env in variants:  # untimed: writes the bytecode cache (and warms the kernel caches)
            timed_run(plan, j, env)
    load_before = os.getloadavg()
    try:
        for _ in range(repeat):
            for key, j, env in variants:  # alternating: a change of the load hits every variant
                wall, cpu_s = timed_run(plan, j, env)
                runs[key].append(wall)
                cpu[key].append(cpu_s)
    finally:
        if tmp is not None:
            tmp.cleanup()
    med = {k: statistics.median(v) for k, v in runs.items()}
    out = {"plan": str(plan.relative_to(ROOT) if plan.is_relative_to(ROOT) else plan), "jobs": jobs, "cpus": cpus,
           "repeat": repeat, "runs_s": runs, "median_s": med, "cpu_s": cpu,
           "median_cpu_s": {k: statistics.median(v) for k, v in cpu.items()},
           "speedup": med["jobs1"] / med[f"jobs{jobs}"], "load_before": load_before, "load_after": os.getloadavg()}
    if oversubscribed:
        out["speedup_oversubscribed"] = med["jobs1"] / med[f"jobs{jobs}_oversubscribed"]
    if baseline:
        out["baseline"] = baseline
        out["speedup_baseline"] = med["baseline_jobs1"] / med[f"baseline_jobs{jobs}"]
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the scaling figures (and write them as JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plan", type=Path, default=PLAN, help="plan file (default benchmarks/plans/jobs30.toml)")
    ap.add_argument("--jobs", type=int, default=2, help="workers to compare with --jobs 1 (default 2)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats; medians are reported (default 3)")
    ap.add_argument("--oversubscribed", action="store_true",
                    help="also run --jobs N with every worker allowed all the cores' threads")
    ap.add_argument("--baseline", metavar="REV", help="also time git revision REV (before/after in one run)")
    ap.add_argument("--json", help="write the figures as JSON")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="run in the caller's environment as it is (no shared bytecode cache, no warm-up runs)")
    args = ap.parse_args(argv)
    res = measure(args.plan.resolve(), args.jobs, args.repeat, args.oversubscribed, args.baseline,
                  cache=None if args.no_bytecode_cache else BYTECODE_CACHE)
    print(f"plan {res['plan']}, {res['cpus']} CPUs, median of {res['repeat']}, load "
          f"{res['load_before'][0]:.2f} -> {res['load_after'][0]:.2f}")
    for k, v in res["median_s"].items():
        print(f"  {k:24s} {v:7.2f} s wall, {res['median_cpu_s'][k]:6.2f} s CPU   "
              f"(runs: {', '.join(f'{x:.2f}' for x in res['runs_s'][k])})")
    print(f"  speed-up --jobs {args.jobs}: {res['speedup']:.2f}x (goal >= 1.6x)")
    if "speedup_oversubscribed" in res:
        print(f"  speed-up --jobs {args.jobs}, oversubscribed threads: {res['speedup_oversubscribed']:.2f}x")
    if "speedup_baseline" in res:
        print(f"  speed-up --jobs {args.jobs} at {res['baseline']}: {res['speedup_baseline']:.2f}x")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
