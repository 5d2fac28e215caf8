"""chi2 and pdf-integral on extreme lobes: no false failures, bugs still caught, honest claims."""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.adapters.protocol import CheckedAdapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.executor import Task, run_task
from bsdfcheck.integration import integrate_cells
from bsdfcheck.materials import parse_material_string
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.results import CheckResult, IncidentDirection, RunResult, Status
from bsdfcheck.slope_domain import lobe_axes, slope_domain
from bsdfcheck.statistics import chi2_sf, pearson, pool_cells

ALPHA = 0.01


def run(adapter: str, material: str, check: str, theta: float, samples: int = 200_000, seed: int = 5, **options):
    task = Task(adapter, parse_material_string(material), material, (theta, 30.0), check, samples, seed, ALPHA, options)
    return run_task(task)


# --- known false failures of extreme lobes pass ---------------------------------------------
NAMED = [
    ("beckmann:alpha_u=0.0001,alpha_v=0.1", 0.0),
    ("beckmann:alpha_u=0.0001,alpha_v=0.1", 89.0),
    ("ggx:alpha_u=0.001,alpha_v=0.05", 45.0),
    ("ggx:alpha_u=0.01,alpha_v=0.5,sampling=vndf", 89.0),
    ("blinn:exponent_u=1e6,exponent_v=1e3", 89.0),
    ("ggx:alpha_u=0.0001,alpha_v=0.1,sampling=vndf", 89.9),
]


@pytest.mark.parametrize(("material", "theta"), NAMED)
@pytest.mark.parametrize("check", ["chi2", "pdf-integral"])
def test_named_extreme_cases_pass(material, theta, check):
    r = run("reference", material, check, theta)
    assert r.status == "passed", r.reason
    assert r.details["domain"]["kind"] == "slope"
    assert r.details["integration_converged"] is True
    if check == "chi2":
        assert r.dof > 500  # the lobe is spread over the chart, not in a few cells
        assert r.details["histogram_backend"] in ("opencl-sample+numpy-bins", "numpy")


def test_planted_bug_on_an_extreme_lobe_still_fails():
    r = run("tests/planted_bugs.py:SwappedAxes", "ggx:alpha_u=0.0001,alpha_v=0.1", "chi2", 45.0)
    assert r.status == "failed" and r.p_value < 1e-6, r.reason
    r = run("tests/planted_bugs.py:MissingJacobian", "ggx:alpha_u=0.0001,alpha_v=0.1", "pdf-integral", 89.0)
    assert r.status == "failed", r.reason


# --- the slope chart itself ------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, 45.0, 89.9])
@pytest.mark.parametrize("axes", [(1e-4, 0.1), (2.0, 2.0), (0.3, 0.003)])
def test_chart_jacobian_integrates_the_uniform_hemisphere_to_one(theta, axes):
    # pdf = 1 / (2 pi) on the upper hemisphere integrates to 1 through the chart's Jacobian (a
    # hard case: the chart spends its cells on the lobe), within the error the integrator claims.
    wi = IncidentDirection(theta, 30.0).vector
    dom = slope_domain(wi, *axes)
    integ = integrate_cells(lambda wo: np.where(wo[:, 2] > 0, 1.0 / (2 * np.pi), 0.0), dom, 10**6, tau=0.1)
    assert abs(integ.total - 1.0) <= integ.total_error + 1e-12
    assert integ.total == pytest.approx(1.0, abs=1e-4)


def test_chart_binning_matches_the_chart_integrals():
    # Uniform directions binned by cell_index follow the integrated cell areas (chi2 at 1e6).
    wi = IncidentDirection(80.0, 30.0).vector
    dom = slope_domain(wi, 0.05, 0.5)
    rng = np.random.default_rng(3)
    z = rng.uniform(-1, 1, 10**6)
    phi = rng.uniform(0, 2 * np.pi, 10**6)
    s = np.sqrt(1 - z * z)
    wo = np.stack([s * np.cos(phi), s * np.sin(phi), z], -1)
    counts = dom.histogram(wo, np.zeros(len(wo), dtype=bool))
    integ = integrate_cells(lambda w: np.full(len(w), 1.0 / (4 * np.pi)), dom, 10**6)
    pooled = pool_cells(counts[:-1].astype(float), 10**6 * integ.values)
    assert integ.total == pytest.approx(1.0, abs=1e-9)
    assert chi2_sf(pearson(pooled.observed, pooled.expected), len(pooled.expected) - 1) > 1e-3


def test_chart_needs_declared_roughness():
    assert lobe_axes({"model": "custom", "roughness": 0.1}) is None
    ax, ay, _ = lobe_axes({"model": "blinn", "exponent_u": 1e6, "exponent_v": 1e3})
    assert ax == pytest.approx(np.sqrt(2 / 1e6), 1e-5) and ay == pytest.approx(np.sqrt(2 / 1002))
    r = run("reference", "ggx:alpha_u=0.2,alpha_v=0.05", "chi2", 45.0, samples=50_000)
    assert r.details["domain"]["kind"] == "sphere"  # the default grid (and its kernel) where it resolves


# --- integration claims -----------------------------------------------------------------------------
def _pdf(material, theta):
    bsdf = ConductorBSDF(material)
    wi = IncidentDirection(theta, 30.0).vector
    return (lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)), wi


