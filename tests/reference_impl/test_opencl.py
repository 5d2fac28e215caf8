"""The OpenCL fast path against the numpy oracle.

Tolerances (measured on pocl's CPU device, 20,000 random ``u`` per case; stated as constants):

- float64: ``max |wo - wo_ref| <= 1e-11`` (measured <= 4e-12, Beckmann VNDF at 85 deg);
  relative pdf error <= 1e-9 (kernel_tolerances.pdf_rtol_f64: for Blinn ``max(1e-9, 2 (e + 2) 2^-53)``, the
  conditioning of ``h_z^(B+1)``, which is 1e-9 for these exponents; measured <= 1.2e-10, Beckmann VNDF at
  85 deg; the Newton solve of Jakob's CDF ends at a slightly different b than scipy's bracketed solver);
  relative weight error <= 1e-8 (measured <= 7e-10: at grazing ``wo`` the weight depends on Lambda(wo) with
  ``wo_z -> 0``, which amplifies the 1e-16 differences of ``wo``). The failed-sample masks agree
  exactly.
- float32: element-wise errors are dominated by the conditioning of the formulas near grazing, so
  they are stated as quantiles: the 99.9th percentile of ``|wo - wo_ref|`` <= 1e-4 and of the
  relative pdf error <= 1e-2 (measured 3e-3 at Blinn 1e4/1e5, where
  D ~ h_z^B amplifies the float32 rounding of h_z by B); the max of ``|wo - wo_ref|`` <= 1e-2
  (measured 1.7e-3, Beckmann VNDF at 85 deg).
  Weights are not compared element-wise in float32 (relative errors up to 0.17 were
  measured at grazing ``wo``, GGX at 85 deg); their median relative error must be <= 1e-4. The
  failed-sample masks may differ on at most 1e-3 of the samples (0 measured).
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.params import parse_material

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

from bsdfcheck.adapters.loader import load_adapter  # noqa: E402
from bsdfcheck.checks import REGISTRY, CheckContext  # noqa: E402
from bsdfcheck.domain import sphere_domain  # noqa: E402
from bsdfcheck.results import IncidentDirection  # noqa: E402
from tests.planted_bugs import swapped  # noqa: E402
from tests.reference_impl.kernel_tolerances import WEIGHT_RTOL_F64, WO_ATOL_F64, pdf_rtol_f64  # noqa: E402

OpenCLSampler = ob.OpenCLSampler

WO_Q999_F32 = 1e-4
WO_MAX_F32 = 1e-2
PDF_Q999_F32 = 1e-2
WEIGHT_MEDIAN_F32 = 1e-4
MASK_FRACTION_F32 = 1e-3

MATERIALS = [
    {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05},
    {"model": "ggx", "alpha_u": 1.5, "alpha_v": 2.0},
    {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
    {"model": "ggx", "alpha_u": 1.5, "alpha_v": 2.0, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05},
    {"model": "beckmann", "alpha_u": 1.5, "alpha_v": 2.0},
    {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 1.5, "alpha_v": 2.0, "sampling": "vndf"},
    {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
    {"model": "blinn", "exponent_u": -1.9, "exponent_v": 5},
    {"model": "blinn", "exponent_u": 1e4, "exponent_v": 1e5},
]
THETAS = [0.0, 45.0, 85.0]
N_AGREE = 20_000


def _wi(theta_deg: float, phi_deg: float = 30.0, n: int = 1) -> np.ndarray:
    return np.tile(IncidentDirection(theta_deg, phi_deg).vector, (n, 1))


def _mid(m: dict) -> str:
    return "-".join(str(v) for v in m.values())


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_sample_agrees_with_oracle(material: dict, precision: str) -> None:
    """OpenCL ``sample`` reproduces ConductorBSDF.sample within the module's tolerances."""
    if precision == "float64" and not ob.device_has_fp64():
        pytest.skip("device has no float64")
    mat = parse_material(material)
    ref = ConductorBSDF(mat)
    cl = OpenCLSampler(mat, precision)
    rng = np.random.default_rng(12345)
    for theta in THETAS:
        wi = _wi(theta, n=N_AGREE)
        u = rng.random((N_AGREE, 2))
        if precision == "float32":
            u = np.minimum(u.astype(np.float32), np.float32(1 - 2**-24)).astype(np.float64)
        wo0, p0, w0 = ref.sample(wi, u)
        wo, p, w = cl.sample(wi, u)
        ok0, ok = p0 > 0, p > 0
        both = ok0 & ok
        assert np.all(np.isfinite(wo)) and np.all(np.isfinite(p)) and np.all(np.isfinite(w))
        assert np.all(w[~ok] == 0.0)
        dwo = np.max(np.abs(wo - wo0), axis=1)[both]
        rp = np.abs(p[both] / p0[both] - 1.0)
        rw = np.abs(w[both] / np.where(w0[both] > 0, w0[both], 1.0) - 1.0)
        if precision == "float64":
            assert np.array_equal(ok0, ok), f"theta {theta}: masks differ on {np.sum(ok0 != ok)}"
            assert dwo.max() <= WO_ATOL_F64, f"theta {theta}: wo {dwo.max():.3g}"
            assert rp.max() <= pdf_rtol_f64(mat), f"theta {theta}: pdf {rp.max():.3g}"
            assert rw.max() <= WEIGHT_RTOL_F64, f"theta {theta}: weight {rw.max():.3g}"
        else:
            assert np.mean(ok0 != ok) <= MASK_FRACTION_F32
            assert np.quantile(dwo, 0.999) <= WO_Q999_F32 and dwo.max() <= WO_MAX_F32, f"theta {theta}"
            assert np.quantile(rp, 0.999) <= PDF_Q999_F32, f"theta {theta}: pdf {np.quantile(rp, 0.999):.3g}"
            assert np.median(rw) <= WEIGHT_MEDIAN_F32, f"theta {theta}: weight {np.median(rw):.3g}"


