"""Figures of the OpenCL paths each printed next to its goal.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_kernels.py [--n-big 1e8]``;
:func:`figures` returns the same figures as a dict (for the side-by-side suite). Timings are wall
seconds, best of ``repeat``, on whatever OpenCL device :mod:`bsdfcheck.reference_impl.opencl_backend`
picks; on a shared machine state the load (printed first).

- program build: a cold build (empty pocl and binary caches) and a second process (cache hits), in subprocesses;
- the integrator's fixed cost at 1e6 and 1e8 (GGX 0.2/0.05 VNDF, wi 45/30, 50 x 100 grid): numpy
  pdf against the OpenCL region kernel (same evaluations, same bound);
- chi2 in-process at 1e6 and 1e8 (the harness API, as benchmarks/bench_mitsuba.py);
- kernel samples/s per model, sampling mode and precision, with the 1e9 time they imply;
- lobe-adapted grid: in-kernel histogram against kernel samples + numpy bins;
- external adapters: the harness's binning (``Domain.histogram``) per 1e7 samples;
- with ``--baseline-kernels DIR`` (a directory holding another version's ``sampler.cl`` and
  ``sampler_lanes.cl``, e.g. ``git archive HEAD~1 reference_impl/kernels | tar -x -C /tmp/old``):
  that version's kernel against this one's, interleaved in one process (before/after on a
  shared machine), samples/s per model, mode and precision and their ratio.
  ``--rows`` with it: the float64 calls with a ``wi`` per row (``eval``, ``pdf``, ``sample`` on 2^20 rows,
  what stability, reciprocity and weight call) instead, 25 alternating rounds, the median ratio of wall
  and of CPU time (:func:`rows_ab`).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WI = (45.0, 30.0)
GGX = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}
MODELS = {
    "ggx ndf": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    "ggx vndf": GGX,
    "beckmann ndf": {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05},
    "beckmann vndf": {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
    "blinn ndf": {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
}


def _best(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def build_times() -> dict:
    """Seconds to build one program in a fresh process: cold (empty cache) and warm (cache hit)."""
    code = ("import time; from bsdfcheck.reference_impl import opencl_backend as ob; ob._context(); "
            "t = time.perf_counter(); ob._program('ggx', 'vndf', 'float64'); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as d:
        # cold: empty pocl cache and binary cache (bsdfcheck.reference_impl.program_cache); warm: both hit
        env = {**os.environ, "POCL_CACHE_DIR": d, "BSDFCHECK_KERNEL_CACHE_DIR": os.path.join(d, "binaries"),
               "PYTHONPATH": str(ROOT)}
        run = [sys.executable, "-c", code]
        cold = float(subprocess.run(run, env=env, capture_output=True, text=True, check=True).stdout)
        warm = float(subprocess.run(run, env=env, capture_output=True, text=True, check=True).stdout)
    return {"build_cold_s": cold, "build_warm_s": warm}


def integration_times(repeat: int = 3) -> dict:
    """The integrator at 1e6 and 1e8: numpy pdf against the OpenCL region kernel."""
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.integration import integrate_cells
    from bsdfcheck.reference_impl.bsdf import ConductorBSDF
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler
    from bsdfcheck.reference_impl.params import parse_material
    from bsdfcheck.results import IncidentDirection

    mat = parse_material(GGX)
    bsdf, cl = ConductorBSDF(mat), OpenCLSampler(mat)
    wi = IncidentDirection(*WI).vector
    dom = sphere_domain(50, 100)

    def pdf(wo):
        return bsdf.pdf(np.broadcast_to(wi, wo.shape).copy(), wo)

    def region(r, o):
        return cl.integrate_regions(wi, r, o)

    region(dom.integration_regions()[0][:10], 4)  # program build / cache load
    out = {}
    for n in (10**6, 10**8):
        out[f"integration_numpy_{n:.0e}_s"] = _best(lambda n=n: integrate_cells(pdf, dom, n), repeat)
        out[f"integration_opencl_{n:.0e}_s"] = _best(lambda n=n: integrate_cells(pdf, dom, n, region_fn=region),
                                                     repeat)
    return out


def chi2_times(n_big: int, repeat: int = 3) -> dict:
    """chi2 in-process (harness API) at 1e6 and ``n_big``."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks import REGISTRY, CheckContext
    from bsdfcheck.results import IncidentDirection

    mat = {**GGX, "shadowing": "separable"}
    ad = load_adapter("reference", mat)

    def run(n):
        ctx = CheckContext(adapter=ad, adapter_spec="reference", material=mat, material_spec="",
                           wi=IncidentDirection(*WI), samples=int(n), seed=1, alpha=0.01,
                           options={"grid": (50, 100), "keep_histograms": False})
        return REGISTRY["chi2"].fn(ctx)

    run(10**5)
    return {f"chi2_inprocess_{n:.0e}_s": _best(lambda n=n: run(n), repeat) for n in (10**6, int(n_big))}


