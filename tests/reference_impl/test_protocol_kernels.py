"""The float64 kernels of the reference adapter's protocol calls against the oracle (ConductorBSDF, numpy).

``OpenCLSampler.sample`` / ``.pdf`` / ``.eval`` (``sample_kernel``, ``pdf_kernel``, ``eval_kernel`` and their
``_vec`` forms, VW rows per work-item, of reference_impl/kernels/sampler.cl) per model and sampling mode, on
random rows (per-row ``wi``, both
hemispheres, cosines uniform and log-uniform down to 1e-6) and on extreme rows (the stability check's
materials: roughness 1e-4 and 2, Blinn exponents -1.9 and 1e7, anisotropy 1000:1; ``cos theta`` of 0,
1e-6, 1e-100, the smallest normal and subnormal float64, and 1: stability's probes). Stated tolerances
(measured on pocl's CPU device; docs/math.md 8, "The protocol calls in float64 kernels"):

- the zero masks (``pdf > 0``, ``eval > 0``, failed samples) are equal, and the kernels give no NaN,
  Inf or negative value where the oracle's is finite;
- ``pdf`` and ``eval``: relative error <= :data:`RTOL` = 1e-9 wherever the oracle's value is a normal
  number (above 1e-290; the max measured 3.4e-13, Beckmann VNDF 0.001/1.0, inline ``erfc_i`` in
  ``(1 + Lambda) cos``); below, where a value underflows, an absolute 1e-300;
- ``sample``: the tolerances of tests/reference_impl/test_opencl.py (``wo`` 1e-11, pdf 1e-9, weight 1e-8; measured
  <= 2e-14, 3e-13, 4e-12), here with per-row ``wi``; except ``wo``, pdf and weight of the VNDF sampler at the
  special ``u`` (``u2`` at 0, ``2^-53``, ``1e-12``): 1e-7 (measured 2.3e-8; the spherical cap's ``sqrt(1 - z^2)`` at
  ``z -> 1`` amplifies the rounding of ``z``, in the oracle and the kernel alike), and Blinn's pdf: ``max(1e-9, 2 (e
  + 2) 2^-53)`` (kernel_tolerances.pdf_rtol_f64: one ulp of the sampled ``h_z`` raised to ``B + 1``; measured
  1.11e-9 = 1.0 ``(e + 2) 2^-53`` at 1e7, 3.2e-13 at -1.9 with ``wi_z`` down to 5e-324, weight 5.2e-11); Beckmann
  VNDF (the Newton slope solve per row; with one ``wi`` the x-slope table and AS 241's y-slope, which rounds ``2 u2
  - 1`` as the oracle: the table's exact y-slope was 2e-6 off at ``u2 = 1e-12``) measured ``wo`` <= 9.7e-14, pdf <=
  3.4e-12, weight <= 1.8e-9 (0.001/1.0 at ``cos theta_o = 1.3e-7``: the absolute rounding of the reflected ``wo``
  relative to its ``z``), <= 2.2e-14 at the special ``u``. Sample is tested for the models the adapter routes to the
  kernel (``KERNEL_CALLS``): every model and mode.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.geometry import spherical
from bsdfcheck.reference_impl.params import parse_material
from tests.materials import MATERIALS
from tests.reference_impl.kernel_tolerances import WEIGHT_RTOL_F64, WO_ATOL_F64, pdf_rtol_f64

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available() or not ob.device_has_fp64():
    pytest.skip("no OpenCL device with float64", allow_module_level=True)

RTOL = 1e-9
TINY = 1e-290
ATOL_TINY = 1e-300
VNDF_SPECIAL_U_TOL = 1e-7

#: The stability sweep's extremes (harness/checks/stability.py sweep_materials): tiny and large
#: roughness, strong anisotropy, Blinn near -2 and at 1e7.
EXTREME = [
    {"model": "ggx", "alpha_u": 1e-4, "alpha_v": 1e-4},
    {"model": "ggx", "alpha_u": 2.0, "alpha_v": 2.0, "sampling": "vndf"},
    {"model": "ggx", "alpha_u": 1e-3, "alpha_v": 1.0, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 1e-4, "alpha_v": 1e-4},
    {"model": "beckmann", "alpha_u": 2.0, "alpha_v": 2.0, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 1e-3, "alpha_v": 1.0, "sampling": "vndf"},
    {"model": "blinn", "exponent_u": -1.9, "exponent_v": -1.9},
    {"model": "blinn", "exponent_u": 1e7, "exponent_v": 1e7},
]


def _mid(m: dict) -> str:
    return "-".join(str(v) for v in m.values())


def _random_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Both hemispheres (1 in 10 below), cos theta half uniform, half log-uniform in [1e-6, 1]."""
    c = np.where(rng.random(n) < 0.5, rng.random(n), np.exp(np.log(1e-6) * rng.random(n)))
    return spherical(c * np.where(rng.random(n) < 0.1, -1.0, 1.0), 2.0 * np.pi * rng.random(n))


