"""OpenCL fast path of the reference samplers: sampling and histogramming inside a kernel.

The kernel (``kernels/sampler.cl``) mirrors the numpy oracle
(:mod:`bsdfcheck.reference_impl.distributions`, :mod:`bsdfcheck.reference_impl.bsdf`) formula by formula.
Its per-sample formulas are written once, in ``kernels/sampler_lanes.cl``, for a lane type ``T``,
and compiled twice: for one sample (``T = REAL``) and for ``VW`` samples in a vector type
(:func:`_kernel_source` inlines the two ``#include`` lines). :meth:`OpenCLSampler.histogram` draws its random
numbers inside the kernel with a counter-based generator (splitmix64 of the seed and the sample
index), so any ``n`` runs in constant memory and only the histogram bins leave the device
(docs/math.md section 8). The samples are computed ``VW`` per work-item in OpenCL vector types (pocl does
not vectorize the scalar per-sample code itself, see sampler.cl). On a CPU device each launch is one kernel,
``bin_count_kernel_vec``: :func:`fused_rows` work-items, each sampling a contiguous part of the launch and
counting it into its own histogram row without atomics. A GPU runs the scalar kernels and counts in each
work-group's local memory (``bin_count_local_kernel``, one global histogram). With ``fused=False`` and
``local=False`` (or a histogram larger than local memory) each launch runs two kernels: ``bin_kernel_vec``
stores one bin index per sample and ``count_kernel`` adds those into ``COUNT_LANES`` private rows. The host
sums the rows; every path gives the same counts. The scalar ``bin_kernel`` (``vector=False``) gives the
same counts too and is the reference for the vector one.
:meth:`OpenCLSampler.sample` takes explicit random numbers and is used to test the kernel against
the oracle.

The OpenCL context, queue and compiled programs are cached per process and device (the device is
chosen by value: ``OpenCLSampler(..., device=...)`` from ``--device`` or a plan's ``device`` option;
``auto``, a float64 device first, ``cpu``, ``gpu`` or an index of :func:`list_devices`). Across processes, the
build is cached by the OpenCL implementation: pyopencl hands pocl (and NVIDIA's driver) the source
and relies on their own caches (pocl: ``~/.cache/pocl/kcache``, or ``POCL_CACHE_DIR``; keyed by
source, build options and device), and keeps its own binary cache (``PYOPENCL_CACHE_DIR``) for
implementations without one; ``POCL_KERNEL_CACHE=0`` or ``PYOPENCL_NO_CACHE=1`` turn them off.
On pocl's CPU device a cold build takes ~1.5 s and a build from pocl's cache ~0.05 s; on top,
:mod:`bsdfcheck.reference_impl.program_cache` keeps the built binaries, from which a later process
builds in ~0.01 s (benchmarks/bench_kernels.py; tests/reference_impl/test_opencl_speed.py checks that
a second process compiles nothing).

:meth:`OpenCLSampler.integrate_regions` runs the integrator's Gauss-Legendre region sums of the
pdf in a kernel (float64), and :meth:`OpenCLSampler.histogram` also bins into non-uniform
(lobe-adapted) cells, by a lookup table and a branch-free search on the edges.
"""

from __future__ import annotations

import collections
import functools
import math
import re
import threading
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .params import Material, parse_material
from .program_cache import build_program
from .slope_table import LAYOUT as SLOPE_LAYOUT

#: The protocol calls (``sample``, ``pdf``, ``eval``) whose float64 kernels (``sample_kernel``, ``pdf_kernel``,
#: ``eval_kernel`` and their ``_vec`` forms) agree with the numpy oracle, per (model, sampling): within
#: tests/reference_impl/test_protocol_kernels.py's tolerances on its extreme rows (docs/math.md 8: Blinn's
#: cos(theta) to its own rounding and its pdf's conditioning bound; Beckmann VNDF's Newton solve at grazing wi
#: and its one-wi y-slope, rounded as the oracle's). Every call of every model. The reference adapter sends
#: these calls to the kernel, and the stability check's float32 map takes ``sample``'s as its float64 side.
KERNEL_CALLS: dict[tuple[str, str], frozenset[str]] = {
    key: frozenset({"sample", "pdf", "eval"})
    for key in (("ggx", "ndf"), ("ggx", "vndf"), ("beckmann", "ndf"), ("beckmann", "vndf"), ("blinn", "ndf"))
}
KERNEL_PATH = Path(__file__).with_name("kernels") / "sampler.cl"
#: ``#include "name"`` lines of the kernel source (files next to it), inlined by :func:`_kernel_source`.
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$', re.MULTILINE)
#: Samples per kernel launch of :meth:`OpenCLSampler.histogram` (memory does not grow with n).
CHUNK = 1 << 20
#: Work-group size; global sizes are rounded up to a multiple of it.
LOCAL_SIZE = 256
#: Work-group size of the vector bin kernel (each work-item takes VW samples).
LOCAL_SIZE_VEC = 64
#: Counting lanes: each counts a contiguous part of a launch into its own histogram row.
COUNT_LANES = 16
#: Fewest histogram rows of the fused sample-and-count kernels (a CPU device): the work-items of one launch,
#: each sampling a contiguous part of it and counting into its own row (:func:`fused_rows`).
FUSED_ROWS = 32
#: Fused rows per compute unit of the device, at least: enough work-items to keep every core busy.
FUSED_ROWS_PER_UNIT = 4
#: Samples per launch of the fused kernels (no bin buffer, so the launch size costs no memory): 24 launches
#: per 1e8 instead of 96, each still well under IN_FLIGHT_SAMPLES.
FUSED_CHUNK = 1 << 22
#: Largest ``chunk``: the bin buffer of a launch holds 4 bytes per sample.
MAX_CHUNK = 1 << 24
#: Samples per launch of the local-memory counting kernels (a GPU's histogram: no bin buffer): large
#: enough that a launch's work (a few ms of a GPU) outweighs the host's cost of launching it (~50 us) and
#: each work-group's flush of its histogram into the global one (n_bins atomics per group).
LOCAL_CHUNK = 1 << 24
#: Work-groups per compute unit of a local-counting launch: each loops over its share of the samples.
LOCAL_GROUPS_PER_UNIT = 4
#: Fewest rows of a one-``wi`` Beckmann VNDF :meth:`OpenCLSampler.sample` that build the slope table of that
#: ``wi`` (about 12 ms in numpy; the per-row Newton solve costs about 0.3 us per row more than the table).
TABLE_MIN_ROWS = 1 << 16
#: Counts are read back (and the device counters reset) at most every this many samples, so a
#: uint32 counter never overflows.
READBACK_EVERY = 1 << 31
#: Samples of :meth:`OpenCLSampler.histogram` queued on the device at most: before enqueueing a
#: launch the host waits for the oldest ones until at most this many (or two launches, where a
#: launch is larger) remain ahead (~0.05-0.1 s of pocl's CPU device, a few ms of a GPU; at least two
#: launches, so the device never idles).
#: The host returns to Python between waits, where a SIGINT/SIGTERM handler runs, so an
#: interrupt stops a 1e10-sample run within about that time, and leaves little queued to drain.
IN_FLIGHT_SAMPLES = 1 << 23