def kernel_rates(n: int, repeat: int = 2) -> dict:
    """Kernel samples/s (histogram fast path, 100 x 50 grid) and the implied 1e9 time."""
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler
    from bsdfcheck.results import IncidentDirection

    wi = IncidentDirection(*WI).vector
    dom = sphere_domain()
    out = {}
    for name, m in MODELS.items():
        for prec in ("float32", "float64"):
            s = OpenCLSampler(m, precision=prec)
            s.histogram(wi, 1000, 1, dom)
            m_n = n if "beckmann vndf" not in name else max(n // 20, 10**5)
            out[f"{name} {prec} samples_per_s"] = m_n / _best(lambda s=s, m_n=m_n: s.histogram(wi, m_n, 1, dom), repeat)
    return out


def sampler_from(path: Path, material: dict, precision: str):
    """An ``OpenCLSampler`` whose program is built from the kernel source at ``path`` (its ``#include`` resolves
    next to it) instead of this tree's; the process's program cache is cleared before and after, so neither
    source's program is reused for the other."""
    from bsdfcheck.reference_impl import opencl_backend as ob

    own = ob._kernel_source
    ob._kernel_source = lambda p=None: own(path if p is None else p)
    ob._programs.clear()
    try:
        return ob.OpenCLSampler(material, precision=precision)
    finally:
        ob._kernel_source = own
        ob._programs.clear()


def kernel_ab(n: int, baseline: Path, repeat: int = 3) -> dict:
    """Samples/s of the histogram path with the kernel source in ``baseline`` against this tree's,
    the two runs alternating (best of ``repeat`` each), and the ratio new / baseline."""
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.reference_impl import opencl_backend as ob
    from bsdfcheck.results import IncidentDirection

    wi = IncidentDirection(*WI).vector
    dom = sphere_domain(50, 100)
    out = {}
    for name, m in MODELS.items():
        for prec in ("float64", "float32"):
            samplers = {}
            for tag, path in (("baseline", baseline / "sampler.cl"), ("new", ob.KERNEL_PATH)):
                samplers[tag] = sampler_from(path, m, prec)
                # a baseline older than the Beckmann VNDF x-slope table has no table argument (ST) in its
                # bin kernels; the new sampler builds its table in the first (warm-up) call
                has_table = "__global const REAL *ST" in path.read_text()
                samplers[tag]._slope_arg = tag == "new" or has_table
                samplers[tag].histogram(wi, 1000, 1, dom)
            m_n = n if "beckmann vndf" not in name else max(n // (20 if prec == "float64" else 4), 10**5)
            best = {tag: float("inf") for tag in samplers}
            for _ in range(repeat):
                for tag, s in samplers.items():
                    t0 = time.perf_counter()
                    s.histogram(wi, m_n, 1, dom)
                    best[tag] = min(best[tag], time.perf_counter() - t0)
            for tag in samplers:
                out[f"{name} {prec} {tag} samples_per_s"] = m_n / best[tag]
            out[f"{name} {prec} new/baseline"] = best["baseline"] / best["new"]
    return out


def rows_ab(n: int, baseline: Path, rounds: int = 25) -> dict:
    """The protocol calls with a ``wi`` per row (``eval``, ``pdf``, ``sample``: the float64 kernels stability,
    reciprocity and weight run on the reference) with the kernel source in ``baseline`` against this tree's, on
    ``n`` random rows (cos theta in [0.01, 1]) of each model and mode: the two alternating for ``rounds`` rounds,
    the median of the per-round ratios baseline / new of wall time (above 1: this tree is faster) and of the
    process's CPU time (pocl's threads included), which a shared machine's drift disturbs less."""
    import statistics

    from bsdfcheck.checks.common import spherical
    from bsdfcheck.reference_impl import opencl_backend as ob

    rng = np.random.default_rng(1)
    wi, wo = (spherical(rng.uniform(0.01, 1.0, n), rng.uniform(0.0, 2.0 * np.pi, n)) for _ in range(2))
    u = rng.random((n, 2))
    out = {}
    for name, m in MODELS.items():
        samplers = {tag: sampler_from(path, m, "float64")
                    for tag, path in (("baseline", baseline / "sampler.cl"), ("new", ob.KERNEL_PATH))}
        for call in ("eval", "pdf", "sample"):
            args = (wi, u) if call == "sample" else (wi, wo)
            fns = {tag: getattr(s, call) for tag, s in samplers.items()}
            for fn in fns.values():
                fn(*args)  # warm-up: the program's first launch
            wall: dict[str, list[float]] = {tag: [] for tag in fns}
            cpu: dict[str, list[float]] = {tag: [] for tag in fns}
            for _ in range(rounds):
                for tag, fn in fns.items():
                    t0, c0 = time.perf_counter(), time.process_time()
                    fn(*args)
                    wall[tag].append(time.perf_counter() - t0)
                    cpu[tag].append(time.process_time() - c0)
            out[f"{name} {call} new ms"] = 1e3 * min(wall["new"])
            for kind, times in (("wall", wall), ("cpu", cpu)):
                out[f"{name} {call} baseline/new {kind}"] = statistics.median(
                    b / a for a, b in zip(times["new"], times["baseline"], strict=True))
    return out


def lobe_rates(n: int, repeat: int = 2) -> dict:
    """Lobe-adapted grid (GGX 0.01): in-kernel histogram against kernel samples + numpy bins."""
    from bsdfcheck.adapters.reference import numpy_histogram
    from bsdfcheck.lobe_domain import lobe_domain
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler
    from bsdfcheck.results import IncidentDirection

    wi = IncidentDirection(*WI).vector
    dom = lobe_domain(wi, 0.01, 0.01)
    s = OpenCLSampler({"model": "ggx", "alpha_u": 0.01, "alpha_v": 0.01})
    s.histogram(wi, 1000, 1, dom)
    k = n / _best(lambda: s.histogram(wi, n, 1, dom), repeat)
    m = min(n, 10**6)
    b = m / _best(lambda: numpy_histogram(s, wi, m, 1, dom), repeat)
    return {"lobe_kernel_samples_per_s": k, "lobe_sample+numpy_bins_samples_per_s": b}


def binning_cost(n: int = 10**7) -> dict:
    """Seconds of ``Domain.histogram`` (the external-adapter path) per ``n`` samples, 1e6 chunks."""
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.reference_impl.bsdf import ConductorBSDF
    from bsdfcheck.reference_impl.params import parse_material
    from bsdfcheck.results import IncidentDirection

    bsdf = ConductorBSDF(parse_material(GGX))
    m = 10**6
    wi = np.tile(IncidentDirection(*WI).vector, (m, 1))
    u = np.random.default_rng(1).random((m, 2))
    t0 = time.perf_counter()
    wo, pdf, _ = bsdf.sample(wi, u)
    t_sample = time.perf_counter() - t0
    dom = sphere_domain()
    t_bin = _best(lambda: dom.histogram(wo, pdf <= 0.0), 3)
    return {"binning_per_1e7_s": t_bin * n / m, "numpy_oracle_sampling_per_1e7_s": t_sample * n / m}


GOALS = {
    "build_warm_s": "a second process does not recompile (cold build for comparison)",
    "chi2_inprocess_1e+08_s": "<= 0.3 x Mitsuba ChiSquareTest in-process at 1e8 (~1.0 s there: <= 0.3 s)",
    "chi2_inprocess_1e+06_s": "whole process <= Mitsuba's (~0.30 s): the rest is start-up",
    "beckmann vndf float32 samples_per_s": ">= 1e8 samples/s",
    "1e9": "<= 10 s for every model and sampling mode",
    "lobe_kernel_samples_per_s": "lobe grids keep the in-kernel histogram (was ~20x slower)",
    "binning_per_1e7_s": "<= 10% of the adapter's own sampling time at 1e7",
}


def figures(n_big: float = 1e8, n_rate: float = 1e7, repeat: int = 3) -> dict:
    """All figures as a dict (keys as printed by :func:`main`)."""
    out = {"load": os.getloadavg(), "cpus": os.cpu_count()}
    out.update(build_times())
    out.update(integration_times(repeat))
    out.update(chi2_times(int(n_big), repeat))
    out.update(kernel_rates(int(n_rate), max(1, repeat - 1)))
    out.update(lobe_rates(int(n_rate), max(1, repeat - 1)))
    out.update(binning_cost())
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the figures next to the goals."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n-big", type=float, default=1e8)
    ap.add_argument("--n-rate", type=float, default=1e7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-kernels", type=Path, help="only compare this kernel source directory with the tree's")
    ap.add_argument("--rows", action="store_true",
                    help="with --baseline-kernels: the per-row eval/pdf/sample calls (2^20 rows), not the histogram")
    a = ap.parse_args(argv)
    if a.baseline_kernels is not None:
        print(f"# load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        ab = rows_ab(1 << 20, a.baseline_kernels) if a.rows else kernel_ab(int(a.n_rate), a.baseline_kernels, a.repeat)
        for k, v in ab.items():
            print(f"{k:48s} {v:12.4g}")
        print(f"# load average {os.getloadavg()[0]:.2f} after")
        return 0
    f = figures(a.n_big, a.n_rate, a.repeat)
    print(f"# load average {f['load'][0]:.2f} on {f['cpus']} CPUs")
    for k, v in f.items():
        if k in ("load", "cpus"):
            continue
        extra = ""
        if k.endswith("samples_per_s") and "lobe" not in k:
            extra = f"  (1e9 in {1e9 / v:.1f} s; goal {GOALS['1e9']})"
        goal = GOALS.get(k, "")
        print(f"{k:42s} {v:12.4g}  {goal}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
