"""Report size and generation time for a run of 12 chi2 checks (the issue's budget: < 20 MB, < 1 min).

Makes the results with the real CLI (4 reference materials x 3 incident directions, 1e6 samples,
not timed), then times ``bsdfcheck report`` on them and prints the figures. Run by hand:

    PYTHONPATH=. python benchmarks/bench_report.py [--samples 1e6] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MATERIALS = [
    "ggx:alpha_u=0.2,alpha_v=0.05",
    "ggx:alpha_u=0.3,alpha_v=0.6,sampling=vndf",
    "beckmann:alpha_u=0.3,alpha_v=0.1",
    "blinn:exponent_u=10,exponent_v=100",
]
WI = [[0, 0], [45, 30], [80, 120]]
SIZE_BUDGET = 20e6
TIME_BUDGET = 60.0


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "bsdfcheck", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True)


def main() -> int:
    """Print results-generation time, report time, sizes and whether the budgets hold."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", default="1e6")
    ap.add_argument("--keep", default=None, help="keep the report in this directory")
    args = ap.parse_args()
    work = Path(args.keep or tempfile.mkdtemp(prefix="bsdfcheck-bench-report-"))
    work.mkdir(parents=True, exist_ok=True)
    plan = work / "plan.toml"
    plan.write_text(
        'name = "bench: 12 chi2 checks"\nadapter = "reference"\n'
        f"samples = {int(float(args.samples))}\nseed = 1\nalpha = 0.01\nchecks = [\"chi2\"]\n"
        f"materials = {json.dumps(MATERIALS)}\nwi = {json.dumps(WI)}\n"
    )
    results = work / "results.json"
    t0 = time.perf_counter()
    proc = _cli("run", str(plan), "--json", str(results), "--quiet")
    t_run = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        print(proc.stdout, proc.stderr, file=sys.stderr)
        return 1
    n = len(json.loads(results.read_text())["results"])
    out = work / "report"
    t0 = time.perf_counter()
    proc = _cli("report", str(results), "-o", str(out))
    t_report = time.perf_counter() - t0
    if proc.returncode != 0:
        print(proc.stdout, proc.stderr, file=sys.stderr)
        return 1
    files = [p for p in out.rglob("*") if p.is_file()]
    total = sum(p.stat().st_size for p in files)
    html = sorted((p for p in files if p.suffix == ".html"), key=lambda p: -p.stat().st_size)
    exr = sum(p.stat().st_size for p in files if p.suffix == ".exr")
    print(f"checks: {n} chi2 at {args.samples} samples (results made in {t_run:.1f}s, not counted)")
    print(f"report generation: {t_report:.1f}s wall (budget {TIME_BUDGET:.0f}s), CLI start-up included")
    print(f"report size: {total / 1e6:.2f} MB in {len(files)} files (budget {SIZE_BUDGET / 1e6:.0f} MB): "
          f"{len(html)} HTML pages, largest {html[0].name} {html[0].stat().st_size / 1e6:.2f} MB; "
          f"EXR {exr / 1e6:.2f} MB; results.json {(out / 'results.json').stat().st_size / 1e6:.2f} MB")
    ok = total < SIZE_BUDGET and t_report < TIME_BUDGET
    print(f"budgets: {'met' if ok else 'EXCEEDED'}; report at {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