_lock = threading.Lock()
#: Per device index (``None``: the default device): ``{"cl", "ctx", "queue", "device"}``.
_state: dict[int | None, dict[str, Any]] = {}
_programs: dict[tuple[str, str, str, bool, int | None], Any] = {}
#: :func:`file_program`'s programs, per (kernel file name, resolved device index).
_file_programs: dict[tuple[str, int], Any] = {}
#: This thread's kernel objects of the per-row and test kernels, per program and kernel name (:func:`_thread_kernel`).
_thread_kernels = threading.local()

#: What ``--device`` accepts (besides ``auto``, the default): a device kind or an index of
#: :func:`list_devices` (``bsdfcheck devices``).
DEVICE_KINDS = ("cpu", "gpu")


class DeviceError(LookupError):
    """The requested OpenCL device does not exist; the message names what exists."""


def _all_devices() -> list[Any]:
    """Every OpenCL device of every platform, in platform order (the indexes of :func:`list_devices`)."""
    import pyopencl as cl

    try:
        platforms = cl.get_platforms()
    except cl.Error:  # pocl/ICD loaders raise when no platform is installed
        return []
    return [d for p in platforms for d in p.get_devices()]


def _kind(device: Any) -> str:
    import pyopencl as cl

    t = int(device.type)
    if t & cl.device_type.GPU:
        return "gpu"
    if t & cl.device_type.CPU:
        return "cpu"
    if t & cl.device_type.ACCELERATOR:
        return "accelerator"
    return "other"


def list_devices() -> list[dict[str, Any]]:
    """The OpenCL devices, one dict each: ``index`` (what ``--device INDEX`` takes), ``platform``,
    ``name``, ``kind`` (``cpu``, ``gpu``, ...), ``compute_units``, ``fp64``, ``global_mem_bytes``.

    Empty when pyopencl is missing or no platform is installed.
    """
    try:
        devices = _all_devices()
    except ImportError:
        return []
    return [{"index": i, "platform": d.platform.name.strip(), "name": d.name.strip(), "kind": _kind(d),
             "compute_units": int(d.max_compute_units), "fp64": bool(d.double_fp_config),
             "global_mem_bytes": int(d.global_mem_size)} for i, d in enumerate(devices)]


def describe_devices(devices: list[dict[str, Any]] | None = None) -> str:
    """``0: cpu 'pthread-Intel(R) Xeon(R)' (Portable Computing Language, 2 units, fp64)``; ``;``-joined."""
    devices = list_devices() if devices is None else devices
    if not devices:
        return "no OpenCL device"
    return "; ".join(f"{d['index']}: {d['kind']} '{d['name']}' ({d['platform']}, {d['compute_units']} units"
                     f"{', fp64' if d['fp64'] else ''})" for d in devices)


def resolve_device(device: str | int | None = None) -> int | None:
    """The index (into :func:`list_devices`) of the device ``device`` names.

    ``None`` or ``"auto"``: the default, returned as ``None`` (the first device with float64, else
    the first device). ``"cpu"``/``"gpu"``: the first device of that kind, float64 ones first. An
    int (or a string of digits): that index.

    Raises
    ------
    DeviceError
        No such device; the message lists the devices that exist.
    ValueError
        ``device`` is none of the above.
    """
    if device is None or device == "auto":
        return None
    if isinstance(device, str) and device.strip().isdigit():
        device = int(device)
    if isinstance(device, bool) or not isinstance(device, (int, str)):
        raise ValueError(f"device must be auto, cpu, gpu or an index, not {device!r}")
    devices = list_devices()
    if isinstance(device, int):
        if 0 <= device < len(devices):
            return device
        raise DeviceError(f"there is no OpenCL device {device}; devices: {describe_devices(devices)}")
    kind = device.strip().lower()
    if kind not in DEVICE_KINDS:
        raise ValueError(f"device must be auto, cpu, gpu or an index, not {device!r}")
    found = sorted((d for d in devices if d["kind"] == kind), key=lambda d: (not d["fp64"], d["index"]))
    if not found:
        raise DeviceError(f"there is no OpenCL {kind.upper()} device; devices: {describe_devices(devices)}")
    return int(found[0]["index"])


@functools.cache
def opencl_available() -> bool:
    """Whether pyopencl imports and at least one OpenCL device exists (cached).

    Returns
    -------
    bool
    """
    try:
        _context()
    except Exception:  # noqa: BLE001 - any failure means "no OpenCL here"
        return False
    return True


def _device_state(device: int | None = None) -> dict[str, Any]:
    """``{"cl", "ctx", "queue", "device"}`` of device index ``device`` (``None``: the default
    device, see :func:`resolve_device`), created on first use; one per physical device."""
    with _lock:
        if device not in _state:
            import pyopencl as cl

            devices = _all_devices()
            if not devices:
                raise RuntimeError("no OpenCL device")
            if device is None:
                # Prefer a device with float64 support (a stable sort keeps the platform order).
                index = sorted(range(len(devices)), key=lambda i: 0 if devices[i].double_fp_config else 1)[0]
            elif 0 <= device < len(devices):
                index = device
            else:
                raise DeviceError(f"there is no OpenCL device {device}; devices: {describe_devices()}")
            if index not in _state:
                ctx = cl.Context([devices[index]])
                _state[index] = {"cl": cl, "ctx": ctx, "queue": cl.CommandQueue(ctx), "device": devices[index],
                                 "index": index}
            _state[device] = _state[index]
        return _state[device]


def _context(device: int | None = None) -> tuple[Any, Any, Any]:
    """The process-wide ``(pyopencl module, context, queue)`` of device index ``device`` (``None``:
    the default device)."""
    st = _device_state(device)
    return st["cl"], st["ctx"], st["queue"]


def device_has_fp64(device: int | None = None) -> bool:
    """Whether OpenCL device ``device`` (index; ``None``: the default one) supports double precision."""
    return bool(_device_state(device)["device"].double_fp_config)


def device_name(device: int | None = None) -> str:
    """The name of OpenCL device ``device`` (index; ``None``: the default one)."""
    return str(_device_state(device)["device"].name).strip()


def vector_width(model: str, precision: str) -> int:
    """Samples per work-item of the vector bin kernel (``VW`` in sampler.cl).

    float32: 16 (one AVX-512 register). float64: 16 (two registers, whose independent chains
    overlap: ~8-13% faster for GGX and Blinn on pocl's CPU device; Beckmann NDF and VNDF, whose slopes
    now come from the table of :mod:`bsdfcheck.reference_impl.slope_table`, 1.2-1.4x against 8). ``model`` and
    ``precision`` stay arguments for the host's callers (8 was Beckmann's while its VNDF solved by Newton).
    """
    return 16


