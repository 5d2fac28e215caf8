"""External adapters: the harness's overhead next to the adapter's own time, before and after, in one run.

Run from the repository root: ``PYTHONPATH=. python benchmarks/bench_overhead.py [--n 1e7] [--repeat 3]``;
:func:`figures` returns the same figures as a dict (for the side-by-side suite). Goal:
harness overhead <= 10 % of the adapter's own time at 1e7 samples.

The adapter is Mitsuba 3's ``roughconductor`` (GGX 0.2/0.05, the legacy ``ggx`` material through
``--adapter mitsuba``), or any other with ``--adapter SPEC`` (the C example:
``--adapter lib:DIR/libggx_example.so`` after ``python -m bsdfcheck.adapters.examples.build DIR``; an
adapter without a ``histogram`` has no ``mitsuba`` row). chi2's sample-and-bin step
(harness/checks/chi2.py ``sample_histogram``, ``chunk`` samples per ``sample`` call) runs on two
grids, the default 100 x 50 sphere grid and a lobe-adapted grid (non-uniform edges), along these paths:

- ``before``: the loop as it was before bsdfcheck.binning (``iter_samples``, numpy validation,
  ``Domain.histogram`` in numpy, one batch after the other);
- ``numpy``: the generic path now (used by ``lib:`` / ``exec:`` / Python adapters and by Mitsuba with
  ``no_fast_path``), option ``binning=numpy``;
- ``opencl``: the same with ``binning=opencl`` (bsdfcheck.binning's kernel: one pass, exact);
- ``mitsuba``: the adapter's own ``histogram`` fast path (Mitsuba samples with its PCG32 and bins in
  Dr.Jit on the sphere grid; lobe grids: ``sample`` batches binned by ``Domain.histogram``, the
  kernel once loaded).

Per path (median of ``repeat``): ``alone_s``, the adapter's own time: its ``sample`` calls in the step
run one batch after the other, with nothing beside them (on the fast path its ``histogram`` call less
the harness's ``Domain.histogram`` inside it); ``adapter_s``, the same calls in the timed run;
``loop_s = wall_s - alone_s``, what the harness adds (random numbers, ``wi``, CheckedAdapter,
validation, binning, less what runs beside the adapter); ``fraction = loop_s / alone_s`` (the goal).
The two adapter times differ for an adapter that declares ``fresh_outputs`` (docs/adapters.md): its
step bins a batch while the adapter samples the next, which takes cores from a multi-threaded
adapter (Dr.Jit's LLVM backend) and lengthens its calls; ``alone_s`` comes from the same step with the
declaration hidden, run right before. The load average is printed first: timings on a shared
machine are noisy. ``check_fraction`` is the same for a whole chi2 check (one run at ``n``
per grid and path, ``before`` excluded): the integration and the statistics added to the harness's
time (``check_rest_s``), the adapter's ``pdf`` calls of the integration to its own (``check_pdf_s``).
``kernel_start_s`` is the one-time cost of the kernel in a fresh process (import pyopencl, context,
cached build, first launch), which option ``binning=auto`` weighs (bsdfcheck.binning.KERNEL_MIN_SAMPLES).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np

WI = (45.0, 30.0)
MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
GOAL = 0.10
PATHS = ("before", "numpy", "opencl", "mitsuba")

START_SCRIPT = """
import time
t0 = time.perf_counter()
import numpy as np
from bsdfcheck.binning import Binner
from bsdfcheck.domain import sphere_domain
b = Binner(sphere_domain(), use_kernel=True)
v = np.zeros((4096, 3)); v[:, 2] = 1.0
b.add(v, np.ones(4096), np.ones(4096))
b.result()
print(time.perf_counter() - t0, b.backend)
"""


def _before_sample_histogram(ctx, domain, chunk: int) -> tuple[np.ndarray, dict[str, int]]:
    """chi2's generic sample-and-bin loop as it was before bsdfcheck.binning (for the before/after figure)."""
    from bsdfcheck.checks.common import iter_samples, zero_weight

    counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
    issues = {"non_finite_pdf": 0, "negative_pdf": 0, "non_unit_wo": 0, "non_finite_wo": 0}
    for _wi, _u, wo, pdf, weight in iter_samples(ctx, ctx.samples, chunk=chunk):
        bad_pdf = ~np.isfinite(pdf)
        issues["non_finite_pdf"] += int(np.count_nonzero(bad_pdf))
        issues["negative_pdf"] += int(np.count_nonzero(pdf < 0.0))
        failed = bad_pdf | (pdf <= 0.0) | zero_weight(weight)
        with np.errstate(invalid="ignore", over="ignore"):
            norm2 = np.einsum("ij,ij->i", wo, wo)
        finite_wo = np.isfinite(norm2)
        issues["non_finite_wo"] += int(np.count_nonzero(~finite_wo & ~failed))
        off = ~failed & finite_wo & (np.abs(np.sqrt(norm2) - 1.0) > 1e-5)
        issues["non_unit_wo"] += int(np.count_nonzero(off))
        failed |= ~finite_wo
        counts += domain.numpy_histogram(wo, failed)
    return counts, {k: v for k, v in issues.items() if v}