QUARTER_U1 = [0.0, 0.25, 0.5, 0.75, 1.0 - 2.0**-24]


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize(
    "material", [m for m in MATERIALS if m.get("sampling") != "vndf" or m["model"] == "ggx"], ids=_mid
)
def test_quarter_points(material: dict, precision: str) -> None:
    """u1 at 0, 1/4, 1/2, 3/4 and 1 - 2^-24: wo equals the oracle's (the continuous limit)."""
    mat = parse_material(material)
    ref = ConductorBSDF(mat)
    cl = OpenCLSampler(mat, precision)
    u2 = np.array([0.1, 0.5, 0.9])
    u = np.array([(a, b) for a in QUARTER_U1 for b in u2])
    for theta in THETAS:
        wi = _wi(theta, n=len(u))
        wo0, p0, _ = ref.sample(wi, u)
        wo, p, _ = cl.sample(wi, u)
        assert np.array_equal(p0 > 0, p > 0)
        tol = 1e-12 if precision == "float64" else 1e-4
        assert np.max(np.abs(wo - wo0)) <= tol
    # At u1 = 1/4, 1/2, 3/4 the NDF samplers' h lies exactly in the axis planes, so wo at normal
    # incidence has an exactly zero component (the quadrant of psi is kept, docs/math.md 7).
    if mat.sampling == "ndf":
        uq = np.array([[0.25, 1e-3], [0.5, 1e-3], [0.75, 1e-3]])
        wo, p, _ = cl.sample(_wi(0.0, n=3), uq)
        assert np.all(p > 0)
        assert wo[0, 0] == 0.0 and wo[1, 1] == 0.0 and wo[2, 0] == 0.0
        assert wo[0, 1] > 0.0 and wo[1, 0] < 0.0 and wo[2, 1] < 0.0


