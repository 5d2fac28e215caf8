"""The built-in ``reference`` adapter: bsdfcheck's own samplers under the protocol.

``sample``/``pdf``/``eval`` use the numpy float64 oracle, through
:class:`~bsdfcheck.reference_impl.fast_conductor.FastConductor` (the same formulas, each evaluated
once: bitwise the oracle's results, about twice as fast), or, where the OpenCL device has float64
and the call has at least :data:`KERNEL_MIN_ROWS` rows, the float64 kernels of the same formulas
for the calls of :data:`KERNEL_CALLS` (equal to the oracle to float64 rounding: the tolerances of
tests/reference_impl/test_protocol_kernels.py, docs/math.md 8). ``histogram`` (the harness's fast
path) samples and bins inside an OpenCL kernel when pyopencl and a device are available, and
falls back to chunked numpy otherwise. ``bsdf=dielectric`` selects the rough dielectric
(docs/math.md 11): it declares ``sample_dimension = 3``, ``transmits = True`` and
``ior = (ext_ior, int_ior)``, and its histogram always takes the numpy path (the OpenCL kernels
cover the conductor). Material keys beyond the protocol's:

- ``backend``: ``auto`` (default: OpenCL when available), ``opencl`` (required; conductor only) or ``numpy``;
- ``precision``: ``float64`` (default where the device has it) or ``float32`` for the kernel (conductor only);
- ``shadowing``: ``correlated`` (default) or ``separable``.

The OpenCL device is not a material key: it is chosen per run (``--device``, the plan's ``device``
option) and handed to the constructor by value.

Any other key is refused (exit 2, with the allowed keys and the closest one), except the keys the
harness itself reads (``convention``, ``remaproughness``: the diff check's reference).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from bsdfcheck.errors import BackendWarning, BadInputError
from bsdfcheck.reference_impl.bsdf import ConductorBSDF, DielectricBSDF, make_bsdf
from bsdfcheck.reference_impl.fast_conductor import FastConductor, supports
from bsdfcheck.reference_impl.geometry import same_rows
from bsdfcheck.reference_impl.opencl_backend import KERNEL_CALLS
from bsdfcheck.reference_impl.params import HARNESS_KEYS, parse_material

if TYPE_CHECKING:
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler

#: The reference adapter's own material keys, beyond the model's (module docstring).
OWN_KEYS = ("backend", "precision", "shadowing")
# How much faster the float64 OpenCL kernels (``sample_kernel``, ``pdf_kernel``, ``eval_kernel`` and their
# ``_vec`` forms of reference_impl/kernels/sampler.cl: VW rows per work-item, inline exp/log/erfc) answer the
# protocol calls than FastConductor, per (model, sampling). Measured at 1e6 rows on pocl's CPU device (2 cores,
# load 4-5; seconds kernel / numpy, medians of 3 interleaved runs; "1": one wi for every row, as the weight and
# furnace checks pass it):
#
# ============== =========== =========== =========== =========== =========== ===========
# model          sample      sample 1    pdf         pdf 1       eval        eval 1
# ============== =========== =========== =========== =========== =========== ===========
# GGX NDF        0.090/0.376 0.057/0.537 0.017/0.073 0.020/0.127 0.035/0.109 0.026/0.254
# GGX VNDF       0.068/0.537 0.063/0.680 0.026/0.102 0.021/0.168 0.032/0.117 0.027/0.252
# Beckmann NDF   0.103/0.493 0.073/0.563 0.025/0.089 0.023/0.138 0.060/0.252 0.058/0.346
# Beckmann VNDF  0.343/1.718 0.043/0.664 0.030/0.122 0.018/0.094 0.028/0.156 0.035/0.230
# Blinn          0.077/0.462 0.058/0.475 0.011/0.046 0.018/0.135 0.051/0.244 0.046/0.286
# ============== =========== =========== =========== =========== =========== ===========
#
# Every call is faster in the kernel (Beckmann VNDF sample with one wi reads the histogram's x-slope table,
# per-row wi solves by Newton in the lanes), so the adapter sends every call that agrees with the oracle
# (:data:`~bsdfcheck.reference_impl.opencl_backend.KERNEL_CALLS`: every call of every model) to the kernel.

#: Fewest rows for which a protocol call takes the kernel (below, a launch's overhead does not pay).
KERNEL_MIN_ROWS = 4096


class ReferenceAdapter:
    """Adapter for the reference GGX, Beckmann and Blinn conductors and rough dielectrics."""

    #: ``sample``'s ``u`` has 2 columns (conductor) or 3 (dielectric: the instance attribute).
    sample_dimension = 2

    def __init__(self, material: dict[str, Any], device: str | int | None = None):
        self.material_dict = dict(material)
        #: The OpenCL device (``None``/``auto``, ``cpu``, ``gpu`` or an index: opencl_backend.resolve_device).
        self.device = device
        self.material = parse_material(material, extra_keys=OWN_KEYS + HARNESS_KEYS)
        shadowing = str(material.get("shadowing", "correlated"))
        if shadowing not in ("correlated", "separable"):
            raise BadInputError("shadowing", shadowing, "correlated | separable")
        self.bsdf: ConductorBSDF | DielectricBSDF = make_bsdf(self.material, shadowing=shadowing)
        # The protocol calls: the oracle's formulas evaluated once (reference_impl/fast_conductor.py);
        # the dielectric (and anything FastConductor does not cover) calls the oracle itself.
        self._calls: ConductorBSDF | DielectricBSDF | FastConductor = (
            FastConductor(self.bsdf) if isinstance(self.bsdf, ConductorBSDF) and supports(self.bsdf) else self.bsdf)
        self.backend = str(material.get("backend", "auto")).lower()
        if self.backend not in ("auto", "opencl", "numpy"):
            raise BadInputError("backend", self.backend, "auto | opencl | numpy")
        self.precision = material.get("precision")
        if self.precision is not None and self.precision not in ("float32", "float64"):
            raise BadInputError("precision", self.precision, "float32 | float64")
        if isinstance(self.bsdf, DielectricBSDF):
            if self.backend == "opencl":
                raise BadInputError("backend", "opencl", "auto | numpy for bsdf=dielectric (the OpenCL kernels "
                                    "cover the conductor only)")
            if self.precision == "float32":
                raise BadInputError("precision", "float32", "float64 for bsdf=dielectric (numpy float64 only)")
            self.sample_dimension = 3
            self.transmits = True
            self.ior = self.bsdf.ior
            self.adjoint = self.bsdf.adjoint
        self._cl: OpenCLSampler | None = None
        self._cl_unavailable = False
        self.last_backend = ""

    def sample(self, wi: np.ndarray, u: np.ndarray):
        """Protocol ``sample`` (float64: the kernel or numpy, :meth:`_kernel_for`)."""
        cl = self._kernel_for("sample", len(u))
        return self._calls.sample(wi, u) if cl is None else cl.sample(_one_wi(wi), u)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Protocol ``pdf`` (float64: the kernel or numpy, :meth:`_kernel_for`)."""
        cl = self._kernel_for("pdf", len(wo))
        return self._calls.pdf(wi, wo) if cl is None else cl.pdf(_one_wi(wi), wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Protocol ``eval`` (float64: the kernel or numpy, :meth:`_kernel_for`)."""
        cl = self._kernel_for("eval", len(wo))
        return self._calls.eval(wi, wo) if cl is None else cl.eval(_one_wi(wi), wo)

    def _kernel_for(self, call: str, rows: int) -> OpenCLSampler | None:
        """The float64 OpenCL sampler that answers protocol ``call`` of ``rows`` rows, or ``None`` (numpy).

        The kernel answers where the call is in :data:`KERNEL_CALLS` for this model and sampling, the
        call has at least :data:`KERNEL_MIN_ROWS` rows, the adapter answers with its own
        :class:`FastConductor` (not the oracle, a subclass's calls or another ``_calls``), the
        shadowing is height-correlated (the kernels' G2), ``backend`` is not ``numpy`` and the device
        (``device``) has float64 (a ``precision=float32`` material's kernel is its histogram's only).
        """
        if (rows < KERNEL_MIN_ROWS or self.backend == "numpy" or self._cl_unavailable
                or not isinstance(self._calls, FastConductor) or not isinstance(self.bsdf, ConductorBSDF)
                or self.bsdf.shadowing != "correlated" or self.precision == "float32"
                or call not in KERNEL_CALLS.get((self.material.model, self.material.sampling), frozenset())):
            return None
        cl = self._opencl()
        return cl if cl is not None and cl.precision == "float64" else None

    def _opencl(self) -> OpenCLSampler | None:
        if (self._cl is None and self.backend != "numpy" and not self._cl_unavailable
                and isinstance(self.bsdf, ConductorBSDF)):
            try:
                from bsdfcheck.reference_impl.opencl_backend import DeviceError, OpenCLSampler, opencl_available
                from bsdfcheck.reference_impl.program_cache import KernelBuildError
            except ImportError:
                available = False
            else:
                available = opencl_available()
            if available or self.device not in (None, "auto", "cpu"):
                # A GPU or an index must exist (exit 2); ``cpu`` without an OpenCL CPU device runs numpy.
                try:
                    self._cl = OpenCLSampler(self.material, precision=self.precision, device=self.device)
                except KernelBuildError as exc:
                    self._cl = self._after_refused_build(exc)
                except (DeviceError, ImportError) as exc:
                    if self.device != "cpu" or self.backend == "opencl":
                        raise BadInputError("--device", self.device, f"an existing OpenCL device ({exc})") from None
            elif self.backend == "opencl":
                raise BadInputError("backend", "opencl", "auto | numpy (no OpenCL device is available)")
            self._cl_unavailable = self._cl is None
        return self._cl

    def _after_refused_build(self, exc: Exception) -> OpenCLSampler | None:
        """The sampler to use where the device's compiler refused the kernels (``exc``).

        ``--device`` ``auto`` (or none): the CPU device's kernels, else numpy; ``cpu``: numpy (as without a
        CPU device). A :class:`~bsdfcheck.errors.BackendWarning` says which ran; the results are the same,
        only slower. A device ``--device`` named (``gpu``, an index) exits 2, as does ``backend = opencl``
        when no device builds the kernels (docs/adapters.md, "The reference adapter's kernels")."""
        from bsdfcheck.reference_impl.opencl_backend import DeviceError, OpenCLSampler

        if self.device not in (None, "auto", "cpu"):
            raise BadInputError("--device", self.device,
                                f"a device whose OpenCL compiler builds the reference kernels ({exc})") from None
        fallback = None
        if self.device != "cpu":
            try:
                fallback = OpenCLSampler(self.material, precision=self.precision, device="cpu")
            except (DeviceError, RuntimeError, ImportError):  # KernelBuildError is a RuntimeError
                fallback = None
        if fallback is None and self.backend == "opencl":
            raise BadInputError("backend", "opencl", f"auto | numpy (no OpenCL device builds the kernels: {exc})")
        instead = "the CPU device's kernels" if fallback is not None else "numpy"
        warnings.warn(f"{exc}; the reference runs on {instead} instead (the same results, slower)",
                      BackendWarning, stacklevel=2)
        return fallback

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain,
                  progress: Callable[[int], None] | None = None) -> np.ndarray:
        """Sample ``n`` directions and bin them into ``domain`` (+1 absorbed cell).

        The uniform sphere grid and the (unrotated) lobe-adapted grids are sampled and binned
        inside the OpenCL kernel (lobe grids by a branch-free search on their edges); other
        domains (the slope chart) are sampled by the OpenCL ``sample`` kernel and binned with
        numpy; without OpenCL, numpy does both. :attr:`last_backend` says which ran.
        ``progress(m)``: the samples done since the last call, as they are done (the protocol's
        optional argument, adapters/protocol.py); the calls add up to ``n``.
        """
        wi = np.asarray(wi, dtype=np.float64)
        if self._replaced("sample"):
            # A subclass's (or the instance's) own sampler: the kernel would sample the parent's lobe.
            self.last_backend = "numpy"
            return numpy_histogram(self, wi, n, seed, domain, progress=progress)
        cl = self._opencl()
        if cl is not None and domain.frame is None and domain.kind in ("sphere", "lobe"):
            # Lobe-adapted cells: the same kernel samples, binned by a search on the edges.
            self.last_backend = "opencl-histogram" if domain.kind == "sphere" else "opencl-histogram-edges"
            return cl.histogram(wi, int(n), int(seed), domain, progress=progress)
        self.last_backend = "opencl-sample+numpy-bins" if cl is not None else "numpy"
        return numpy_histogram(cl if cl is not None else self._calls, wi, n, seed, domain, progress=progress)

    def integrate_regions(self, wi: np.ndarray, regions: np.ndarray, order: int) -> np.ndarray | None:
        """The integrator's Gauss-Legendre sums of :meth:`pdf` on ``regions`` in the OpenCL kernel.

        See :meth:`bsdfcheck.reference_impl.opencl_backend.OpenCLSampler.integrate_regions`;
        ``None`` without OpenCL or float64 on the device, or where a subclass (or the instance) replaced
        :meth:`pdf`: the harness then evaluates the adapter's own :meth:`pdf`.
        """
        cl = None if self._replaced("pdf") else self._float64_device()
        return None if cl is None else cl.integrate_regions(wi, regions, order)

    def weak_furnace_regions(self, dist: Any, wo: np.ndarray, frame: np.ndarray | None, regions: np.ndarray,
                             order: int) -> np.ndarray | None:
        """The weak white furnace's Gauss-Legendre sums of ``dist`` on ``regions`` in the OpenCL kernel.

        See :meth:`bsdfcheck.reference_impl.opencl_backend.OpenCLSampler.integrate_weak_regions` (the kernel's
        ``D`` and ``Lambda`` of this material); ``None`` (the furnace then evaluates ``dist`` in numpy) unless
        ``dist`` is this adapter's own distribution (``bsdf.dist``) of exactly a reference class
        (:class:`~bsdfcheck.reference_impl.distributions.GGX`, ``Beckmann``, ``Blinn``: not Walter's rational
        ``G1``) with its parameters and none of its formulas replaced on the instance, and the kernel runs
        here (a conductor, OpenCL with float64, ``backend`` not ``numpy``, ``precision`` not ``float32``).
        """
        from bsdfcheck.reference_impl.distributions import GGX, Beckmann, Blinn

        own: Any = getattr(self.bsdf, "dist", None)
        if (own is None or dist is not own or type(dist) not in (GGX, Beckmann, Blinn)
                or any(name in vars(dist) for name in ("D", "G1", "Lambda"))):
            return None
        blinn = type(dist) is Blinn
        params = (dist.ex, dist.ey) if blinn else (dist.ax, dist.ay)
        if params != (self.material.ax, self.material.ay) or (blinn and type(dist._masking) is not Beckmann):
            return None
        cl = self._float64_device()
        if cl is None or cl.precision != "float64":  # a float32 kernel's parameters are rounded to float32
            return None
        return cl.integrate_weak_regions(wo, frame, regions, order)

    def _float64_device(self) -> OpenCLSampler | None:
        """The OpenCL sampler whose float64 region kernels run here (:meth:`integrate_regions`,
        :meth:`weak_furnace_regions`): ``None`` without OpenCL (``backend = numpy`` included) or without
        float64 on its device."""
        cl = self._opencl()
        if cl is None:
            return None
        from bsdfcheck.reference_impl.opencl_backend import device_has_fp64

        return cl if device_has_fp64(cl.device) else None

    def _replaced(self, method: str) -> bool:
        """Whether ``method`` is not this class's own: overridden by a subclass or set on the instance.

        The fast paths (:meth:`histogram`, :meth:`integrate_regions`) compute what the reference's
        ``sample`` and ``pdf`` would give; an adapter built on this class that replaces one of them
        (a renderer's variant, a planted bug) must get its own method's answers instead.
        """
        return method in vars(self) or getattr(type(self), method) is not getattr(ReferenceAdapter, method)

    @property
    def fast_path(self) -> str:
        """Which backend ``histogram`` uses."""
        if self._replaced("sample"):
            return "numpy"
        return "opencl" if self._opencl() is not None else "numpy"


def _one_wi(wi: np.ndarray) -> np.ndarray:
    """``wi``'s first row where every row equals it bit for bit (the kernel then reads one row), else ``wi``."""
    wi = np.asarray(wi, dtype=np.float64)
    if wi.ndim == 2 and len(wi) > 1 and wi.flags.c_contiguous and same_rows(wi):
        return wi[:1]
    return wi


def numpy_histogram(sampler, wi: np.ndarray, n: int, seed: int, domain, chunk: int = 1 << 18,
                    progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Chunked sample-and-bin (``sampler.sample(wi, u)``, numpy bins); memory does not grow with ``n``.

    ``u`` has ``sampler.sample_dimension`` columns (2 when the sampler does not say); ``progress(m)``
    after each chunk of ``m`` samples.
    """
    rng = np.random.default_rng(seed)
    dim = int(getattr(sampler, "sample_dimension", 2))
    counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
    wi = np.asarray(wi, dtype=np.float64)
    done = 0
    while done < n:
        m = min(chunk, n - done)
        wo, pdf, weight = sampler.sample(np.broadcast_to(wi, (m, 3)).copy(), rng.random((m, dim)))[:3]
        failed = (pdf <= 0.0) | (weight <= 0.0)
        counts += domain.histogram(wo, failed)
        done += m
        if progress is not None:
            progress(m)
    return counts