class _Timers:
    """Wall time spent in the adapter's ``sample`` / ``histogram`` and in the harness's ``Domain.histogram``."""

    def __init__(self, inner: Any, domain: Any):
        self.inner, self.domain = inner, domain
        self.sample_s = self.histogram_s = self.domain_s = 0.0
        self._sample, self._histogram = inner.sample, getattr(inner, "histogram", None)
        self._dom_histogram = domain.histogram

    def __enter__(self):
        def timed(store: str, fn):
            def call(*a, **k):
                t0 = time.perf_counter()
                try:
                    return fn(*a, **k)
                finally:
                    setattr(self, store, getattr(self, store) + time.perf_counter() - t0)
            return call

        self.inner.sample = timed("sample_s", self._sample)
        if self._histogram is not None:
            self.inner.histogram = timed("histogram_s", self._histogram)
        self.domain.histogram = timed("domain_s", self._dom_histogram)
        return self

    def __exit__(self, *exc):
        for obj, name in ((self.inner, "sample"), (self.inner, "histogram"), (self.domain, "histogram")):
            obj.__dict__.pop(name, None)

    def adapter_s(self, fast: bool) -> float:
        """The adapter's own time: its sample calls, or on the fast path its histogram call less the harness's bins."""
        return self.histogram_s - self.domain_s if fast else self.sample_s


def _context(ad, n: int, path: str):
    from bsdfcheck.checks.base import CheckContext
    from bsdfcheck.results import IncidentDirection

    options: dict[str, Any] = {"no_fast_path": path != "mitsuba"}
    if path in ("numpy", "opencl"):
        options["binning"] = path
    return CheckContext(ad, "mitsuba", MATERIAL, "", IncidentDirection(*WI), int(n), 1, 0.01, options)


def _run_loop(ad, domain, n: int, path: str, chunk: int) -> tuple[float, float, np.ndarray]:
    """One sample-and-bin step: (wall s, adapter's own s, counts)."""
    from bsdfcheck.checks.chi2 import sample_histogram

    ctx = _context(ad, n, path)
    with _Timers(ad.inner, domain) as t:
        t0 = time.perf_counter()
        if path == "before":
            counts, _ = _before_sample_histogram(ctx, domain, chunk)
        else:
            counts, _ = sample_histogram(ctx, domain, chunk=chunk)
        wall = time.perf_counter() - t0
    return wall, t.adapter_s(path == "mitsuba"), counts


def _check_rest(ad, domain, n: int, path: str) -> tuple[float, float]:
    """A whole chi2 check outside its sample-and-bin step (integration, statistics): (harness s, adapter s),
    the adapter's share being its ``pdf`` calls of the integration."""
    from bsdfcheck.checks import chi2

    ctx = _context(ad, n, path)
    saved, saved_pdf = chi2.select_domain, ad.inner.pdf
    spent = [0.0]

    def pdf(*a):
        t0 = time.perf_counter()
        try:
            return saved_pdf(*a)
        finally:
            spent[0] += time.perf_counter() - t0

    chi2.select_domain = lambda _ctx: domain
    ad.inner.pdf = pdf
    try:
        r = chi2.run_chi2(ctx)
    finally:
        chi2.select_domain = saved
        del ad.inner.__dict__["pdf"]
    return float(r.runtime_s - r.details["time_sampling_s"]) - spent[0], spent[0]


def _sequential(ad, fn):
    """``fn()`` with the adapter's ``fresh_outputs`` declaration hidden: chi2's loop one batch after the other."""
    inner = ad.inner
    had = "fresh_outputs" in vars(inner)
    saved = vars(inner).get("fresh_outputs")
    inner.fresh_outputs = False
    try:
        return fn()
    finally:
        if had:
            inner.fresh_outputs = saved
        else:
            del inner.fresh_outputs


def kernel_start_s() -> tuple[float, str]:
    """The kernel's one-time cost in a fresh process (seconds, backend)."""
    out = subprocess.run([sys.executable, "-c", START_SCRIPT], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.environ.get("PYTHONPATH", ".")})
    t, backend = out.stdout.split()
    return float(t), backend


