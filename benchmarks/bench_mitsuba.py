"""bsdfcheck's chi2 against Mitsuba 3's own ``mi.chi2.ChiSquareTest``, side by side in one run.

Run from the repository root::

    PYTHONPATH=. python benchmarks/bench_mitsuba.py [--max-n 1e8] [--ires 8,32] [--json out.json]

For the same BSDF (Mitsuba ``roughconductor``, GGX 0.2/0.05, visible-normal sampling, F = 1), the
same incident direction and the same grid (50 phi x 100 cos theta cells: Mitsuba's ``res=100``
on its SphericalDomain, bsdfcheck's ``--grid 50x100``) at N = 1e6, 1e7, 1e8, it prints:

1. Mitsuba's ChiSquareTest (trapezoid rule, ``ires`` per cell) time, p-value and verdict;
2. bsdfcheck's chi2 on ``--adapter mitsuba`` (the same Mitsuba BSDF, sampled and binned inside
   Dr.Jit by the adapter's histogram fast path; pdf integrated adaptively by bsdfcheck): time,
   p-value, verdict, and the time ratio to Mitsuba's test;
3. bsdfcheck's chi2 on ``--adapter reference`` (bsdfcheck's own sampler with the separable
   shadowing Mitsuba uses; its OpenCL fast path when ``reference_impl/opencl_backend.py`` and a
   device exist, numpy otherwise): time, verdict, ratio;
4. harness overhead on an external adapter: chi2 on the Mitsuba adapter and on the example C
   program over the process protocol *without* a fast path, split into the adapter's own
   sampling time and bsdfcheck's histogram, integration and statistics.

Every timing is warm: one small warm-up run per configuration first (Dr.Jit kernel compilation and
OpenCL program builds excluded), which is also how Mitsuba's own figures are usually quoted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bsdfcheck.adapters.loader import load_adapter  # noqa: E402
from bsdfcheck.adapters.mitsuba_adapter import import_mitsuba  # noqa: E402
from bsdfcheck.checks import REGISTRY, CheckContext  # noqa: E402
from bsdfcheck.results import IncidentDirection  # noqa: E402

MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}
GRID = (50, 100)  # (n_phi, n_z): Mitsuba's res=100 on its SphericalDomain gives 50 x 100
ALPHA = 0.01


def wi_of(theta: float, phi: float) -> IncidentDirection:
    """The incident direction in degrees."""
    return IncidentDirection(theta, phi)


def mitsuba_chi2(wi: np.ndarray, n: int, ires: int, seed: int = 0) -> dict:
    """Mitsuba's own ChiSquareTest on the roughconductor; returns time, p-value, verdict."""
    mi, dr = import_mitsuba()
    from mitsuba.python.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

    plugin = {"type": "roughconductor", "distribution": "ggx", "alpha_u": MATERIAL["alpha_u"],
              "alpha_v": MATERIAL["alpha_v"], "sample_visible": True, "material": "none"}
    sample_func, pdf_func = BSDFAdapter("roughconductor", plugin, wi=[float(x) for x in wi])
    t0 = time.perf_counter()
    test = ChiSquareTest(domain=SphericalDomain(), sample_func=sample_func, pdf_func=pdf_func, sample_dim=3,
                         sample_count=int(n), res=GRID[1], ires=ires, seed=seed)
    ok = bool(test.run(significance_level=ALPHA, quiet=True))
    dt = time.perf_counter() - t0
    p = float(np.ravel(test.p_value)[0]) if test.p_value is not None else None
    return {"time_s": dt, "p_value": p, "passed": ok, "cells": int(test.res.x * test.res.y)}


def bsdfcheck_chi2(adapter_spec: str, material: dict, wi: IncidentDirection, n: int, seed: int = 1,
                   options: dict | None = None, adapter=None) -> dict:
    """bsdfcheck's chi2 check through the harness API (no CLI start-up in the timing)."""
    adapter = adapter or load_adapter(adapter_spec, material)
    ctx = CheckContext(adapter=adapter, adapter_spec=adapter_spec, material=material, material_spec="", wi=wi,
                       samples=int(n), seed=seed, alpha=ALPHA,
                       options={"grid": GRID, "keep_histograms": False, **(options or {})})
    t0 = time.perf_counter()
    r = REGISTRY["chi2"].fn(ctx)
    dt = time.perf_counter() - t0
    d = r.details
    return {"time_s": dt, "p_value": r.p_value, "passed": r.passed, "reason": r.reason,
            "time_sampling_s": d.get("time_sampling_s"), "time_integration_s": d.get("time_integration_s"),
            "fast_path": d.get("fast_path"), "integration_evaluations": d.get("integration_evaluations")}


