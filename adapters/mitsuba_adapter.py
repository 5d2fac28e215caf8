"""The ``mitsuba`` adapter: any Mitsuba 3 BSDF plugin under the adapter protocol.

Spec: ``--adapter mitsuba`` (no argument). Needs the optional extra ``bsdfcheck[mitsuba]`` (pip
``mitsuba``, ``drjit``) and a libLLVM for Dr.Jit's LLVM backend (Debian ``libllvm19``; see
:func:`find_libllvm`). Variant ``llvm_ad_rgb`` unless the material key ``mitsuba_variant`` says
otherwise.

Three kinds of material (docs/adapters.md, "Mitsuba"):

- ``mitsuba:PLUGIN,key=value,...`` (``{"model": "mitsuba", "plugin": PLUGIN, ...}``): the plugin
  dict ``{"type": PLUGIN, key: value, ...}`` for ``mi.load_dict``; numbers are floats,
  ``true`` / ``false`` become booleans,
  other values stay strings (named IORs such as ``bk7``, ``distribution=ggx``). The keys the
  harness reads (:data:`NOT_PLUGIN_KEYS`) are not passed on; Mitsuba itself rejects an unknown key.
- ``@bsdf.xml`` (``{"model": "mitsuba", "xml": text, "xml_path": path}``): the ``<bsdf>`` element,
  nested BSDFs, RGB values and textures included, loaded by Mitsuba's own ``mi.load_string``.
- our roughconductor materials (``ggx:...`` / ``beckmann:...``), mapped as below: two random
  numbers, scalar values, exactly as before the plugin forms existed.

A plugin or XML material declares the protocol's optional attributes (docs/adapters.md,
"Optional declarations"): ``sample_dimension = 3`` (``u[:,0]`` is Mitsuba's ``sample1``, the lobe
choice; ``u[:,1:]`` its ``sample2``), a fourth
``delta`` array from ``sample`` (``bs.sampled_type`` has a ``Delta`` flag: delta reflection or
transmission, or a ``Null`` pass-through), RGB ``eval`` / ``weight`` as ``(N, 3)`` (Mitsuba's
``Color3f``; ``(N, 1)`` in the ``mono`` variants), and from the plugin's flags ``delta_only`` (every
component delta), ``transmits`` (a ``Transmission`` component), ``two_sided`` (a ``BackSide``
component) and ``ior = (1, eta)`` from the plugin's relative ``eta`` (Mitsuba keeps only
``int_ior / ext_ior``, resolving named IORs; reciprocity needs only the ratio). Transport mode:
Radiance (what is tested by default); the material key ``adjoint=true`` selects Mitsuba's
``TransportMode.Importance`` and declares ``adjoint``.

Roughconductor mapping of our materials (our material dict -> Mitsuba's plugin dict):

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
``f |cos theta_o|``; the adapter divides by ``|cos theta_o|`` (the protocol's ``f`` has no cosine).
Values are float32 inside Mitsuba and float64 in the protocol.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Callable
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
#: :meth:`MitsubaAdapter._edges_histogram` trusts Dr.Jit's float64 phi this far (rad) from a cell edge
#: (far above the few-ulp differences between its atan2 and numpy's arctan2).
PHI_MARGIN = 1e-9
#: The model of the plugin and XML materials (``mitsuba:PLUGIN,...``, ``@bsdf.xml``).
MITSUBA_MODEL = "mitsuba"
#: Material keys of a plugin material that are not Mitsuba plugin parameters: the plugin itself,
#: this adapter's own keys, and the keys the harness reads (the convention preset and its knobs).
NOT_PLUGIN_KEYS = ("model", "plugin", "mitsuba_variant", "adjoint", "convention", "remaproughness", "frame",
                   "eval_includes_cosine", "shadowing", "g1", "roughness_remap")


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


def _plugin_value(value: Any) -> Any:
    """A material value as a Mitsuba plugin parameter: true/false -> bool, numbers float, else as is.

    Numbers stay floats (Mitsuba's IORs take a float or a name, not an int; its BSDFs have no int
    parameters)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    return value


