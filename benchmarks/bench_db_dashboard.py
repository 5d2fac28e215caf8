"""How long recording runs and building the dashboard take (run by hand; prints figures).

    PYTHONPATH=. python benchmarks/bench_db_dashboard.py [--runs 50] [--checks 45] [--db URL]

Synthetic results (no sampling): one transaction per run into SQLite (default, a temp file) or
the given database, then ``load_history`` and the dashboard page.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np

from bsdfcheck.db import count_rows, dispose_engines, record_run
from bsdfcheck.executor import run_tasks
from bsdfcheck.plans import plan_from_dict
from bsdfcheck.reports.dashboard import build_dashboard
from bsdfcheck.results import RunResult, Status


def main() -> None:
    """Print write, read and page-build times."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--checks", type=int, default=45, help="rounded to materials x 3 wi")
    ap.add_argument("--db", default=None)
    args = ap.parse_args()
    n_mat = max(1, args.checks // 3)
    mats = [f"ggx:alpha_u={0.05 + 0.01 * i:.2f},alpha_v=0.2" for i in range(n_mat)]
    plan = plan_from_dict({"name": "bench", "materials": mats, "wi": [[0, 0], [45, 30], [75, 120]],
                           "samples": 2000, "options": {"grid": "10x6"}})
    template = RunResult(results=run_tasks(plan.tasks()), alpha=plan.alpha, n_tests=plan.n_statistical,
                         plan=plan.to_dict(), harness_version="bench")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        url = args.db or f"sqlite:///{Path(tmp) / 'bench.sqlite'}"
        t_write = []
        for i in range(args.runs):
            run = copy.deepcopy(template)
            for r in run.results:
                r.p_value = float(rng.random())
                r.status = Status.from_passed(r.p_value > r.alpha)
                r.data = {}
            t0 = time.perf_counter()
            record_run(url, run, commit=f"{i:040x}", branch="main")
            t_write.append(time.perf_counter() - t0)
        rows = count_rows(url)
        t0 = time.perf_counter()
        page = build_dashboard(url, Path(tmp) / "site")
        t_dash = time.perf_counter() - t0
        size = page.stat().st_size
        dispose_engines()
    print(f"database: {url.split(':')[0]}; {rows}")
    print(f"record_run: {len(template.results)} results per run, median {1e3 * np.median(t_write):.1f} ms "
          f"(first, with schema migration: {1e3 * t_write[0]:.1f} ms)")
    print(f"dashboard: {args.runs} runs x {len(template.results)} checks built in {t_dash:.2f} s, "
          f"index.html {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
