"""The OpenCL fast paths against the paths they replace.

- Lobe-adapted (non-uniform) cells are binned in the kernel (lookup table + branch-free search,
  ``edge_index`` in sampler.cl): the counts equal ``Domain.histogram`` of ``sample()`` at the
  kernel generator's random numbers (float64; the kernel's polynomial atan2 may move a sample
  lying within ~1e-15 of a phi edge: up to 2 of 1e5 samples are allowed to move, 0 were measured),
  and the vector kernel equals the scalar one exactly (both precisions).
- The integrator's region sums in the kernel (``pdf_region_kernel``) equal the numpy evaluator's:
  measured max absolute difference 5e-18 (rule values up to ~1e-3), relative up to 7e-13 in the
  far tails; asserted ``atol = 1e-15``, ``rtol = 1e-10``. Through :func:`integrate_cells` the
  refinement takes the same decisions (same evaluations, same stop reason) and the expected
  counts move Pearson's statistic by far less than the integrator's own bound.
- The weak white furnace's region sums in the kernel (``weak_region_kernel``: ``G1(wo, h) max(0, wo.h)
  D(h)`` on the furnace's domains) equal the numpy rule of the reference distribution's formulas to
  the same tolerances: measured relative up to 6.5e-12 where a region's value exceeds 1e-3 (the kernel's
  inline sin/cos and exp/log/erfc against libm's, a few ulps per node), up to 9e-11 in regions of value
  < 1e-4 that the kink ``wo.h = 0`` crosses (the cancellation of the dot product there, rounded in a
  different order), absolute up to 4.7e-10 (on a value of 164). Through :func:`integrate_cells` they
  take the same refinement. The vector kernel (``VW`` regions per work-item) equals the scalar one bit
  for bit.
- Compiled programs are cached across processes (pocl's kernel cache): a second process finds
  the program in the cache and compiles (writes) nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.params import parse_material

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

from bsdfcheck.domain import sphere_domain  # noqa: E402
from bsdfcheck.integration import _Evaluator, _quarters, integrate_cells  # noqa: E402
from bsdfcheck.lobe_domain import lobe_domain  # noqa: E402
from tests.reference_impl.test_opencl import MATERIALS, THETAS, _mid, _splitmix_u, _wi  # noqa: E402

RULE_ATOL = 1e-15
RULE_RTOL = 1e-10
LOBE_MATERIALS = [
    {"model": "ggx", "alpha_u": 0.01, "alpha_v": 0.01},
    {"model": "ggx", "alpha_u": 0.005, "alpha_v": 0.02, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 0.01, "alpha_v": 0.01, "sampling": "vndf"},
    {"model": "blinn", "exponent_u": 1e4, "exponent_v": 1e5},
]


def _lobe(theta: float, material: dict):
    a = [v for k, v in material.items() if k.startswith("alpha")] or [0.005, 0.015]
    return lobe_domain(_wi(theta)[0], min(a), max(a))


@pytest.mark.parametrize("material", LOBE_MATERIALS, ids=_mid)
def test_lobe_histogram_equals_sample_then_bin(material: dict) -> None:
    mat = parse_material(material)
    cl = ob.OpenCLSampler(mat, "float64")
    n = 100_000
    u = _splitmix_u(7, n)
    for theta in (0.0, 45.0, 80.0):
        domain = _lobe(theta, material)
        assert domain.kind == "lobe" and not np.allclose(np.diff(domain.z_edges), np.diff(domain.z_edges)[0])
        wi = _wi(theta, n=n)
        wo, p, _ = cl.sample(wi, u)
        ref = domain.histogram(wo, p <= 0)
        h = cl.histogram(wi[0], n, 7, domain)
        assert int(h.sum()) == n and h[-1] == ref[-1]
        assert np.sum(np.abs(h - ref)) <= 4, f"theta {theta}: {np.sum(np.abs(h - ref)) // 2} samples moved"


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("material", LOBE_MATERIALS, ids=_mid)
def test_lobe_vector_histogram_equals_scalar(material: dict, precision: str) -> None:
    mat = parse_material(material)
    vec = ob.OpenCLSampler(mat, precision)
    sca = ob.OpenCLSampler(mat, precision, vector=False)
    for theta in (0.0, 60.0):
        domain = _lobe(theta, material)
        a = vec.histogram(_wi(theta)[0], 200_001, 3, domain, chunk=65_536)
        b = sca.histogram(_wi(theta)[0], 200_001, 3, domain)
        assert np.array_equal(a, b)


def test_reference_adapter_bins_lobe_grids_in_the_kernel() -> None:
    from bsdfcheck.adapters.reference import ReferenceAdapter

    ad = ReferenceAdapter({"model": "ggx", "alpha_u": 0.01, "alpha_v": 0.01})
    domain = _lobe(30.0, {"alpha_u": 0.01})
    counts = ad.histogram(_wi(30.0)[0], 10_000, 1, domain)
    assert ad.last_backend == "opencl-histogram-edges" and int(counts.sum()) == 10_000


def test_edge_lut_steps_cover_each_fine_bin() -> None:
    """Host side of edge_index: the table holds the cell of each fine bin's start."""
    edges = np.concatenate([[0.0], np.geomspace(1e-6, 0.5, 40), np.linspace(0.6, 1.0, 5)])
    lut, scale, fix = ob._edge_lut(edges, 64)
    starts = edges[0] + np.arange(64) / scale
    assert np.array_equal(lut, np.searchsorted(edges, starts, side="right") - 1)
    assert fix >= 2 + int(np.sum(edges[1:-1] < 1.0 / 64))  # the first fine bin holds the geometric run