def figures(n: float = 1e7, repeat: int = 3, chunk: int | None = None, adapter: str = "mitsuba") -> dict:
    """Figures as a dict (keys as printed by :func:`main`)."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks.common import CHUNK
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.lobe_domain import lobe_domain
    from bsdfcheck.results import IncidentDirection

    chunk = CHUNK if chunk is None else int(chunk)
    n = int(n)
    ad = load_adapter(adapter, MATERIAL)
    grids = {"sphere": sphere_domain(), "lobe": lobe_domain(IncidentDirection(*WI).vector, 0.05, 0.2)}
    start, start_backend = kernel_start_s()
    out: dict[str, Any] = {"load": os.getloadavg(), "cpus": os.cpu_count(), "n": float(n), "adapter": adapter,
                           "chunk": chunk, "kernel_start_s": start, "kernel_backend": start_backend, "paths": {}}
    # The adapter's own histogram path only where it has one (Mitsuba; a lib: or exec: adapter has none).
    paths = PATHS if callable(getattr(ad.inner, "histogram", None)) else tuple(p for p in PATHS if p != "mitsuba")
    for grid, dom in grids.items():
        counts = {}
        for path in paths:  # warm-up: Dr.Jit kernels, the OpenCL program, first-call costs
            counts[path] = _run_loop(ad, dom, 1 << 16, path, chunk)[2]
        if not all(np.array_equal(counts["before"], counts[p]) for p in ("numpy", "opencl")):
            raise AssertionError(f"{grid}: the binning paths disagree")
        overlapped = ad.fresh_outputs
        for path in paths:
            # The adapter's own time: its sample calls in the step run one batch after the other, with nothing
            # beside them (run right before each overlapped run, as the machine's speed drifts). An overlapped
            # step bins while the adapter samples, which slows a multi-threaded adapter's calls: their in-loop
            # time would hide that. The fast path: its own histogram call.
            walls, owns, bases = [], [], []
            for _ in range(repeat):
                alone = None
                if overlapped and path in ("numpy", "opencl"):
                    alone = _sequential(ad, lambda path=path, dom=dom: _run_loop(ad, dom, n, path, chunk))[1]
                wall, own, _counts = _run_loop(ad, dom, n, path, chunk)
                walls.append(wall)
                owns.append(own)
                bases.append(own if alone is None else alone)
            rest, rest_own = _check_rest(ad, dom, n, path) if path != "before" else (float("nan"), 0.0)
            base = statistics.median(bases)
            loop = statistics.median([w - b for w, b in zip(walls, bases, strict=True)])
            out["paths"][(grid, path)] = {
                "wall_s": statistics.median(walls), "adapter_s": statistics.median(owns), "alone_s": base,
                "loop_s": loop, "fraction": statistics.median([(w - b) / b for w, b in zip(walls, bases, strict=True)]),
                "check_rest_s": rest, "check_pdf_s": rest_own, "check_fraction": (loop + rest) / (base + rest_own),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    """Print the figures next to the goal."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=1e7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=None, help="samples per sample() call (default: chi2's CHUNK)")
    ap.add_argument("--adapter", default="mitsuba")
    a = ap.parse_args(argv)
    f = figures(a.n, repeat=a.repeat, chunk=a.chunk, adapter=a.adapter)
    print(f"# load average {f['load'][0]:.2f} on {f['cpus']} CPUs; {f['adapter']} adapter, {f['n']:.0e} samples in "
          f"sample() calls of {f['chunk']}; median of {a.repeat}")
    print(f"# kernel start (fresh process: pyopencl, context, cached build, first launch): "
          f"{f['kernel_start_s']:.2f} s ({f['kernel_backend']})")
    print(f"{'grid':7s} {'path':8s} {'alone s':>8s} {'in loop s':>10s} {'wall s':>7s} {'harness s':>10s} "
          f"{'overhead':>9s} {'goal':>7s} {'met':>4s} {'+ check s':>10s} {'+ pdf s':>8s} {'whole check':>12s}")
    for (grid, path), r in f["paths"].items():
        rest = "" if np.isnan(r["check_rest_s"]) else \
            f"{r['check_rest_s']:10.3f} {r['check_pdf_s']:8.3f} {100 * r['check_fraction']:11.1f}%"
        print(f"{grid:7s} {path:8s} {r['alone_s']:8.3f} {r['adapter_s']:10.3f} {r['wall_s']:7.3f} {r['loop_s']:10.3f} "
              f"{100 * r['fraction']:8.1f}% {'<= 10%':>7s} {'yes' if r['fraction'] <= GOAL else 'no':>4s} {rest}")
    print("# overhead = (wall of chi2's sample-and-bin step - the adapter's time alone) / the adapter's time alone "
          "(alone: its sample calls with nothing beside them; in loop: the same calls inside the step, which a "
          "helper thread binning beside them slows); whole check: the same with the integration and statistics "
          "(+ check s, harness) and the adapter's pdf calls (+ pdf s, adapter)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