def plugin_dict(material: dict[str, Any]) -> dict[str, Any]:
    """``mi.load_dict``'s dict of a ``mitsuba:PLUGIN,key=value,...`` material.

    Every key but :data:`NOT_PLUGIN_KEYS` is a plugin parameter (and is read; a key the plugin does
    not know is Mitsuba's error). Keys are listed without reading the others, so that a harness key
    nobody reads is still reported as unused.

    Raises
    ------
    BadInputError
        Without a plugin name.
    """
    plugin = material.get("plugin")
    if not isinstance(plugin, str) or not plugin.strip():
        raise BadInputError("plugin", plugin, "a Mitsuba BSDF plugin name: 'mitsuba:PLUGIN,key=value,...', e.g. "
                            "'mitsuba:roughdielectric,distribution=ggx,alpha=0.1,int_ior=1.5', or '@bsdf.xml'")
    d: dict[str, Any] = {"type": plugin.strip()}
    for key in dict.keys(material):  # dict.keys: listing the keys does not mark them read
        if key not in NOT_PLUGIN_KEYS:
            d[key] = _plugin_value(material[key])
    return d


def _flag_bool(material: dict[str, Any], key: str) -> bool:
    """A boolean material key (true/false, 1/0); absent: False."""
    value = material.get(key, False)
    if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0"):
        return value.strip().lower() in ("true", "1")
    if isinstance(value, (bool, int, float)) and value in (0, 1):
        return bool(value)
    raise BadInputError(key, value, "true | false")