def test_converged_only_when_the_final_bound_holds():
    from bsdfcheck.domain import sphere_domain

    fn, _ = _pdf({"model": "ggx", "alpha_u": 0.02, "alpha_v": 0.05}, 30.0)
    starved = integrate_cells(fn, sphere_domain(), 10**8, max_evaluations=400_000)
    assert not starved.converged and starved.bound > starved.tau
    assert starved.stop_reason == "max_evaluations"
    assert starved.bound == pytest.approx(starved.chi2_bound(10**8))
    shallow = integrate_cells(fn, sphere_domain(), 10**8, max_level=1)
    assert not shallow.converged and shallow.stop_reason == "max_level"
    full = integrate_cells(fn, sphere_domain(), 10**8)
    assert full.converged and full.bound <= 0.1


def _f32(fn):
    def g(wo):
        return fn(wo.astype(np.float32).astype(np.float64)).astype(np.float32).astype(np.float64)

    return g


def test_float32_pdf_noise_is_detected_and_counted():
    # A float32 pdf's rounding pattern does not shrink under refinement: the regions are marked
    # noise-limited, their error stays in the bound, and the integrator stops within its budget.
    fn, wi = _pdf({"model": "ggx", "alpha": 1e-4}, 45.0)
    dom = slope_domain(wi, 1e-4, 1e-4)
    exact = integrate_cells(fn, dom, 10**6)
    noisy = integrate_cells(_f32(fn), dom, 10**6, max_evaluations=6_000_000)
    assert exact.converged and exact.noise_error == 0.0
    assert noisy.evaluations <= 6_000_000
    assert not noisy.converged and noisy.noise_error > 0.0
    assert noisy.bound >= noisy.noise_chi2_bound(10**6) > 0.0
    assert abs(noisy.total - exact.total) <= noisy.total_error + exact.total_error


class Float32Pdf:
    """The reference sampler with a pdf() evaluated from float32 directions and rounded to float32."""

    def __init__(self, material):
        self.b = ConductorBSDF(material)

    def sample(self, wi, u):
        return self.b.sample(wi, u)

    def pdf(self, wi, wo):
        with np.errstate(all="ignore"):
            return self.b.pdf(wi.astype(np.float32), wo.astype(np.float32)).astype(np.float32)

    def eval(self, wi, wo):
        return self.b.eval(wi, wo)


def _ctx(inner, material, theta, n, **options):
    adapter = CheckedAdapter(inner, type(inner).__name__)
    return CheckContext(adapter, "test", material, "", IncidentDirection(theta, 30.0), n, 3, ALPHA, options)


def test_float32_pdf_is_inconclusive_not_failed_and_says_why(capsys):
    material = {"model": "ggx", "alpha": 1e-4}
    ctx = _ctx(Float32Pdf(material), material, 45.0, 10**6, domain="slope", integration_max_evaluations=5_000_000)
    r = REGISTRY["chi2"].fn(ctx)
    # inconclusive is not a failure (`passed` is derived from the status: it does not fail the gate)
    assert r.status == "inconclusive" and not r.status.is_failure
    assert "integration" in r.reason and "fix:" in r.reason and "rounding noise" in r.reason
    assert r.details["integration_converged"] is False
    assert r.details["integration_evaluations"] <= 5_000_000


# --- inconclusive instead of a false FAIL ----------------------------------------------------------
@pytest.mark.parametrize("check", ["chi2", "pdf-integral"])
def test_missed_ridge_on_the_sphere_grid_is_inconclusive_with_its_fix(check):
    # The default grid cannot integrate a 1000:1 ridge (the p = 0): forced onto it, the
    # check cross-checks the integral on the slope chart and reports the harness's limit.
    r = run("reference", "beckmann:alpha_u=0.0001,alpha_v=0.1", check, 0.0, domain="sphere")
    assert r.status == "inconclusive", r.reason
    assert "could not resolve this lobe" in r.reason and "domain=slope" in r.reason
    assert r.details["integration_cross_check"]["alternative_domain"]["kind"] == "slope"


def test_unconverged_bound_makes_a_pass_inconclusive():
    opts = dict(domain="sphere", integration_max_evaluations=400_000, samples=10**6)
    r = run("reference", "ggx:alpha_u=0.02,alpha_v=0.05", "chi2", 30.0, **opts)
    assert r.status == "inconclusive", r.reason
    assert r.details["integration_converged"] is False and r.details["integration_stop_reason"] == "max_evaluations"
    assert r.details["p_value_range"][0] <= ALPHA < r.p_value
    assert "did not reach its accuracy" in r.reason and "fix:" in r.reason
    # Samples in cells whose (unconverged) integral is 0 are the integrator's miss, not a FAIL.
    r = run("reference", "ggx:alpha_u=0.005,alpha_v=0.01", "chi2", 30.0, **opts)
    assert r.status == "inconclusive" and "expected count is 0" in r.reason, r.reason


def test_inconclusive_does_not_fail_the_run():
    base = dict(material={}, wi={}, p_value=None, statistic=None, dof=None, samples=1, alpha=0.01, runtime_s=0.0)
    ok = CheckResult(check="chi2", status=Status.PASSED, **base)
    unsure = CheckResult(check="chi2", status=Status.INCONCLUSIVE, reason="inconclusive: x", **base)
    bad = CheckResult(check="chi2", status=Status.FAILED, **base)
    assert RunResult([ok, unsure], 0.01, 2).passed
    assert not RunResult([ok, unsure, bad], 0.01, 3).passed
    summary = RunResult([ok, unsure, bad], 0.01, 3).to_dict()["summary"]
    assert summary["inconclusive"] == 1 and summary["failed"] == 1
