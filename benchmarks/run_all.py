"""Every speed goal's figure, next to its goal and Mitsuba 3's, in one run (``make bench``).

Run from the repository root::

    PYTHONPATH=. python benchmarks/run_all.py [--repeat 5] [--skip-1e9] [--skip-main] [--skip-jobs]
        [--skip-mitsuba] [--skip-gpu] [--only-chi2] [--no-bytecode-cache] [--json out.json]

Whole-process figures are wall seconds of a fresh ``python -m bsdfcheck ...`` process (start-up,
imports, kernel builds or their cache, the check, the outputs), median of ``--repeat``; Mitsuba
3's are the same for a fresh process that imports Mitsuba and runs ``mitsuba.chi2.ChiSquareTest``
on the same BSDF (roughconductor GGX 0.2/0.05, visible normals), incident direction (45, 30) and
grid (bsdfcheck ``--grid 50x100``, Mitsuba ``res=100``; ``ires=64``, the resolution at which its
quadrature stops failing correct BSDFs: docs/benchmarks.md). In-process figures time the check
call only, warm (benchmarks/bench_mitsuba.py). ``--only-chi2`` measures the ``--version`` and chi2 rows
alone.

Python bytecode: an installed package has its ``.pyc`` files (pip compiles them), but an editable
checkout run with ``PYTHONDONTWRITEBYTECODE=1`` compiles every bsdfcheck module from source in each
process (~50-90 ms here), while numpy, SciPy and Mitsuba load their installed ``.pyc``. So the
whole-process runs of both tools get one bytecode cache (``PYTHONPYCACHEPREFIX`` in the temporary
directory, ``PYTHONDONTWRITEBYTECODE`` dropped) and one untimed warm-up run each, which measures
both as installed; ``--no-bytecode-cache`` keeps the caller's environment as it is.

The load average is printed with the figures: on the shared 2-core machine each figure is only as
good as the cores were free. So is a speed probe (:func:`speed_probe`, a fixed numpy workload) at the
start and the end: the VM's speed drifts within minutes at the same load average.

Figures that other benchmarks own are called, not copied: benchmarks/bench_checks.py (each check at
1e6) when it exists, else the fallback here; benchmarks/bench_jobs.py (``--jobs 2``);
benchmarks/bench_gpu.py (one ``no GPU`` line without a GPU).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(BENCH))

import bench_jobs  # noqa: E402  (benchmarks/ on sys.path: the bytecode cache of the whole-process runs)

MATERIAL = "ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf"
MATERIAL_DICT = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}
WI = (45.0, 30.0)
#: 1e9 samples, every model and sampling mode (goal <= 10 s each).
MODELS_1E9 = ("ggx:alpha_u=0.2,alpha_v=0.05", "ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf",
              "beckmann:alpha_u=0.3,alpha_v=0.1", "beckmann:alpha_u=0.3,alpha_v=0.1,sampling=vndf",
              "blinn:exponent_u=10,exponent_v=100")
CHECKS = ("weight", "reciprocity", "furnace", "stability", "pdf-integral", "chi2")

MITSUBA_SCRIPT = """
import math, sys
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
try:
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
except ImportError:
    from mitsuba.python.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain
n, ires = int(float(sys.argv[1])), int(sys.argv[2])
theta, phi = math.radians(float(sys.argv[3])), math.radians(float(sys.argv[4]))
plugin = {"type": "roughconductor", "distribution": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sample_visible": True,
          "material": "none"}
wi = [math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)]
sample, pdf = BSDFAdapter("roughconductor", plugin, wi=wi)
t = ChiSquareTest(domain=SphericalDomain(), sample_func=sample, pdf_func=pdf, sample_dim=3, sample_count=n, res=100,
                  ires=ires, seed=0)
