"""The chi-square gate: correct samplers pass, planted bugs fail, integration stays right as N grows."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import integrate

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.domain import sphere_domain
from bsdfcheck.integration import integrate_cells
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.results import IncidentDirection
from bsdfcheck.statistics import (
    chi2_sf,
    min_detectable_effect,
    normal_isf,
    normal_ppf,
    normal_sf,
    pearson,
    pool_cells,
    sidak,
)
from tests.materials import MATERIALS


def run_chi2(adapter_or_spec, material, theta=45.0, phi=30.0, n=300_000, seed=1, alpha=0.01, **options):
    adapter = load_adapter(adapter_or_spec, material) if isinstance(adapter_or_spec, str) else adapter_or_spec
    ctx = CheckContext(adapter, "test", material, "", IncidentDirection(theta, phi), n, seed, alpha, options)
    return REGISTRY["chi2"].fn(ctx)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: f"{m['model']}-{m.get('sampling', 'ndf')}")
@pytest.mark.parametrize("theta", [0.0, 60.0, 88.0])
def test_reference_passes(material, theta):
    mat = {**material, "backend": "numpy"}
    r = run_chi2("reference", mat, theta=theta, n=300_000, seed=11)
    assert r.passed, r.reason
    assert r.dof > 100
    assert r.details["integration_error_bound"] < 0.1
    assert 0 < r.min_detectable_effect < 0.05


# --- planted bugs: samplers that disagree with their own pdf -----------------------------
class _Wrapped:
    """Reference pdf/eval with a sampler built from a different (buggy) material or mapping."""

    def __init__(self, material):
        self.good = ConductorBSDF({k: v for k, v in material.items() if k != "backend"})

    def pdf(self, wi, wo):
        return self.good.pdf(wi, wo)

    def eval(self, wi, wo):
        return self.good.eval(wi, wo)


class SwappedAxesSampler(_Wrapped):
    def __init__(self, material):
        super().__init__(material)
        m = dict(material)
        m["alpha_u"], m["alpha_v"] = material["alpha_v"], material["alpha_u"]
        self.bad = ConductorBSDF(m)

    def sample(self, wi, u):
        return self.bad.sample(wi, u)


class AtanQuadrantSampler(_Wrapped):
    """phi = atan((ay/ax) tan psi) without the quadrant fix-up: half the lobe is mirrored."""

    def sample(self, wi, u):
        d = self.good.dist
        psi = 2 * np.pi * u[:, 0]
        phi = np.arctan(d.ay / d.ax * np.tan(psi))
        inv_a = 1.0 / ((np.cos(phi) / d.ax) ** 2 + (np.sin(phi) / d.ay) ** 2)
        tan2 = u[:, 1] / (1 - u[:, 1]) * inv_a
        ct = 1 / np.sqrt(1 + tan2)
        st = np.sqrt(tan2) * ct
        h = np.stack([st * np.cos(phi), st * np.sin(phi), ct], axis=1)
        c = np.sum(wi * h, axis=1)
        wo = 2 * c[:, None] * h - wi
        pdf = self.good.pdf(wi, wo)
        ok = pdf > 0
        w = np.where(ok, self.good.eval(wi, wo) * wo[:, 2] / np.where(ok, pdf, 1), 0.0)
        return wo, pdf, w


class MissingJacobianPdf(_Wrapped):
    """pdf() forgets the 1/(4 |wi.h|) reflection Jacobian (rescaled to stay below 1)."""

    def sample(self, wi, u):
        return self.good.sample(wi, u)

    def pdf(self, wi, wo):
        h = wi + wo
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        return np.where(wo[:, 2] > 0, self.good.dist.pdf_h(h) * 0.25 / 0.72, 0.0)


class BelowHorizonSampler(_Wrapped):
    """Returns some valid-looking samples under the surface."""

    def sample(self, wi, u):
        wo, pdf, w = self.good.sample(wi, u)
        flip = u[:, 0] < 0.001
        wo[flip, 2] *= -1
        pdf[flip] = 1.0
        w[flip] = 1.0
        return wo, pdf, w


class NaNPdfSampler(_Wrapped):
    def sample(self, wi, u):
        wo, pdf, w = self.good.sample(wi, u)
        pdf[u[:, 1] > 0.999] = np.nan
        return wo, pdf, w


GGX = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}


@pytest.mark.parametrize("cls", [SwappedAxesSampler, AtanQuadrantSampler, MissingJacobianPdf])
def test_planted_bugs_fail(cls):
    r = run_chi2(_checked(cls, GGX), GGX, n=300_000, seed=5)
    assert not r.passed
    assert r.p_value is not None and r.p_value < 1e-6, r.reason


def test_samples_in_zero_expected_cells_are_hard_failures():
    r = run_chi2(_checked(BelowHorizonSampler, GGX), GGX, n=200_000)
    assert not r.passed
    assert any("expected count is 0" in h for h in r.hard_failures)


def test_nan_pdf_is_a_failure_not_a_crash():
    r = run_chi2(_checked(NaNPdfSampler, GGX), GGX, n=100_000)
    assert not r.passed and r.status == "failed"
    assert any("non-finite pdf" in h for h in r.hard_failures)


def _checked(cls, material):
    from bsdfcheck.adapters.protocol import CheckedAdapter

    return CheckedAdapter(cls(material), cls.__name__)


# --- integration accuracy as N grows -------------------------------------------------------
def _truth(bsdf, wi, domain):
    """Cell probabilities integrated far more accurately than any test needs."""
    pdf_fn = lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)  # noqa: E731
    return integrate_cells(pdf_fn, domain, 10**11, tau=0.01, order=6, max_level=14)


def _trapezoid(bsdf, wi, domain, ires):
    """Mitsuba-style fixed trapezoid rule with ires x ires nodes per cell."""
    b = domain.cell_bounds()
    t = np.linspace(0.0, 1.0, ires)
    w = np.full(ires, 1.0)
    w[0] = w[-1] = 0.5
    w /= w.sum()
    p = b[:, 0, None] + (b[:, 1] - b[:, 0])[:, None] * t[None, :]
    z = b[:, 2, None] + (b[:, 3] - b[:, 2])[:, None] * t[None, :]
    pp = np.repeat(p[:, :, None], ires, axis=2)
    zz = np.repeat(z[:, None, :], ires, axis=1)
    wo = domain.direction(pp.ravel(), zz.ravel())
    vals = bsdf.pdf(np.broadcast_to(wi, wo.shape), wo).reshape(len(b), ires, ires)
    area = (b[:, 1] - b[:, 0]) * (b[:, 3] - b[:, 2])
    return np.einsum("cij,i,j->c", vals, w, w) * area


def _p_value(counts, prob, n):
    expected = np.append(n * prob, max(n * (1 - prob.sum()), 0.0))
    pooled = pool_cells(counts, expected)
    return chi2_sf(pearson(pooled.observed, pooled.expected), len(pooled.expected) - 1)


@pytest.fixture(scope="module")
def ggx_truth():
    bsdf = ConductorBSDF(GGX)
    wi = IncidentDirection(45, 30).vector
    domain = sphere_domain()
    return bsdf, wi, domain, _truth(bsdf, wi, domain)


@pytest.mark.parametrize("n", [10**7, 10**8, 10**9])
def test_integration_error_bound_is_honest(ggx_truth, n):
    bsdf, wi, domain, truth = ggx_truth
    pdf_fn = lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)  # noqa: E731
    ours = integrate_cells(pdf_fn, domain, n)
    assert ours.converged
    # The shift of the statistic that the actual integration error causes is within the reported
    # bound, which is itself below the target tau = 0.1.
    actual = ours.values - truth.values
    shift = np.sum(actual**2 * n / np.maximum(truth.values, 1.0 / n))
    shift += (n * actual.sum()) ** 2 / max(n * (1.0 - truth.values.sum()), 1.0)
    assert shift <= ours.chi2_bound(n)
    assert abs(ours.total - truth.total) <= ours.total_error + truth.total_error
    assert ours.chi2_bound(n) <= 0.1


def test_integration_agrees_with_scipy_dblquad(ggx_truth):
    # An independent check of the cell integrals (scipy's adaptive quadrature in (phi, z)) on the
    # cells that hold the lobe's peak, its flanks and the pole ring.
    bsdf, wi, domain, _ = ggx_truth
    pdf_fn = lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)  # noqa: E731
    ours = integrate_cells(pdf_fn, domain, 10**9)
    bounds = domain.cell_bounds()
    top = np.argsort(ours.values)[::-1]
    picks = list(top[:8]) + list(top[200:1400:200]) + list(range(domain.n_cells - 6, domain.n_cells))

    def f(z, phi):
        return bsdf.pdf(wi[None], domain.direction(np.array([phi]), np.array([z])))[0]

    for c in picks:
        p0, p1, z0, z1 = bounds[c]
        ref, ref_err = integrate.dblquad(f, p0, p1, z0, z1, epsabs=1e-12, epsrel=1e-10)
        assert abs(ours.values[c] - ref) <= ours.errors[c] + ref_err + 1e-11, c


def test_tolerance_tightens_with_n():
    # A narrow lobe needs more work at 1e9 than at 1e6 samples; both stay within tau.
    bsdf = ConductorBSDF({"model": "ggx", "alpha_u": 0.02, "alpha_v": 0.05})
    wi = IncidentDirection(30, 30).vector
    pdf_fn = lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)  # noqa: E731
    a = integrate_cells(pdf_fn, sphere_domain(), 10**6)
    b = integrate_cells(pdf_fn, sphere_domain(), 10**9)
    assert b.total_error < a.total_error / 10
    assert b.evaluations > a.evaluations
    assert a.chi2_bound(10**6) <= 0.1 and b.chi2_bound(10**9) <= 0.1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_correct_counts_pass_at_1e9_where_trapezoid_fails_at_1e7(ggx_truth, seed):
    # Multinomial counts from the true cell probabilities are what a correct sampler produces;
    # this isolates the expected-count computation from the sampler (docs/math.md 5).
    bsdf, wi, domain, truth = ggx_truth
    rng = np.random.default_rng(seed)
    pdf_fn = lambda wo: bsdf.pdf(np.broadcast_to(wi, wo.shape), wo)  # noqa: E731
    p_true = np.append(truth.values, 1 - truth.values.sum())
    for n in (10**7, 10**9):
        counts = rng.multinomial(n, p_true)
        ours = integrate_cells(pdf_fn, domain, n)
        assert _p_value(counts.astype(float), ours.values, n) > 1e-3
    counts = rng.multinomial(10**7, p_true).astype(float)
    trap = _trapezoid(bsdf, wi, domain, 8)
    assert _p_value(counts, trap, 10**7) < 1e-4


# --- statistics ---------------------------------------------------------------------------
def test_pooling_groups_small_cells_and_keeps_leftover():
    expected = np.array([100.0, 50.0, 1.0, 2.0, 3.0, 0.5, 4.0, 0.2, 0.0])
    observed = np.array([98.0, 52.0, 1.0, 1.0, 4.0, 0.0, 5.0, 1.0, 0.0])
    pooled = pool_cells(observed, expected)
    assert pooled.expected.sum() == pytest.approx(expected.sum())
    assert pooled.observed.sum() == observed.sum()
    # 0.2+0.5+1+2+3 -> 6.7 (a group), 4 -> leftover kept as its own group
    assert sorted(pooled.expected.tolist()) == pytest.approx(sorted([100, 50, 6.7, 4.0]))
    bad = pool_cells(np.array([5.0, 3.0]), np.array([8.0, 0.0]))
    assert bad.zero_expected_hits == 3 and bad.zero_expected_cells == 1


def test_sidak_and_power():
    assert sidak(0.01, 1) == 0.01
    assert sidak(0.01, 10) == pytest.approx(1 - 0.99 ** 0.1, rel=1e-12)
    w6 = min_detectable_effect(10**6, 2000, 0.01)
    w8 = min_detectable_effect(10**8, 2000, 0.01)
    assert w6 / w8 == pytest.approx(10.0, rel=1e-6)
    # Finer grids lower the power for the same N (docs/math.md 5).
    assert min_detectable_effect(10**6, 8000, 0.01) > w6



@pytest.mark.parametrize("dof", [1, 2, 7, 199, 4999, 100_000])
def test_chi2_sf_is_scipy_stats_chi2_sf(dof):
    # scipy.special.chdtrc is the ufunc behind scipy.stats.chi2.sf: the same values, bitwise, including the edges
    from scipy import stats

    for x in (-1.0, 0.0, 1e-300, 0.5, float(dof), 3.0 * dof + 10.0, 1e7, float("inf")):
        assert chi2_sf(x, dof) == float(stats.chi2.sf(x, dof))


def test_normal_tails_are_scipy_stats_norms():
    # scipy.special.ndtr / ndtri are what scipy.stats.norm.sf / ppf / isf compute: the same values, bitwise,
    # including the infinities at the ends (furnace's p-value and pdf-integral's detectable mass error)
    from scipy import stats

    for z in (-40.0, -8.5, -1.0, -1e-300, 0.0, 0.3, 2.326, 9.0, 40.0, float("inf"), -float("inf")):
        assert normal_sf(z) == float(stats.norm.sf(z))
    for q in (0.0, 1e-300, 1e-12, 0.005, 0.2, 0.5, 0.8, 1.0 - 1e-12, 1.0):
        assert normal_ppf(q) == float(stats.norm.ppf(q))
        assert normal_isf(q) == float(stats.norm.isf(q))


def test_min_detectable_effect_solves_the_power_equation():
    # The definition (docs/math.md 5), solved the old way: ncx2.sf(chi2.isf(alpha, dof), dof, N w^2) = power by
    # bracketing; scipy.special.chndtrinc agrees to ~1e-11 (the bracketing's own tolerance is 1e-10).
    from scipy import stats
    from scipy.optimize import brentq

    for dof in (1, 3, 99, 2000, 4999, 10**5):
        for alpha in (0.05, 0.01, 1e-4, 1e-8):
            for power in (0.5, 0.8, 0.95):
                crit = stats.chi2.isf(alpha, dof)

                def gap(lam, crit=crit, dof=dof, power=power):
                    return stats.ncx2.sf(crit, dof, lam) - power

                hi = 1.0
                while gap(hi) < 0.0:
                    hi *= 2.0
                lam = brentq(gap, 1e-9, hi, xtol=1e-10, rtol=1e-10)
                w = min_detectable_effect(10**6, dof, alpha, power)
                assert w == pytest.approx(np.sqrt(lam / 10**6), rel=1e-9)
                assert stats.ncx2.sf(crit, dof, 10**6 * w * w) == pytest.approx(power, abs=1e-9)
    assert min_detectable_effect(0, 10, 0.01) == min_detectable_effect(10, 0, 0.01) == float("inf")

def test_g_test_option():
    r = run_chi2("reference", {**GGX, "backend": "numpy"}, n=200_000, statistic="g")
    assert r.passed and r.details["statistic_name"] == "g"


# --- CLI contract --------------------------------------------------------------------------
ADAPTER_FILE = '''
import numpy as np
from bsdfcheck.reference_impl.bsdf import ConductorBSDF

class Good:
    def __init__(self, material):
        self.b = ConductorBSDF({k: v for k, v in material.items()})
    def sample(self, wi, u): return self.b.sample(wi, u)
    def pdf(self, wi, wo): return self.b.pdf(wi, wo)
    def eval(self, wi, wo): return self.b.eval(wi, wo)

class Raises(Good):
    def sample(self, wi, u): raise RuntimeError("boom in the renderer")

class WrongShape(Good):
    def pdf(self, wi, wo): return np.zeros(len(wi) + 1)

class NoEval:
    def __init__(self, material): pass
    def sample(self, wi, u): pass
    def pdf(self, wi, wo): pass

class Swapped(Good):
    def __init__(self, material):
        super().__init__(material)
        m = dict(material); m["alpha_u"], m["alpha_v"] = m["alpha_v"], m["alpha_u"]
        self.s = ConductorBSDF(m)
    def sample(self, wi, u): return self.s.sample(wi, u)
'''


@pytest.fixture
def adapter_file(tmp_path):
    p = tmp_path / "my_adapter.py"
    p.write_text(ADAPTER_FILE)
    return p


def test_cli_json_contract(cli, tmp_path, adapter_file):
    out = tmp_path / "out.json"
    r = cli("check", "--adapter", f"{adapter_file}:Good", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
            "--wi-theta", "45", "--wi-phi", "30", "--samples", "200000", "--seed", "1", "--checks", "chi2",
            "--json", str(out))
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["passed"] is True and len(d["results"]) == 1
    res = d["results"][0]
    for key in ("check", "material", "wi", "passed", "p_value", "statistic", "dof", "samples", "alpha", "runtime_s"):
        assert key in res
    assert res["material"] == {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
    assert res["samples"] == 200000 and res["check"] == "chi2"


def test_cli_planted_bug_exit_1(cli, adapter_file):
    r = cli("check", "--adapter", f"{adapter_file}:Swapped", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
            "--samples", "200000")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "FAIL" in r.stdout


@pytest.mark.parametrize("cls", ["Raises", "WrongShape", "NoEval"])
def test_cli_adapter_errors_exit_3(cli, adapter_file, cls):
    r = cli("check", "--adapter", f"{adapter_file}:{cls}", "--material", "ggx:alpha=0.3", "--samples", "1000")
    assert r.returncode == 3, r.stdout + r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert "adapter" in (r.stdout + r.stderr).lower()


def test_cli_module_spec_and_missing_class(cli, adapter_file):
    r = cli("check", "--adapter", "bsdfcheck.adapters.reference:ReferenceAdapter", "--material",
            "beckmann:alpha_u=0.3,alpha_v=0.1,backend=numpy", "--samples", "100000")
    assert r.returncode == 0, r.stdout + r.stderr
    r = cli("check", "--adapter", f"{adapter_file}:Nope", "--material", "ggx:alpha=0.3", "--samples", "1000")
    assert r.returncode == 3 and "Nope" in r.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--material", "ggx:alpha_u=0,alpha_v=0.1"], "alpha_u"),
        (["--material", "blinn:exponent_u=-3,exponent_v=1"], "exponent_u"),
        (["--material", "ggx:alpha=0.1", "--samples", "-5"], "--samples"),
        (["--material", "ggx:alpha=0.1", "--wi-theta", "181"], "--wi-theta"),
        (["--material", "ggx:alpha=0.1", "--checks", "chi2,nope"], "--checks"),
        (["--material", "ggx:alpha=0.1", "--alpha", "1.5"], "--alpha"),
        (["--material", "ggx alpha=0.1"], "--material"),
        (["--material", "ggx:alpha=0.1", "--grid", "10x7"], "grid"),
        (["--material", "ggx:alpha=0.1", "--adapter", "missing_file.py:Cls"], "adapter"),
    ],
)
def test_cli_bad_input_exit_2(cli, args, needle):
    r = cli("check", *args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert needle in r.stderr and "allowed" in r.stderr
    assert "Traceback" not in r.stderr


PLAN = """
name = "mini"
adapter = "reference"
samples = 100_000
seed = 3
alpha = 0.01
checks = ["chi2"]
materials = ["ggx:alpha_u=0.2,alpha_v=0.05,backend=numpy", "blinn:exponent_u=10,exponent_v=100,backend=numpy"]
wi = [[0, 0], [70, 120]]