def _kernel_source(path: Path = KERNEL_PATH) -> str:
    """The kernel source with its ``#include "file"`` lines replaced by the files (recursively).

    sampler.cl includes sampler_lanes.cl twice, once per lane type (the one-body scheme described
    in sampler.cl). Inlining here, rather than passing ``-I`` to the compiler, keeps the build
    independent of the working directory and of compiler caches that do not track included files.
    ``#line`` directives keep the compiler's messages pointing at the right file and line.
    """
    lines = []
    for k, line in enumerate(path.read_text().splitlines(), start=1):
        m = _INCLUDE.match(line)
        if m is None:
            lines.append(line)
            continue
        lines += [f'#line 1 "{m.group(1)}"', _kernel_source(path.with_name(m.group(1))), f'#line {k + 1} "{path.name}"']
    return "\n".join(lines) + "\n"


def program_options(model: str, sampling: str, precision: str, vector_kernels: bool = True) -> list[str]:
    """The build options of sampler.cl for a model, sampling mode and precision; ``vector_kernels=False``
    (a device that is not a CPU, which never launches them: :class:`OpenCLSampler` ``vector``) leaves the
    ``*_vec`` kernels out, ~90 % of the program a GPU's driver would otherwise compile."""
    double = precision == "float64"
    options = [
        f"-DREAL={'double' if double else 'float'}",
        f"-DUSE_DOUBLE={1 if double else 0}",
        f"-DMODEL_GGX={int(model == 'ggx')}",
        f"-DMODEL_BECKMANN={int(model == 'beckmann')}",
        f"-DMODEL_BLINN={int(model == 'blinn')}",
        f"-DSAMPLING_VNDF={int(sampling == 'vndf')}",
        f"-DVW={vector_width(model, precision)}",
        # the Beckmann VNDF x-slope table's layout (reference_impl/slope_table.py)
        f"-DSLOPE_E={SLOPE_LAYOUT[precision][0]}",
        f"-DSLOPE_M={SLOPE_LAYOUT[precision][1]}",
        f"-DSLOPE_K={SLOPE_LAYOUT[precision][2]}",
    ]
    if not double:
        options.append("-cl-single-precision-constant")
    if not vector_kernels:
        options.append("-DVECTOR_KERNELS=0")
    return options


def _program(model: str, sampling: str, precision: str, device: int | None = None) -> Any:
    """Compile (once per process and device) the kernel for a model, sampling mode and precision.

    Raises :class:`~bsdfcheck.reference_impl.program_cache.KernelBuildError` where the device's compiler
    refuses the source (:func:`~bsdfcheck.reference_impl.program_cache.build_program` keeps the refusal, so a
    later sampler of this process does not compile again). The vector kernels are built for a CPU device only
    (:func:`program_options`)."""
    state = _device_state(device)
    vector_kernels = _kind(state["device"]) == "cpu"
    key = (model, sampling, precision, vector_kernels, state["index"])
    with _lock:
        prog = _programs.get(key)
    if prog is not None:
        return prog
    cl, ctx, _ = _context(device)
    prog = build_program(cl, ctx, state["device"], _kernel_source(),
                         program_options(model, sampling, precision, vector_kernels))
    with _lock:
        _programs[key] = prog
    return prog


def file_program(name: str, device: int | None = None) -> Any:
    """The program of the harness's own kernel file ``name`` (next to sampler.cl, built without options: the
    binning and cell-direction kernels) on device index ``device``, built once per process, from the kept
    device binary of :func:`~bsdfcheck.reference_impl.program_cache.build_program` where there is one.

    Raises :class:`~bsdfcheck.reference_impl.program_cache.KernelBuildError` where the device's compiler
    refuses it (``build_program`` keeps the refusal: it is not compiled again)."""
    from .program_cache import build_program  # looked up at the call (tests plant a refusing one)

    state = _device_state(device)
    key = (name, state["index"])  # as _program's: None and the default device's index are one device
    with _lock:
        prog = _file_programs.get(key)
    if prog is None:
        cl, ctx, _ = _context(device)
        prog = build_program(cl, ctx, state["device"], KERNEL_PATH.with_name(name).read_text(), [])
        with _lock:
            prog = _file_programs.setdefault(key, prog)
    return prog


def file_program_loaded(name: str) -> bool:
    """Whether :func:`file_program` has built ``name`` in this process (on any device)."""
    with _lock:
        return any(key[0] == name for key in _file_programs)


def _thread_kernel(cl: Any, prog: Any, name: str) -> Any:
    """Kernel ``name`` of ``prog``, one object per thread and program, shared by this thread's samplers.

    A new ``cl.Kernel`` object looks up its argument-setting code in pyopencl's on-disk invoker cache, which
    keeps nothing in memory (about 0.2 ms each; the stability check's ~30 samplers made ~190 such lookups per
    run, 0.03-0.04 s); samplers
    of one program (one model, sampling mode, precision and device: the materials a check sweeps) share
    one object instead. Per thread, not per process: a kernel object holds its arguments between
    ``set_args`` and the enqueue that captures them, so two threads calling one object could enqueue each
    other's arguments; within one thread each call sets every argument and enqueues at once. Entries go with
    their program (weak keys: a program rebuilt from another source gets its own kernels).
    """
    per_prog: weakref.WeakKeyDictionary[Any, dict[str, Any]] | None = getattr(_thread_kernels, "by_program", None)
    if per_prog is None:
        per_prog = _thread_kernels.by_program = weakref.WeakKeyDictionary()
    kernels = per_prog.get(prog)
    if kernels is None:
        kernels = per_prog[prog] = {}
    kernel = kernels.get(name)
    if kernel is None:
        kernel = kernels[name] = cl.Kernel(prog, name)
    return kernel


def _edges_ok(domain) -> bool:
    """Whether a domain's edges suit the search kernels: increasing, from 0 to 2 pi and -1 to 1."""
    p, z = domain.phi_edges, domain.z_edges
    return bool(
        len(p) >= 2 and len(z) >= 2 and np.all(np.diff(p) > 0.0) and np.all(np.diff(z) > 0.0)
        and p[0] == 0.0 and abs(p[-1] - 2.0 * np.pi) <= 1e-12 and z[0] == -1.0 and z[-1] == 1.0
    )


#: Fine bins per axis of the lookup table of non-uniform cells (``edge_index`` in sampler.cl).
EDGE_LUT_BINS = 1 << 13


def _edge_lut(edges: np.ndarray, n_lut: int = EDGE_LUT_BINS) -> tuple[np.ndarray, float, int]:
    """Lookup table of ``edge_index`` (sampler.cl): the cell of each fine bin's start, the scale
    ``n_lut / (e[-1] - e[0])`` and the step count ``fix`` (1 + the most edges inside one fine bin).

    Computed in the edges' own precision, so the kernel's ``(x - e[0]) * scale`` and the table
    agree on which fine bin a value starts; ``fix`` adds one step of slack for rounding.
    """
    e = np.asarray(edges)
    real = e.dtype.type
    scale = real(n_lut) / (e[-1] - e[0])
    starts = e[0] + np.arange(n_lut, dtype=e.dtype) / scale
    lut = np.clip(np.searchsorted(e, starts, side="right") - 1, 0, len(e) - 2).astype(np.uint32)
    # Edges per fine bin: by the fine bin each interior edge falls in.
    pos = np.clip(((e[1:-1] - e[0]) * scale).astype(np.int64), 0, n_lut - 1)
    most = int(np.bincount(pos, minlength=n_lut).max()) if len(pos) else 0
    return lut, float(scale), most + 2


