"""Binning of an adapter's samples: chi2's validation and :meth:`Domain.histogram`'s cells in one pass.

An external adapter (``lib:``, ``exec:``, a Python class, Mitsuba's sample() path) hands the
harness directions; chi2 validates them (non-finite or negative pdf, non-finite or non-unit
``wo``), marks failed samples and bins the rest (harness/checks/chi2.py). :func:`check_and_bin` is
that step, written once in numpy (the reference, and what runs without OpenCL), and
:class:`Binner` runs it in an OpenCL kernel (``reference_impl/kernels/binning.cl``) on the same
arrays: one pass over them instead of about twenty numpy passes.

The kernel's counts equal the numpy ones exactly. Its decisions are exact IEEE operations that
numpy does the same way, except phi (numpy's ``arctan2``) and the squared norm (``einsum``'s
order), whose roundings the kernel cannot reproduce: it trusts its own values only away from a
cell edge or the unit tolerance and hands every sample within a margin of one (and every
non-finite or huge coordinate) back to the host, which bins those with the numpy code
(docs/math.md section 8). Failed samples never need that.

Domains the kernel bins: :class:`Domain` itself with no frame, the uniform sphere grid (its
arithmetic) or any increasing edges from 0 to 2 pi and -1 to 1 (a lookup table and a branch-free
search; the lobe-adapted grids). Other domains (rotated, the slope chart with its own
``cell_index``) are binned by numpy.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

#: Unit tolerance of chi2's non-unit ``wo`` check (harness/checks/chi2.py ``UNIT_TOLERANCE``).
UNIT_TOLERANCE = 1e-5
#: Issue names of :func:`check_and_bin`, in the kernel's counter order.
ISSUES = ("non_finite_pdf", "negative_pdf", "non_unit_wo", "non_finite_wo")
#: Counting lanes of the kernel, each with SUB private histogram rows (the host sums them).
LANES = 16
SUB = 4
#: Work-group size of the bin kernels, and samples per work-item (``VW`` in binning.cl).
LOCAL_SIZE = 64
VW = 8
#: Cells the kernel's codes hold (27 bits, the absorbed cell included).
MAX_CELLS = (1 << 27) - 1
#: Samples per lane between two read-backs of the device counters (uint32 never overflows).
READBACK_EVERY = 1 << 31
#: Samples of one kernel launch (a multiple of :data:`VW`; ~0.04 s on pocl's CPU device): a larger
#: batch is binned in launches of this size, each waited for, so the host returns to Python (where
#: a SIGINT/SIGTERM handler runs) between them, and the recheck buffer stays this small.
LAUNCH_SAMPLES = 1 << 22
#: Option ``binning = auto`` uses the kernel from this many samples of a check on (or when OpenCL is
#: already up): below it, importing pyopencl and loading the kernel from the binary cache (~0.07-0.09 s
#: once per process) costs more than the kernel saves over numpy (~0.035 s per 1e6 samples). Measured in
#: fresh processes (a Binner over unit directions, 100 x 50 grid, batches of 2^18): numpy / kernel
#: 0.04 / 0.10 s at 1e6, 0.15-0.19 / 0.15-0.17 s at 4e6, 0.72-0.80 / 0.18-0.21 s at 1.6e7 (docs/benchmarks.md).
KERNEL_MIN_SAMPLES = 1 << 22

#: The kernel file (reference_impl/kernels).
KERNEL_FILE = "binning.cl"


def _zero_weight(weight: np.ndarray) -> np.ndarray:
    zero = weight == 0.0
    return zero if zero.ndim == 1 else np.all(zero, axis=1)


def check_and_bin(domain: Any, wo: np.ndarray, pdf: np.ndarray, weight: np.ndarray,
                  unit_tol: float = UNIT_TOLERANCE) -> tuple[np.ndarray, dict[str, int]]:
    """Counts (``n_cells + 1``, last = failed) and protocol issues of one batch, in numpy.

    Failed: pdf non-finite or <= 0, weight 0 in every channel, or ``wo`` non-finite. Issues (sample
    counts): ``non_finite_pdf``, ``negative_pdf``, ``non_finite_wo`` (of samples not failed
    otherwise) and ``non_unit_wo`` (valid samples with ``| |wo| - 1 | > unit_tol``).
    """
    bad_pdf = ~np.isfinite(pdf)
    issues = {"non_finite_pdf": int(np.count_nonzero(bad_pdf)), "negative_pdf": int(np.count_nonzero(pdf < 0.0))}
    failed = bad_pdf | (pdf <= 0.0) | _zero_weight(weight)
    with np.errstate(invalid="ignore", over="ignore"):
        norm2 = np.einsum("ij,ij->i", wo, wo)  # NaN/Inf for a non-finite wo
    finite_wo = np.isfinite(norm2)
    issues["non_finite_wo"] = int(np.count_nonzero(~finite_wo & ~failed))
    off = ~failed & finite_wo & (np.abs(np.sqrt(norm2) - 1.0) > unit_tol)
    issues["non_unit_wo"] = int(np.count_nonzero(off))
    failed |= ~finite_wo
    return domain.numpy_histogram(wo, failed), issues


def kernel_bins(domain: Any) -> bool:
    """Whether :class:`Binner` bins ``domain`` (a :class:`~bsdfcheck.domain.Domain`) in the kernel (else
    it bins with numpy): plain cells (:attr:`~bsdfcheck.domain.Domain.plain_cells`), the sphere grid's
    arithmetic or increasing edges from 0 to 2 pi and -1 to 1."""
    if not getattr(domain, "plain_cells", False):
        return False
    if domain.n_cells + 1 > MAX_CELLS:
        return False
    if domain.kind == "sphere":
        return True
    p, z = domain.phi_edges, domain.z_edges
    return bool(len(p) >= 2 and len(z) >= 2 and np.all(np.diff(p) > 0.0) and np.all(np.diff(z) > 0.0)
                and p[0] == 0.0 and p[-1] == 2.0 * np.pi and z[0] == -1.0 and z[-1] == 1.0)


def binning_device() -> int | None:
    """The OpenCL device the kernel runs on: the first CPU device (float64 ones first; the samples
    are in host memory), whatever ``--device`` chose for the reference kernels; None without one."""
    try:
        from bsdfcheck.reference_impl.opencl_backend import resolve_device

        return resolve_device("cpu")
    except Exception:  # noqa: BLE001 - no pyopencl, no platform, no CPU device
        return None


def opencl_binning_available(device: int | None = None) -> bool:
    """Whether the kernel can run: an OpenCL CPU device with float64 (``device``: an index of
    ``bsdfcheck devices`` instead); False without pyopencl."""
    device = binning_device() if device is None else device
    if device is None:
        return False
    from bsdfcheck.reference_impl.opencl_backend import device_has_fp64

    try:
        return device_has_fp64(device)
    except Exception:  # noqa: BLE001 - no usable device
        return False


def opencl_started() -> bool:
    """Whether this process has the binning kernel loaded already (then it costs nothing more)."""
    ob = sys.modules.get("bsdfcheck.reference_impl.opencl_backend")  # not imported: nothing is loaded
    return ob is not None and ob.file_program_loaded(KERNEL_FILE)


def _program(device: int | None):
    """The binning program on ``device``, built once per process
    (:func:`bsdfcheck.reference_impl.opencl_backend.file_program`; raises its
    :class:`~bsdfcheck.reference_impl.program_cache.KernelBuildError` where the device's compiler refuses it)."""
    from bsdfcheck.reference_impl.opencl_backend import file_program

    return file_program(KERNEL_FILE, device)


class Binner:
    """Accumulates the counts and issues of batches, in the OpenCL kernel where it can.

    ``Binner(domain).add(wo, pdf, weight)`` per batch, then :meth:`result`; the same as the sum of
    :func:`check_and_bin` over the batches, exactly. Without a float64 OpenCL device, for a
    domain :func:`kernel_bins` refuses, or where the device's compiler refuses the kernel, every batch
    goes through :func:`check_and_bin`.

    Parameters
    ----------
    domain : bsdfcheck.domain.Domain
    device : int or None
        OpenCL device index (``None``: :func:`binning_device`, the CPU device).
    use_kernel : bool or None
        ``None``: the kernel where available; ``False``: numpy only.
    """

    def __init__(self, domain: Any, device: int | None = None, use_kernel: bool | None = None,
                 unit_tol: float = UNIT_TOLERANCE):
        self.domain = domain
        self.unit_tol = float(unit_tol)
        self.counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
        self.issues = dict.fromkeys(ISSUES, 0)
        self.rechecked = 0
        self.kernel = self.backend_for(domain, device, use_kernel) == "opencl"
        if self.kernel:
            from bsdfcheck.reference_impl.program_cache import KernelBuildError

            try:
                self._setup(binning_device() if device is None else device)
            except KernelBuildError:  # the device's compiler refused binning.cl: numpy bins (the same counts)
                self.kernel = False
        #: How the batches are binned: ``opencl`` or ``numpy``.
        self.backend = "opencl" if self.kernel else "numpy"

    @staticmethod
    def backend_for(domain: Any, device: int | None = None, use_kernel: bool | None = None) -> str:
        """``opencl`` or ``numpy``: how a :class:`Binner` with these arguments bins."""
        ok = use_kernel is not False and kernel_bins(domain) and opencl_binning_available(device)
        return "opencl" if ok else "numpy"

    # --- the kernel ------------------------------------------------------------------------------
    def _setup(self, device: int | None) -> None:
        from bsdfcheck.reference_impl.opencl_backend import _context, _edge_lut

        cl, ctx, queue = _context(device)
        prog = _program(device)
        self._cl, self._ctx, self._queue = cl, ctx, queue
        self._k_checked = cl.Kernel(prog, "count_checked_kernel")
        self._k_failed = cl.Kernel(prog, "count_failed_kernel")
        mf = cl.mem_flags
        d = self.domain
        args: list[Any] = [np.uint32(d.n_phi), np.uint32(d.n_z), np.uint32(d.kind == "sphere"),
                           np.float64(d.n_phi / (2.0 * np.pi)), np.float64(0.5 * d.n_z)]
        for edges in (d.phi_edges, d.z_edges):
            e = np.ascontiguousarray(edges, dtype=np.float64)
            lut, scale, fix = _edge_lut(e)
            args += [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=e), np.uint32(len(e)),
                     cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lut), np.uint32(len(lut)),
                     np.float64(scale), np.uint32(fix)]
        self._grid = args
        self._n_bins = d.n_cells + 2  # the absorbed cell and a spare one for samples to recheck
        self._hist = np.zeros(LANES * SUB * self._n_bins, dtype=np.uint32)
        self._issue_rows = np.zeros(4 * LANES, dtype=np.uint32)
        self._hist_buf = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=self._hist)
        self._issue_buf = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=self._issue_rows)
        self._n_rec = np.zeros(LANES, dtype=np.uint32)
        self._n_rec_buf = cl.Buffer(ctx, mf.READ_WRITE, self._n_rec.nbytes)
        self._cap = 0
        self._since_readback = 0

    def _scratch(self, n: int) -> None:
        if n > self._cap:
            cap = max(n, 1 << 16)
            mf = self._cl.mem_flags
            self._rec_buf = self._cl.Buffer(self._ctx, mf.READ_WRITE, 4 * cap)
            self._cap = cap

    def _host_buffer(self, a: np.ndarray):
        mf = self._cl.mem_flags
        return self._cl.Buffer(self._ctx, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=a)

    def _run(self, kernel, arrays: list[np.ndarray], scalars: list[Any], n: int) -> np.ndarray:
        """Bin and count the first ``n`` (a multiple of :data:`VW`) samples of a batch in launches of
        at most :data:`LAUNCH_SAMPLES`; the indices to recheck (the counts are sums, the same
        whatever the launches)."""
        step = max(VW, LAUNCH_SAMPLES // VW * VW)
        parts = []
        for start in range(0, n, step):
            m = min(step, n - start)
            rec = self._launch(kernel, [a[start:start + m] for a in arrays], scalars, m)
            if len(rec):
                parts.append(rec + start)
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def _launch(self, kernel, arrays: list[np.ndarray], scalars: list[Any], n: int) -> np.ndarray:
        """Bin and count the first ``n`` (a multiple of :data:`VW`) samples of ``arrays`` in one
        launch of :data:`LANES` work-items, and wait for it; the indices to recheck."""
        cl, queue = self._cl, self._queue
        self._scratch(n)
        bufs = [self._host_buffer(a) for a in arrays]
        n_vec = n // VW
        per_lane = (n_vec + LANES - 1) // LANES
        kernel(queue, (LANES,), (1,), *bufs, *scalars, *self._grid, np.uint32(n_vec), np.uint32(per_lane),
               np.uint32(self._n_bins), self._hist_buf, self._issue_buf, self._rec_buf, self._n_rec_buf)
        cl.enqueue_copy(queue, self._n_rec, self._n_rec_buf)  # blocking: the batch is done
        self._since_readback += per_lane * VW
        if self._since_readback >= READBACK_EVERY - (1 << 25):
            self._readback()
        if not self._n_rec.any():
            return np.zeros(0, dtype=np.int64)
        parts = []
        for lane, r in enumerate(self._n_rec.tolist()):
            if r:
                part = np.empty(r, dtype=np.uint32)
                cl.enqueue_copy(queue, part, self._rec_buf, src_offset=4 * lane * per_lane * VW)
                parts.append(part)
        return np.concatenate(parts).astype(np.int64)

    def _readback(self) -> None:
        """Move the device counters into :attr:`counts` / :attr:`issues` and zero them."""
        cl, queue = self._cl, self._queue
        cl.enqueue_copy(queue, self._hist, self._hist_buf)
        cl.enqueue_copy(queue, self._issue_rows, self._issue_buf)
        self.counts += self._hist.reshape(LANES * SUB, -1).sum(axis=0, dtype=np.int64)[:-1]
        for k, v in zip(ISSUES, self._issue_rows.reshape(LANES, 4).sum(axis=0, dtype=np.int64).tolist(), strict=True):
            self.issues[k] += int(v)
        self._hist[:] = 0
        self._issue_rows[:] = 0
        cl.enqueue_copy(queue, self._hist_buf, self._hist)
        cl.enqueue_copy(queue, self._issue_buf, self._issue_rows)
        self._since_readback = 0

    # --- the interface ---------------------------------------------------------------------------
    def add(self, wo: np.ndarray, pdf: np.ndarray, weight: np.ndarray) -> None:
        """Validate and bin one batch (:func:`check_and_bin`'s semantics)."""
        n = len(pdf) // VW * VW
        if not self.kernel or n == 0:
            self._add_numpy(wo, pdf, weight)
            return
        wo = np.ascontiguousarray(wo, dtype=np.float64)
        pdf = np.ascontiguousarray(pdf, dtype=np.float64)
        w = np.asarray(weight, dtype=np.float64)
        w2 = np.ascontiguousarray(w.reshape(len(w), -1))
        rec = self._run(self._k_checked, [wo, pdf, w2],
                        [np.uint32(w2.shape[1]), np.uint32(w2.shape[1]), np.float64(self.unit_tol)], n)
        if n < len(pdf):  # the tail of fewer than VW samples
            rec = np.concatenate([rec, np.arange(n, len(pdf))])
        if len(rec):
            self.rechecked += len(rec)
            self._add_numpy(wo[rec], pdf[rec], w[rec])

    def _add_numpy(self, wo, pdf, weight) -> None:
        counts, issues = check_and_bin(self.domain, wo, pdf, weight, self.unit_tol)
        self.counts += counts
        for k, v in issues.items():
            self.issues[k] += v

    def add_failed(self, wo: np.ndarray, failed: np.ndarray) -> None:
        """Bin one batch with a given failed mask (:meth:`Domain.histogram`'s semantics)."""
        failed = np.asarray(failed)
        if failed.dtype != bool:
            mask = np.zeros(len(wo), dtype=bool)
            mask[failed] = True
            failed = mask
        n = len(wo) // VW * VW
        if not self.kernel or n == 0:
            self.counts += self.domain.numpy_histogram(wo, failed)
            return
        wo = np.ascontiguousarray(wo, dtype=np.float64)
        flags = np.ascontiguousarray(failed).view(np.uint8)
        rec = self._run(self._k_failed, [wo, flags], [], n)
        if n < len(wo):
            rec = np.concatenate([rec, np.arange(n, len(wo))])
        if len(rec):
            self.rechecked += len(rec)
            self.counts += self.domain.numpy_histogram(wo[rec], failed[rec])

    def result(self) -> tuple[np.ndarray, dict[str, int]]:
        """``(counts, issues)`` of every batch so far (issues with a count of 0 included)."""
        if self.kernel:
            self._readback()
        return self.counts.copy(), dict(self.issues)


def histogram(domain: Any, wo: np.ndarray, failed: np.ndarray, use_kernel: bool | None = None) -> np.ndarray:
    """:meth:`Domain.histogram` through :class:`Binner` (the kernel where it applies): the same counts."""
    b = Binner(domain, use_kernel=use_kernel)
    b.add_failed(wo, failed)
    return b.result()[0]


def kernel_histogram(domain: Any, wo: np.ndarray, failed: np.ndarray, start: bool = False) -> np.ndarray | None:
    """:meth:`Domain.histogram` in the kernel, or None where it does not run: a domain
    :func:`kernel_bins` refuses, no float64 OpenCL device, or (``start=False``) OpenCL binning not
    loaded in this process yet."""
    if not kernel_bins(domain) or (not start and not opencl_started()) or not opencl_binning_available():
        return None
    return histogram(domain, wo, failed)