@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_region_rule_equals_numpy(material: dict) -> None:
    mat = parse_material(material)
    cl = ob.OpenCLSampler(mat)
    bsdf = ConductorBSDF(mat)
    domain = sphere_domain(50, 100)
    regions = _quarters(domain.integration_regions()[0]).reshape(-1, 5)
    for theta in THETAS:
        wi = _wi(theta)[0]
        ev = _Evaluator(lambda wo, wi=wi: bsdf.pdf(np.broadcast_to(wi, wo.shape).copy(), wo), domain, 4, 1 << 19)
        ref = ev.integrate(regions)
        got = cl.integrate_regions(wi, regions, 4)
        np.testing.assert_allclose(got, ref, rtol=RULE_RTOL, atol=RULE_ATOL, err_msg=f"theta {theta}")


@pytest.mark.parametrize("material", [MATERIALS[2], MATERIALS[6], MATERIALS[8]], ids=_mid)
def test_integrate_cells_with_the_kernel_keeps_the_bound(material: dict) -> None:
    mat = parse_material(material)
    cl = ob.OpenCLSampler(mat)
    bsdf = ConductorBSDF(mat)
    domain = sphere_domain(50, 100)
    n = 10**8
    wi = _wi(45.0)[0]

    def pdf(wo):
        return bsdf.pdf(np.broadcast_to(wi, wo.shape).copy(), wo)

    ref = integrate_cells(pdf, domain, n, notify_after_s=None)
    fast = integrate_cells(pdf, domain, n, notify_after_s=None, region_fn=lambda r, o: cl.integrate_regions(wi, r, o))
    assert fast.evaluations == ref.evaluations and fast.stop_reason == ref.stop_reason
    assert fast.converged == ref.converged
    expected = np.maximum(n * ref.values, 1.0)
    shift = float(np.sum((n * (fast.values - ref.values)) ** 2 / expected))
    assert shift <= 1e-6 * max(ref.chi2_bound(n), 1e-3)
    np.testing.assert_allclose(fast.errors, ref.errors, rtol=1e-6, atol=1e-15)


def test_region_fn_returning_none_falls_back_to_numpy() -> None:
    mat = parse_material(MATERIALS[0])
    bsdf = ConductorBSDF(mat)
    wi = _wi(45.0)[0]

    def pdf(wo):
        return bsdf.pdf(np.broadcast_to(wi, wo.shape).copy(), wo)

    domain = sphere_domain(20, 10)
    ref = integrate_cells(pdf, domain, 10**6, notify_after_s=None)
    got = integrate_cells(pdf, domain, 10**6, notify_after_s=None, region_fn=lambda r, o: None)
    assert np.array_equal(got.values, ref.values)


def _weak_domains(wo: np.ndarray, material: dict) -> list:
    """The weak furnace's domains for ``wo`` (harness/checks/furnace.py): the grid with its pole at ``wo``
    (rotated by the mirror frame), and the lobe domain around the normal (unrotated) it takes for narrow lobes."""
    from bsdfcheck.domain import Domain
    from bsdfcheck.lobe_domain import lobe_alphas, mirror_frame

    grid = Domain(np.linspace(0.0, 2 * np.pi, 65), np.linspace(-1.0, 1.0, 33), kind="grid",
                  frame=mirror_frame(np.array([-wo[0], -wo[1], wo[2]])))
    alphas = lobe_alphas(material)
    return [grid] if alphas is None else [grid, lobe_domain(np.array([0.0, 0.0, 1.0]), *alphas)]


