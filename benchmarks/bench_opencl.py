"""Throughput of the OpenCL histogram fast path against numpy sample + bincount.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_opencl.py [--max 1e8]``.
Prints samples per second for GGX, Beckmann, Blinn (NDF) and GGX VNDF, float32 and float64, at
1e6, 1e7 and 1e8 samples (kernel compilation excluded: one warm-up call first).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from harness.domain import sphere_domain
from reference_impl.bsdf import ConductorBSDF
from reference_impl.opencl_backend import OpenCLSampler, opencl_available
from reference_impl.params import parse_material

MATERIALS = {
    "ggx ndf 0.2/0.05": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    "beckmann ndf 0.2/0.05": {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05},
    "blinn ndf 10/100": {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
    "ggx vndf 0.2/0.05": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
}


def wi_vector(theta_deg: float = 45.0, phi_deg: float = 30.0) -> np.ndarray:
    """Unit incident direction from angles in degrees."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def bench_opencl(material: dict, precision: str, n: int, domain) -> float:
    """Samples per second of :meth:`OpenCLSampler.histogram` (after a warm-up)."""
    s = OpenCLSampler(parse_material(material), precision)
    s.histogram(wi_vector(), 1 << 16, 0, domain)
    t0 = time.perf_counter()
    counts = s.histogram(wi_vector(), n, 1, domain)
    dt = time.perf_counter() - t0
    assert int(counts.sum()) == n
    return n / dt


def bench_numpy(material: dict, n: int, domain) -> float:
    """Samples per second of numpy float64 sample + Domain.histogram (bincount)."""
    bsdf = ConductorBSDF(parse_material(material))
    rng = np.random.default_rng(0)
    wi = np.broadcast_to(wi_vector(), (n, 3))
    t0 = time.perf_counter()
    wo, pdf, weight = bsdf.sample(wi, rng.random((n, 2)))
    domain.histogram(wo, (pdf <= 0.0) | (weight <= 0.0))
    return n / (time.perf_counter() - t0)


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max", type=float, default=1e8, help="largest sample count (default 1e8)")
    args = ap.parse_args()
    if not opencl_available():
        print("no OpenCL device")
        return
    domain = sphere_domain(100, 50)
    sizes = [n for n in (10**6, 10**7, 10**8) if n <= args.max]
    print(f"{'material':24s} {'backend':16s} " + " ".join(f"{n:>12.0e}" for n in sizes) + "   (samples/s)")
    for name, mat in MATERIALS.items():
        for prec in ("float32", "float64"):
            rates = [bench_opencl(mat, prec, n, domain) for n in sizes]
            print(f"{name:24s} {'opencl ' + prec:16s} " + " ".join(f"{r:12.3e}" for r in rates), flush=True)
        print(f"{name:24s} {'numpy float64':16s} {bench_numpy(mat, 10**6, domain):12.3e}", flush=True)


if __name__ == "__main__":
    main()
