"""Directions drawn from a proposal over a domain's cells: the furnace check's Monte Carlo directions.

A row's two random numbers pick a cell ``c`` of a cdf over the cells (``np.searchsorted(cdf, x cdf[-1],
"right")``, the last cell at most) and a point uniform in the cell's ``(phi, z)`` rectangle, whose
direction is :meth:`Domain.direction <bsdfcheck.domain.Domain.direction>`'s: the density over solid
angle is the cell's probability over its area (``d omega = dz dphi``, docs/math.md 1).
:func:`numpy_directions` is that step in numpy (the reference, and what runs without OpenCL);
:class:`CellDirections` runs it in an OpenCL kernel (``reference_impl/kernels/cell_directions.cl``) on
the same arrays, in one pass instead of about fifteen numpy passes with libm's sin and cos.

The kernel's cells equal numpy's exactly (the same comparisons of the same doubles). Its directions
are within about an ulp of numpy's (1 eps measured at 2^20 rows, 1.25 eps with a rotated frame):
``phi``, ``z``, ``sin theta`` and the frame's rotation round as numpy's separate operations, but ``cos``
and ``sin`` are fdlibm's polynomials rather than libm's. A furnace estimate is therefore the same in
every process, and differs from the numpy path's in its last digits only
(tests/checks/test_cell_directions.py bounds both).

Domains the kernel serves: any whose ``direction`` is :class:`~bsdfcheck.domain.Domain`'s (the sphere
grid and the lobe-adapted grids, rotated or not); others (the slope chart) take numpy.

The same kernel file makes reciprocity's stratified directions from its Sobol points
(:class:`StratifiedDirections`, the numpy code of ``checks.reciprocity._directions_into`` in one pass; option
``reciprocity_directions``): the same operations, rounded alike, but OpenCL's ``exp`` and fdlibm's ``cos`` and
``sin``, so within a few ulps of numpy's (``z`` exactly where ``cos theta`` is the uniform coordinate).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .domain import Domain

#: Option ``furnace_directions = auto`` takes the kernel from this many samples on. Decided from the
#: sample count alone (not from what the process has loaded), so a run gives the same estimate in every
#: process, a ``--jobs`` worker's included. Below it the numpy path (~0.09 s per 1e6 rows here) costs less
#: than importing pyopencl and loading the kernel in a fresh process (~0.07-0.09 s).
KERNEL_MIN_SAMPLES = 1 << 19
#: Work-group size of the kernel; the global size is rounded up to a multiple of it.
LOCAL_SIZE = 64
#: Rows per work-item of the vector kernel (``VW`` in cell_directions.cl).
VW = 8
#: Rows of :func:`numpy_directions` computed at once (their temporaries stay in cache).
BLOCK = 1 << 14


class GuideSearch:
    """``np.searchsorted(cdf, x, side="right")`` for many ``x``, exactly, through a guide table.

    A table of ``BUCKETS * len(cdf)`` buckets over ``[cdf[0], cdf[-1]]`` holds, per bucket, the count of
    ``cdf`` entries <= its left edge (the guide table of Chen & Asau 1974, "On generating random
    variates from an empirical distribution"); an ``x`` starts from its bucket's count and adds the
    entries up to ``x``, a fixed ``steps`` times. The answer is the searchsorted count by
    construction (every step adds ``cdf[r] <= x`` for the next entry; an ``x`` whose bucket edge is
    above it, by rounding or below ``cdf[0]``, or whose steps did not reach past it is searchsorted);
    where a bucket holds too many entries, all are searchsorted.
    """

    #: buckets per cdf entry (the furnace's defensive mixture, every entry >= 1/10 of the mean, takes 2 or 3 steps)
    BUCKETS = 16
    #: the most linear steps a search may take before :meth:`__call__` calls searchsorted instead
    MAX_STEPS = 6
    #: below this many entries searchsorted's binary search stays in cache and is the faster
    MIN_ENTRIES = 64

    def __init__(self, cdf: np.ndarray):
        self.cdf = np.asarray(cdf, dtype=np.float64)
        k = self.BUCKETS * len(self.cdf)
        lo, hi = (float(self.cdf[0]), float(self.cdf[-1])) if k else (0.0, 0.0)
        self.lo, self.scale, self.k = lo, (k / (hi - lo) if hi > lo else 0.0), k
        self.edges = lo + np.arange(k + 1) / self.scale if self.scale > 0.0 else np.full(k + 1, lo)
        self.start = np.searchsorted(self.cdf, self.edges, side="right")  # entries <= each bucket's left edge
        self.padded = np.append(self.cdf, np.inf)  # cdf[r] for r = len(cdf): never <= x
        # from bucket j's count to the count of any x below bucket j + 2's left edge (one bucket of rounding)
        reach = self.start[np.minimum(np.arange(k) + 2, k)] - self.start[np.arange(k)]
        self.steps = int(reach.max()) if k else 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.scale == 0.0 or self.steps > self.MAX_STEPS or len(self.cdf) < self.MIN_ENTRIES:
            return np.searchsorted(self.cdf, x, side="right")
        with np.errstate(invalid="ignore"):  # NaN: any bucket, searchsorted below
            j = ((x - self.lo) * self.scale).astype(np.intp)
        np.clip(j, 0, self.k - 1, out=j)
        ok = self.edges[j] <= x
        r = self.start[j]  # every entry <= edges[j] <= x counts
        for _ in range(self.steps):
            r += self.padded[r] <= x
        # Exact by construction where edges[j] <= x and the steps reached the first entry above x;
        # elsewhere (x below cdf[0], NaN, a rounding that put the bucket's edge above x) searchsorted answers.
        ok &= self.padded[r] > x
        if not ok.all():
            redo = ~ok
            r[redo] = np.searchsorted(self.cdf, x[redo], side="right")
        return r


class CellTable:
    """A proposal over ``domain``'s cells: the cdf of the cells' probabilities and their ``(phi, z)`` rectangles.

    Parameters
    ----------
    domain : bsdfcheck.domain.Domain
        The cells (``cell_bounds`` rows ``(phi0, phi1, z0, z1)``) and the direction of a point.
    q : numpy.ndarray
        Each cell's probability (``n_cells``, summing to 1 up to rounding).
    """

    def __init__(self, domain: Domain, q: np.ndarray):
        bounds = domain.cell_bounds()
        self.domain = domain
        self.cdf = np.cumsum(np.asarray(q, dtype=np.float64))
        self.search = GuideSearch(self.cdf)  # np.searchsorted(cdf, x, side="right"), exactly
        # The cells' corners and widths as 1-D arrays (a 1-D gather per column: ~3x faster than rows of
        # bounds; the widths are the same differences, so the same values).
        self.phi0, self.dphi = bounds[:, 0].copy(), bounds[:, 1] - bounds[:, 0]
        self.z0, self.dz = bounds[:, 2].copy(), bounds[:, 3] - bounds[:, 2]


def numpy_directions(table: CellTable, x: np.ndarray, r: np.ndarray, cell: np.ndarray, wo: np.ndarray) -> None:
    """Cells and directions of rows ``x`` (``m``) and ``r`` (``m x 2``) of uniform numbers in ``[0, 1)``, into
    ``cell`` (``m``, integers) and ``wo`` (``m x 3``); ``x`` is scaled in place (by ``cdf[-1]``)."""
    x *= table.cdf[-1]
    cell[...] = table.search(x)
    np.minimum(cell, len(table.cdf) - 1, out=cell)
    # Every operation is elementwise, so each row's values are those of the whole batch's expressions.
    for b in range(0, len(x), BLOCK):
        cb, rb = cell[b:b + BLOCK], r[b:b + BLOCK]
        wo[b:b + BLOCK] = table.domain.direction(table.phi0[cb] + table.dphi[cb] * rb[:, 0],
                                                 table.z0[cb] + table.dz[cb] * rb[:, 1])


def kernel_serves(domain: Any) -> bool:
    """Whether the kernel computes ``domain``'s directions: its ``direction`` is :class:`Domain`'s."""
    return isinstance(domain, Domain) and type(domain).direction is Domain.direction


def _program(device: int | None):
    """The kernel's program on ``device``, built once per process
    (:func:`bsdfcheck.reference_impl.opencl_backend.file_program`; raises its
    :class:`~bsdfcheck.reference_impl.program_cache.KernelBuildError` where the compiler refuses it)."""
    from .reference_impl.opencl_backend import file_program

    return file_program("cell_directions.cl", device)


def kernel_backend(n: int, mode: str = "auto", device: int | None = None) -> str:
    """``opencl`` or ``numpy``: whether this file's kernels make the directions of a check of ``n`` samples
    (or pairs) under its option ``mode`` (``furnace_directions``, ``reciprocity_directions``): ``auto``, the
    kernel from :data:`KERNEL_MIN_SAMPLES` on (decided from the count alone, so every process of a run takes
    the same path); ``opencl``, wherever it can run; ``numpy``. Without a float64 CPU device, ``numpy``."""
    from .binning import binning_device, opencl_binning_available

    if mode == "numpy" or (mode == "auto" and n < KERNEL_MIN_SAMPLES):
        return "numpy"
    device = binning_device() if device is None else device
    return "opencl" if device is not None and opencl_binning_available(device) else "numpy"


def backend_for(domain: Any, n: int, mode: str = "auto", device: int | None = None) -> str:
    """``opencl`` or ``numpy``: how :class:`CellDirections` makes ``n`` rows' directions on ``domain``
    under option ``furnace_directions = mode``: :func:`kernel_backend`'s answer, and ``numpy`` for a domain
    the kernel does not serve."""
    return kernel_backend(n, mode, device) if kernel_serves(domain) else "numpy"


def _launch_rows(kernels: tuple[Any, Any], queue: Any, args: list[Any], m: int,
                 outputs: list[tuple[Any, np.ndarray]]) -> None:
    """Run a kernel pair of this file over ``m`` rows: the ``_vec`` kernel (``kernels[1]``, :data:`VW` rows per
    work-item) over the whole vectors, with ``args`` and the work-item count, the scalar one (``kernels[0]``)
    over the rows left, with ``args``, ``m`` and its first row; then map each ``(buffer, array)`` of
    ``outputs`` (``USE_HOST_PTR`` buffers) and unmap it, which makes the kernels' writes visible in the arrays."""
    import pyopencl as cl

    kernel, kernel_vec = kernels
    n_vec = m // VW
    if n_vec:
        kernel_vec(queue, (-(-n_vec // LOCAL_SIZE) * LOCAL_SIZE,), (LOCAL_SIZE,), *args, np.uint32(n_vec))
    if m > VW * n_vec:  # the rows left, one per work-item
        kernel(queue, (VW,), (1,), *args, np.uint32(m), np.uint32(VW * n_vec))
    for buf, a in outputs:
        mapped, _ev = cl.enqueue_map_buffer(queue, buf, cl.map_flags.READ, 0, a.shape, a.dtype)
        mapped.base.release(queue)
    queue.finish()


class CellDirections:
    """Makes the cells and directions of batches of rows, in the OpenCL kernel where it can.

    ``CellDirections(table, backend)(x, r, cell, wo)`` per batch: :func:`numpy_directions`'s cells
    exactly and its directions to a few ulps (module docstring). A device whose compiler refuses the
    kernel gets numpy (:attr:`backend` says which runs).

    Parameters
    ----------
    table : CellTable
        The proposal.
    backend : str
        ``opencl`` or ``numpy`` (:func:`backend_for`).
    device : int or None
        OpenCL device index (``None``: the CPU device of :func:`bsdfcheck.binning.binning_device`).
    """

    def __init__(self, table: CellTable, backend: str = "numpy", device: int | None = None):
        self.table = table
        self.backend = "numpy"
        if backend == "opencl":
            from .binning import binning_device
            from .reference_impl.program_cache import KernelBuildError

            try:
                self._setup(binning_device() if device is None else device)
                self.backend = "opencl"
            except KernelBuildError:  # the device's compiler refused the kernel: numpy (the same cells)
                pass

    def _setup(self, device: int | None) -> None:
        from .reference_impl.opencl_backend import _context

        cl, ctx, queue = _context(device)
        prog = _program(device)
        self._kernel = cl.Kernel(prog, "cell_directions_kernel")
        self._kernel_vec = cl.Kernel(prog, "cell_directions_kernel_vec")
        self._cl, self._ctx, self._queue = cl, ctx, queue
        t, g = self.table, self.table.search
        mf = cl.mem_flags

        def const(a: np.ndarray, dtype: Any) -> Any:
            return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=dtype))

        frame = t.domain.frame
        self._args = [
            const(g.padded, np.float64), np.uint32(len(t.cdf)), const(g.edges, np.float64),
            const(g.start, np.uint32), np.uint32(max(g.k, 1)), np.float64(g.lo), np.float64(g.scale),
            np.uint32(min(g.steps, g.MAX_STEPS)), np.float64(t.cdf[-1]),
            const(t.phi0, np.float64), const(t.dphi, np.float64), const(t.z0, np.float64), const(t.dz, np.float64),
            const(np.eye(3) if frame is None else frame, np.float64), np.uint32(frame is not None),
        ]

    def __call__(self, x: np.ndarray, r: np.ndarray, cell: np.ndarray, wo: np.ndarray) -> None:
        """Cells (``int64``) and directions of the rows into ``cell`` and ``wo`` (contiguous arrays)."""
        if self.backend == "numpy" or len(x) == 0:
            numpy_directions(self.table, x, r, cell, wo)
            return
        cl, m = self._cl, len(x)
        mf = cl.mem_flags

        def host(a: np.ndarray, flags: Any) -> Any:
            return cl.Buffer(self._ctx, flags | mf.USE_HOST_PTR, hostbuf=a)

        d_x, d_r = host(x, mf.READ_ONLY), host(r, mf.READ_ONLY)
        d_cell, d_wo = host(cell, mf.WRITE_ONLY), host(wo, mf.WRITE_ONLY)
        _launch_rows((self._kernel, self._kernel_vec), self._queue, [d_x, d_r, *self._args, d_cell, d_wo], m,
                     [(d_cell, cell), (d_wo, wo)])


class StratifiedDirections:
    """Reciprocity's stratified directions from rows of Sobol points, in the OpenCL kernel.

    ``StratifiedDirections(min_cos)(rows, (c, p, y), flip, out)`` writes, for each row ``s`` of ``rows``
    (a C-ordered ``(m, d)`` array), ``spherical(cos_from(s[c], s[y]), 2 pi s[p])`` with its ``z`` times the
    hemisphere sign of ``s[flip]`` (``None``: none) into ``out`` (``(m, 3)``, C-ordered): ``cos_from`` is
    ``max(x, min_cos)`` where ``s[y] < 1/2`` and ``exp(log(min_cos) (1 - x))`` elsewhere
    (``checks.reciprocity._cos_from``). The kernel's ``exp``, ``cos`` and ``sin`` are not libm's, so the
    directions are within a few ulps of the numpy path's (tests/checks/test_cell_directions.py).
    :attr:`backend` is ``opencl``, or ``numpy`` where the device's compiler refused the kernel: the caller
    then takes its numpy path.

    Parameters
    ----------
    min_cos : float
        The smallest ``cos theta`` of the log-uniform half.
    device : int or None
        OpenCL device index (``None``: the CPU device of :func:`bsdfcheck.binning.binning_device`).
    """

    def __init__(self, min_cos: float, device: int | None = None):
        from .binning import binning_device
        from .reference_impl.opencl_backend import _context
        from .reference_impl.program_cache import KernelBuildError

        self.backend = "numpy"
        device = binning_device() if device is None else device
        try:
            prog = _program(device)
        except KernelBuildError:  # the device's compiler refused the kernel file: numpy
            return
        cl, self._ctx, self._queue = _context(device)
        self._cl = cl
        self._kernel = cl.Kernel(prog, "stratified_directions_kernel")
        self._kernel_vec = cl.Kernel(prog, "stratified_directions_kernel_vec")
        # the constants as numpy computes them (the same doubles as the numpy path's)
        self._consts = [np.float64(min_cos), np.float64(np.log(min_cos)), np.float64(2 * np.pi)]
        self.backend = "opencl"

    def __call__(self, rows: np.ndarray, cols: tuple[int, int, int], flip: int | None, out: np.ndarray) -> None:
        """The directions of ``rows`` into ``out`` (both C-ordered; ``out`` has ``len(rows)`` rows)."""
        m = len(rows)
        if m == 0:
            return
        cl = self._cl
        mf = cl.mem_flags
        d_s = cl.Buffer(self._ctx, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=rows)
        d_out = cl.Buffer(self._ctx, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=out)
        c, p, y = cols
        args = [d_s, np.uint32(rows.shape[1]), np.uint32(c), np.uint32(p), np.uint32(y),
                np.int32(-1 if flip is None else flip), *self._consts, d_out]
        _launch_rows((self._kernel, self._kernel_vec), self._queue, args, m, [(d_out, out)])
