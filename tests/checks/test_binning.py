"""bsdfcheck.binning: the OpenCL binning of adapter samples gives numpy's counts and issues exactly.

The reference is :func:`bsdfcheck.binning.check_and_bin` (chi2's validation as it was written in
harness/checks/chi2.py, then :meth:`Domain.histogram`); the kernel must match it count for count
on directions exactly on and one ulp next to every cell edge, the poles, the phi = 0 / 2 pi wrap,
signed zeros, non-finite and huge vectors, failed samples (NaN wo included), |wo| next to the unit
tolerance, multi-channel weights, and sizes that are not a multiple of the kernel's vector width.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck import binning
from bsdfcheck.binning import Binner, check_and_bin, kernel_bins
from bsdfcheck.domain import Domain, sphere_domain
from bsdfcheck.lobe_domain import lobe_domain, mirror_frame
from bsdfcheck.results import IncidentDirection
from bsdfcheck.slope_domain import slope_domain

if not binning.opencl_binning_available():
    pytest.skip("no float64 OpenCL device", allow_module_level=True)

WI = IncidentDirection(40.0, 25.0).vector


def _edge_directions(dom: Domain) -> np.ndarray:
    """Directions on every phi edge x z edge and cell centre, each also moved by one ulp in x, y and z,
    plus special vectors (poles, zeros, signed zeros at the phi = 0 / 2 pi wrap, non-finite, huge)."""
    phi = np.concatenate([dom.phi_edges, 0.5 * (dom.phi_edges[1:] + dom.phi_edges[:-1])])
    z = np.concatenate([dom.z_edges, 0.5 * (dom.z_edges[1:] + dom.z_edges[:-1])])
    pp, zz = np.meshgrid(phi, z)
    s = np.sqrt(np.clip(1.0 - zz.ravel() ** 2, 0.0, 1.0))
    w = np.stack([s * np.cos(pp.ravel()), s * np.sin(pp.ravel()), zz.ravel()], -1)
    moved = [w]
    for axis in range(3):
        for direction in (np.inf, -np.inf):
            m = w.copy()
            m[:, axis] = np.nextafter(m[:, axis], direction)
            moved.append(m)
    tiny = 5e-324
    special = np.array([
        [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [-0.0, -0.0, 1.0], [0.0, -0.0, -1.0], [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0], [1.0, -0.0, 0.0], [-1.0, 0.0, 0.0], [-1.0, -0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
        [1.0, tiny, 0.0], [1.0, -tiny, 0.0], [1.0, -1e-300, 0.0], [-1.0, -1e-300, 0.5], [-1.0, 1e-300, 0.5],
        [1.0, -1e-17, 0.0], [1.0, 1e-17, 0.0], [1.0, -2e-16, 0.3], [-1.0, tiny, 0.0], [tiny, tiny, 1.0],
        [np.nan, 0.0, 1.0], [0.0, np.nan, 0.0], [0.0, 0.0, np.nan], [np.inf, 0.0, 0.0], [-np.inf, np.inf, 0.0],
        [0.0, 0.0, np.inf], [0.0, 0.0, -np.inf], [1.0, 1.0, 1.0 + 1e-15], [1.0, 1.0, -1.0 - 1e-15],
        [1e200, 1e200, 0.0], [1e155, 0.0, 1e155], [3.0, 4.0, 0.0], [0.6, 0.8, 1.0 - 1e-16],
    ])
    return np.concatenate([*moved, special])


def _unit_tolerance_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Unit vectors scaled to | |wo| - 1 | within a few ulps of the unit tolerance (either side)."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    scale = 1.0 + binning.UNIT_TOLERANCE * np.where(rng.random(n) < 0.5, 1.0, -1.0)
    scale = scale + rng.integers(-8, 9, n) * 2.2e-16
    return v * scale[:, None]


def _domains() -> list[Domain]:
    return [sphere_domain(), sphere_domain(7, 3), sphere_domain(3, 1), lobe_domain(WI, 0.02, 0.05),
            lobe_domain(np.array([0.0, 0.0, 1.0]), 0.01, 0.01), Domain(sphere_domain(12, 6).phi_edges,
                                                                     sphere_domain(12, 6).z_edges, kind="grid")]


def _batch(dom: Domain, rng: np.random.Generator, n_random: int = 20011, channels: int = 1):
    v = rng.normal(size=(n_random, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    edges = _edge_directions(dom)
    wo = np.concatenate([edges, v, _unit_tolerance_directions(rng, 2000), edges[::-1]])
    n = len(wo)
    pdf = rng.random(n) + 0.1
    pick = rng.random(n)
    pdf[pick < 0.03] = 0.0
    pdf[(pick >= 0.03) & (pick < 0.05)] = -1.0
    pdf[(pick >= 0.05) & (pick < 0.06)] = np.nan
    pdf[(pick >= 0.06) & (pick < 0.065)] = np.inf
    pdf[(pick >= 0.065) & (pick < 0.07)] = -np.inf
    weight = rng.random((n, channels)) + 0.1
    weight[rng.random((n, channels)) < 0.05] = 0.0
    weight[pick > 0.99] = 0.0  # every channel 0: failed
    weight[(pick > 0.98) & (pick <= 0.99), 0] = np.nan
    return wo, pdf, weight if channels > 1 else weight[:, 0]


@pytest.mark.parametrize("dom", _domains(), ids=lambda d: f"{d.kind}-{d.n_phi}x{d.n_z}")
@pytest.mark.parametrize("channels", [1, 3])
def test_kernel_counts_and_issues_equal_numpy(dom: Domain, channels: int) -> None:
    assert kernel_bins(dom)
    rng = np.random.default_rng(11 + channels)
    wo, pdf, weight = _batch(dom, rng, channels=channels)
    ref_counts, ref_issues = check_and_bin(dom, wo, pdf, weight)
    b = Binner(dom)
    assert b.backend == "opencl"
    # several batches, one of them shorter than the kernel's vector width and one not a multiple of it
    cuts = [0, 5, 5 + 8 * 997, 5 + 8 * 997 + 3, len(wo)]
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        b.add(wo[lo:hi], pdf[lo:hi], weight[lo:hi])
    counts, issues = b.result()
    assert counts.dtype == np.int64 and counts.sum() == len(wo)
    assert np.array_equal(counts, ref_counts)
    assert issues == ref_issues
    assert all(ref_issues[k] > 0 for k in ("non_finite_pdf", "negative_pdf", "non_finite_wo", "non_unit_wo"))
    # the host recheck ran (edges, poles, non-finite wo), and stayed a small share of the samples
    assert 0 < b.rechecked < 0.5 * len(wo)


@pytest.mark.parametrize("dom", _domains(), ids=lambda d: f"{d.kind}-{d.n_phi}x{d.n_z}")
def test_kernel_histogram_with_failed_mask_equals_domain_histogram(dom: Domain) -> None:
    rng = np.random.default_rng(3)
    wo, _, _ = _batch(dom, rng)
    failed = rng.random(len(wo)) < 0.1
    wo[failed & (rng.random(len(wo)) < 0.5)] = np.nan  # failed samples may hold anything
    ref = dom.histogram(wo, failed)
    assert np.array_equal(binning.histogram(dom, wo, failed), ref)
    assert np.array_equal(binning.histogram(dom, wo, np.nonzero(failed)[0]), ref)  # indices as well
    none = np.zeros(len(wo), dtype=bool)
    with np.errstate(invalid="ignore"):
        assert np.array_equal(binning.histogram(dom, wo, none), dom.histogram(wo, none))  # NaN wo binned as numpy does


@pytest.mark.parametrize("launch", [8 * 101, 1001], ids=["multiple-of-vw", "rounded-down-to-vw"])
def test_a_batch_binned_in_several_launches_gives_the_same_counts(monkeypatch, launch: int) -> None:
    """A batch longer than LAUNCH_SAMPLES is binned in launches (each waited for, so a signal handler
    runs between them): the same counts, issues and rechecked samples as numpy and as one launch."""
    dom = lobe_domain(WI, 0.02, 0.05)
    rng = np.random.default_rng(5)
    wo, pdf, weight = _batch(dom, rng, channels=3)
    failed = rng.random(len(wo)) < 0.1
    ref_counts, ref_issues = check_and_bin(dom, wo, pdf, weight)
    one = Binner(dom)
    one.add(wo, pdf, weight)
    monkeypatch.setattr(binning, "LAUNCH_SAMPLES", launch)
    launches = []
    original = Binner._launch
    monkeypatch.setattr(Binner, "_launch", lambda self, *a: launches.append(a[-1]) or original(self, *a))
    b = Binner(dom)
    b.add(wo, pdf, weight)
    counts, issues = b.result()
    assert len(launches) == -(-(len(wo) // 8 * 8) // (launch // 8 * 8)) > 10
    assert set(launches[:-1]) == {launch // 8 * 8}
    assert np.array_equal(counts, ref_counts) and issues == ref_issues
    assert np.array_equal(counts, one.result()[0]) and b.rechecked == one.rechecked > 0
    assert np.array_equal(binning.histogram(dom, wo, failed), dom.numpy_histogram(wo, failed))


def test_domains_the_kernel_does_not_bin_go_through_numpy() -> None:
    rotated = Domain(sphere_domain(36, 18).phi_edges, sphere_domain(36, 18).z_edges, kind="grid",
                     frame=mirror_frame(WI))
    rng = np.random.default_rng(4)
    for dom in (rotated, slope_domain(WI, 0.05, 0.02)):
        assert not kernel_bins(dom)
        wo, pdf, weight = _batch(dom, rng, n_random=3000)
        b = Binner(dom)
        assert b.backend == "numpy"
        b.add(wo, pdf, weight)
        counts, issues = b.result()
        ref_counts, ref_issues = check_and_bin(dom, wo, pdf, weight)
        assert np.array_equal(counts, ref_counts) and issues == ref_issues


def test_random_lobe_samples_rarely_need_the_host() -> None:
    """Directions concentrated in a few cells (a narrow lobe): the same counts, few rechecks."""
    rng = np.random.default_rng(9)
    n = 1 << 18
    phi = 0.3 + 0.01 * rng.normal(size=n)
    z = np.clip(0.8 + 0.01 * rng.normal(size=n), -1.0, 1.0)
    s = np.sqrt(1.0 - z * z)
    wo = np.stack([s * np.cos(phi), s * np.sin(phi), z], -1)
    pdf, weight = np.ones(n), np.ones(n)
    for dom in (sphere_domain(), lobe_domain(WI, 0.01, 0.01)):
        b = Binner(dom)
        b.add(wo, pdf, weight)
        counts, issues = b.result()
        ref_counts, ref_issues = check_and_bin(dom, wo, pdf, weight)
        assert np.array_equal(counts, ref_counts) and issues == ref_issues
        assert b.rechecked < 1e-4 * n


def test_chi2_counts_are_the_same_with_either_binning() -> None:
    """chi2's sample-and-bin loop: option binning=opencl and binning=numpy give the same histogram
    and issues, and the random numbers are the checks' stream (common.iter_samples, the plain loop over draw_inputs)."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks.base import CheckContext
    from bsdfcheck.checks.chi2 import sample_histogram
    from bsdfcheck.checks.common import iter_samples

    mat = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
    ad = load_adapter("reference", mat)
    out = {}
    for mode in ("opencl", "numpy"):
        ctx = CheckContext(ad, "reference", mat, "", IncidentDirection(45, 30), 300_001, 5, 0.01,
                           {"no_fast_path": True, "binning": mode})
        out[mode] = sample_histogram(ctx, sphere_domain(), chunk=1 << 16)
    assert np.array_equal(out["opencl"][0], out["numpy"][0]) and out["opencl"][1] == out["numpy"][1]
    # the old loop: the checks' sample stream (iter_samples) + check_and_bin per chunk
    ctx = CheckContext(ad, "reference", mat, "", IncidentDirection(45, 30), 300_001, 5, 0.01, {"no_fast_path": True})
    ref = np.zeros(sphere_domain().n_cells + 1, dtype=np.int64)
    for _wi, _u, wo, pdf, weight in iter_samples(ctx, ctx.samples, chunk=1 << 16):
        ref += check_and_bin(sphere_domain(), wo, pdf, weight)[0]
    assert np.array_equal(out["numpy"][0], ref)