TAIL_U2 = [0.0, 2.0**-53, 1e-12, 1e-6, 0.5, 1.0 - 1e-6, 1.0 - 1e-12, 1.0 - 2.0**-53]


@pytest.mark.parametrize(
    "material", [m for m in MATERIALS if m["model"] == "beckmann" or m.get("sampling") != "vndf"], ids=_mid
)
def test_unnormalized_normal_tails(material: dict) -> None:
    """float64, u2 at both ends: the kernel's unnormalized microfacet normal (GGX NDF
    (sqrt(u2) ax cos psi, sqrt(u2) ay sin psi, sqrt(1 - u2)), Beckmann NDF (sqrt(t) ax cos psi, ..., 1),
    Beckmann VNDF (-slope, 1)) and its reflection wo = (2 wi.v / v.v) v - wi give the oracle's wo and
    the same failed-sample mask (the pole u2 = 0, the horizon u2 -> 1).  GGX VNDF is left out: at
    u2 -> 0 its cap point sqrt(1 - z^2), z -> 1, amplifies the rounding of z to ~2e-9 in wo, with the
    normalized and the unnormalized normal alike (measured equal)."""
    mat = parse_material(material)
    ref = ConductorBSDF(mat)
    cl = OpenCLSampler(mat, "float64")
    u = np.array([(a, b) for a in (0.0, 0.1, 0.3, 0.55, 0.8) for b in TAIL_U2])
    for theta in THETAS:
        wi = _wi(theta, n=len(u))
        wo0, p0, _ = ref.sample(wi, u)
        wo, p, _ = cl.sample(wi, u)
        assert np.array_equal(p0 > 0, p > 0), f"theta {theta}"
        both = (p0 > 0) & (p > 0)
        assert np.max(np.abs(wo - wo0)[both]) <= WO_ATOL_F64, f"theta {theta}"


def _chi2(adapter, material: dict, n: int, seed: int = 101):
    ctx = CheckContext(adapter, "reference", material, "", IncidentDirection(45, 30), n, seed, 0.01, {})
    return REGISTRY["chi2"].fn(ctx)


def test_histogram_passes_chi2() -> None:
    """The kernel histogram of GGX 0.2/0.05 at (45, 30) deg, 2e6 samples, passes chi2.

    Any fixed seed fails a correct sampler with probability alpha = 0.01; over seeds 100..139 the
    p-values were uniform (KS p = 0.42), and the same 2e6-sample check at 1e7 passed seeds 1..8.
    """
    material = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "backend": "opencl"}
    adapter = load_adapter("reference", material)
    result = _chi2(adapter, material, 2_000_000)
    assert result.details["fast_path"] is True
    assert adapter.inner.fast_path == "opencl"
    assert result.passed, result.reason


class _SwappedAlphaAdapter:
    """Planted bug: samples with alpha_u and alpha_v swapped (OpenCL), pdf of the right material."""

    def __init__(self, material: dict):
        self.ref = ConductorBSDF(parse_material(material))
        self.cl = OpenCLSampler(parse_material(swapped(material)))

    def sample(self, wi, u):
        return self.cl.sample(wi, u)

    def pdf(self, wi, wo):
        return self.ref.pdf(wi, wo)

    def eval(self, wi, wo):
        return self.ref.eval(wi, wo)

    def histogram(self, wi, n, seed, domain):
        return self.cl.histogram(wi, n, seed, domain)


