"""External adapters, every sampling check: the harness's time next to the adapter's own, before and after.

Run from the repository root::

    PYTHONPATH=. python benchmarks/bench_check_overhead.py [--n 1e7] [--repeat 3] [--checks C,...]
        [--adapter SPEC] [--material M] [--baseline REV] [--json out.json]

Goal (the external-adapter goal of the speed work): the harness's overhead <= 10 % of the adapter's
own time at 1e7 samples. benchmarks/bench_overhead.py breaks chi2's sample-and-bin step down by
path; this one times whole checks (chi2, weight, reciprocity, pdf-integral, furnace) through the
harness API, no CLI start-up.

The adapter is the shipped C example through the C ABI (``lib:``, built into a temporary directory
with ``python -m bsdfcheck.adapters.examples.build``: single-threaded, as a renderer's BSDF library),
or any other with ``--adapter SPEC``. Per check and repeat, two runs on a fresh adapter each, the
same seed and samples:

- ``alone``: the adapter's ``fresh_outputs`` declaration hidden (docs/adapters.md), so the check runs
  one batch after the other; the adapter's own time ``adapter_s`` is the time spent in its
  ``sample``, ``pdf`` and ``eval`` calls there, with nothing beside them;
- ``declared``: the declaration as the adapter makes it (the C ABI, process and Mitsuba adapters
  declare it): the harness's work on a batch runs in a helper thread beside the adapter's next calls.

``overhead = check_s / adapter_s - 1`` for each (median of ``--repeat``). Both runs must give the
same result (every field but the timings), or the benchmark stops with an error. ``--baseline REV``
runs the same figures on git revision ``REV``'s code (its package tree exported as
benchmarks/bench_jobs.py does) in a subprocess right after, and prints both. The load average is
printed: timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CHECKS = ("chi2", "weight", "reciprocity", "pdf-integral", "furnace")
MATERIAL = "ggx:alpha_u=0.2,alpha_v=0.05"
WI = (45.0, 30.0)


class Timed:
    """Wraps an adapter: the time spent in its ``sample``, ``pdf`` and ``eval`` calls, and its ``fresh_outputs``
    declaration as given (hidden for the ``alone`` run)."""

    def __init__(self, inner: Any, fresh: bool):
        self.inner = inner
        self.fresh_outputs = fresh
        self.spent = 0.0

    def __getattr__(self, name: str) -> Any:  # every other declaration of the adapter
        return getattr(self.inner, name)

    def _timed(self, name: str, *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return getattr(self.inner, name)(*args)
        finally:
            self.spent += time.perf_counter() - t0

    def sample(self, wi, u):  # noqa: D102
        return self._timed("sample", wi, u)

    def pdf(self, wi, wo):  # noqa: D102
        return self._timed("pdf", wi, wo)

    def eval(self, wi, wo):  # noqa: D102
        return self._timed("eval", wi, wo)


def _without_timings(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _without_timings(v) for k, v in d.items() if "time" not in k and k != "runtime_s"}
    if isinstance(d, list):
        return [_without_timings(v) for v in d]
    return d


def run_check(spec: str, material: str, check: str, n: int, fresh: bool | None) -> tuple[float, float, dict]:
    """One check on a fresh adapter: ``(check_s, adapter_s, result dict)``; ``fresh=None`` keeps the adapter's own
    declaration."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.adapters.protocol import CheckedAdapter
    from bsdfcheck.checks import REGISTRY
    from bsdfcheck.checks.base import CheckContext
    from bsdfcheck.materials import parse_material_string
    from bsdfcheck.results import IncidentDirection

    mat = parse_material_string(material)
    base = load_adapter(spec, mat)
    declared = bool(getattr(base.inner, "fresh_outputs", False))
    timed = Timed(base.inner, declared if fresh is None else fresh)
    ctx = CheckContext(adapter=CheckedAdapter(timed, base.name), adapter_spec=spec, material=mat,
                       material_spec=material, wi=IncidentDirection(*WI), samples=n, seed=1, alpha=0.01, options={})
    t0 = time.perf_counter()
    result = REGISTRY[check].fn(ctx)
    return time.perf_counter() - t0, timed.spent, result.to_dict()


