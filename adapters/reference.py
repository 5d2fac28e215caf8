"""The built-in ``reference`` adapter: bsdfcheck's own samplers under the protocol.

``sample``/``pdf``/``eval`` use the numpy float64 oracle, through
:class:`~bsdfcheck.reference_impl.fast_conductor.FastConductor` (the same formulas, each evaluated
once: bitwise the oracle's results, about twice as fast). ``histogram`` (the harness's fast
path) samples and bins inside an OpenCL kernel when pyopencl and a device are available, and
falls back to chunked numpy otherwise. Material keys beyond the protocol's:

- ``backend``: ``auto`` (default: OpenCL when available), ``opencl`` (required) or ``numpy``;
- ``precision``: ``float64`` (default where the device has it) or ``float32`` for the kernel;
- ``shadowing``: ``correlated`` (default) or ``separable``.

Any other key is refused (exit 2, with the allowed keys and the closest one), except the keys the
harness itself reads (``convention``, ``remaproughness``: the diff check's reference).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from bsdfcheck.errors import BadInputError
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.fast_conductor import FastConductor, supports
from bsdfcheck.reference_impl.params import HARNESS_KEYS, parse_material

if TYPE_CHECKING:
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler

#: The reference adapter's own material keys, beyond the model's (module docstring).
OWN_KEYS = ("backend", "precision", "shadowing")


class ReferenceAdapter:
    """Adapter for the reference GGX, Beckmann and Blinn conductors."""

    def __init__(self, material: dict[str, Any]):
        self.material_dict = dict(material)
        self.material = parse_material(material, extra_keys=OWN_KEYS + HARNESS_KEYS)
        shadowing = str(material.get("shadowing", "correlated"))
        if shadowing not in ("correlated", "separable"):
            raise BadInputError("shadowing", shadowing, "correlated | separable")
        self.bsdf = ConductorBSDF(self.material, shadowing=shadowing)
        # The protocol calls: the oracle's formulas evaluated once (reference_impl/fast_conductor.py).
        self._calls: ConductorBSDF | FastConductor = FastConductor(self.bsdf) if supports(self.bsdf) else self.bsdf
        self.backend = str(material.get("backend", "auto")).lower()
        if self.backend not in ("auto", "opencl", "numpy"):
            raise BadInputError("backend", self.backend, "auto | opencl | numpy")
        self.precision = material.get("precision")
        if self.precision is not None and self.precision not in ("float32", "float64"):
            raise BadInputError("precision", self.precision, "float32 | float64")
        self._cl: OpenCLSampler | None = None
        self.last_backend = ""

    def sample(self, wi: np.ndarray, u: np.ndarray):
        """Protocol ``sample`` (numpy float64)."""
        return self._calls.sample(wi, u)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Protocol ``pdf`` (numpy float64)."""
        return self._calls.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Protocol ``eval`` (numpy float64)."""
        return self._calls.eval(wi, wo)

    def _opencl(self) -> OpenCLSampler | None:
        if self._cl is None and self.backend != "numpy":
            try:
                from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler, opencl_available
            except ImportError:
                available = False
            else:
                available = opencl_available()
            if available:
                self._cl = OpenCLSampler(self.material, precision=self.precision)
            elif self.backend == "opencl":
                raise BadInputError("backend", "opencl", "auto | numpy (no OpenCL device is available)")
        return self._cl

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Sample ``n`` directions and bin them into ``domain`` (+1 absorbed cell).

        The uniform sphere grid is sampled and binned inside the OpenCL kernel; other domains
        (lobe-adapted ones) are sampled by the OpenCL ``sample`` kernel and binned with numpy;
        without OpenCL, numpy does both. :attr:`last_backend` says which ran.
        """
        cl = self._opencl()
        wi = np.asarray(wi, dtype=np.float64)
        if cl is not None and domain.frame is None and domain.kind == "sphere":
            self.last_backend = "opencl-histogram"
            return cl.histogram(wi, int(n), int(seed), domain)
        self.last_backend = "opencl-sample+numpy-bins" if cl is not None else "numpy"
        return numpy_histogram(cl if cl is not None else self._calls, wi, n, seed, domain)

    @property
    def fast_path(self) -> str:
        """Which backend ``histogram`` uses."""
        return "opencl" if self._opencl() is not None else "numpy"


def numpy_histogram(sampler, wi: np.ndarray, n: int, seed: int, domain, chunk: int = 1 << 18) -> np.ndarray:
    """Chunked sample-and-bin (``sampler.sample(wi, u)``, numpy bins); memory does not grow with ``n``.

    ``u`` has ``sampler.sample_dimension`` columns (2 when the sampler does not say).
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
    return counts
