"""The ``mitsuba`` adapter: Mitsuba 3's ``roughconductor`` under the adapter protocol.

Spec: ``--adapter mitsuba`` (no argument). Needs the optional extra ``bsdfcheck[mitsuba]`` (pip
``mitsuba``, ``drjit``) and a libLLVM for Dr.Jit's LLVM backend (Debian ``libllvm19``; see
:func:`find_libllvm`). Variant ``llvm_ad_rgb`` unless the material key ``mitsuba_variant`` says
otherwise.

Material mapping (our material dict -> Mitsuba's plugin dict):

- ``model`` ``ggx`` | ``beckmann`` -> ``distribution``; ``blinn`` is rejected: Mitsuba 3's
  microfacet distributions are only Beckmann and GGX (Mitsuba 0.6's ``phong`` was dropped);
- ``alpha_u``, ``alpha_v`` -> the same names (Mitsuba's alpha is our alpha: no remapping);
- ``sampling`` ``ndf`` | ``vndf`` -> ``sample_visible`` false | true (Mitsuba's default is true);
- F = 1: ``material = "none"`` (a perfect conductor); ``fresnel`` < 1 -> ``specular_reflectance``.

Mitsuba's roughconductor uses the separable ``G1(wi) G1(wo)`` shadowing, with Walter's rational
approximation of the Beckmann ``G1``: compare it with the reference using
``shadowing=separable`` (the ``diff`` check's ``convention=mitsuba`` does both).

All calls are vectorized: a whole numpy batch becomes one Dr.Jit array and goes through
``bsdf.sample`` / ``bsdf.eval`` / ``bsdf.pdf`` at once. Mitsuba's ``eval`` returns
``f |cos theta_o|``; the adapter divides by ``cos theta_o`` (the protocol's ``f`` has no cosine).
Values are float32 inside Mitsuba and float64 in the protocol.
"""

from __future__ import annotations

import glob
import os
import re
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.reference_impl.geometry import TWO_PI
from bsdfcheck.reference_impl.params import parse_material

DEFAULT_VARIANT = "llvm_ad_rgb"
#: Oldest LLVM Dr.Jit's LLVM backend runs with here (LLVM 14 and 15 crash Mitsuba 3.9's JIT).
MIN_LLVM = 16
LLVM_GLOBS = (
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
)
#: Largest batch of one Dr.Jit histogram kernel launch (bounds memory at ~1 GB).
HISTOGRAM_CHUNK = 1 << 25


def _llvm_version(path: str) -> int:
    """Major LLVM version from a library file name (``libLLVM-19.so``, ``libLLVM.so.19.1``, ``llvm-19/``)."""
    # /usr/lib/llvm-19/lib/libLLVM.so.1: the directory names the version, the ".so.1" does not.
    m = re.search(r"llvm-(\d+)", path) or re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
    return int(m.group(1)) if m else 0


def find_libllvm() -> str | None:
    """Path of the newest usable libLLVM (major >= :data:`MIN_LLVM`) on this machine, or None.

    The real file is returned (symlinks resolved), so ``DRJIT_LIBLLVM_PATH`` points at a file
    that exists.
    """
    found: dict[str, int] = {}
    for pattern in LLVM_GLOBS:
        for p in glob.glob(pattern):
            real = os.path.realpath(p)
            if os.path.isfile(real):
                found[real] = max(found.get(real, 0), _llvm_version(p), _llvm_version(real))
    usable = [(v, p) for p, v in found.items() if v >= MIN_LLVM]
    return max(usable)[1] if usable else None


def ensure_libllvm() -> str:
    """Set ``DRJIT_LIBLLVM_PATH`` (if unset) before Mitsuba is imported; return the path used.

    Raises
    ------
    AdapterError
        When the variable points at a missing file or no libLLVM >= 16 is installed.
    """
    path = os.environ.get("DRJIT_LIBLLVM_PATH")
    if path:
        if not os.path.isfile(path):
            raise AdapterError(f"DRJIT_LIBLLVM_PATH={path} does not exist; install libLLVM (Debian: apt-get install "
                               "libllvm19) or unset the variable to let bsdfcheck search for it")
        return path
    path = find_libllvm()
    if path is None:
        raise AdapterError(
            f"the mitsuba adapter needs libLLVM >= {MIN_LLVM} for Dr.Jit's LLVM backend and none was found "
            f"(searched {', '.join(LLVM_GLOBS[:3])}); install it (Debian: apt-get install libllvm19, as "
            "scripts/setup.sh does) or set DRJIT_LIBLLVM_PATH to the library file"
        )
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