def test_planted_bug_fails_chi2() -> None:
    """Swapped alphas in the sampler (pdf correct) fail chi2 at 1e6 samples."""
    from bsdfcheck.adapters.protocol import CheckedAdapter

    material = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
    adapter = CheckedAdapter(_SwappedAlphaAdapter(material), "swapped")
    result = _chi2(adapter, material, 1_000_000)
    assert result.details["fast_path"] is True
    assert not result.passed


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_histogram_counts_and_chunking(precision: str) -> None:
    """counts.sum() == n, and the counts do not depend on the chunk size (n not a multiple)."""
    cl = OpenCLSampler(parse_material({"model": "blinn", "exponent_u": 10, "exponent_v": 100}), precision)
    domain = sphere_domain(20, 10)
    wi = IncidentDirection(60, 10).vector
    n = 1_234_567
    a = cl.histogram(wi, n, 3, domain)
    b = cl.histogram(wi, n, 3, domain, chunk=100_000)
    assert a.dtype == np.int64 and a.shape == (domain.n_cells + 1,)
    assert int(a.sum()) == n
    assert np.array_equal(a, b)
    assert not np.array_equal(a, cl.histogram(wi, n, 4, domain))
    # normal incidence never fails for a conductor sampled from D cos; grazing fails a lot
    assert cl.histogram(np.array([0.0, 0.0, 1.0]), 10_000, 1, domain)[-1] < 10_000
    assert int(cl.histogram(np.array([0.0, 0.0, -1.0]), 1000, 1, domain)[-1]) == 1000