@functools.lru_cache(maxsize=8)
def _unit_gauss_legendre(order: int) -> np.ndarray:
    """The ``order``-point Gauss-Legendre nodes on ``[0, 1]`` followed by their weights (``numpy.polynomial.
    legendre.leggauss`` mapped as the integrator's rule, harness/integration.py): the region kernels' ``GL``."""
    from numpy.polynomial.legendre import leggauss

    x, w = leggauss(order)
    gl = np.ascontiguousarray(np.concatenate([0.5 * (x + 1.0), 0.5 * w]), dtype=np.float64)
    gl.setflags(write=False)
    return gl


def _round_up(n: int, m: int) -> int:
    return max(m, (n + m - 1) // m * m)


def _seed_key(seed: int) -> int:
    """64-bit generator key from a seed: the splitmix64 finalizer of the seed (any int)."""
    z = (int(seed) * 0x9E3779B97F4A7C15 + 0x2545F4914F6CDD1D) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return z ^ (z >> 31)


def _is_uniform(edges: np.ndarray, lo: float, hi: float) -> bool:
    ref = np.linspace(lo, hi, len(edges))
    return bool(np.allclose(edges, ref, rtol=0.0, atol=1e-12))


def fused_rows(device: Any) -> int:
    """Histogram rows (work-items) of a fused launch on ``device``: :data:`FUSED_ROWS`, or
    :data:`FUSED_ROWS_PER_UNIT` per compute unit where that is more (over 8 compute units: a fixed 32
    would leave the cores of a larger CPU idle). The counts do not depend on it: the host sums the rows."""
    return max(FUSED_ROWS, FUSED_ROWS_PER_UNIT * int(getattr(device, "max_compute_units", 1) or 1))


def local_memory_bytes(device: Any) -> int:
    """The local memory of a work-group on ``device`` (bytes): where a histogram of 4-byte counters fits,
    an unfused :meth:`OpenCLSampler.histogram` counts in it (``local``)."""
    return int(getattr(device, "local_mem_size", 0) or 0)


class OpenCLSampler:
    """The reference conductor's sampler as an OpenCL kernel.

    On a device that is not a CPU the default is the scalar kernels (``vector=False``), for the
    histogram and the protocol rows alike: a GPU's lanes are its work-items, and a work-item of ``VW``
    float64 samples would need more registers than a GPU thread has. Its program has no vector kernels
    (:func:`program_options`), so ``vector=True`` there is a ValueError.

    Parameters
    ----------
    material : Material or dict
        A validated material (or a protocol dict).
    precision : {None, "float32", "float64"}
        Kernel arithmetic; ``None`` means float64 when the device supports it, else float32.
    vector : bool or None
        Whether :meth:`histogram` uses the vector bin kernel (``VW`` samples per work-item, the
        fast path, the default ``None``) or the scalar one (``False``), which gives the same counts
        and is used to test the vector one.
    fused : bool or None
        Whether :meth:`histogram` samples and counts in one kernel (``bin_count_kernel_vec``: each work-item
        counts into its own histogram row) or, without it, counts in local memory (``local``) or stores a bin
        per sample and counts in a second kernel (``bin_kernel_vec`` + ``count_kernel``). ``None`` (default):
        fused on a CPU device with the vector kernel, where it saves the bin buffer's write and second pass
        (one row per work-item would need a row per thread on a GPU). Every path gives the same counts.
    local : bool or None
        Whether an unfused :meth:`histogram` samples and counts in one scalar kernel whose work-groups count
        in local memory (``bin_count_local_kernel``), where the histogram fits the device's local memory;
        else the two kernels above. ``None`` (default): on a device that is not a CPU (a GPU).
    device : None, "auto", "cpu", "gpu" or int
        The OpenCL device (:func:`resolve_device`; ``bsdfcheck devices`` lists the indexes);
        ``None`` or ``"auto"``: the default device.

    Raises
    ------
    RuntimeError
        If no OpenCL device is available or float64 is asked of a device without it.
    DeviceError
        If ``device`` names a device that does not exist.
    KernelBuildError
        If the device's OpenCL compiler refuses the kernels (:mod:`~bsdfcheck.reference_impl.program_cache`).
    """

    def __init__(self, material: Material | dict, precision: str | None = None, vector: bool | None = None,
                 device: str | int | None = None, fused: bool | None = None, local: bool | None = None):
        self.material = material if isinstance(material, Material) else parse_material(material)
        self.device = resolve_device(device)
        if precision is None:
            precision = "float64" if device_has_fp64(self.device) else "float32"
        if precision not in ("float32", "float64"):
            raise ValueError(f"precision must be 'float32' or 'float64', got {precision!r}")
        if precision == "float64" and not device_has_fp64(self.device):
            raise RuntimeError("the OpenCL device has no float64 support")
        self.precision = precision
        self.dtype = np.dtype(np.float64 if precision == "float64" else np.float32)
        self._cl, self._ctx, self._queue = _context(self.device)
        on_cpu = _kind(_device_state(self.device)["device"]) == "cpu"
        if vector and not on_cpu:
            raise ValueError("vector=True needs a CPU device (other devices build the scalar kernels only)")
        self._prog = _program(self.material.model, self.material.sampling, precision, self.device)
        # Samples per work-item of the bin kernel: VW (sampler.cl) with the vector kernel, else 1.
        self._vector = on_cpu if vector is None else bool(vector)
        self._width = vector_width(self.material.model, precision) if self._vector else 1
        if fused is None:
            fused = self._vector and on_cpu
        elif fused and not self._vector:
            raise ValueError("fused histograms need the vector kernel (vector=True)")
        self._fused = bool(fused)
        self._local = (not on_cpu if local is None else bool(local)) and not self._fused
        # The kernels are the calling thread's objects, made on first use (_kernel, _k_bin, _k_count, ...).
        self._region: tuple[Any, Any] | None = None  # float64 pdf_region_kernel's program and parameters
        # The bin kernels take the Beckmann VNDF x-slope table of their wi (``ST``; other models: a
        # placeholder). False only for kernel sources older than the table (benchmarks/bench_kernels.py's
        # baseline), whose bin kernels have no such argument.
        self._slope_arg = True
        self._slope_buffers: dict[tuple[float, float], Any] = {}
        self._no_table = self._cl.Buffer(self._ctx, self._cl.mem_flags.READ_ONLY, self.dtype.itemsize)
        self._params = self._cl.Buffer(
            self._ctx,
            self._cl.mem_flags.READ_ONLY | self._cl.mem_flags.COPY_HOST_PTR,
            hostbuf=self._param_array(),
        )

    @property
    def counting(self) -> str:
        """How :meth:`histogram` counts: ``"rows"`` (fused, a row per work-item: a CPU's), ``"local"`` (in
        work-group local memory where the histogram fits it: a GPU's) or ``"buffer"`` (bin buffer + count kernel)."""
        return "rows" if self._fused else "local" if self._local else "buffer"

    @property
    def _k_bin(self) -> Any:
        """The bin kernel of :meth:`histogram` on uniform cells (vector or scalar, :attr:`_vector`)."""
        return self._kernel("bin_kernel_vec" if self._vector else "bin_kernel")

    @property
    def _k_bin_edges(self) -> Any:
        """The bin kernel of :meth:`histogram` on non-uniform cells (a search on the edges)."""
        return self._kernel("bin_edges_kernel_vec" if self._vector else "bin_edges_kernel")

    @property
    def _k_count(self) -> Any:
        """The kernel that adds a launch's bin indices into the histogram rows."""
        return self._kernel("count_kernel")

    @property
    def _k_bin_count(self) -> Any:
        """The fused sample-and-count kernel of :meth:`histogram` on uniform cells (:attr:`_fused`)."""
        return self._kernel("bin_count_kernel_vec")

    @property
    def _k_bin_count_local(self) -> Any:
        """The local-memory counting kernel of :meth:`histogram` on uniform cells (:attr:`_local`)."""
        return self._kernel("bin_count_local_kernel")

    @property
    def _k_bin_edges_count_local(self) -> Any:
        """The local-memory counting kernel of :meth:`histogram` on non-uniform cells."""
        return self._kernel("bin_edges_count_local_kernel")

    @property
    def _k_bin_edges_count(self) -> Any:
        """The fused sample-and-count kernel of :meth:`histogram` on non-uniform cells (:attr:`_fused`)."""
        return self._kernel("bin_edges_count_kernel_vec")

    def _param_array(self) -> np.ndarray:
        """Kernel parameters: ax, ay, phi scales, masking roughness, Fresnel (see sampler.cl)."""
        m = self.material
        if m.model == "blinn":
            # phi: normalize(sqrt(ey+2) cos psi, sqrt(ex+2) sin psi) (docs/math.md 2); masking with
            # Beckmann roughness sqrt(2/(e+2)) (docs/math.md 3).
            phx, phy = math.sqrt(m.ey + 2.0), math.sqrt(m.ex + 2.0)
            mx, my = math.sqrt(2.0 / (m.ex + 2.0)), math.sqrt(2.0 / (m.ey + 2.0))
        else:
            phx, phy, mx, my = m.ax, m.ay, m.ax, m.ay
        return np.array([m.ax, m.ay, phx, phy, mx, my, m.fresnel, 0.0], dtype=self.dtype)

    def stretched_angles(self, wi: np.ndarray) -> tuple[float, float]:
        """``(cos theta_i, sin theta_i)`` of ``wi`` stretched to unit roughness, as ``stretch_wi`` in
        sampler_lanes.cl (``normalize(ax wx, ay wy, wz)``; Heitz 2014, section 5), in float64 from ``wi``
        rounded to the kernel's precision: the direction the x-slope table is built for."""
        m = self.material
        wx, wy, wz = (float(self.dtype.type(v)) for v in np.asarray(wi, dtype=np.float64).reshape(3))
        sx, sy = m.ax * wx, m.ay * wy
        inv = 1.0 / math.sqrt(sx * sx + sy * sy + wz * wz)
        wsx, wsy = sx * inv, sy * inv
        return wz * inv, math.sqrt(wsx * wsx + wsy * wsy)

    def _slope_table(self, cos_i: float, sin_i: float) -> Any:
        """The device buffer of the x-slope table of a stretched ``wi`` (:func:`slope_table.slope_table`),
        kept per direction (a few; a check samples one ``wi`` many times)."""
        from .slope_table import slope_table

        key = (float(cos_i), float(sin_i))
        buf = self._slope_buffers.get(key)
        if buf is None:
            table = np.ascontiguousarray(slope_table(key[0], key[1], self.precision), dtype=self.dtype)
            mf = self._cl.mem_flags
            buf = self._cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=table)
            if len(self._slope_buffers) >= 16:
                self._slope_buffers.pop(next(iter(self._slope_buffers)))
            self._slope_buffers[key] = buf
        return buf

    def _table_args(self, wi: np.ndarray) -> tuple:
        """The ``ST`` argument of the bin kernels for ``wi``: the table (Beckmann VNDF) or a placeholder."""
        if not self._slope_arg:
            return ()
        m = self.material
        if m.model == "beckmann" and m.sampling == "vndf":
            return (self._slope_table(*self.stretched_angles(wi)),)
        return (self._no_table,)

    def _to_real(self, a: np.ndarray, unit: bool = False) -> np.ndarray:
        out = np.ascontiguousarray(a, dtype=self.dtype)
        if unit and self.dtype == np.float32:
            # Rounding may reach 1.0; keep random numbers in [0, 1) like the kernel's generator.
            out = np.minimum(out, np.float32(1.0 - 2.0**-24))
        return out

    def _edge_args(self, edges: np.ndarray) -> tuple:
        """Kernel arguments of one axis of non-uniform cells (``EDGE_ARGS`` in sampler.cl)."""
        cl = self._cl
        mf = cl.mem_flags
        e = np.ascontiguousarray(edges, dtype=self.dtype)
        lut, scale, fix = _edge_lut(e)
        return (cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=e), np.uint32(len(e)),
                cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lut), np.uint32(len(lut)),
                self.dtype.type(scale), np.uint32(fix))

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample outgoing directions for explicit random numbers.

        Same semantics as :meth:`bsdfcheck.reference_impl.bsdf.ConductorBSDF.sample` (height-correlated G2,
        ``F = material.fresnel``); failed samples have ``pdf = weight = 0`` and ``wo`` the mirror
        of ``wi``.

        Parameters
        ----------
        wi : (N, 3) array
            Incident directions (local frame); or one ``(3,)`` direction for every row.
        u : (N, 2) array
            Random numbers in [0, 1).

        Returns
        -------
        wo : (N, 3) float64 array
        pdf : (N,) float64 array
        weight : (N,) float64 array
        """
        wi_r = self._to_real(np.asarray(wi, dtype=np.float64).reshape(-1, 3))
        u_r = self._to_real(np.asarray(u, dtype=np.float64).reshape(-1, 2), unit=True)
        n = len(u_r)
        if len(wi_r) not in (1, n):
            raise ValueError(f"wi has {len(wi_r)} rows, u has {n}")
        if n == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
        wo = np.empty((n, 3), dtype=self.dtype)
        pdf = np.empty(n, dtype=self.dtype)
        weight = np.empty(n, dtype=self.dtype)
        one = len(wi_r) == 1
        m = self.material
        if one and n > 1 and n < TABLE_MIN_ROWS and m.model == "beckmann" and m.sampling == "vndf":
            # building the table does not pay for few rows: the per-row Newton solve. By the row count alone,
            # not by whether this process has the table already (a chi2 histogram of the same wi builds it): the
            # two paths differ in the last bits, and a task's results must not depend on what ran before it.
            wi_r, one = np.ascontiguousarray(np.broadcast_to(wi_r, (n, 3))), False
        # One wi (stride 0): Beckmann VNDF reads its slopes from the table of that wi, as the histogram.
        st = self._table_args(wi_r[0])[0] if one and self._slope_arg else self._no_table
        outs = [self._host_buffer(a, write=True) for a in (wo, pdf, weight)]
        self._rows_launch("sample_kernel", n, (self._host_buffer(wi_r), np.uint32(0 if one else 3),
                                               self._host_buffer(u_r), self._params, *outs), (st,))
        for d, a in zip(outs, (wo, pdf, weight), strict=True):
            self._read_back(d, a)
        return tuple(a.astype(np.float64, copy=False) for a in (wo, pdf, weight))  # type: ignore[return-value]

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """:meth:`ConductorBSDF.pdf <bsdfcheck.reference_impl.bsdf.ConductorBSDF.pdf>` per row in the kernel
        (``pdf_kernel``: ``pdf_wo`` of sampler_lanes.cl, the pdf of :meth:`integrate_regions` too).

        Parameters
        ----------
        wi, wo : (N, 3) arrays
            Incident and outgoing directions; ``wi`` may also be one ``(3,)`` direction for every row.

        Returns
        -------
        (N,) float64 array
        """
        return self._pair_kernel("pdf_kernel", wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """:meth:`ConductorBSDF.eval <bsdfcheck.reference_impl.bsdf.ConductorBSDF.eval>` (height-correlated
        G2, ``F = material.fresnel``) per row in the kernel (``eval_kernel``: ``brdf_of`` of sampler.cl,
        which :meth:`sample`'s weight uses too). Arguments as :meth:`pdf`."""
        return self._pair_kernel("eval_kernel", wi, wo)

    def _host_buffer(self, a: np.ndarray, write: bool = False) -> Any:
        """A device buffer over the host array ``a`` (``USE_HOST_PTR``: on a CPU device no copy, on a GPU
        the driver's transfer); ``write``: the kernel's output, synchronized into ``a`` by :meth:`_read_back`.
        ``a`` must stay alive until then."""
        mf = self._cl.mem_flags
        return self._cl.Buffer(self._ctx, (mf.WRITE_ONLY if write else mf.READ_ONLY) | mf.USE_HOST_PTR, hostbuf=a)

    def _read_back(self, d_out: Any, out: np.ndarray) -> None:
        """Make the kernel's writes to the ``USE_HOST_PTR`` buffer ``d_out`` visible in ``out`` (map, unmap)."""
        mapped, _ev = self._cl.enqueue_map_buffer(self._queue, d_out, self._cl.map_flags.READ, 0, out.shape, out.dtype)
        mapped.base.release(self._queue)
        self._queue.finish()

    def _pair_kernel(self, name: str, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``name(wi, wi_stride, wo, P, out, ...)`` on rows of ``wo`` (``wi``: rows, or one row: stride 0)."""
        wo_r = self._to_real(np.asarray(wo, dtype=np.float64).reshape(-1, 3))
        wi_r = self._to_real(np.asarray(wi, dtype=np.float64).reshape(-1, 3))
        n = len(wo_r)
        if len(wi_r) not in (1, n):
            raise ValueError(f"wi has {len(wi_r)} rows, wo has {n}")
        out = np.empty(n, dtype=self.dtype)
        if n == 0:
            return out.astype(np.float64)
        stride = np.uint32(3 if len(wi_r) == n and n > 1 else 0)
        d_wi, d_wo, d_out = self._host_buffer(wi_r), self._host_buffer(wo_r), self._host_buffer(out, write=True)
        self._rows_launch(name, n, (d_wi, stride, d_wo, self._params, d_out))
        self._read_back(d_out, out)
        return out.astype(np.float64, copy=False)

    def _rows_launch(self, name: str, n: int, args: tuple, after: tuple = ()) -> None:
        """Launch the per-row kernel pair of ``name`` on ``n`` rows (sampler.cl, "per-row protocol calls"):
        ``name_vec(*args, nv, *after)`` on the ``nv = n // VW`` full vectors of rows, then the scalar
        ``name(*args, n, *after, first)`` on the ``n % VW`` rows left, from ``first = VW nv``; without the vector
        kernels (``vector=False``: a GPU's default) the scalar one on every row."""
        width = vector_width(self.material.model, self.precision) if self._vector else 0
        nv = n // width if width else 0
        for kname, rows, tail in ((name + "_vec", nv, (np.uint32(nv), *after)),
                                  (name, n - nv * width, (np.uint32(n), *after, np.uint32(nv * width)))):
            if rows == 0:
                continue
            local = LOCAL_SIZE_VEC if kname.endswith("_vec") else LOCAL_SIZE
            self._kernel(kname)(self._queue, (_round_up(rows, local),), (local,), *args, *tail)

    def _kernel(self, name: str) -> Any:
        """Kernel ``name`` of this sampler's program: the calling thread's object (:func:`_thread_kernel`)."""
        return _thread_kernel(self._cl, self._prog, name)

    def beckmann_slopes(self, cos_i: float, sin_i: float, u: np.ndarray, table: bool = True) -> np.ndarray:
        """The visible standard-Beckmann slopes ``(x~, y~)`` of the kernel's VNDF sampler (``slope_kernel``).

        For a stretched incident direction with ``(cos theta_i, sin theta_i)`` and random numbers
        ``u`` (N, 2): ``x~`` solves the visible x-slope CDF at ``u[:, 0]``, ``y~ = erfinv(2 u[:, 1] - 1)``
        (docs/math.md 2), as :func:`bsdfcheck.reference_impl.distributions._beckmann_visible_slope_x`.
        ``table``: ``x~`` from the table of ``(cos_i, sin_i)`` as the histogram kernels read it
        (:mod:`bsdfcheck.reference_impl.slope_table`), else by the Newton solve of :meth:`sample`.

        Returns
        -------
        (N, 2) float64 array

        Raises
        ------
        ValueError
            If the material is not Beckmann with visible-normal sampling.
        """
        m = self.material
        if m.model != "beckmann" or m.sampling != "vndf":
            raise ValueError("beckmann_slopes needs a Beckmann material with sampling=vndf")
        u_r = self._to_real(np.asarray(u, dtype=np.float64).reshape(-1, 2), unit=True)
        real = self.dtype.type
        st = self._slope_table(float(real(cos_i)), float(real(sin_i))) if table else self._no_table
        return self._rows_kernel("slope_kernel", u_r, 2, before=(real(cos_i), real(sin_i)),
                                 after=(st, np.uint32(bool(table))))

    def kernel_math(self, x: np.ndarray) -> np.ndarray:
        """The kernel's inline math at ``x`` in this sampler's precision (``math_kernel``, for tests).

        Returns
        -------
        (N, 7) float64 array
            Columns ``exp(x)``, ``expm1(min(x, 0))``, ``log(x)``, ``log1p(-x)``, ``erfinv(2 x - 1)``, ``erfc(x)``
            and ``exp(-x^2)`` as sampler_lanes.cl computes them (``exp_i``, ``expm1_neg_i``, ``log_i``, ``log1m_i``,
            ``slope_y_of``, ``erfc_exp_i``'s two values; docs/math.md 8).
        """
        x_r = np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel(), dtype=self.dtype)
        return self._rows_kernel("math_kernel", x_r, 7)

    def _rows_kernel(self, name: str, rows: np.ndarray, width: int, before: tuple = (),
                     after: tuple = ()) -> np.ndarray:
        """Run the one-row-per-work-item kernel ``name(*before, rows, out, n, *after)``; ``(n, width)`` float64."""
        cl = self._cl
        n = len(rows)
        out = np.empty((n, width), dtype=self.dtype)
        if n == 0:
            return out.astype(np.float64)
        mf = cl.mem_flags
        d_in = cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=rows)
        d_out = cl.Buffer(self._ctx, mf.WRITE_ONLY, out.nbytes)
        self._kernel(name)(self._queue, (_round_up(n, LOCAL_SIZE),), (LOCAL_SIZE,), *before, d_in, d_out,
                           np.uint32(n), *after)
        cl.enqueue_copy(self._queue, out, d_out)
        self._queue.finish()
        return out.astype(np.float64)

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain, chunk: int | None = None,
                  progress: Callable[[int], None] | None = None) -> np.ndarray:
        """Sample ``n`` directions for one ``wi`` in the kernel and bin them into ``domain``.

        Random numbers come from splitmix64 of ``(seed, sample index)`` (53-bit uniforms in
        float64, 24-bit in float32), so the result depends only on ``seed``, not on ``chunk``.

        Parameters
        ----------
        wi : (3,) array
            Incident direction.
        n : int
            Number of samples (any size: launched in chunks of ``chunk`` samples).
        seed : int
            Seed of the counter-based generator.
        domain : bsdfcheck.domain.Domain
            Uniform ``(phi, z)`` grid without a frame rotation.
        chunk : int or None
            Samples per launch (at most ``MAX_CHUNK``; with the bin buffer, device memory 4 bytes per sample);
            ``None``: ``FUSED_CHUNK`` for the fused kernels, ``LOCAL_CHUNK`` for local counting, else ``CHUNK``.
        progress : callable or None
            ``progress(m)`` with the samples of the launches the device has finished since the last call,
            as the host waits for them (at most :data:`IN_FLIGHT_SAMPLES` ahead, and at each read-back);
            the calls add up to ``n``.

        Returns
        -------
        (domain.n_cells + 1,) int64 array
            Counts per cell in ``Domain.cell_index`` order; the last entry counts failed samples
            (``wi_z <= 0``, ``wo_z <= 0``, ``wi.h <= 0``, non-finite ``wo``, horizon ``h``).

        Raises
        ------
        ValueError
            If the domain is rotated or its edges are not uniform.
        """
        if domain.frame is not None:
            raise ValueError("OpenCL histogram needs an unrotated domain")
        uniform = _is_uniform(domain.phi_edges, 0.0, 2.0 * np.pi) and _is_uniform(domain.z_edges, -1.0, 1.0)
        if not uniform and not _edges_ok(domain):
            raise ValueError("OpenCL histogram needs increasing phi edges on [0, 2 pi] and z edges on [-1, 1]")
        cl = self._cl
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        n_cells = domain.n_cells
        total = np.zeros(n_cells + 1, dtype=np.int64)
        if n == 0:
            return total
        n_bins = n_cells + 1
        dev = _device_state(self.device)["device"]
        fused = self._fused
        # Local counting where the work-group's histogram fits the device's local memory (a GPU's path).
        local_count = self._local and 4 * n_bins <= local_memory_bytes(dev)
        if chunk is None:
            chunk = FUSED_CHUNK if fused else LOCAL_CHUNK if local_count else CHUNK
        chunk = max(LOCAL_SIZE, min(int(chunk), MAX_CHUNK))
        # At least two launches queued, so the device never waits for the host to launch the next one.
        in_flight = max(IN_FLIGHT_SAMPLES, 2 * chunk)
        wi = np.asarray(wi, dtype=np.float64).reshape(3)
        wx, wy, wz = (self.dtype.type(v) for v in wi)
        width = self._width
        local = LOCAL_SIZE_VEC if self._vector else LOCAL_SIZE
        # Fused: fused_rows rows and no bin buffer; local counting: one row, no bin buffer; else the bin
        # indices of one launch (padded to the global size; only the first m are counted) and COUNT_LANES
        # rows. The host sums the rows.
        rows = fused_rows(dev) if fused else 1 if local_count else COUNT_LANES
        if not fused and not local_count:
            d_bins = cl.Buffer(self._ctx, cl.mem_flags.READ_WRITE, 4 * width * _round_up(-(-chunk // width), local))
        host = np.zeros((rows, n_bins), dtype=np.uint32)
        d_hist = cl.Buffer(self._ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=host)
        key = np.uint64(_seed_key(seed))
        st = self._table_args(wi)
        if uniform:
            k_bin = self._k_bin_count if fused else self._k_bin_count_local if local_count else self._k_bin
            cells = (np.uint32(domain.n_phi), np.uint32(domain.n_z))
        else:
            # Non-uniform (lobe-adapted) cells: the same samples, binned by a search on the edges.
            k_bin = (self._k_bin_edges_count if fused else self._k_bin_edges_count_local if local_count
                     else self._k_bin_edges)
            cells = self._edge_args(domain.phi_edges) + self._edge_args(domain.z_edges)
        if local_count:
            groups = LOCAL_GROUPS_PER_UNIT * int(getattr(dev, "max_compute_units", 1) or 1)
            # LOCAL_SIZE, or fewer where the kernel's registers allow fewer work-items per group on the device.
            size = min(LOCAL_SIZE, int(k_bin.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev)))
        done = 0
        pending = 0
        # Launches on the device not yet waited for: (event of its count kernel, samples).
        queued: collections.deque[tuple[Any, int]] = collections.deque()
        ahead = 0
        while done < n:
            m = min(chunk, n - done)
            while queued and ahead + m > in_flight:
                event, k = queued.popleft()
                event.wait()  # returns to Python: a pending signal handler runs here
                ahead -= k
                if progress is not None:
                    progress(k)
            if fused:
                # `rows` work-items (one per work-group), each sampling per_item vectors into its row.
                n_vec = -(-m // width)
                per_item = -(-n_vec // rows)
                event = k_bin(
                    self._queue, (-(-n_vec // per_item),), (1,),
                    wx, wy, wz, self._params, *st, key, np.uint64(done), *cells,
                    np.uint32(m), np.uint32(per_item), np.uint32(n_bins), d_hist,
                )  # fmt: skip
            elif local_count:
                # `groups` work-groups of `size` work-items, each taking every global-size-th sample.
                event = k_bin(
                    self._queue, (groups * size,), (size,),
                    wx, wy, wz, self._params, *st, key, np.uint64(done), *cells,
                    np.uint32(m), np.uint32(n_bins), d_hist, cl.LocalMemory(4 * n_bins),
                )  # fmt: skip
            else:
                k_bin(
                    self._queue, (_round_up(-(-m // width), local),), (local,),
                    wx, wy, wz, self._params, *st, key, np.uint64(done), *cells, d_bins,
                )  # fmt: skip
                event = self._k_count(
                    self._queue, (COUNT_LANES,), (1,),
                    d_bins, np.uint32(m), np.uint32(-(-m // COUNT_LANES)), np.uint32(n_bins), d_hist,
                )  # fmt: skip
            queued.append((event, m))
            ahead += m
            done += m
            pending += m
            if pending + chunk > READBACK_EVERY or done >= n:
                cl.enqueue_copy(self._queue, host, d_hist)  # blocking: every launch so far is done
                total += host.sum(axis=0, dtype=np.int64)
                if progress is not None and queued:
                    progress(sum(k for _, k in queued))
                queued.clear()
                ahead = 0
                pending = 0
                if done < n:
                    cl.enqueue_fill_buffer(self._queue, d_hist, np.uint32(0), 0, host.nbytes)
        self._queue.finish()
        return total

    def integrate_regions(self, wi: np.ndarray, regions: np.ndarray, order: int) -> np.ndarray:
        """The integrator's tensor Gauss-Legendre rule of ``pdf(wi, .)`` on regions of the ``(phi, s)`` chart.

        The kernel counterpart of :class:`bsdfcheck.integration._Evaluator` for the chart of
        :meth:`bsdfcheck.domain.Domain.points` without a frame rotation (``z = tag (1 - s^2)``,
        measure ``2 s``): the same nodes, weights and pdf (:meth:`ConductorBSDF.pdf`'s formulas), in
        float64 whatever :attr:`precision` is, so the sums agree with the numpy path to rounding
        (docs/math.md 5; tests/reference_impl/test_opencl.py measures it).

        Parameters
        ----------
        wi : (3,) array
            Incident direction.
        regions : (R, 5) array
            Rows ``(u0, u1, v0, v1, tag)`` (:meth:`~bsdfcheck.domain.Domain.integration_regions`).
        order : int
            Gauss-Legendre points per dimension.

        Returns
        -------
        (R,) float64 array
            The rule's value per region.

        Raises
        ------
        RuntimeError
            If the device has no float64.
        """
        wx, wy, wz = (np.float64(v) for v in np.asarray(wi, dtype=np.float64).reshape(3))
        return self._region_sums("pdf_region_kernel", (wx, wy, wz), regions, order)

    def integrate_weak_regions(self, wo: np.ndarray, frame: np.ndarray | None, regions: np.ndarray,
                               order: int) -> np.ndarray:
        """The integrator's tensor Gauss-Legendre rule of the weak white furnace's integrand
        ``G1(wo, h) max(0, wo.h) D(h)`` (Heitz 2014, JCGT 3(2), eq. 12) on regions of the ``(phi, s)`` chart
        of a domain rotated by ``frame`` (``weak_region_kernel`` of sampler.cl).

        The kernel counterpart of :func:`bsdfcheck.integration.rule_sums` on that integrand with this
        material's distribution: the same nodes (``h = local @ frame``, :func:`bsdfcheck.domain.rotate_columns`)
        and weights, the kernel's ``D`` and ``Lambda`` (those of :meth:`eval`), in float64 whatever
        :attr:`precision` is; the sums agree with numpy's to rounding (tests/reference_impl/test_opencl_speed.py).
        ``wo``: the furnace's (unit) direction; ``frame``: the domain's rotation
        (:attr:`bsdfcheck.domain.Domain.frame`, ``None``: none); ``regions``, ``order``, the result and the
        error as :meth:`integrate_regions`'s.
        """
        ox, oy, oz = (np.float64(v) for v in np.asarray(wo, dtype=np.float64).reshape(3))
        fr = np.ascontiguousarray(np.eye(3) if frame is None else frame, dtype=np.float64).reshape(9)
        d_frame = self._cl.Buffer(self._ctx, self._cl.mem_flags.READ_ONLY | self._cl.mem_flags.COPY_HOST_PTR,
                                  hostbuf=fr)
        head = (ox, oy, oz, d_frame)
        reg = np.asarray(regions, dtype=np.float64).reshape(-1, 5)
        # Whole vectors of regions by weak_region_kernel_vec (a CPU device's), the rest one per work-item.
        nv = len(reg) - len(reg) % vector_width(self.material.model, "float64") if self._vector else 0
        if nv == 0:
            return self._region_sums("weak_region_kernel", head, reg, order)
        out = self._region_sums("weak_region_kernel", head, reg[nv:], order)
        return np.concatenate([self._region_sums("weak_region_kernel", head, reg[:nv], order, vector=True), out])

    def _region_sums(self, name: str, head: tuple, regions: np.ndarray, order: int,
                     vector: bool = False) -> np.ndarray:
        """Launch the float64 region kernel ``name`` (``pdf_region_kernel``, ``weak_region_kernel``) with its
        leading arguments ``head``, then ``P, regions, n, order, GL, out``: one work-item per region, the
        Gauss-Legendre nodes and weights on ``[0, 1]`` (``numpy.polynomial.legendre.leggauss``, as the
        integrator's rule). ``vector``: the regions a multiple of ``VW`` of them, by ``name_vec`` (``VW`` per
        work-item from the regions' columns, ``n`` their count)."""
        if not device_has_fp64(self.device):
            raise RuntimeError("the OpenCL device has no float64 support")
        cl = self._cl
        if self._region is None:
            prog = _program(self.material.model, self.material.sampling, "float64", self.device)
            params = self._param_array().astype(np.float64)
            mf = cl.mem_flags
            self._region = (prog, cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=params))
        prog, d_params = self._region
        reg = np.ascontiguousarray(regions, dtype=np.float64).reshape(-1, 5)
        r = len(reg)
        out = np.empty(r, dtype=np.float64)
        if r == 0:
            return out
        items = r
        if vector:
            width = vector_width(self.material.model, "float64")
            assert r % width == 0, "the vector region kernel takes whole vectors of regions"
            name, reg, items = name + "_vec", np.ascontiguousarray(reg.T), r // width
        kernel = _thread_kernel(cl, prog, name)
        gl = _unit_gauss_legendre(int(order))
        mf = cl.mem_flags
        d_reg = cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=reg)
        d_gl = cl.Buffer(self._ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=gl)
        d_out = cl.Buffer(self._ctx, mf.WRITE_ONLY, out.nbytes)
        kernel(
            self._queue, (_round_up(items, LOCAL_SIZE_VEC),), (LOCAL_SIZE_VEC,),
            *head, d_params, d_reg, np.uint32(r), np.uint32(order), d_gl, d_out,
        )  # fmt: skip
        cl.enqueue_copy(self._queue, out, d_out)
        self._queue.finish()
        return out