def import_mitsuba(variant: str = DEFAULT_VARIANT):
    """Import Mitsuba 3 and Dr.Jit with ``variant`` set; clear AdapterErrors when that fails."""
    ensure_libllvm()
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as exc:
        raise AdapterError(f"the mitsuba adapter needs the optional extra: pip install 'bsdfcheck[mitsuba]' ({exc})"
                           ) from None
    vectorized = [v for v in mi.variants() if v.startswith(("llvm_", "cuda_"))]
    if variant not in vectorized:
        raise BadInputError("mitsuba_variant", variant, " | ".join(vectorized) + " (a vectorized variant)")
    try:
        if mi.variant() != variant:
            mi.set_variant(variant)
        dr.zeros(mi.Float, 1).numpy()  # forces the JIT backend up: a bad libLLVM fails here, not later
    except Exception as exc:  # noqa: BLE001 - a broken JIT backend is an adapter error
        raise AdapterError(f"Mitsuba variant {variant} could not start (DRJIT_LIBLLVM_PATH="
                           f"{os.environ.get('DRJIT_LIBLLVM_PATH')}): {type(exc).__name__}: {exc}") from None
    return mi, dr


def mitsuba_plugin_dict(material: dict[str, Any]) -> dict[str, Any]:
    """Mitsuba's ``roughconductor`` dict for one of our materials (see the module docstring).

    Raises
    ------
    BadInputError
        For Blinn (not in Mitsuba 3) or an invalid material.
    """
    model = str(material.get("model", "")).lower()
    if model == "blinn":
        raise BadInputError("model", "blinn", "ggx | beckmann for --adapter mitsuba: Mitsuba 3's roughconductor has "
                            "no Blinn / Ashikhmin-Shirley (Phong) distribution, only GGX and Beckmann")
    m = parse_material(material)
    d: dict[str, Any] = {
        "type": "roughconductor",
        "distribution": m.model,
        "alpha_u": m.ax,
        "alpha_v": m.ay,
        "sample_visible": m.sampling == "vndf",
        "material": "none",
    }
    if m.fresnel != 1.0:
        d["specular_reflectance"] = {"type": "rgb", "value": [m.fresnel] * 3}
    return d


