"""External adapters: the harness's binning cost next to the adapter's own sampling time.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_overhead.py [--n 1e7]``;
:func:`figures` returns the same figures as a dict (for the side-by-side suite). Goal: harness
overhead <= 10% of the adapter's own time at 1e7 samples.

The adapter is Mitsuba 3's ``roughconductor`` (GGX 0.2/0.05, the legacy ``ggx`` material through
``--adapter mitsuba``), sampled in batches of 1e6 as the chi2 check does when it bins an adapter's
samples itself (harness/checks/chi2.py). Figures, seconds per ``n`` samples (median of
``repeat``), the load average printed first (timings on a shared machine are noisy):

- ``adapter_sample_s``: the adapter's ``sample`` calls (through the protocol's CheckedAdapter);
- ``binning_s``: ``Domain.histogram`` of those directions (the blocked in-place path);
- ``binning_plain_s``: the same counts by the plain one-pass expressions (the path before);
- ``binning_fraction``: binning_s / adapter_sample_s (goal <= 0.10).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

WI = (45.0, 30.0)
MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
GOAL = 0.10


def _median_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def _plain_histogram(dom, wo: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """The one-pass binning of a uniform sphere grid as written before (for the before/after figure)."""
    from bsdfcheck.reference_impl.geometry import TWO_PI

    with np.errstate(invalid="ignore"):
        z = np.clip(wo[:, 2], -1.0, 1.0)
        phi = np.arctan2(wo[:, 1], wo[:, 0])
        phi = np.where(phi < 0.0, phi + TWO_PI, phi)
        ip = (phi * (dom.n_phi / TWO_PI)).astype(np.int64)
        iz = ((z + 1.0) * (0.5 * dom.n_z)).astype(np.int64)
        idx = np.clip(iz, 0, dom.n_z - 1) * dom.n_phi + np.clip(ip, 0, dom.n_phi - 1)
    idx[failed] = dom.n_cells
    return np.bincount(idx, minlength=dom.n_cells + 1).astype(np.int64)


def figures(n: float = 1e7, batch: int = 10**6, repeat: int = 3, adapter: str = "mitsuba") -> dict:
    """Figures as a dict (keys as printed by :func:`main`); ``n`` samples in batches of ``batch``."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.results import IncidentDirection

    ad = load_adapter(adapter, MATERIAL)
    wi = np.tile(IncidentDirection(*WI).vector, (batch, 1))
    u = np.random.default_rng(1).random((batch, int(getattr(ad, "sample_dimension", 2))))
    ad.sample(wi[:1000], u[:1000])  # JIT / first-call costs out of the timing
    out = ad.sample(wi, u)
    wo, pdf, weight = np.asarray(out[0]), np.asarray(out[1]), np.asarray(out[2])
    failed = (pdf <= 0.0) | np.all(np.reshape(weight, (batch, -1)) <= 0.0, axis=1)
    dom = sphere_domain()
    if not np.array_equal(dom.histogram(wo, failed), _plain_histogram(dom, wo, failed)):
        raise AssertionError("the blocked binning differs from the plain one")
    scale = float(n) / batch
    t_sample = _median_time(lambda: ad.sample(wi, u), repeat) * scale
    t_bin = _median_time(lambda: dom.histogram(wo, failed), repeat) * scale
    t_plain = _median_time(lambda: _plain_histogram(dom, wo, failed), repeat) * scale
    return {
        "load": os.getloadavg(), "cpus": os.cpu_count(), "n": float(n), "adapter": adapter,
        "adapter_sample_s": t_sample, "binning_s": t_bin, "binning_plain_s": t_plain,
        "binning_fraction": t_bin / t_sample, "binning_plain_fraction": t_plain / t_sample,
    }


def main(argv: list[str] | None = None) -> int:
    """Print the figures next to the goal."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=1e7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--adapter", default="mitsuba")
    a = ap.parse_args(argv)
    f = figures(a.n, repeat=a.repeat, adapter=a.adapter)
    print(f"# load average {f['load'][0]:.2f} on {f['cpus']} CPUs; {f['adapter']} adapter, {f['n']:.0e} samples")
    for k in ("adapter_sample_s", "binning_s", "binning_plain_s"):
        print(f"{k:24s} {f[k]:8.3f} s")
    print(f"{'binning_fraction':24s} {f['binning_fraction']:8.3f}    goal <= {GOAL} (plain path: "
          f"{f['binning_plain_fraction']:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