print("PASS" if t.run(significance_level=0.01, quiet=True) else "FAIL")
"""


def mitsuba_cmd(n: str, ires: int = 64) -> list[str]:
    """A fresh process that imports Mitsuba 3 and runs its ChiSquareTest (the whole-process figure)."""
    return [sys.executable, "-c", MITSUBA_SCRIPT, n, str(ires), f"{WI[0]:g}", f"{WI[1]:g}"]


#: Whole-process runs share a bytecode cache (module docstring; bench_jobs' for its runs too);
#: ``--no-bytecode-cache`` clears it.
BYTECODE_CACHE: str | None = bench_jobs.BYTECODE_CACHE


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return bench_jobs.with_bytecode_cache(env, BYTECODE_CACHE)


def wall(cmd: list[str], repeat: int, env: dict[str, str] | None = None,
         timeout: float | None = None) -> tuple[float, str]:
    """Median wall seconds of ``cmd`` over ``repeat`` runs, and the last run's output.

    With the bytecode cache on, one untimed run first writes the cache (and warms the kernel caches).
    A run past ``timeout`` seconds is stopped and returns ``(inf, "timed out")``.
    """
    times, out = [], ""
    warmup = BYTECODE_CACHE is not None and timeout is None
    for i in range(repeat + warmup):
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, cwd=ROOT, env=env or _env(), capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return float("inf"), "timed out"
        if i >= warmup:
            times.append(time.perf_counter() - t0)
        out = (proc.stdout + proc.stderr).strip()
        if proc.returncode not in (0, 1):
            raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {out[-1500:]}")
    return statistics.median(times), out


def bsdfcheck(*args: str) -> list[str]:
    """``python -m bsdfcheck ARGS``."""
    return [sys.executable, "-m", "bsdfcheck", *args]


def chi2_cmd(n: str, material: str = MATERIAL, grid: str = "50x100") -> list[str]:
    """The whole-process chi2 command of the side-by-side figures."""
    return bsdfcheck("check", "--material", material, "--samples", n, "--wi-theta", f"{WI[0]:g}", "--wi-phi",
                     f"{WI[1]:g}", "--grid", grid, "--quiet", "--no-progress")


def mitsuba_env() -> dict[str, str] | None:
    """The environment a Mitsuba process needs (``DRJIT_LIBLLVM_PATH``), or None without Mitsuba."""
    if importlib.util.find_spec("mitsuba") is None:
        return None
    from bsdfcheck.adapters.mitsuba_adapter import ensure_libllvm

    env = _env()  # with the same bytecode cache as bsdfcheck's runs
    env["DRJIT_LIBLLVM_PATH"] = ensure_libllvm()
    return env


class Table:
    """The printed figures: name, bsdfcheck, goal, Mitsuba 3, ratio, whether the goal is met."""

    def __init__(self) -> None:
        self.rows: list[dict] = []
        print(f"{'figure':46s} {'bsdfcheck':>11s} {'goal':>14s} {'Mitsuba 3':>11s} {'ratio':>6s}  met")

    def add(self, figure: str, value: float | None, goal: str = "", mitsuba: float | None = None,
            met: bool | None = None, unit: str = "s", note: str = "") -> None:
        """Print and keep one row (``value`` None: not measured, ``note`` says why)."""
        ratio = value / mitsuba if value is not None and mitsuba else None
        row = {"figure": figure, "value": value, "unit": unit, "goal": goal, "mitsuba": mitsuba, "ratio": ratio,
               "met": met, "note": note}
        self.rows.append(row)

        def fmt(x: float | None) -> str:
            if x is None:
                return "-"
            return f"{x:.3g} {unit}" if unit == "s" else f"{x:.3g}{unit}"

        mark = {True: "yes", False: "NO", None: ""}[met]
        print(f"{figure:46s} {fmt(value):>11s} {goal:>14s} {fmt(mitsuba):>11s} "
              f"{'-' if ratio is None else f'{ratio:.2f}':>6s}  {mark} {note}".rstrip(), flush=True)


def each_check_fallback(n: int) -> dict[str, float]:
    """In-process seconds of each check at ``n`` on the reference (used while bench_checks.py is missing)."""
    from bsdfcheck.executor import Task, run_task

    out = {}
    for check in CHECKS:
        task = Task("reference", {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}, "ggx:alpha_u=0.2,alpha_v=0.05",
                    WI, check, n, 1, 0.01, {})
        run_task(task)  # warm (kernel builds, adapter)
        t0 = time.perf_counter()
        run_task(task)
        out[check] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:  # noqa: C901 - one section per figure
    """Measure and print every figure (and write them as JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per whole-process figure, median (default 5)")
    ap.add_argument("--skip-1e9", action="store_true", help="skip the 1e9-sample runs (about a minute)")
    ap.add_argument("--timeout-1e9", type=float, default=120.0,
                    help="stop a 1e9 run after this many seconds (default 120)")
    ap.add_argument("--skip-main", action="store_true", help="skip the main plan (plans/reference.toml)")
    ap.add_argument("--skip-jobs", action="store_true", help="skip the --jobs 2 scaling (two 30-task runs)")
    ap.add_argument("--skip-mitsuba", action="store_true", help="skip Mitsuba 3's side of the table")
    ap.add_argument("--skip-gpu", action="store_true", help="skip benchmarks/bench_gpu.py")
    ap.add_argument("--only-chi2", action="store_true",
                    help="only the --version and chi2 rows (whole process at 1e6 and 1e8, in-process at 1e8)")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="run the whole-process figures in the caller's environment as it is (no shared bytecode "
                         "cache, no warm-up run)")
    ap.add_argument("--json", help="write the figures as JSON")
    args = ap.parse_args(argv)
    global BYTECODE_CACHE
    if args.no_bytecode_cache:
        BYTECODE_CACHE = None
    if args.only_chi2:
        args.skip_1e9 = args.skip_main = args.skip_jobs = args.skip_gpu = True
    r = max(1, args.repeat)
    load0 = os.getloadavg()
    probe0 = speed_probe()
    print(f"bsdfcheck benchmark suite: {os.cpu_count()} CPUs, {cpu_description()}, load {load0[0]:.2f}, "
          f"speed probe {probe0 * 1e3:.1f} ms, "
          f"median of {r} "
          f"(whole process: a fresh `python -m bsdfcheck` each run; bytecode "
          f"{'cached in ' + BYTECODE_CACHE if BYTECODE_CACHE else 'as the environment has it'})")
    tab = Table()
    menv = None if args.skip_mitsuba else mitsuba_env()

    # --- start-up
    t, _ = wall(bsdfcheck("--version"), r)
    tab.add("--version (whole process)", t, "<= 0.15 s", met=t <= 0.15)

    # --- chi2, whole process, side by side
    for n, goal in (("1e6", 1.0), ("1e8", 0.5)):
        t, _ = wall(chi2_cmd(n), r)
        m = None
        if menv is not None:
            m, _ = wall(mitsuba_cmd(n), r, menv)
        tab.add(f"chi2 {n} (whole process)", t, f"<= {goal:g}x Mitsuba", m, met=None if m is None else t <= goal * m)

    # --- chi2 1e8, in-process
    from bench_mitsuba import bsdfcheck_chi2, mitsuba_chi2, overhead

    from bsdfcheck.results import IncidentDirection

    wi = IncidentDirection(*WI)
    ref = {**MATERIAL_DICT, "shadowing": "separable"}
    bsdfcheck_chi2("reference", ref, wi, 10**5)  # warm-up
    t = statistics.median(bsdfcheck_chi2("reference", ref, wi, 10**8)["time_s"] for _ in range(min(r, 3)))
    m = None
    if menv is not None:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", menv["DRJIT_LIBLLVM_PATH"])
        mitsuba_chi2(wi.vector, 10**5, 64)  # warm-up (Dr.Jit kernels)
        m = statistics.median(mitsuba_chi2(wi.vector, 10**8, 64)["time_s"] for _ in range(min(r, 3)))
    tab.add("chi2 1e8 (in-process)", t, "<= 0.3x Mitsuba", m, met=None if m is None else t <= 0.3 * m)
    if args.only_chi2:
        return _finish(args, tab, load0, r, probe0)

    # --- 1e9 per model and mode
    if not args.skip_1e9:
        for mat in MODELS_1E9:
            t, _ = wall(chi2_cmd("1e9", mat, "100x50"), 1, timeout=args.timeout_1e9)
            late = t == float("inf")
            tab.add(f"1e9 {mat[:38]}", None if late else t, "<= 10 s", met=t <= 10.0,
                    note=f"(stopped after {args.timeout_1e9:g} s)" if late else "")
    else:
        tab.add("1e9 samples per model and mode", None, "<= 10 s", note="(skipped: --skip-1e9)")

    # --- Beckmann VNDF float32 kernel rate
    try:
        from bench_gpu import rate

        from bsdfcheck.reference_impl.opencl_backend import opencl_available

        if opencl_available():
            v = rate({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1, "sampling": "vndf"}, "float32", 0, 10**7)
            tab.add("Beckmann VNDF float32 (OpenCL CPU)", v, ">= 1e8 /s", met=v >= 1e8, unit=" /s")
    except ImportError:
        tab.add("Beckmann VNDF float32", None, ">= 1e8 /s", note="(no pyopencl)")

    # --- each check at 1e6
    if (BENCH / "bench_checks.py").exists():
        proc = subprocess.run([sys.executable, str(BENCH / "bench_checks.py")], cwd=ROOT, env=_env(),
                              capture_output=True, text=True)
        print("benchmarks/bench_checks.py (each check at 1e6):\n" + proc.stdout.rstrip())
    else:
        # benchmarks/bench_checks.py owns this figure; the fallback serves a tree without it.
        for check, t in each_check_fallback(10**6).items():
            goal = "<= 0.3 s" if check != "chi2" else ""
            tab.add(f"{check} 1e6 (in-process, fallback)", t, goal, met=t <= 0.3 if goal else None)

    # --- the main plan
    if not args.skip_main:
        t, _ = wall(bsdfcheck("run", "plans/reference.toml", "--quiet", "--no-progress"), 1)
        tab.add("main plan, 90 checks (whole process)", t, "<= 20 s", met=t <= 20.0)

    # --- harness overhead on external adapters at 1e7: Mitsuba 3 (multi-threaded Dr.Jit) and the C example
    # through the C ABI (one thread, as a renderer's BSDF library); the generic path's kernel binning
    # (bench_overhead.py: every path, both grids)
    externals = []
    if menv is not None:
        externals.append(("mitsuba adapter", "mitsuba", {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05,
                                                         "sampling": "vndf"}))
    with tempfile.TemporaryDirectory() as tmp:
        try:
            from bsdfcheck.adapters.examples.build import build_lib

            externals.append(("C ABI example (lib:)", f"lib:{build_lib(tmp)}", {"model": "ggx", "alpha_u": 0.2,
                                                                                "alpha_v": 0.05}))
        except Exception as exc:  # noqa: BLE001 - no C compiler: the row says why
            tab.add("overhead, C ABI example (lib:) 1e7", None, "<= 10 %", note=f"not built: {exc}")
        for label, spec, material in externals:
            o = overhead(spec, material, wi, 10**7, binning="opencl", repeat=r)
            share, own = o["overhead_ratio"], o["adapter_sampling_s"]
            runs = " / ".join(f"{100 * x:.0f}" for x in o["overhead_ratios"])
            tab.add(f"overhead, {label} 1e7", share * 100, "<= 10 %", met=share <= 0.10, unit=" %",
                    note=f"(median of {runs} %; adapter {own:.2f} s, whole check {o['total_s']:.2f} s)")
        # the other sampling checks on the C example (bench_check_overhead.py: before/after with --baseline)
        c_abi = [spec for label, spec, _m in externals if spec.startswith("lib:")]
        if c_abi:
            from bench_check_overhead import figures as check_figures

            others = check_figures(c_abi[0], "ggx:alpha_u=0.2,alpha_v=0.05", ["weight", "reciprocity", "pdf-integral",
                                                                                "furnace"], 10**7, min(r, 3))
            for check, f in others.items():
                tab.add(f"overhead, C ABI example, {check} 1e7", 100 * f["overhead_declared"], "<= 10 %",
                        met=f["overhead_declared"] <= 0.10, unit=" %",
                        note=f"(adapter {f['adapter_s']:.2f} s, check {f['declared_s']:.2f} s; one batch after "
                             f"the other {100 * f['overhead_alone']:.0f} %)")

    # --- --jobs 2
    if not args.skip_jobs:
        j = bench_jobs.measure(repeat=args.repeat, cache=BYTECODE_CACHE)  # as the other whole-process rows
        tab.add("--jobs 2 speed-up, 30-task plan", j["speedup"], ">= 1.6x", met=j["speedup"] >= 1.6, unit="x",
                note=f"({j['median_s']['jobs1']:.1f} s -> {j['median_s']['jobs2']:.1f} s, median of {args.repeat})")

    # --- GPU
    if not args.skip_gpu:
        proc = subprocess.run([sys.executable, str(BENCH / "bench_gpu.py")], cwd=ROOT, env=_env(),
                              capture_output=True, text=True)
        print("benchmarks/bench_gpu.py: " + (proc.stdout.strip() or proc.stderr.strip()[-500:]))

    return _finish(args, tab, load0, r, probe0)