def _weak_integrand(dist, wo: np.ndarray):
    def integrand(h: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            return dist.G1(wo[None, :], h) * np.maximum(0.0, h @ wo) * dist.D(h)

    return integrand


@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_weak_region_rule_equals_numpy(material: dict) -> None:
    """``weak_region_kernel`` against the numpy rule of the reference distribution on the weak furnace's
    domains, normal to grazing ``wo`` (the far hemisphere of the grid included: 0 in both)."""
    from bsdfcheck.reference_impl.distributions import make_distribution

    mat = parse_material(material)
    cl = ob.OpenCLSampler(mat)
    dist = make_distribution(mat)
    for theta in (0.0, 0.5, 1.0, 1.5, 1.56):
        wo = np.array([np.sin(theta) * np.cos(0.7), np.sin(theta) * np.sin(0.7), np.cos(theta)])
        for domain in _weak_domains(wo, material):
            regions = _quarters(domain.integration_regions()[0]).reshape(-1, 5)
            ref = _Evaluator(_weak_integrand(dist, wo), domain, 4, 1 << 19).integrate(regions)
            got = cl.integrate_weak_regions(wo, domain.frame, regions, 4)
            assert np.all(np.isfinite(got)) == np.all(np.isfinite(ref))
            np.testing.assert_allclose(got, ref, rtol=RULE_RTOL, atol=RULE_ATOL,
                                       err_msg=f"theta_o {theta}, {domain.kind}")


@pytest.mark.parametrize("material", [MATERIALS[0], MATERIALS[6], MATERIALS[8], MATERIALS[10]], ids=_mid)
def test_weak_region_vector_kernel_is_the_scalar_one(material: dict) -> None:
    """``weak_region_kernel_vec`` (``VW`` regions per work-item, a CPU device's) gives the scalar kernel's sums
    bit for bit, on a region count that leaves a remainder for the scalar kernel."""
    mat = parse_material(material)
    vec, one = ob.OpenCLSampler(mat), ob.OpenCLSampler(mat, vector=False)
    for theta in (0.0, 1.0, 1.56):
        wo = np.array([np.sin(theta) * np.cos(0.7), np.sin(theta) * np.sin(0.7), np.cos(theta)])
        domain = _weak_domains(wo, material)[0]
        regions = _quarters(domain.integration_regions()[0]).reshape(-1, 5)[:-3]
        assert len(regions) % ob.vector_width(mat.model, "float64")
        got = vec.integrate_weak_regions(wo, domain.frame, regions, 4)
        want = one.integrate_weak_regions(wo, domain.frame, regions, 4)
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), f"theta_o {theta}"


@pytest.mark.parametrize("material", [MATERIALS[0], MATERIALS[5], MATERIALS[8]], ids=_mid)
def test_weak_furnace_integration_with_the_kernel_takes_the_same_steps(material: dict) -> None:
    from bsdfcheck.reference_impl.distributions import make_distribution

    mat = parse_material(material)
    cl = ob.OpenCLSampler(mat)
    dist = make_distribution(mat)
    wo = np.array([np.sin(1.0), 0.0, np.cos(1.0)])
    domain = _weak_domains(wo, material)[0]
    fn = _weak_integrand(dist, wo)
    ref = integrate_cells(fn, domain, 10**6, max_level=6, notify_after_s=None)
    fast = integrate_cells(fn, domain, 10**6, max_level=6, notify_after_s=None,
                           region_fn=lambda r, o: cl.integrate_weak_regions(wo, domain.frame, r, o))
    assert fast.evaluations == ref.evaluations and fast.stop_reason == ref.stop_reason
    assert abs(fast.total - ref.total) <= 1e-12 * abs(ref.total)
    np.testing.assert_allclose(fast.errors, ref.errors, rtol=1e-6, atol=1e-15)


_BUILD = """
from bsdfcheck.reference_impl import opencl_backend as ob
ob._program("blinn", "ndf", "float32")
"""


def test_programs_are_cached_across_processes(tmp_path: Path) -> None:
    """A second process builds from the caches (pocl's kernel cache, bsdfcheck's binaries): it writes no file there."""
    import pyopencl as cl

    if not any("Portable Computing Language" in p.name for p in cl.get_platforms()):
        pytest.skip("the cross-process cache is the ICD's own (pocl here); other ICDs have theirs")
    env = {**os.environ, "POCL_CACHE_DIR": str(tmp_path / "pocl"), "POCL_KERNEL_CACHE": "1",
           "BSDFCHECK_KERNEL_CACHE_DIR": str(tmp_path / "binaries")}
    env.pop("BSDFCHECK_KERNEL_CACHE", None)
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-c", _BUILD], check=True, env=env, cwd=root)

    def built() -> dict[Path, int]:  # compiled programs and kernels (not pocl's access stamps, temp files)
        return {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.suffix in (".bc", ".so", ".bin")}

    first = built()
    assert any(p.suffix == ".bc" for p in first), "pocl wrote no program to its cache"
    assert any(p.suffix == ".bin" for p in first), "no program binary was kept"
    subprocess.run([sys.executable, "-c", _BUILD], check=True, env=env, cwd=root)
    assert built() == first