def test_domain_histogram_uses_the_kernel_only_when_asked_or_loaded(monkeypatch) -> None:
    """Domain.histogram: kernel=True bins in the kernel, kernel=False in numpy, the default only
    once the kernel is loaded (and from KERNEL_MIN_BATCH rows on); every way the same counts."""
    from bsdfcheck import domain as domain_mod

    dom = lobe_domain(WI, 0.02, 0.05)
    rng = np.random.default_rng(8)
    wo = rng.normal(size=(domain_mod.KERNEL_MIN_BATCH + 5, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    failed = rng.random(len(wo)) < 0.2
    ref = dom.numpy_histogram(wo, failed)
    calls = []
    real = binning.histogram
    monkeypatch.setattr(binning, "histogram", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert np.array_equal(dom.histogram(wo, failed, kernel=False), ref) and not calls
    assert np.array_equal(dom.histogram(wo, failed, kernel=True), ref) and len(calls) == 1
    assert binning.opencl_started()
    assert np.array_equal(dom.histogram(wo, failed), ref) and len(calls) == 2
    assert np.array_equal(dom.histogram(wo[:100], failed[:100]), dom.numpy_histogram(wo[:100], failed[:100]))
    assert len(calls) == 2  # a small batch stays in numpy


def test_kernel_phi_polynomial_error_is_well_inside_the_margin() -> None:
    """The kernel's phi (binning.cl: octant reduction and the ATAN_P polynomial) redone in numpy
    float64 stays within a third of PHI_MARGIN of numpy's arctan2, so the margin covers it."""
    import re

    from bsdfcheck.reference_impl.opencl_backend import KERNEL_PATH

    src = KERNEL_PATH.with_name("binning.cl").read_text()
    body = src.split("#define ATAN_P(s)", 1)[1].split("\n\n", 1)[0]
    coef = [float(c) for c in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", body)]
    margin = float(re.search(r"#define PHI_MARGIN (\S+)", src).group(1))
    assert len(coef) == 5 and margin > 0
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(2, 1_000_000))
    x[:1000], y[1000:2000] = 0.0, 0.0  # the axes
    ax, ay = np.abs(x), np.abs(y)
    mx, mn = np.maximum(ax, ay), np.minimum(ax, ay)
    big = mn > np.tan(np.pi / 8) * mx
    with np.errstate(invalid="ignore", divide="ignore"):
        tr = np.where(big, mn - mx, mn) / np.where(big, mn + mx, mx)
    tr = np.where(mx > 0, tr, 0.0)
    s = tr * tr
    p = coef[-1]
    for c in coef[-2::-1]:
        p = c + s * p
    a = np.where(big, np.pi / 4, 0.0) + (tr + tr * s * p)
    a = np.where(ay > ax, np.pi / 2 - a, a)
    a = np.where(x < 0, np.pi - a, a)
    a = np.where(y < 0, 2 * np.pi - a, a)
    ref = np.arctan2(y, x)
    ref = np.where(ref < 0, ref + 2 * np.pi, ref)
    err = np.abs(a - ref)
    err = np.minimum(err, 2 * np.pi - err)  # the same angle across the wrap
    assert err.max() < margin / 3