def _extreme_dirs() -> np.ndarray:
    """Grazing, exactly horizontal, normal and below-horizon directions at a few azimuths."""
    cos = np.array([1.0, 0.5, 1e-3, 1e-6, 1e-100, 2.2250738585072014e-308, 5e-324, 0.0, -1e-6, -0.5])
    phi = np.array([0.0, 0.3, np.pi / 2, 2.0])
    c, p = np.meshgrid(cos, phi, indexing="ij")
    return spherical(c.ravel(), p.ravel())


def _pairs(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random pairs, every pair of extreme directions, mirror pairs (wo = mirror of wi) and wo = -wi."""
    e = _extreme_dirs()
    a, b = np.meshgrid(np.arange(len(e)), np.arange(len(e)), indexing="ij")
    r_wi, r_wo = _random_dirs(rng, 20_000), _random_dirs(rng, 20_000)
    mirror = r_wi * np.array([-1.0, -1.0, 1.0])
    wi = np.concatenate([r_wi, e[a.ravel()], r_wi, e])
    wo = np.concatenate([r_wo, e[b.ravel()], mirror, -e])
    return wi, wo


def _assert_close(name: str, got: np.ndarray, ref: np.ndarray) -> None:
    fin = np.isfinite(ref)
    assert np.all(np.isfinite(got[fin])), f"{name}: NaN/Inf where the oracle is finite"
    assert np.all(got[fin] >= 0.0), f"{name}: negative values"
    assert np.array_equal(got > 0.0, ref > 0.0), f"{name}: zero masks differ on {np.sum((got > 0) != (ref > 0))}"
    normal = fin & (np.abs(ref) > TINY)
    rel = np.abs(got[normal] / ref[normal] - 1.0)
    assert rel.max(initial=0.0) <= RTOL, f"{name}: relative error {rel.max():.3g}"
    sub = fin & ~normal
    assert np.all(np.abs(got[sub] - ref[sub]) <= ATOL_TINY), f"{name}: below {TINY:g}"


@pytest.mark.parametrize("material", MATERIALS + EXTREME, ids=_mid)
def test_pdf_and_eval_agree_with_oracle(material: dict) -> None:
    """pdf and eval per row: equal zero masks and RTOL on random and extreme (wi, wo) pairs."""
    mat = parse_material(material)
    ref = ConductorBSDF(mat)
    cl = ob.OpenCLSampler(mat, "float64")
    wi, wo = _pairs(np.random.default_rng(7))
    with np.errstate(all="ignore"):
        _assert_close("pdf", cl.pdf(wi, wo), ref.pdf(wi, wo))
        _assert_close("eval", cl.eval(wi, wo), ref.eval(wi, wo))
        # One wi for every row (stride 0), as the adapter passes a fixed wi.
        w1 = wi[:1]
        _assert_close("pdf (one wi)", cl.pdf(w1, wo), ref.pdf(np.broadcast_to(w1, wo.shape).copy(), wo))
        _assert_close("eval (one wi)", cl.eval(w1, wo), ref.eval(np.broadcast_to(w1, wo.shape).copy(), wo))


def _kernel_sample(m: dict) -> bool:
    from bsdfcheck.reference_impl.opencl_backend import KERNEL_CALLS

    return "sample" in KERNEL_CALLS.get((m["model"], m.get("sampling", "ndf")), frozenset())


@pytest.mark.parametrize("one_wi", [False, True], ids=["per-row-wi", "one-wi"])
@pytest.mark.parametrize("material", [m for m in MATERIALS + EXTREME if _kernel_sample(m)], ids=_mid)
def test_sample_agrees_with_oracle(material: dict, one_wi: bool) -> None:
    """sample per row (the models whose sample the adapter sends to the kernel), with a wi per row or one wi for
    every row (stride 0; Beckmann VNDF then reads the slope table of that wi, as the histogram kernels):
    equal failed masks, wo, pdf, weight."""
    mat = parse_material(material)
    ref = ConductorBSDF(mat)
    cl = ob.OpenCLSampler(mat, "float64")
    rng = np.random.default_rng(9)
    wi = np.concatenate([_random_dirs(rng, 20_000), np.repeat(_extreme_dirs(), 50, axis=0)])
    if one_wi:
        wi = np.repeat(_random_dirs(rng, 1), 1 << 16, axis=0)  # >= TABLE_MIN_ROWS rows: the table path
    u = rng.random((len(wi), 2))
    u[:12] = [[0.0, 0.0], [0.0, 0.5], [0.5, 0.0], [0.25, 1.0 - 2.0**-53], [1.0 - 2.0**-53, 0.5], [0.75, 2.0**-53],
              [0.5, 0.5], [0.1, 1e-12], [0.9, 1.0 - 1e-12], [0.3, 0.7], [0.6, 0.2], [0.0, 1.0 - 2.0**-53]]
    with np.errstate(all="ignore"):
        wo0, p0, w0 = ref.sample(wi, u)
        wo, p, w = cl.sample(wi[:1] if one_wi else wi, u)
    assert np.all(np.isfinite(wo)) and np.all(np.isfinite(p)) and np.all(np.isfinite(w))
    assert np.all(p >= 0.0) and np.all(w >= 0.0)
    ok0, ok = p0 > 0, p > 0
    assert np.array_equal(ok0, ok), f"failed masks differ on {np.sum(ok0 != ok)}"
    special = np.arange(len(wi)) < 12
    tol = VNDF_SPECIAL_U_TOL if mat.sampling == "vndf" else 0.0
    dwo = np.max(np.abs(wo - wo0), axis=1)
    rp = np.abs(p / np.where(ok0, p0, 1.0) - 1.0)
    live = ok & (w0 > TINY)
    rw = np.abs(w / np.where(live, w0, 1.0) - 1.0)
    cases = (("wo", dwo, ok, WO_ATOL_F64), ("pdf", rp, ok, pdf_rtol_f64(mat)), ("weight", rw, live, WEIGHT_RTOL_F64))
    for name, err, mask, bound in cases:
        e, es = np.max(err[mask & ~special]), np.max(err[mask & special])
        assert e <= bound, f"{name}: {e:.3g}"
        assert es <= max(bound, tol), f"{name} (special u): {es:.3g}"
    assert np.all(wo[~ok] == wo0[~ok])  # the mirror of wi


def test_the_adapter_takes_the_kernel_only_where_listed(monkeypatch: pytest.MonkeyPatch) -> None:
    """GGX's calls from KERNEL_MIN_ROWS rows go to the kernel (values within RTOL of the oracle); small
    calls, backend=numpy, a replaced ``_calls`` (the oracle) and a call not in KERNEL_CALLS stay numpy."""
    from bsdfcheck.adapters import reference
    from bsdfcheck.adapters.reference import KERNEL_MIN_ROWS, ReferenceAdapter

    material = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
    rng = np.random.default_rng(5)
    n = KERNEL_MIN_ROWS
    wi, wo = _random_dirs(rng, n), _random_dirs(rng, n)
    oracle = ConductorBSDF(parse_material(material))
    fast = ReferenceAdapter(material)
    assert fast._kernel_for("eval", n) is not None and fast._kernel_for("eval", n - 1) is None
    with np.errstate(all="ignore"):
        _assert_close("adapter eval", fast.eval(wi, wo), oracle.eval(wi, wo))
        np.testing.assert_array_equal(fast.eval(wi[:100], wo[:100]), oracle.eval(wi[:100], wo[:100]))
        numpy_only = ReferenceAdapter(dict(material, backend="numpy"))
        assert numpy_only._kernel_for("eval", n) is None
        slow = ReferenceAdapter(material)
        slow._calls = slow.bsdf
        assert slow._kernel_for("eval", n) is None
        np.testing.assert_array_equal(slow.pdf(wi, wo), oracle.pdf(wi, wo))
    separable = ReferenceAdapter(dict(material, shadowing="separable"))
    assert separable._kernel_for("eval", n) is None
    blinn = {"model": "blinn", "exponent_u": 10, "exponent_v": 100}
    assert ReferenceAdapter(blinn)._kernel_for("eval", n) is not None
    monkeypatch.setitem(reference.KERNEL_CALLS, ("blinn", "ndf"), frozenset({"pdf"}))
    listed = ReferenceAdapter(blinn)
    assert listed._kernel_for("eval", n) is None and listed._kernel_for("pdf", n) is not None


def test_one_wi_sample_does_not_depend_on_a_table_built_before() -> None:
    """Beckmann VNDF ``sample`` with one wi and fewer than TABLE_MIN_ROWS rows takes the per-row Newton path
    whether or not the sampler holds the slope table of that wi already (a chi2 histogram of the same wi builds
    it): the two paths differ in the last bits, so a task's results would depend on what ran before it."""
    mat = parse_material({"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf"})
    rng = np.random.default_rng(3)
    wi = spherical(np.array([0.7]), np.array([0.5]))
    u_small, u_big = rng.random((30_000, 2)), rng.random((ob.TABLE_MIN_ROWS, 2))
    fresh = ob.OpenCLSampler(mat, "float64").sample(wi, u_small)
    warm = ob.OpenCLSampler(mat, "float64")
    table_path = warm.sample(wi, u_big)  # builds and keeps the table of wi
    assert warm._slope_buffers  # the table is there
    again = warm.sample(wi, u_small)
    for a, b in zip(fresh, again, strict=True):
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    # and the table path is a different computation (else this test would not tell the paths apart)
    newton = ob.OpenCLSampler(mat, "float64").sample(np.repeat(wi, ob.TABLE_MIN_ROWS, axis=0), u_big)
    assert not np.array_equal(table_path[0], newton[0])