class MitsubaAdapter:
    """A Mitsuba 3 BSDF through the adapter protocol, whole batches at a time (module docstring)."""

    #: Mitsuba's ``llvm_ad_rgb`` computes in float32: the ``diff`` check rounds its pairs to match.
    input_precision = "float32"
    #: Random numbers per sample: 2 for our roughconductor materials; plugin and XML materials: 3.
    sample_dimension = 2
    #: ``sample``, ``pdf`` and ``eval`` return new float64 arrays on each call (converted from Dr.Jit's float32),
    #: so the batch checks reduce a batch while Dr.Jit works on the next.
    fresh_outputs = True

    def __init__(self, material: dict[str, Any]):
        self.variant = str(material.get("mitsuba_variant", DEFAULT_VARIANT))
        #: Plugin or XML material (the protocol's extensions); False: our roughconductor mapping.
        self.rich = str(material.get("model", "")).lower() == MITSUBA_MODEL
        if not self.rich:
            self.plugin: dict[str, Any] | None = mitsuba_plugin_dict(material)
            self.mi, self.dr = import_mitsuba(self.variant)
            self.bsdf = self._load(lambda: self.mi.load_dict(self.plugin), str(self.plugin))
            self.ctx = self.mi.BSDFContext()
            return
        if "spectral" in self.variant:
            raise BadInputError("mitsuba_variant", self.variant, "an RGB or mono variant for mitsuba: plugin and XML "
                                "materials (a spectral variant samples wavelengths per ray, not a fixed colour)")
        self.adjoint = _flag_bool(material, "adjoint")
        xml = material.get("xml")
        if xml is not None:
            self.plugin = None
            self.xml_path = material.get("xml_path")
            self.mi, self.dr = import_mitsuba(self.variant)
            self.bsdf = self._load(lambda: self._load_xml(str(xml)), f"the <bsdf> of {self.xml_path or 'the XML'}")
        else:
            self.plugin = plugin_dict(material)
            self.mi, self.dr = import_mitsuba(self.variant)
            self.bsdf = self._load(lambda: self.mi.load_dict(self.plugin), str(self.plugin))
        mi = self.mi
        self.ctx = mi.BSDFContext(mi.TransportMode.Importance if self.adjoint else mi.TransportMode.Radiance)
        self.sample_dimension = 3
        flags = [int(self.bsdf.flags(i)) for i in range(self.bsdf.component_count())]
        F = mi.BSDFFlags
        self.delta_only = bool(flags) and all(f & int(F.Delta) for f in flags)
        self.transmits = any(f & int(F.Transmission) for f in flags)
        self.two_sided = any(f & int(F.BackSide) for f in flags)
        eta = self._relative_eta()
        if eta is not None:
            self.ior = (1.0, eta)
        self.channels = int(np.asarray(self.bsdf.eval(self.ctx, self._si(np.array([[0.0, 0.0, 1.0]])),
                                                      self._vec3(np.array([[0.0, 0.0, 1.0]])))).reshape(-1, 1).shape[0])

    def _load(self, load, what: str):
        try:
            bsdf = load()
        except (AdapterError, BadInputError):
            raise
        except Exception as exc:  # noqa: BLE001 - Mitsuba's loader errors name the bad parameter
            raise AdapterError(f"Mitsuba could not load {what}: {exc}") from None
        if not isinstance(bsdf, self.mi.BSDF):
            raise BadInputError("xml", what, f"a Mitsuba <bsdf> element (Mitsuba loaded a {type(bsdf).__name__})")
        return bsdf

    def _load_xml(self, text: str):
        """Mitsuba's own ``mi.load_string`` on the element (a missing ``version`` is set to 3.0.0).

        The XML's directory goes on Mitsuba's file resolver, so that files the element names
        (textures, measured data) are found relative to it, as with ``mi.load_file``.
        """
        import xml.etree.ElementTree as ET

        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise BadInputError("xml", self.xml_path, f"well-formed XML ({exc})") from None
        if root.tag != "bsdf":
            raise BadInputError("xml", self.xml_path, f"a Mitsuba <bsdf> element as the root (found <{root.tag}>)")
        if "version" not in root.attrib:
            root.set("version", "3.0.0")
            text = ET.tostring(root, encoding="unicode")
        folder = os.path.dirname(str(self.xml_path)) if self.xml_path else ""
        if not folder:
            return self.mi.load_string(text)
        resolver = self.mi.file_resolver()
        saved = [str(p) for p in resolver]
        resolver.prepend(folder)
        try:
            return self.mi.load_string(text)
        finally:  # Mitsuba's resolver is process-wide: leave it as it was
            resolver.clear()
            for folder in saved:
                resolver.append(folder)

    def _relative_eta(self) -> float | None:
        """The plugin's relative IOR ``int_ior / ext_ior`` (Mitsuba's scalar ``eta`` parameter).

        None when it has none or several differing ones (nested BSDFs), and for a conductor's
        complex ``eta`` texture. Read with ``mi.traverse``, so named IORs are Mitsuba's values.
        """
        params = self.mi.traverse(self.bsdf)
        found = set()
        for key in params.keys():
            if key == "eta" or key.endswith(".eta"):
                try:
                    v = np.asarray(params[key], dtype=np.float64).ravel()
                except (TypeError, ValueError):
                    continue
                if v.size == 1 and np.isfinite(v[0]) and v[0] > 0:
                    found.add(round(float(v[0]), 6))
        return found.pop() if len(found) == 1 else None

    def reference_material(self) -> dict[str, Any] | str:
        """The reference material the ``diff`` check compares this plugin with, or why there is none.

        ``roughconductor`` with ``F = 1`` (``material=none``, Mitsuba's default, and no
        ``specular_reflectance`` or a grey constant one, which becomes the reference's constant
        ``fresnel``) maps to our ``ggx`` / ``beckmann`` conductor: Mitsuba's ``distribution``
        (default ``beckmann``), its alphas as they are (read back with ``mi.traverse``) and
        ``sample_visible`` (default true) as ``sampling=vndf|ndf``, with ``convention=mitsuba``
        (docs/adapters.md, "Differential check"). Every other plugin, a named conductor (a complex
        IOR, not a constant F), textured or coloured parameters and XML materials: a reason string.
        """
        plugin = (self.plugin or {}).get("type") if self.rich else None
        if plugin not in ("roughconductor", "roughdielectric"):
            return (f"no reference model for Mitsuba's '{plugin or 'XML'}' plugin (the reference covers "
                    "roughconductor with F = 1 and roughdielectric)")
        params = self.mi.traverse(self.bsdf)
        values: dict[str, np.ndarray] = {}
        for key in params.keys():
            try:
                values[key.removesuffix(".value")] = np.unique(np.asarray(params[key], dtype=np.float64).ravel())
            except (TypeError, ValueError):
                return f"Mitsuba's {key} is not a number (a texture): no reference"
        if plugin == "roughdielectric":
            return self._dielectric_reference(values)
        if values.get("eta", np.zeros(0)).tolist() != [0.0] or values.get("k", np.zeros(0)).tolist() != [1.0]:
            return ("a conductor with a complex IOR (Mitsuba's 'material' / 'eta' / 'k'): the reference has a "
                    "constant Fresnel factor (material=none, Mitsuba's default, gives F = 1)")
        for key, v in values.items():
            if v.size != 1:
                return f"Mitsuba's {key} = {v.tolist()} differs per channel: the reference is grey"
        alpha_u = float(values.get("alpha_u", values.get("alpha", np.zeros(1)))[0])
        alpha_v = float(values.get("alpha_v", values.get("alpha", np.zeros(1)))[0])
        material: dict[str, Any] = {
            "model": str(self.plugin.get("distribution", "beckmann")).lower(),  # type: ignore[union-attr]
            "alpha_u": alpha_u,
            "alpha_v": alpha_v,
            "sampling": "vndf" if self.plugin.get("sample_visible", True) else "ndf",  # type: ignore[union-attr]
            "convention": "mitsuba",
        }
        if "specular_reflectance" in values:
            material["fresnel"] = float(values["specular_reflectance"][0])
        return material

    def _dielectric_reference(self, values: dict[str, np.ndarray]) -> dict[str, Any] | str:
        """``roughdielectric`` -> the reference rough dielectric (docs/math.md 11): Mitsuba's relative
        ``eta`` (interior over exterior, read back with ``mi.traverse``) as ``int_ior`` with
        ``ext_ior = 1``, its alphas, ``distribution`` and ``sample_visible``, ``convention=mitsuba``;
        only with the default white ``specular_reflectance`` / ``specular_transmittance`` (the
        reference has no scale factors)."""
        for key in ("specular_reflectance", "specular_transmittance"):
            if key in values and values[key].tolist() != [1.0]:
                return f"Mitsuba's {key} = {values[key].tolist()}: the reference dielectric has no scale factor"
        for key, v in values.items():
            if v.size != 1:
                return f"Mitsuba's {key} = {v.tolist()} differs per channel: the reference is grey"
        alpha = values.get("alpha", np.zeros(1))
        return {
            "model": str(self.plugin.get("distribution", "beckmann")).lower(),  # type: ignore[union-attr]
            "bsdf": "dielectric",
            "alpha_u": float(values.get("alpha_u", alpha)[0]),
            "alpha_v": float(values.get("alpha_v", alpha)[0]),
            "int_ior": float(values["eta"][0]),
            "ext_ior": 1.0,
            "sampling": "vndf" if self.plugin.get("sample_visible", True) else "ndf",  # type: ignore[union-attr]
            "convention": "mitsuba",
        }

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
    def _np(x, n: int | None = None) -> np.ndarray:
        """A Dr.Jit array as float64; with ``n``, a literal of width 1 (Mitsuba returns one for a
        value that is the same in every lane, e.g. a conductor's pdf) is broadcast to ``(n,)``."""
        a = np.asarray(x, dtype=np.float64)
        return a if n is None else np.ascontiguousarray(np.broadcast_to(a.reshape(-1), (n,)))

    def _color(self, x, n: int) -> np.ndarray:
        """A Mitsuba colour as ``(n, C)`` float64 (a literal of width 1, as Mitsuba returns for a
        constant weight, is broadcast)."""
        a = np.asarray(x, dtype=np.float64)
        a = a.reshape(-1, a.shape[-1]).T if a.ndim > 1 else a[:, None]
        return np.ascontiguousarray(np.broadcast_to(a, (n, a.shape[1])))

    # --- the protocol -----------------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray):
        """``bsdf.sample`` on the batch; Mitsuba's weight is already ``f |cos_o| / pdf``.

        Our roughconductor materials: ``u (N, 2)``, ``u[:,0]`` serves as both ``sample1`` (unused by
        a one-lobe plugin) and ``sample2.x``; returns ``(wo, pdf, weight)``. Plugin and XML
        materials: ``u (N, 3)``; returns ``(wo, pdf, weight (N, C), delta (N,))`` where ``pdf`` of a
        delta sample is Mitsuba's discrete probability of that component.
        """
        mi = self.mi
        u = np.asarray(u, dtype=np.float32)
        if len(u) == 0:  # Dr.Jit cannot combine arrays of width 0 with the plugin's literals
            empty = np.zeros(0)
            if not self.rich:
                return np.zeros((0, 3)), empty, empty
            return np.zeros((0, 3)), empty, np.zeros((0, self.channels)), np.zeros(0, dtype=bool)
        bs, weight = self._dr_sample(wi, u)
        if not self.rich:
            self.dr.eval(bs.wo, bs.pdf, weight)  # one kernel for every output (each conversion would launch its own)
            wo = np.stack([self._np(bs.wo.x), self._np(bs.wo.y), self._np(bs.wo.z)], axis=-1)
            return wo, self._np(bs.pdf), self._np(weight[0])
        n = len(u)
        is_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
        self.dr.eval(bs.wo, bs.pdf, weight, is_delta)
        wo = np.stack([self._np(bs.wo.x, n), self._np(bs.wo.y, n), self._np(bs.wo.z, n)], axis=-1)
        delta = self._np(is_delta, n) != 0
        return wo, self._np(bs.pdf, n), self._color(weight, n), delta

    def _dr_sample(self, wi: np.ndarray, u: np.ndarray):
        """``bsdf.sample`` on a non-empty batch: Mitsuba's ``(BSDFSample3f, weight)`` (see :meth:`sample`)."""
        mi = self.mi
        u = np.asarray(u, dtype=np.float32)
        u1 = np.ascontiguousarray(u[:, 0])
        u2 = (u1, np.ascontiguousarray(u[:, 1])) if not self.rich else \
            (np.ascontiguousarray(u[:, 1]), np.ascontiguousarray(u[:, 2]))
        return self.bsdf.sample(self.ctx, self._si(wi), mi.Float(u1), mi.Point2f(*u2))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdf.eval`` divided by ``|cos theta_o|`` (Mitsuba's eval includes the cosine).

        ``(N,)`` for our roughconductor materials, ``(N, C)`` for plugin and XML materials; 0 where
        ``cos theta_o = 0``. A delta component's eval is 0 (Mitsuba evaluates smooth components only).
        """
        if len(wo) == 0:  # an empty batch (Dr.Jit cannot combine arrays of width 0 with literals)
            return np.zeros((0, self.channels)) if self.rich else np.zeros(0)
        raw = self.bsdf.eval(self.ctx, self._si(wi), self._vec3(wo))
        cos_o = np.abs(np.asarray(wo, dtype=np.float64)[:, 2])
        if not self.rich:
            value = self._np(raw[0])
        else:
            value = self._color(raw, len(cos_o))
            cos_o = cos_o[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cos_o > 0.0, value / cos_o, 0.0)

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """``bsdf.pdf`` on the batch (an empty batch gives an empty array)."""
        if len(wo) == 0:
            return np.zeros(0)
        return self._np(self.bsdf.pdf(self.ctx, self._si(wi), self._vec3(wo)), len(wi) if self.rich else None)

    # --- the optional fast path -------------------------------------------------------
    def histogram(self, wi: np.ndarray, n: int, seed: int, domain,
                  progress: Callable[[int], None] | None = None) -> np.ndarray:
        """Sample with Mitsuba's own PCG32 and bin inside one Dr.Jit kernel per chunk.

        The uniform unrotated ``(phi, cos theta)`` grid is sampled and binned in the kernel, with
        ``PCG32`` streams seeded by TEA from ``(index, seed)`` as in Mitsuba's ChiSquareTest. Other
        unrotated grids with increasing edges (the lobe-adapted ones) are binned inside Dr.Jit too
        (:meth:`_edges_histogram`: numpy's random numbers, the counts of :meth:`_numpy_histogram`
        exactly); any other domain falls back to numpy binning of :meth:`sample` batches.
        ``progress(m)`` after each chunk of ``m`` samples (the protocol's optional argument).
        """
        if not _uniform(domain):
            if _plain_edges(domain):
                return self._edges_histogram(wi, n, seed, domain, progress=progress)
            return self._numpy_histogram(wi, n, seed, domain, progress=progress)
        # Plugin and XML materials: three PCG32 numbers per sample (sample1, then sample2); a delta
        # sample counts as failed (docs/adapters.md, "Optional declarations"), as does a sample whose
        # weight is 0 in every channel. Legacy materials: two numbers, u1 also as sample1 (as before).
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
            u1 = rng.next_float32()
            u2 = rng.next_float32()
            si = dr.zeros(mi.SurfaceInteraction3f, m)
            si.wi = mi.Vector3f(*wi32)
            if self.rich:
                u3 = rng.next_float32()
                bs, weight = self.bsdf.sample(self.ctx, si, u1, mi.Point2f(u2, u3))
                zero = weight[0] == 0
                for c in range(1, self.channels):
                    zero &= weight[c] == 0
                failed = (bs.pdf <= 0) | zero | ~dr.isfinite(bs.pdf) | mi.has_flag(bs.sampled_type,
                                                                                   mi.BSDFFlags.Delta)
            else:
                bs, weight = self.bsdf.sample(self.ctx, si, u1, mi.Point2f(u1, u2))
                failed = (bs.pdf <= 0) | (weight[0] == 0) | ~dr.isfinite(bs.pdf)
            phi = dr.atan2(bs.wo.y, bs.wo.x)
            phi = dr.select(phi < 0, phi + TWO_PI, phi)
            ip = dr.clip(mi.Int32(phi * (n_phi / TWO_PI)), 0, n_phi - 1)
            iz = dr.clip(mi.Int32((bs.wo.z + 1.0) * (0.5 * n_z)), 0, n_z - 1)
            # + zeros(m): a plugin whose samples are all alike (a conductor) gives a literal of width 1
            cell = mi.UInt32(dr.select(failed, n_cells, iz * n_phi + ip)) + dr.zeros(mi.UInt32, m)
            hist = dr.zeros(mi.UInt32, n_cells + 1)
            dr.scatter_reduce(dr.ReduceOp.Add, hist, mi.UInt32(1), cell)
            counts += np.asarray(hist, dtype=np.int64)
            done += m
            if progress is not None:
                progress(m)
        return counts

    def _edges_histogram(self, wi, n, seed, domain, chunk: int = 1 << 20,
                         progress: Callable[[int], None] | None = None) -> np.ndarray:
        """:meth:`_numpy_histogram`'s counts, exactly, with the binning inside Dr.Jit (lobe grids).

        The same random numbers (numpy's, per chunk) and the same :meth:`sample` kernel; the failed
        samples as there, then ``wo`` in float64 (exact from float32), ``z`` clamped and both cells by
        a branch-free binary search on the edges (``searchsorted(e, x, 'right') - 1``, clipped) and
        ``phi`` by Dr.Jit's float64 ``atan2``. Its ``phi`` is trusted only :data:`PHI_MARGIN` away
        from an edge (numpy's arctan2 rounds differently): those samples are binned on the host with
        ``domain.numpy_histogram``. Only the counts leave Dr.Jit.
        """
        mi, dr = self.mi, self.dr
        rng = np.random.default_rng(seed)
        phi_e, z_e = mi.Float64(domain.phi_edges), mi.Float64(domain.z_edges)
        counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
        done = 0
        while done < n:
            m = min(chunk, n - done)
            u = rng.random((m, self.sample_dimension))
            bs, weight = self._dr_sample(np.broadcast_to(wi, (m, 3)), u)
            width = dr.zeros(mi.Float64, m)  # literals of width 1 (a conductor's pdf) -> width m
            x, y, z = (mi.Float64(c) + width for c in (bs.wo.x, bs.wo.y, bs.wo.z))
            pdf = mi.Float64(bs.pdf) + width
            zero = mi.Float64(weight[0]) + width == 0
            for c in range(1, self.channels if self.rich else 1):
                zero &= weight[c] == 0
            failed = ~dr.isfinite(pdf) | (pdf <= 0) | zero | ~(dr.isfinite(x) & dr.isfinite(y) & dr.isfinite(z))
            if self.rich:
                failed |= mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
            counts += self._dr_bin(x, y, z, failed, domain, phi_e, z_e)[0]
            done += m
            if progress is not None:
                progress(m)
        return counts

    def _dr_bin(self, x, y, z, failed, domain, phi_e=None, z_e=None) -> tuple[np.ndarray, int]:
        """Counts (``n_cells + 1``) of Dr.Jit float64 directions ``x, y, z`` (``failed``: the absorbed
        cell) over ``domain``'s edges, equal to ``domain.numpy_histogram`` of the same directions, and
        how many were binned on the host (within :data:`PHI_MARGIN` of a phi edge); see
        :meth:`_edges_histogram`."""
        mi, dr = self.mi, self.dr
        phi_e = mi.Float64(domain.phi_edges) if phi_e is None else phi_e
        z_e = mi.Float64(domain.z_edges) if z_e is None else z_e
        n_phi, n_cells = domain.n_phi, domain.n_cells
        iz = _dr_search(mi, dr, z_e, dr.clip(z, -1.0, 1.0), len(domain.z_edges))
        phi = dr.atan2(y, x)
        phi = dr.select(phi < 0, phi + TWO_PI, phi)
        ip = _dr_search(mi, dr, phi_e, phi, len(domain.phi_edges))
        near = (phi - dr.gather(mi.Float64, phi_e, ip) < PHI_MARGIN) | \
            (dr.gather(mi.Float64, phi_e, ip + 1) - phi < PHI_MARGIN)
        again = near & ~failed
        cell = dr.select(failed, n_cells, dr.select(again, n_cells + 1, iz * n_phi + ip))
        hist = dr.zeros(mi.UInt32, n_cells + 2)
        dr.scatter_reduce(dr.ReduceOp.Add, hist, mi.UInt32(1), mi.UInt32(cell))
        dr.eval(hist)
        counts = np.asarray(hist, dtype=np.int64)[:-1]
        idx = dr.compress(again)
        if dr.width(idx):
            v = np.stack([np.asarray(dr.gather(mi.Float64, c, idx), dtype=np.float64) for c in (x, y, z)], -1)
            counts = counts + domain.numpy_histogram(v, np.zeros(len(v), dtype=bool))
        return counts, int(dr.width(idx))

    def _numpy_histogram(self, wi, n, seed, domain, chunk: int = 1 << 20,
                         progress: Callable[[int], None] | None = None) -> np.ndarray:
        """Bin :meth:`sample` batches with ``domain.histogram`` (rotated grids, the slope chart); delta
        samples count as failed (docs/adapters.md, "Optional declarations")."""
        rng = np.random.default_rng(seed)
        counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
        done = 0
        while done < n:
            m = min(chunk, n - done)
            out = self.sample(np.broadcast_to(wi, (m, 3)), rng.random((m, self.sample_dimension)))
            wo, pdf, weight = out[0], out[1], out[2]
            zero = np.all(np.reshape(weight, (m, -1)) == 0.0, axis=1)
            failed = ~np.isfinite(pdf) | (pdf <= 0.0) | zero | ~np.all(np.isfinite(wo), axis=1)
            if len(out) == 4:
                failed |= np.asarray(out[3], dtype=bool)
            counts += domain.histogram(np.where(failed[:, None], 0.0, wo), failed)
            done += m
            if progress is not None:
                progress(m)
        return counts


def _plain_edges(domain) -> bool:
    """Whether :meth:`MitsubaAdapter._edges_histogram` bins ``domain``: :class:`Domain`'s own cells
    (no frame) with increasing edges from 0 to 2 pi and -1 to 1 (the lobe-adapted grids)."""
    if not getattr(domain, "plain_cells", False):
        return False
    p, z = np.asarray(domain.phi_edges), np.asarray(domain.z_edges)
    return bool(len(p) >= 2 and len(z) >= 2 and np.all(np.diff(p) > 0.0) and np.all(np.diff(z) > 0.0)
                and p[0] == 0.0 and p[-1] == TWO_PI and z[0] == -1.0 and z[-1] == 1.0)


def _dr_search(mi, dr, edges, x, n_edges: int):
    """``searchsorted(edges, x, 'right') - 1`` clipped to ``[0, n_edges - 2]`` for ``x >= edges[0]``,
    as a branch-free binary search in Dr.Jit (Khuong & Morin 2017, "Array layouts for
    comparison-based searching": the largest ``c <= n_edges - 2`` with ``edges[c] <= x``)."""
    last = n_edges - 2
    c = dr.zeros(mi.UInt32, dr.width(x))
    step = 1 << max(last.bit_length() - 1, 0)
    while step >= 1:
        cand = c + step
        ok = (cand <= last) & (dr.gather(mi.Float64, edges, dr.minimum(cand, last)) <= x)
        c = dr.select(ok, cand, c)
        step >>= 1
    return c


def _uniform(domain) -> bool:
    """Whether ``domain`` is the uniform unrotated ``(phi, z)`` grid the kernel bins."""
    if getattr(domain, "frame", None) is not None:
        return False
    return bool(
        np.allclose(domain.phi_edges, np.linspace(0.0, TWO_PI, domain.n_phi + 1), rtol=0, atol=1e-12)
        and np.allclose(domain.z_edges, np.linspace(-1.0, 1.0, domain.n_z + 1), rtol=0, atol=1e-12)
    )
