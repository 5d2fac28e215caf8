"""Throughput of the OpenCL histogram fast path, and the end-to-end chi2 check that uses it.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_opencl.py [--max 1e8]``.
Prints samples per second of :meth:`OpenCLSampler.histogram` (100 x 50 sphere domain, wi at
theta 45, phi 30 deg) for GGX, Beckmann and Blinn NDF and GGX and Beckmann VNDF sampling, float32
and float64, at 1e6, 1e7 and 1e8 samples (best of ``--repeat`` runs; kernel compilation excluded by
a warm-up call; ``--cpu``: per CPU second / cores, steadier on a shared machine), numpy float64
sample + bincount for comparison (wall), and the wall time of the chi2 check through the CLI
path (``REGISTRY['chi2']``) with its sampling and integration times.
Materials in ``SLOW`` (none now) stop at ``--max-slow`` samples.
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import numpy as np

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.domain import sphere_domain
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler, opencl_available
from bsdfcheck.reference_impl.params import parse_material
from bsdfcheck.results import IncidentDirection

MATERIALS = {
    "ggx ndf 0.2/0.05": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    "beckmann ndf 0.2/0.05": {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05},
    "blinn ndf 10/100": {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
    "ggx vndf 0.2/0.05": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
    "beckmann vndf 0.2/0.05": {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
}
#: Materials capped at ``--max-slow`` samples: none since the Beckmann VNDF slopes come from a table
#: (docs/math.md 8; it solved by Newton per sample at ~4e6/s in float64 before).
SLOW: set[str] = set()
WI = IncidentDirection(45.0, 30.0)


def _cpu_seconds() -> float:
    """User + system CPU time of this process, all threads (pocl's worker threads included)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bench_opencl(material: dict, precision: str, n: int, domain, repeat: int, cpu: bool = False) -> float:
    """Samples per second of :meth:`OpenCLSampler.histogram` (best of ``repeat``, after a warm-up).

    With ``cpu``, per second of this process's CPU time divided by the core count: what an idle
    machine would give, a steadier figure than wall time where other jobs share the cores.
    """
    s = OpenCLSampler(parse_material(material), precision)
    s.histogram(WI.vector, 1 << 16, 0, domain)
    best = float("inf")
    for k in range(repeat):
        t0, c0 = time.perf_counter(), _cpu_seconds()
        counts = s.histogram(WI.vector, n, 1 + k, domain)
        dt = (_cpu_seconds() - c0) / (os.cpu_count() or 1) if cpu else time.perf_counter() - t0
        best = min(best, dt)
        assert int(counts.sum()) == n
    return n / best


def bench_numpy(material: dict, n: int, domain) -> float:
    """Samples per second of numpy float64 sample + Domain.histogram (bincount)."""
    bsdf = ConductorBSDF(parse_material(material))
    rng = np.random.default_rng(0)
    wi = np.broadcast_to(WI.vector, (n, 3))
    t0 = time.perf_counter()
    wo, pdf, weight = bsdf.sample(wi, rng.random((n, 2)))
    domain.histogram(wo, (pdf <= 0.0) | (weight <= 0.0))
    return n / (time.perf_counter() - t0)


def bench_chi2(material: dict, n: int) -> tuple[float, dict, bool]:
    """Wall seconds, details and verdict of the chi2 check (reference adapter, default options)."""
    adapter = load_adapter("reference", material)
    ctx = CheckContext(adapter, "reference", material, "", WI, n, 1, 0.01, {})
    t0 = time.perf_counter()
    result = REGISTRY["chi2"].fn(ctx)
    return time.perf_counter() - t0, result.details, result.passed


def main() -> None:
    """Print the tables."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max", type=float, default=1e8, help="largest sample count (default 1e8)")
    ap.add_argument("--max-slow", type=float, default=1e7, help="largest count for Beckmann VNDF (default 1e7)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure, best kept (default 3)")
    ap.add_argument("--no-chi2", action="store_true", help="skip the end-to-end chi2 timings")
    ap.add_argument("--cpu", action="store_true", help="OpenCL rates per CPU second / cores, not per wall second")
    args = ap.parse_args()
    if not opencl_available():
        print("no OpenCL device")
        return
    domain = sphere_domain(100, 50)
    sizes = [n for n in (10**6, 10**7, 10**8) if n <= args.max]
    unit = "samples per CPU second / cores" if args.cpu else "samples/s"
    print(f"{'material':24s} {'backend':16s} " + " ".join(f"{n:>10.0e}" for n in sizes) + f"   ({unit})")
    for name, mat in MATERIALS.items():
        cap = args.max_slow if name in SLOW else args.max
        for prec in ("float32", "float64"):
            rates = [
                f"{bench_opencl(mat, prec, n, domain, args.repeat, args.cpu):10.3e}" if n <= cap else f"{'-':>10s}"
                for n in sizes
            ]
            print(f"{name:24s} {'opencl ' + prec:16s} " + " ".join(rates), flush=True)
        print(f"{name:24s} {'numpy float64':16s} {bench_numpy(mat, 10**6, domain):10.3e}", flush=True)
    if args.no_chi2:
        return
    material = dict(MATERIALS["ggx ndf 0.2/0.05"], backend="opencl")
    bench_chi2(material, 10**5)  # warm-up: kernel compilation
    print(f"\nchi2 check, reference adapter, {material}, wi {WI.theta_deg:g}/{WI.phi_deg:g} deg")
    print(f"{'samples':>10s} {'total s':>9s} {'sampling s':>11s} {'integration s':>14s} {'passed':>7s}")
    for n in sizes:
        total, d, passed = bench_chi2(material, n)
        ts, ti = d["time_sampling_s"], d["time_integration_s"]
        print(f"{n:10.0e} {total:9.3f} {ts:11.3f} {ti:14.3f} {passed!s:>7s}", flush=True)


if __name__ == "__main__":
    main()
