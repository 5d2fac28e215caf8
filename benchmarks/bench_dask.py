"""Calibration speed-up on Dask with 1 and 2 workers (run by hand; prints figures; docs/distributed.md).

    PYTHONPATH=. python benchmarks/bench_dask.py [--seeds 40] [--samples 1e6] [--workers 1,2]
        [--address tcp://HOST:PORT] [--chunk-samples N]

``calibrate``'s task list (``--seeds`` chi2 runs of one material) is timed three ways: the local
serial executor (with calibrate's shared memo), and a Dask ``LocalCluster`` of each worker count
(processes, one thread each). Cluster start-up and one warm-up task per worker (adapter and OpenCL
set-up) are timed apart from the run. The p-values of every run must equal the serial ones; the
load average is printed with the figures, since on a shared machine the other processes decide
how much a second worker can add.
"""

from __future__ import annotations

import argparse
import os
import time

from bsdfcheck.calibrate import seed_tasks
from bsdfcheck.dask_executor import ExecutorChoice, make_dask_executor, parse_executor
from bsdfcheck.executor import run_tasks, usable_cpus
from bsdfcheck.plans import parse_samples, plan_from_dict


def main() -> None:
    """Print the serial and Dask wall times, the speed-ups and the load."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--samples", default="1e6")
    ap.add_argument("--material", default="ggx:alpha_u=0.3,alpha_v=0.3")
    ap.add_argument("--workers", default="1,2", help="LocalCluster sizes, comma-separated")
    ap.add_argument("--address", default=None, help="time a running cluster too (dask://HOST:PORT)")
    ap.add_argument("--chunk-samples", default=None)
    args = ap.parse_args()
    options = {} if args.chunk_samples is None else {"chunk_samples": parse_samples(args.chunk_samples, "chunk")}
    plan = plan_from_dict({"name": "bench-dask", "materials": [args.material], "wi": [[45, 30]], "checks": ["chi2"],
                           "samples": parse_samples(args.samples, "--samples"), "seed": 1, "options": options})
    tasks = seed_tasks(plan, args.seeds)
    print(f"calibrate {args.seeds} seeds x {plan.cases[0].samples:.3g} samples ({args.material}); "
          f"{usable_cpus()} usable CPU(s), load average {os.getloadavg()[0]:.2f} at start")

    t0 = time.perf_counter()
    reference = run_tasks(tasks, memo={})
    serial_s = time.perf_counter() - t0
    p_ref = [r.p_value for r in reference]
    print(f"  local serial          : {serial_s:7.2f} s   (load {os.getloadavg()[0]:.2f})")

    rows: list[tuple[str, float]] = []
    targets: list[tuple[str, ExecutorChoice, int | None]] = [
        (f"dask LocalCluster x{w}", ExecutorChoice("dask"), int(w)) for w in args.workers.split(",") if w.strip()]
    if args.address:
        targets.append((f"dask {args.address}", parse_executor(args.address), None))
    for label, choice, workers in targets:
        t0 = time.perf_counter()
        ex = make_dask_executor(choice, workers=workers, timeout=30.0)
        try:
            n = ex.workers
            ex.client.wait_for_workers(n)
            start_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            run_tasks(tasks[:n], ex)  # warm-up: the adapter (and its OpenCL program) on each worker
            warm_s = time.perf_counter() - t1
            t2 = time.perf_counter()
            results = run_tasks(tasks, ex)
            run_s = time.perf_counter() - t2
        finally:
            ex.shutdown()
        same = [r.p_value for r in results] == p_ref
        rows.append((label, run_s))
        print(f"  {label:22s}: {run_s:7.2f} s   (start {start_s:.1f} s, warm-up {warm_s:.1f} s, {n} worker(s), "
              f"load {os.getloadavg()[0]:.2f}; p-values {'identical' if same else 'DIFFER'} to serial)")
        if not same:
            raise SystemExit("p-values differ from the serial run")
    base = dict(rows).get("dask LocalCluster x1")
    for label, run_s in rows:
        vs_one = f", {base / run_s:.2f}x vs 1 worker" if base else ""
        print(f"  speed-up {label:22s}: {serial_s / run_s:.2f}x vs serial{vs_one}")


if __name__ == "__main__":
    main()
