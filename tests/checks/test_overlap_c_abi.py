"""The batch checks on the shipped C example through the C ABI (``lib:``, which declares ``fresh_outputs``):
the results with the helper thread are those of one batch after the other, the example with its planted
wrong pdf still fails weight, and benchmarks/bench_check_overhead.py's figures come from such pairs of runs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from bsdfcheck.adapters.examples.build import build_lib

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_check_overhead import figures, run_check  # noqa: E402

GGX = "ggx:alpha_u=0.2,alpha_v=0.05"
CHECKS = ["chi2", "weight", "reciprocity", "pdf-integral", "furnace"]


@pytest.fixture(scope="module")
def libs(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("c-abi")
    return {"ok": f"lib:{build_lib(d)}", "bug": f"lib:{build_lib(d, planted_bug=True)}"}


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if "time" not in k and k != "runtime_s"}
    return d


@pytest.mark.parametrize("check", ["weight", "reciprocity", "furnace"])
def test_the_planted_bug_gives_the_same_result_with_and_without_the_helper(libs: dict[str, str], check: str) -> None:
    _t, _a, alone = run_check(libs["bug"], GGX, check, 600_001, fresh=False)
    _t, _a, declared = run_check(libs["bug"], GGX, check, 600_001, fresh=None)
    assert _strip(alone) == _strip(declared)
    if check == "weight":  # the planted bug is a wrong pdf: sample()'s pdf != pdf(wi, wo)
        assert declared["status"] == "failed" and "pdf" in declared["reason"], declared["reason"]


def test_the_benchmark_figures_pair_the_two_runs(libs: dict[str, str]) -> None:
    figs = figures(libs["ok"], GGX, CHECKS, 300_001, 1)
    assert list(figs) == CHECKS
    for check, f in figs.items():
        assert f["status"] == "passed", check
        (adapter_s, alone_s, declared_s), = f["runs"]
        assert 0 < adapter_s < alone_s and declared_s > 0
        assert f["overhead_declared"] == pytest.approx(declared_s / adapter_s - 1.0)
        assert f["overhead_alone"] == pytest.approx(alone_s / adapter_s - 1.0)