[[cases]]
materials = ["ggx:alpha_u=0.3,alpha_v=0.3,sampling=vndf,backend=numpy"]
wi = [[85, 10]]
"""


def test_cli_run_plan(cli, tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    out = tmp_path / "r.json"
    r = cli("run", str(plan), "--json", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(out.read_text())
    assert len(d["results"]) == 5 and d["n_tests"] == 5
    assert all(res["alpha"] == pytest.approx(sidak(0.01, 5)) for res in d["results"])
    # Seeds differ per task and are reproducible.
    seeds = {res["seed"] for res in d["results"]}
    assert len(seeds) == 5
    r2 = cli("run", str(plan), "--json", str(tmp_path / "r2.json"))
    d2 = json.loads((tmp_path / "r2.json").read_text())
    assert [x["statistic"] for x in d2["results"]] == [x["statistic"] for x in d["results"]]
    assert r2.returncode == 0


def test_cli_bad_plan(cli, tmp_path):
    plan = tmp_path / "bad.toml"
    plan.write_text('materials = ["ggx:alpha=0.2"]\nsamples = 0\n')
    r = cli("run", str(plan))
    assert r.returncode == 2 and "samples" in r.stderr
    r = cli("run", str(tmp_path / "none.toml"))
    assert r.returncode == 2 and "plan" in r.stderr


def test_domain_choice_keeps_the_kernel_fast_path_where_the_grid_resolves_the_lobe():
    from bsdfcheck.reference_impl.opencl_backend import opencl_available

    assert opencl_available()
    r = run_chi2("reference", GGX, theta=0.0, n=200_000)
    assert r.passed and r.details["domain"]["kind"] == "sphere"
    assert r.details["histogram_backend"] == "opencl-histogram"
    tiny = {"model": "ggx", "alpha": 1e-3}
    r = run_chi2("reference", tiny, theta=30.0, n=200_000)
    assert r.passed and r.details["domain"]["kind"] == "lobe"
    # lobe grids keep the in-kernel histogram (binned by a search on their edges)
    assert r.details["histogram_backend"] == "opencl-histogram-edges"
    r = run_chi2("reference", {**tiny, "backend": "numpy"}, theta=30.0, n=100_000)
    assert r.passed and r.details["histogram_backend"] == "numpy"


def test_cli_failed_output_keeps_the_others_and_exits_2(cli, tmp_path):
    # --junit into a path that cannot exist: the JSON is still written, the error names the
    # output, exit code 2, no traceback.
    out = tmp_path / "r.json"
    r = cli("check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05", "--samples", "20000",
            "--junit", "/proc/no/such/dir/junit.xml", "--json", str(out))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "junit output failed" in r.stderr and "Traceback" not in r.stderr
    assert json.loads(out.read_text())["passed"] is True


@pytest.mark.slow
def test_cli_jobs_give_the_same_results_as_serial(cli, tmp_path):
    # The executor interface: two spawned worker processes reproduce the serial run exactly.
    args = ("check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05", "--material", "blinn:exponent=20",
            "--wi-theta", "0,60", "--samples", "50000", "--checks", "chi2,weight")
    a = cli(*args, "--json", str(tmp_path / "a.json"))
    b = cli(*args, "--jobs", "2", "--json", str(tmp_path / "b.json"))
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    ra = json.loads((tmp_path / "a.json").read_text())["results"]
    rb = json.loads((tmp_path / "b.json").read_text())["results"]
    assert [(r["key"], r["seed"], r["statistic"]) for r in ra] == [(r["key"], r["seed"], r["statistic"]) for r in rb]


def _swapped_bsdf():
    from bsdfcheck.reference_impl.params import parse_material

    return ConductorBSDF(parse_material({**GGX, "alpha_u": GGX["alpha_v"], "alpha_v": GGX["alpha_u"]}))


def test_the_fast_paths_stand_aside_for_an_overridden_sample_or_pdf():
    """A ReferenceAdapter subclass that replaces only ``sample`` (or only ``pdf``) is tested as itself.

    The OpenCL histogram samples the parent's lobe and the OpenCL region integration integrates the
    parent's pdf; a subclass with swapped roughness axes in one of the two must still fail chi2.
    """
    from bsdfcheck.adapters.protocol import CheckedAdapter
    from bsdfcheck.adapters.reference import ReferenceAdapter

    wrong = _swapped_bsdf()

    class OwnSampler(ReferenceAdapter):
        def sample(self, wi, u):
            return wrong.sample(wi, u)

    class OwnPdf(ReferenceAdapter):
        def pdf(self, wi, wo):
            return wrong.pdf(wi, wo)

    for cls in (OwnSampler, OwnPdf):
        adapter = CheckedAdapter(cls(GGX), cls.__name__)
        r = run_chi2(adapter, GGX, n=300_000, seed=5)
        assert not r.passed and r.p_value is not None and r.p_value < 1e-6, (cls.__name__, r.reason)
    correct = CheckedAdapter(ReferenceAdapter(GGX), "reference")
    assert run_chi2(correct, GGX, n=300_000, seed=5).passed
    # Set on the instance instead of the class: the same.
    patched = ReferenceAdapter(GGX)
    patched.sample = wrong.sample
    assert patched._replaced("sample") and not patched._replaced("pdf") and patched.fast_path == "numpy"
    assert not run_chi2(CheckedAdapter(patched, "patched"), GGX, n=300_000, seed=5).passed