def cpu_description() -> str:
    """The CPU model and its widest vector extension (``avx512f``, ``avx2`` or neither) from /proc/cpuinfo:
    the float64 kernels run 8 lanes per instruction with AVX-512 and 4 with AVX2, so kernel-bound figures
    of two machines of one kind differ by up to 2.5x (README, run H); ``unknown`` where there is no
    /proc/cpuinfo."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "unknown"
    model = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("model name")), "?")
    flags = next((set(ln.split(":", 1)[1].split()) for ln in text.splitlines() if ln.startswith("flags")), set())
    isa = "avx512f" if "avx512f" in flags else "avx2" if "avx2" in flags else "no avx2"
    return f"{model} ({isa})"


def speed_probe(repeat: int = 5) -> float:
    """Seconds of a fixed single-threaded numpy workload (sin and cos of 2^22 float64 values and their
    products), the smallest of ``repeat``: the machine's speed of the moment.

    On a shared VM the cores' speed drifts by up to a third within minutes at the same load average,
    which the load average does not show; the probe printed at the start and the end of a run tells
    two runs' figures apart (docs/benchmarks.md).
    """
    import numpy as np

    x = np.linspace(0.0, 100.0, 1 << 22)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        float(np.dot(np.sin(x), np.cos(x)))
        best = min(best, time.perf_counter() - t0)
    return best


def _finish(args: argparse.Namespace, tab: Table, load0: tuple[float, float, float], r: int,
            probe0: float) -> int:
    """Print the load average and the speed probe at the end and write ``--json``."""
    load1 = os.getloadavg()
    probe1 = speed_probe()
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f}; speed probe {probe0 * 1e3:.1f} -> {probe1 * 1e3:.1f} ms")
    if args.json:
        Path(args.json).write_text(json.dumps({"load": [load0, load1], "speed_probe_s": [probe0, probe1],
                                               "repeat": r, "rows": tab.rows, "cpu": cpu_description(),
                                               "bytecode_cache": BYTECODE_CACHE is not None}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