@pytest.mark.parametrize("fused", [True, False])
def test_histogram_keeps_a_bounded_queue(monkeypatch, fused: bool) -> None:
    """At most IN_FLIGHT_SAMPLES are queued (the host waits for the oldest launches and returns to
    Python between waits, where a SIGINT/SIGTERM handler runs); the counts stay the same. Fused: each
    launch is the one sample-and-count kernel; unfused: the bin kernel and its count kernel."""
    cl = OpenCLSampler(parse_material({"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3}), fused=fused)
    domain = sphere_domain(20, 10)
    wi = IncidentDirection(30, 0).vector
    chunk, launches = 1 << 16, 48
    reference = cl.histogram(wi, chunk * launches, 9, domain)
    monkeypatch.setattr(ob, "IN_FLIGHT_SAMPLES", 3 * chunk)
    events, not_done = [], []
    last_kernel = "_k_bin_count" if fused else "_k_count"  # the kernel whose event each launch waits on
    count = getattr(cl, last_kernel)

    def recording_count(*args):
        # launches before the last 3 queued must be done before another one is enqueued
        not_done.append(sum(e.command_execution_status != cl._cl.command_execution_status.COMPLETE
                            for e in events[:-3]))
        events.append(count(*args))
        return events[-1]

    monkeypatch.setattr(OpenCLSampler, last_kernel, property(lambda self: recording_count))
    counts = cl.histogram(wi, chunk * launches, 9, domain, chunk=chunk)
    assert len(events) == launches and not_done == [0] * launches
    assert np.array_equal(counts, reference)


@pytest.mark.parametrize("fused", [True, False])
def test_histogram_reports_launches_as_they_finish(monkeypatch, fused: bool) -> None:
    """``progress(m)`` gets the samples of finished launches: as the host waits for the oldest ones
    (:data:`IN_FLIGHT_SAMPLES` ahead) and at the read-back; they add up to ``n``, and the counts are
    those without it."""
    cl = OpenCLSampler(parse_material({"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3}), fused=fused)
    domain = sphere_domain(20, 10)
    wi = IncidentDirection(30, 0).vector
    chunk, in_flight = 1 << 16, 3
    n = 40 * chunk + 123  # 41 launches
    reference = cl.histogram(wi, n, 9, domain, chunk=chunk)
    monkeypatch.setattr(ob, "IN_FLIGHT_SAMPLES", in_flight * chunk)
    reported: list[int] = []
    counts = cl.histogram(wi, n, 9, domain, chunk=chunk, progress=reported.append)
    assert np.array_equal(counts, reference)
    # each launch past the first `in_flight` waits for the oldest one (reported), the read-back reports the rest
    assert reported == [chunk] * (41 - in_flight) + [(in_flight - 1) * chunk + 123]


def test_histogram_matches_numpy_binning() -> None:
    """The kernel's binning (polynomial atan2, arithmetic z index) equals Domain.histogram."""
    mat = parse_material({"model": "ggx", "alpha_u": 0.5, "alpha_v": 0.3, "sampling": "vndf"})
    cl = OpenCLSampler(mat, "float64")
    domain = sphere_domain(100, 50)
    rng = np.random.default_rng(5)
    u = rng.random((200_000, 2))
    wo, p, w = cl.sample(_wi(45, n=len(u)), u)
    counts = domain.histogram(wo, p <= 0)
    assert int(counts.sum()) == len(u)
    # the same samples through the histogram kernel are not available (its RNG is internal), so
    # compare the distributions: both are multinomial with the same cell probabilities.
    h = cl.histogram(_wi(45)[0], len(u), 11, domain)
    exp = 0.5 * (counts + h)
    keep = exp > 20
    stat = np.sum((counts[keep] - h[keep]) ** 2 / (counts[keep] + h[keep]))
    assert stat < keep.sum() + 6 * np.sqrt(2 * keep.sum())


def _splitmix_u(seed: int, n: int) -> np.ndarray:
    """The kernel generator's (u1, u2) for samples 0..n-1, in numpy float64 (53-bit uniforms)."""
    gamma = np.uint64(0x9E3779B97F4A7C15)
    idx = np.arange(n, dtype=np.uint64)
    out = np.empty((n, 2))
    with np.errstate(over="ignore"):
        for j in (0, 1):
            z = np.uint64(ob._seed_key(seed)) + (np.uint64(2) * idx + np.uint64(j + 1)) * gamma
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
            out[:, j] = (z >> np.uint64(11)).astype(np.float64) * 2.0**-53
    return out


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_vector_histogram_equals_scalar(material: dict, precision: str) -> None:
    """The vector bin kernel gives exactly the scalar bin kernel's counts (same samples, bins)."""
    mat = parse_material(material)
    vec = OpenCLSampler(mat, precision)
    sca = OpenCLSampler(mat, precision, vector=False)
    domain = sphere_domain(100, 50)
    for theta in THETAS:
        wi = _wi(theta)[0]
        a = vec.histogram(wi, 300_001, 21, domain, chunk=65_536)
        b = sca.histogram(wi, 300_001, 21, domain)
        assert np.array_equal(a, b), f"theta {theta}: {np.sum(np.abs(a - b))} samples moved"


#: The other ways of counting, against the fused kernels: the bin buffer + count kernel, and the GPU's local counting.
OTHER_COUNTING = {"buffer": {"fused": False, "local": False}, "local": {"vector": False, "fused": False, "local": True}}


@pytest.mark.parametrize("counting", sorted(OTHER_COUNTING))
@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_every_counting_gives_the_fused_counts(material: dict, precision: str, counting: str) -> None:
    """The fused sample-and-count kernels (a CPU device's default) give exactly the counts of the bin kernel and
    its count kernel, and of the GPU's scalar kernels that count in work-group local memory, on the sphere grid
    and on lobe-adapted edges, for sample counts and chunks that leave a partial vector (n % VW != 0), a partial
    work-group and a last launch shorter than the others."""
    from bsdfcheck.lobe_domain import lobe_domain

    mat = parse_material(material)
    fused = OpenCLSampler(mat, precision, fused=True)
    other = OpenCLSampler(mat, precision, **OTHER_COUNTING[counting])
    assert fused.counting == "rows" and other.counting == counting
    for theta in THETAS:
        wi = _wi(theta)[0]
        for domain in (sphere_domain(100, 50), lobe_domain(wi, 0.05, 0.2)):
            for n, chunk in ((300_001, None), (100_003, 65_541)):
                a = fused.histogram(wi, n, 21, domain, chunk=chunk)
                b = other.histogram(wi, n, 21, domain, chunk=chunk)
                assert int(b.sum()) == n and np.array_equal(a, b), f"theta {theta}, {domain.kind}, n {n}"


def test_local_counting_falls_back_to_the_bin_buffer_when_the_histogram_does_not_fit(monkeypatch) -> None:
    """A histogram larger than the device's local memory is counted by the bin and count kernels instead."""
    mat = parse_material({"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3})
    local = OpenCLSampler(mat, vector=False, fused=False, local=True)
    wi, domain = _wi(40.0)[0], sphere_domain(20, 10)  # 201 bins: 804 bytes fit 1 KiB, 5001 do not
    expected = local.histogram(wi, 200_003, 3, sphere_domain(100, 50))
    monkeypatch.setattr(ob, "local_memory_bytes", lambda device: 1024)
    counted: list[int] = []
    count = local._k_count
    monkeypatch.setattr(OpenCLSampler, "_k_count", property(lambda self: lambda *a: counted.append(1) or count(*a)))
    assert np.array_equal(local.histogram(wi, 200_003, 3, sphere_domain(100, 50)), expected) and counted
    counted.clear()
    local.histogram(wi, 200_003, 3, domain)  # fits: local counting, no count kernel
    assert not counted


def test_gpu_defaults(monkeypatch) -> None:
    """On a device that is not a CPU the sampler uses the scalar kernels and counts in local memory (a work-item
    of VW float64 samples would need more registers than a GPU thread has); its samples, pdf, eval and counts are
    those of the CPU default, bit for bit."""
    mat = parse_material({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1, "sampling": "vndf"})
    cpu = OpenCLSampler(mat)
    monkeypatch.setattr(ob, "_kind", lambda device: "gpu")
    gpu = OpenCLSampler(mat)
    assert (gpu._vector, gpu._fused, gpu._local, gpu.counting) == (False, False, True, "local")
    assert (cpu._vector, cpu._fused, cpu._local, cpu.counting) == (True, True, False, "rows")
    # the GPU's program leaves the vector kernels out (a GPU driver would compile ~10x the code for nothing)
    names = {p: set(s._prog.get_info(s._cl.program_info.KERNEL_NAMES).split(";")) for p, s in (("cpu", cpu),
                                                                                               ("gpu", gpu))}
    assert {k for k in names["cpu"] if k.endswith("_vec")} and not {k for k in names["gpu"] if k.endswith("_vec")}
    assert names["gpu"] == {k for k in names["cpu"] if not k.endswith("_vec")}
    with pytest.raises(ValueError, match="vector=True needs a CPU device"):
        OpenCLSampler(mat, vector=True)
    wi, u = _wi(60.0), np.random.default_rng(4).random((10_007, 2))
    for a, b in zip(cpu.sample(wi[0], u), gpu.sample(wi[0], u), strict=True):
        assert np.array_equal(a, b)
    wo = cpu.sample(wi[0], u)[0]
    w = np.broadcast_to(wi[0], wo.shape).copy()
    assert np.array_equal(cpu.pdf(w, wo), gpu.pdf(w, wo)) and np.array_equal(cpu.eval(w, wo), gpu.eval(w, wo))
    assert np.array_equal(cpu.histogram(wi[0], 500_001, 8, sphere_domain()), gpu.histogram(wi[0], 500_001, 8,
                                                                                          sphere_domain()))


def test_fused_is_the_cpu_default() -> None:
    """A CPU device samples and counts in one kernel by default; the scalar reference kernel never fuses."""
    mat = parse_material({"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3})
    cl = OpenCLSampler(mat)
    assert cl._fused == (ob._kind(ob._device_state(cl.device)["device"]) == "cpu")
    assert not OpenCLSampler(mat, vector=False)._fused
    with pytest.raises(ValueError, match="vector"):
        OpenCLSampler(mat, vector=False, fused=True)


def test_fused_rows_follow_the_cores_and_leave_the_counts(monkeypatch) -> None:
    """A larger CPU gets more fused rows (work-items), so that its cores are busy; any number of rows gives the
    same counts (the host sums them)."""
    from types import SimpleNamespace

    assert ob.fused_rows(SimpleNamespace(max_compute_units=2)) == ob.FUSED_ROWS
    assert ob.fused_rows(SimpleNamespace(max_compute_units=64)) == 64 * ob.FUSED_ROWS_PER_UNIT
    mat = parse_material({"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1, "sampling": "vndf"})
    wi, domain = _wi(60.0)[0], sphere_domain(40, 20)
    ref = OpenCLSampler(mat, "float64", fused=True).histogram(wi, 200_003, 9, domain)
    for rows in (5, 97):
        monkeypatch.setattr(ob, "fused_rows", lambda _device, rows=rows: rows)
        assert np.array_equal(OpenCLSampler(mat, "float64", fused=True).histogram(wi, 200_003, 9, domain), ref)


@pytest.mark.parametrize("material", MATERIALS, ids=_mid)
def test_histogram_equals_sample_then_bin(material: dict) -> None:
    """float64: the kernel histogram is Domain.histogram of sample() at the generator's u.

    The kernel bins with a polynomial atan2, so a sample within ~1e-15 of a phi edge could land in
    the neighbour cell; none did here (up to 2 of the 1e5 samples are allowed to).
    """
    mat = parse_material(material)
    cl = OpenCLSampler(mat, "float64")
    domain = sphere_domain(100, 50)
    n = 100_000
    u = _splitmix_u(5, n)
    for theta in THETAS:
        wi = _wi(theta, n=n)
        wo, p, _ = cl.sample(wi, u)
        ref = domain.histogram(wo, p <= 0)
        h = cl.histogram(wi[0], n, 5, domain)
        assert h[-1] == ref[-1], f"theta {theta}: failed {h[-1]} vs {ref[-1]}"
        assert np.sum(np.abs(h - ref)) <= 4, f"theta {theta}: {np.sum(np.abs(h - ref)) // 2} samples moved"


def test_kernel_objects_are_shared_per_thread_and_program() -> None:
    """Samplers of one program share one kernel object per thread (no invoker lookup per sampler); another
    thread gets its own objects (a kernel object holds its arguments until the enqueue), and a sampler
    called from two threads at once gives the values it gives alone."""
    import threading

    a = OpenCLSampler(parse_material({"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}), "float64")
    b = OpenCLSampler(parse_material({"model": "ggx", "alpha_u": 0.05, "alpha_v": 0.7}), "float64")
    other = OpenCLSampler(parse_material({"model": "blinn", "exponent_u": 10, "exponent_v": 100}), "float64")
    assert a._kernel("pdf_kernel_vec") is b._kernel("pdf_kernel_vec")
    assert a._k_count is b._k_count and a._kernel("pdf_kernel_vec") is not other._kernel("pdf_kernel_vec")
    rng = np.random.default_rng(3)
    wo = rng.normal(size=(5000, 3))
    wo /= np.linalg.norm(wo, axis=1)[:, None]
    wi = _wi(40, n=len(wo))
    alone = {s: (s.pdf(wi, wo), s.eval(wi, wo)) for s in (a, b)}
    seen: dict[str, object] = {}
    got: list[bool] = []

    def work(s: OpenCLSampler) -> None:
        seen.setdefault(threading.current_thread().name, s._kernel("pdf_kernel_vec"))
        for _ in range(20):
            got.append(all(np.array_equal(x, y) for x, y in zip((s.pdf(wi, wo), s.eval(wi, wo)), alone[s],
                                                                 strict=True)))

    threads = [threading.Thread(target=work, args=(s,), name=f"t{k}") for k, s in enumerate((a, b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 40 and all(got)
    assert seen["t0"] is not seen["t1"] and seen["t0"] is not a._kernel("pdf_kernel_vec")