def figures(spec: str, material: str, checks: list[str], n: int, repeat: int) -> dict[str, dict[str, Any]]:
    """Per check: the medians of ``adapter_s``, ``alone_s``, ``declared_s`` and the two overheads."""
    out: dict[str, dict[str, Any]] = {}
    for check in checks:
        rows = []
        for _ in range(max(1, repeat)):
            alone_s, adapter_s, r_alone = run_check(spec, material, check, n, False)
            declared_s, _, r_declared = run_check(spec, material, check, n, None)
            if _without_timings(r_alone) != _without_timings(r_declared):
                raise SystemExit(f"{check}: the declared run's result differs from the one-batch-after-the-other run")
            rows.append((adapter_s, alone_s, declared_s))
        adapter_s, alone_s, declared_s = (statistics.median(c) for c in zip(*rows, strict=True))
        out[check] = {"adapter_s": adapter_s, "alone_s": alone_s, "declared_s": declared_s,
                      "overhead_alone": alone_s / adapter_s - 1.0, "overhead_declared": declared_s / adapter_s - 1.0,
                      "status": r_declared["status"], "runs": rows}
    return out


def print_table(title: str, figs: dict[str, dict[str, Any]]) -> None:
    print(title)
    print(f"  {'check':13s} {'adapter s':>9s} {'alone s':>8s} {'overhead':>8s} {'declared s':>10s} {'overhead':>8s}"
          f"  goal <= 10 %")
    for check, f in figs.items():
        met = "met" if f["overhead_declared"] <= 0.10 else "not met"
        print(f"  {check:13s} {f['adapter_s']:9.3f} {f['alone_s']:8.3f} {100 * f['overhead_alone']:7.1f}% "
              f"{f['declared_s']:10.3f} {100 * f['overhead_declared']:7.1f}%  {met} ({f['status']})")


def main(argv: list[str] | None = None) -> int:
    """Print the table (and the baseline's with ``--baseline``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=1e7)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--checks", default=",".join(CHECKS), help=f"comma-separated (default {','.join(CHECKS)})")
    ap.add_argument("--adapter", default=None, help="adapter spec (default: the C example through lib:)")
    ap.add_argument("--material", default=MATERIAL)
    ap.add_argument("--baseline", default=None, help="git revision to time the same way, in a subprocess")
    ap.add_argument("--json", default=None, help="write the figures as JSON")
    a = ap.parse_args(argv)
    checks = [c.strip() for c in a.checks.split(",") if c.strip()]
    with tempfile.TemporaryDirectory(prefix="bsdfcheck-overhead-") as tmp:
        spec = a.adapter
        if spec is None:
            from bsdfcheck.adapters.examples.build import build_lib

            spec = f"lib:{build_lib(Path(tmp))}"
        print(f"harness overhead per check, {a.n:.0e} samples, {spec}, {a.material}, wi {WI}, median of {a.repeat}, "
              f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
        figs = figures(spec, a.material, checks, int(a.n), a.repeat)
        print_table("this tree:", figs)
        result: dict[str, Any] = {"n": a.n, "adapter": spec, "material": a.material, "figures": figs}
        if a.baseline:
            from bench_jobs import export_revision

            src = export_revision(a.baseline, Path(tmp) / "baseline")
            env = {**os.environ, "PYTHONPATH": f"{src}{os.pathsep}{ROOT / 'benchmarks'}"}
            out = Path(tmp) / "baseline.json"
            code = ("import json, sys; sys.argv = sys.argv[:1]; from bench_check_overhead import figures; "
                    f"json.dump(figures({spec!r}, {a.material!r}, {checks!r}, {int(a.n)}, {a.repeat}), "
                    f"open({str(out)!r}, 'w'))")
            subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=tmp)
            base = json.loads(out.read_text())
            print_table(f"baseline {a.baseline}:", base)
            result["baseline"] = {"revision": a.baseline, "figures": base}
        print(f"load after: {os.getloadavg()[0]:.2f}")
    if a.json:
        from bsdfcheck.fileio import write_text_atomic

        write_text_atomic(Path(a.json), json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
