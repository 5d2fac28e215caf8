"""A reduced run of benchmarks/bench_service.py: 4 clients x 25 runs, with re-sends, nothing lost or doubled."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT


def test_reduced_load_benchmark():
    p = subprocess.run([sys.executable, "benchmarks/bench_service.py", "--clients", "4", "--runs", "25",
                        "--resend", "0.2"], cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stdout + p.stderr
    assert "lost 0, duplicated 0, failed 0, inconsistent 0" in p.stdout
    assert "throughput" in p.stdout and "p99" in p.stdout