class TimedAdapter:
    """Wraps an adapter and accumulates the time spent inside its ``sample`` calls; ``fresh_outputs`` is the
    adapter's declaration (docs/adapters.md), which :func:`overhead` hides for its sequential run."""

    def __init__(self, inner):
        self.inner = inner
        self.sample_s = 0.0
        self.fresh_outputs = bool(getattr(inner, "fresh_outputs", False))

    def sample(self, wi, u):  # noqa: D102
        t0 = time.perf_counter()
        out = self.inner.sample(wi, u)
        self.sample_s += time.perf_counter() - t0
        return out

    def pdf(self, wi, wo):  # noqa: D102
        return self.inner.pdf(wi, wo)

    def eval(self, wi, wo):  # noqa: D102
        return self.inner.eval(wi, wo)


def overhead(spec: str, material: dict, wi: IncidentDirection, n: int, binning: str = "auto", repeat: int = 3) -> dict:
    """chi2 without a fast path: the whole check's time against the adapter's own sampling time (option
    ``binning`` of chi2: ``auto``, ``opencl`` or ``numpy``; benchmarks/bench_overhead.py has the breakdown).

    The adapter's own time is that of its ``sample`` calls in a check run one batch after the other
    (``fresh_outputs`` hidden: nothing runs beside the adapter); the timed check is the one users get,
    which for an adapter that declares ``fresh_outputs`` bins a batch while the adapter samples the next.
    ``overhead_ratio = (check time - own time) / own time``, the median over ``repeat`` pairs of runs (the
    machine's speed drifts between runs: one pair alone moved it by +-20 % here); the other figures are
    those of the median pair."""
    from bsdfcheck.adapters.protocol import CheckedAdapter

    base = load_adapter(spec, material)
    timed = TimedAdapter(base.inner)
    declared = timed.fresh_outputs
    adapter = CheckedAdapter(timed, spec)
    options = {"no_fast_path": True, "binning": binning}
    bsdfcheck_chi2(spec, material, wi, min(n, 10**5), options=options, adapter=adapter)  # warm-up
    pairs = []
    for _ in range(max(1, repeat)):
        timed.fresh_outputs, timed.sample_s = False, 0.0
        bsdfcheck_chi2(spec, material, wi, n, options=options, adapter=adapter)
        own = timed.sample_s
        timed.fresh_outputs, timed.sample_s = declared, 0.0
        r = bsdfcheck_chi2(spec, material, wi, n, options=options, adapter=adapter)
        pairs.append(((r["time_s"] - own) / own, own, timed.sample_s, r))
    ratio, own, in_check, r = sorted(pairs, key=lambda p: p[0])[len(pairs) // 2]
    stats = r["time_s"] - r["time_sampling_s"] - r["time_integration_s"]
    return {"adapter_sampling_s": own, "adapter_sampling_in_check_s": in_check, "overlapped": declared,
            "histogram_s": r["time_sampling_s"] - own, "integration_s": r["time_integration_s"],
            "statistics_s": stats, "total_s": r["time_s"], "passed": r["passed"], "overhead_ratio": ratio,
            "overhead_ratios": [p[0] for p in pairs]}


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-n", type=float, default=1e8, help="largest N (default 1e8)")
    ap.add_argument("--ires", default="8,32", help="Mitsuba ChiSquareTest ires values (default 8,32)")
    ap.add_argument("--wi-theta", default="0,45,60,80", help="incident theta list in degrees (default 0,45,60,80)")
    ap.add_argument("--wi-phi", type=float, default=30.0)
    ap.add_argument("--overhead-n", type=float, default=1e7, help="N of the overhead measurement (default 1e7)")
    ap.add_argument("--json", help="write the figures as JSON")
    a = ap.parse_args(argv)
    ns = [n for n in (10**6, 10**7, 10**8) if n <= a.max_n]
    ires_list = [int(x) for x in a.ires.split(",")]
    thetas = [float(t) for t in a.wi_theta.split(",")]
    wi = wi_of(thetas[0], a.wi_phi)
    mat_mi = {**MATERIAL, "convention": "mitsuba"}
    mat_ref = {**MATERIAL, "shadowing": "separable"}
    ref_adapter = load_adapter("reference", mat_ref)
    try:
        fast = ref_adapter.inner.fast_path
    except Exception:  # noqa: BLE001 - older reference adapters have no fast_path property
        fast = "numpy"
    print(f"# bsdfcheck vs Mitsuba 3 ChiSquareTest: roughconductor GGX 0.2/0.05 vndf, wi theta {a.wi_theta} deg, "
          f"phi {a.wi_phi:g} deg, grid {GRID[0]}x{GRID[1]}, alpha={ALPHA}, {os.cpu_count()} CPUs; "
          f"reference fast path: {fast}")
    # Warm-ups: Dr.Jit kernels, OpenCL programs.
    for ires in ires_list:
        mitsuba_chi2(wi.vector, 10**5, ires)
    bsdfcheck_chi2("mitsuba", mat_mi, wi, 10**5)
    bsdfcheck_chi2("reference", mat_ref, wi, 10**5, adapter=ref_adapter)

    rows = []
    head = f"{'theta':>5} {'N':>6} | " + " | ".join(f"mitsuba ires={i:<3} t/s   p      ok" for i in ires_list)
    head += " | bsdfcheck+mitsuba t/s  p      ok  ratio | bsdfcheck reference t/s ok  ratio"
    print(head)
    for theta in thetas:
        w = wi_of(theta, a.wi_phi)
        for n in ns:
            m = {i: mitsuba_chi2(w.vector, n, i) for i in ires_list}
            b = bsdfcheck_chi2("mitsuba", mat_mi, w, n)
            r = bsdfcheck_chi2("reference", mat_ref, w, n, adapter=ref_adapter)
            base = m[ires_list[0]]["time_s"]
            line = f"{theta:>5g} {n:>6.0e} | " + " | ".join(
                f"{m[i]['time_s']:7.3f} {m[i]['p_value']:8.2g} {'PASS' if m[i]['passed'] else 'FAIL'}"
                for i in ires_list)
            line += (f" | {b['time_s']:7.3f} {b['p_value']:8.2g} {'PASS' if b['passed'] else 'FAIL'} "
                     f"{b['time_s'] / base:5.2f}x | {r['time_s']:7.3f} {'PASS' if r['passed'] else 'FAIL'} "
                     f"{r['time_s'] / base:5.2f}x")
            print(line, flush=True)
            rows.append({"theta": theta, "n": n, "mitsuba": {str(i): v for i, v in m.items()},
                         "bsdfcheck_mitsuba": b, "bsdfcheck_reference": r})
    t_m = sum(row["mitsuba"][str(ires_list[0])]["time_s"] for row in rows)
    t_b = sum(row["bsdfcheck_mitsuba"]["time_s"] for row in rows)
    t_r = sum(row["bsdfcheck_reference"]["time_s"] for row in rows)
    verdicts = {
        f"mitsuba ires={i}": sum(row["mitsuba"][str(i)]["passed"] for row in rows) for i in ires_list
    }
    verdicts["bsdfcheck+mitsuba"] = sum(row["bsdfcheck_mitsuba"]["passed"] for row in rows)
    verdicts["bsdfcheck reference"] = sum(row["bsdfcheck_reference"]["passed"] for row in rows)
    print(f"totals: Mitsuba ires={ires_list[0]} {t_m:.2f} s, bsdfcheck+mitsuba {t_b:.2f} s ({t_b / t_m:.2f}x), "
          f"bsdfcheck reference {t_r:.2f} s ({t_r / t_m:.2f}x); passed (of {len(rows)} correct-BSDF runs): "
          + ", ".join(f"{k} {v}" for k, v in verdicts.items()))
    print(f"(ratio = bsdfcheck time / Mitsuba ChiSquareTest time at ires={ires_list[0]}; < 1 is faster)")

    print("\n# harness overhead on an external adapter (chi2 without a fast path, N="
          f"{a.overhead_n:.0e}): adapter sampling vs bsdfcheck's histogram, integration, statistics")
    over = {}
    specs = [("mitsuba", mat_mi)]
    with tempfile.TemporaryDirectory() as d:
        try:
            from bsdfcheck.adapters.examples.build import build_exec

            specs.append((f"exec:{build_exec(d)}", {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}))
        except Exception as exc:  # noqa: BLE001 - no compiler: skip that row, say so
            print(f"(example C program not built: {exc})")
        for spec, mat in specs:
            o = overhead(spec, mat, wi, int(a.overhead_n))
            over[spec.split(":")[0]] = o
            print(f"{spec.split('/')[-1]:>10}: adapter sampling {o['adapter_sampling_s']:.3f} s, histogram "
                  f"{o['histogram_s']:.3f} s, integration {o['integration_s']:.3f} s, statistics "
                  f"{o['statistics_s']:.3f} s; total {o['total_s']:.3f} s -> harness overhead "
                  f"{o['overhead_ratio']:.2f}x the adapter's own sampling time ({'PASS' if o['passed'] else 'FAIL'})",
                  flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "overhead": over, "reference_fast_path": fast}, indent=1,
                                           default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