class MitsubaAdapter:
    """Mitsuba 3 ``roughconductor`` through the adapter protocol, whole batches at a time."""

    #: Mitsuba's ``llvm_ad_rgb`` computes in float32: the ``diff`` check rounds its pairs to match.
    input_precision = "float32"

    def __init__(self, material: dict[str, Any]):
        self.plugin = mitsuba_plugin_dict(material)
        self.variant = str(material.get("mitsuba_variant", DEFAULT_VARIANT))
        self.mi, self.dr = import_mitsuba(self.variant)
        try:
            self.bsdf = self.mi.load_dict(self.plugin)
        except Exception as exc:  # noqa: BLE001
            raise AdapterError(f"Mitsuba could not load {self.plugin}: {exc}") from None
        self.ctx = self.mi.BSDFContext()

    # --- conversions ------------------------------------------------------------------
    def _vec3(self, a: np.ndarray):
        a = np.asarray(a, dtype=np.float32)
        return self.mi.Vector3f(np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1]),
                                np.ascontiguousarray(a[:, 2]))

    def _si(self, wi: np.ndarray):
        si = self.dr.zeros(self.mi.SurfaceInteraction3f, len(wi))
        si.wi = self._vec3(wi)
        return si

    @staticmethod
    def _np(x) -> np.ndarray:
        return np.asarray(x, dtype=np.float64)

    # --- the protocol -----------------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``bsdf.sample`` on the batch; Mitsuba's weight is already ``f |cos_o| / pdf``."""
        mi = self.mi
        u = np.asarray(u, dtype=np.float32)
        u1 = np.ascontiguousarray(u[:, 0])
        bs, weight = self.bsdf.sample(self.ctx, self._si(wi), mi.Float(u1),
                                      mi.Point2f(u1, np.ascontiguousarray(u[:, 1])))
        wo = np.stack([self._np(bs.wo.x), self._np(bs.wo.y), self._np(bs.wo.z)], axis=-1)
        return wo, self._np(bs.pdf), self._np(weight[0])

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdf.eval`` divided by ``cos theta_o`` (Mitsuba's eval includes the cosine)."""
        value = self._np(self.bsdf.eval(self.ctx, self._si(wi), self._vec3(wo))[0])
        cos_o = np.asarray(wo, dtype=np.float64)[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cos_o > 0.0, value / np.abs(cos_o), 0.0)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdf.pdf`` on the batch."""
        return self._np(self.bsdf.pdf(self.ctx, self._si(wi), self._vec3(wo)))

    # --- the optional fast path -------------------------------------------------------
    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Sample with Mitsuba's own PCG32 and bin inside one Dr.Jit kernel per chunk.

        Only the uniform unrotated ``(phi, cos theta)`` grid is binned in the kernel; any other
        domain falls back to numpy binning of :meth:`sample` batches. Random numbers are
        ``PCG32`` streams seeded by TEA from ``(index, seed)``, as in Mitsuba's ChiSquareTest.
        """
        if not _uniform(domain):
            return self._numpy_histogram(wi, n, seed, domain)
        mi, dr = self.mi, self.dr
        n_phi, n_z, n_cells = domain.n_phi, domain.n_z, domain.n_cells
        wi32 = [float(x) for x in np.asarray(wi, dtype=np.float64)]
        counts = np.zeros(n_cells + 1, dtype=np.int64)
        done = 0
        while done < n:
            m = min(HISTOGRAM_CHUNK, n - done)
            idx = dr.arange(mi.UInt64, done, done + m)
            v0, v1 = mi.sample_tea_32(idx, int(seed) & 0xFFFFFFFF)
            rng = mi.PCG32(initstate=v0, initseq=v1)
            u1, u2 = rng.next_float32(), rng.next_float32()
            si = dr.zeros(mi.SurfaceInteraction3f, m)
            si.wi = mi.Vector3f(*wi32)
            bs, weight = self.bsdf.sample(self.ctx, si, u1, mi.Point2f(u1, u2))
            failed = (bs.pdf <= 0) | (weight[0] == 0) | ~dr.isfinite(bs.pdf)
            phi = dr.atan2(bs.wo.y, bs.wo.x)
            phi = dr.select(phi < 0, phi + TWO_PI, phi)
            ip = dr.clip(mi.Int32(phi * (n_phi / TWO_PI)), 0, n_phi - 1)
            iz = dr.clip(mi.Int32((bs.wo.z + 1.0) * (0.5 * n_z)), 0, n_z - 1)
            cell = dr.select(failed, n_cells, iz * n_phi + ip)
            hist = dr.zeros(mi.UInt32, n_cells + 1)
            dr.scatter_reduce(dr.ReduceOp.Add, hist, mi.UInt32(1), mi.UInt32(cell))
            counts += np.asarray(hist, dtype=np.int64)
            done += m
        return counts

    def _numpy_histogram(self, wi, n, seed, domain, chunk: int = 1 << 20) -> np.ndarray:
        rng = np.random.default_rng(seed)
        counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
        done = 0
        while done < n:
            m = min(chunk, n - done)
            wo, pdf, weight = self.sample(np.broadcast_to(wi, (m, 3)), rng.random((m, 2)))
            failed = ~np.isfinite(pdf) | (pdf <= 0.0) | (weight == 0.0) | ~np.all(np.isfinite(wo), axis=1)
            counts += domain.histogram(np.where(failed[:, None], 0.0, wo), failed)
            done += m
        return counts


def _uniform(domain) -> bool:
    """Whether ``domain`` is the uniform unrotated ``(phi, z)`` grid the kernel bins."""
    if getattr(domain, "frame", None) is not None:
        return False
    return bool(
        np.allclose(domain.phi_edges, np.linspace(0.0, TWO_PI, domain.n_phi + 1), rtol=0, atol=1e-12)
        and np.allclose(domain.z_edges, np.linspace(-1.0, 1.0, domain.n_z + 1), rtol=0, atol=1e-12)
    )
