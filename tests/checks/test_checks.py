"""The issue-3 checks through the CLI contract: correct samplers pass, results say what they could
detect, NaN is a finding (exit 1) and broken adapters are errors (exit 3), bad input exits 2."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bsdfcheck.checks import REGISTRY
from bsdfcheck.domain import sphere_domain
from bsdfcheck.executor import Task, run_task
from bsdfcheck.lobe_domain import lobe_alphas, maybe_lobe_domain
from bsdfcheck.materials import parse_material_string
from tests.conftest import run_cli

NEW_CHECKS = ("pdf-integral", "weight", "reciprocity", "furnace", "stability")
ALL = "chi2," + ",".join(NEW_CHECKS)


def _json(path):
    return json.loads(path.read_text())


def _run(adapter, material, check, wi=(45.0, 30.0), samples=200_000, seed=3, alpha=0.01, **options):
    task = Task(adapter, parse_material_string(material), material, tuple(wi), check, samples, seed, alpha, options)
    return run_task(task)


def test_registered_with_statistical_flags():
    assert {"chi2", *NEW_CHECKS} <= set(REGISTRY)
    assert REGISTRY["pdf-integral"].statistical and REGISTRY["furnace"].statistical
    assert not any(REGISTRY[c].statistical for c in ("weight", "reciprocity", "stability"))
    assert REGISTRY["chi2"].statistical and not REGISTRY["diff"].statistical
    assert all(spec.name == name and callable(spec.fn) and spec.description for name, spec in REGISTRY.items())
    out = run_cli("list-checks")
    assert out.returncode == 0 and all(c in out.stdout for c in NEW_CHECKS)


@pytest.mark.slow
def test_correct_reference_samplers_pass_every_check(tmp_path):
    out = tmp_path / "all.json"
    mats = ["ggx:alpha_u=0.2,alpha_v=0.05", "ggx:alpha_u=0.3,alpha_v=0.6,sampling=vndf",
            "beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf", "blinn:exponent_u=10,exponent_v=100"]
    args = ["check", "--checks", ALL, "--samples", "1e5", "--wi-theta", "60", "--wi-phi", "20", "--json", str(out)]
    for m in mats:
        args += ["--material", m]
    res = run_cli(*args)
    assert res.returncode == 0, res.stdout + res.stderr
    d = _json(out)
    assert d["passed"] is True and len(d["results"]) == 4 * 6
    # Sidak over the statistical tests only: chi2, pdf-integral and furnace per material.
    assert d["n_tests"] == 4 * 3
    for r in d["results"]:
        assert r["detectable"], r["check"]
        if REGISTRY[r["check"]].statistical:
            assert r["p_value"] is not None and r["alpha"] < 0.01
        else:
            assert r["p_value"] is None
    byc = {(r["material_spec"], r["check"]): r for r in d["results"]}
    w = byc[(mats[0], "weight")]
    assert w["detectable"]["rtol"] == 1e-3 and w["detectable"]["samples"] > 75_000
    rc = byc[(mats[0], "reciprocity")]
    assert rc["detectable"]["min_cos_theta_covered"] < 1e-4  # grazing pairs are covered
    pi = byc[(mats[0], "pdf-integral")]
    assert 0 < pi["detectable"]["smallest_mass_error"] < 0.01
    assert abs(pi["details"]["pdf_integral"] - pi["details"]["valid_fraction"]) < 0.01
    fu = byc[(mats[0], "furnace")]
    assert fu["details"]["albedo_mc"] < 1.0
    assert abs(fu["details"]["albedo_mc"] - fu["details"]["albedo_quadrature"]) < 0.01
    weak = fu["details"]["weak_furnace"]["directions"]
    assert weak and all(abs(x["deviation"]) < 2e-3 for x in weak)  # exact for GGX


TINY = ["ggx:alpha=1e-4", "blinn:exponent=1e6", "ggx:alpha_u=1e-4,alpha_v=1e-3", "blinn:exponent=1e7"]


@pytest.mark.parametrize("material", TINY)
def test_chi2_resolves_tiny_roughness_with_the_lobe_domain(material):
    r = _run("reference", material, "chi2", samples=300_000)
    assert r.details["domain"]["kind"] == "lobe"
    assert r.passed, r.reason
    assert r.dof > 100  # the lobe is spread over many cells, not one


def test_lobe_domain_is_chosen_from_the_material():
    class Ctx:
        options: dict = {}

        def __init__(self, material, wi):
            self.material = material
            self.wi_vector = np.asarray(wi, dtype=float)

    default = sphere_domain(100, 50)
    wi = np.array([0.5, 0.3, np.sqrt(1 - 0.34)])
    assert maybe_lobe_domain(Ctx({"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.3}, wi), default) is default
    assert maybe_lobe_domain(Ctx({"model": "custom", "roughness": 1e-4}, wi), default) is default
    dom = maybe_lobe_domain(Ctx({"model": "blinn", "exponent": 1e6}, wi), default)
    assert dom.kind == "lobe" and dom.z_edges[0] == -1 and dom.z_edges[-1] == 1 and 0.0 in dom.z_edges
    assert dom.phi_edges[0] == 0 and dom.phi_edges[-1] == pytest.approx(2 * np.pi)
    assert np.all(np.diff(dom.z_edges) > 0) and np.all(np.diff(dom.phi_edges) > 0)
    assert lobe_alphas({"model": "blinn", "exponent": 1e6})[0] == pytest.approx(np.sqrt(2 / (1e6 + 2)))


def test_weight_failure_reports_the_worst_sample(tmp_path):
    out = tmp_path / "w.json"
    res = run_cli("check", "--adapter", "tests/planted_bugs.py:MissingCosineWeight", "--material",
                  "ggx:alpha_u=0.2,alpha_v=0.05", "--checks", "weight,chi2", "--samples", "1e5", "--json", str(out))
    assert res.returncode == 1, res.stderr
    d = _json(out)
    w = next(r for r in d["results"] if r["check"] == "weight")
    c = next(r for r in d["results"] if r["check"] == "chi2")
    assert not w["passed"] and c["passed"]
    assert "weight != eval |cos_o| / pdf" in w["reason"]
    worst = w["details"]["worst_sample"]
    assert {"wi", "u", "wo", "sample_pdf", "pdf", "weight", "expected_weight"} <= set(worst)
    assert worst["weight"] * abs(worst["wo"][2]) == pytest.approx(worst["expected_weight"], rel=1e-9)
    assert w["details"]["violator_share"] > 0.99 and w["details"]["max_relative_error_weight"] > 0


def test_nan_is_a_check_failure_not_an_adapter_error(tmp_path):
    out = tmp_path / "n.json"
    res = run_cli("check", "--adapter", "tests/planted_bugs.py:NaNAtGrazing", "--material",
                  "ggx:alpha_u=0.2,alpha_v=0.05", "--checks", "stability", "--json", str(out))
    assert res.returncode == 1, res.stderr
    r = _json(out)["results"][0]
    assert r["status"] == "failed" and "NaN" in r["reason"]
    assert r["details"]["examples"]["nan_inf_eval"]["wi"][2] < 1e-3


def test_adapter_that_raises_or_returns_wrong_shapes_exits_3(tmp_path):
    src = tmp_path / "broken.py"
    src.write_text(
        "import numpy as np\n"
        "from bsdfcheck.reference_impl.bsdf import ConductorBSDF\n"
        "class Raises(ConductorBSDF):\n"
        "    def eval(self, wi, wo):\n"
        "        raise RuntimeError('boom')\n"
        "class Shapes(ConductorBSDF):\n"
        "    def pdf(self, wi, wo):\n"
        "        return np.zeros((len(wi), 2))\n"
    )
    for cls, check in (("Raises", "reciprocity"), ("Shapes", "weight")):
        res = run_cli("check", "--adapter", f"{src}:{cls}", "--material", "ggx:alpha=0.3", "--checks", check,
                      "--samples", "1e4")
        assert res.returncode == 3, (cls, res.stdout, res.stderr)


def test_weak_white_furnace_catches_a_wrong_normalization():
    r = _run("tests/planted_bugs.py:BadNormalization", "ggx:alpha_u=0.2,alpha_v=0.05", "furnace", samples=50_000)
    assert not r.passed and "weak white furnace" in r.reason


@pytest.mark.parametrize("cls", ["GGX", "Beckmann", "Blinn", "WalterBeckmann", "WalterBlinn"])
def test_reference_g1_of_one_row_is_that_of_every_row(cls):
    """The weak furnace passes ``wo`` to a reference distribution's ``G1`` as one ``(1, 3)`` row: the
    values of the broadcast ``(N, 3)`` form, bit for bit (normal, grazing, below the horizon, random)."""
    from bsdfcheck.checks.furnace import _broadcasts_w
    from bsdfcheck.reference_impl import distributions as dm

    dist = getattr(dm, cls)(*((10.0, 100.0) if "Blinn" in cls else (0.3, 0.1)))
    assert _broadcasts_w(dist)
    rng = np.random.default_rng(3)
    h = rng.normal(size=(5000, 3))
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    for wo in ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8], [0.0, 0.6, -0.8], *rng.normal(size=(6, 3))):
        wo = np.asarray(wo, dtype=float) / np.linalg.norm(wo)
        with np.errstate(all="ignore"):
            one, every = dist.G1(wo[None, :], h), dist.G1(np.broadcast_to(wo, h.shape), h)
        assert one.shape == every.shape and np.array_equal(one, every, equal_nan=True)


def test_weak_furnace_the_same_with_and_without_the_one_row(monkeypatch):
    from bsdfcheck.checks import furnace
    from bsdfcheck.reference_impl.distributions import make_distribution
    from bsdfcheck.reference_impl.params import parse_material

    material = {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1}
    wi = np.array([0.6, 0.0, 0.8])
    dist = make_distribution(parse_material(material))
    fast = furnace.weak_white_furnace(dist, material, wi, n_acc=20_000)
    monkeypatch.setattr(furnace, "_broadcasts_w", lambda d: False)
    assert json.dumps(furnace.weak_white_furnace(dist, material, wi, n_acc=20_000)) == json.dumps(fast)


@pytest.mark.parametrize("material", [
    {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.6},
    {"model": "ggx", "alpha": 1.0},
    {"model": "ggx", "alpha_u": 0.02, "alpha_v": 0.5},  # narrow: the lobe domain, every region evaluated
    {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4},
    {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1, "g1": "walter"},
    {"model": "blinn", "exponent_u": 10, "exponent_v": 100},
    {"model": "blinn", "exponent_u": 0, "exponent_v": 2},
])
def test_weak_furnace_near_side_is_the_full_integration(monkeypatch, material):
    """A reference distribution's far hemisphere (wo.h < 0) is not evaluated: its rule sums are exactly +0.0
    (asserted on every far region of every direction), so the rows are those of the full integration."""
    from bsdfcheck.checks import furnace
    from bsdfcheck.domain import Domain
    from bsdfcheck.integration import rule_sums
    from bsdfcheck.lobe_domain import mirror_frame
    from bsdfcheck.reference_impl.distributions import make_distribution
    from bsdfcheck.reference_impl.params import parse_material

    dist = make_distribution(parse_material(material))
    wi = np.array([math.sin(1.4) * math.cos(2.0), math.sin(1.4) * math.sin(2.0), math.cos(1.4)])
    near = furnace.weak_white_furnace(dist, material, wi, n_acc=20_000)
    for theta_o in (0.0, 0.5, 1.5, 1.56):
        wo = np.array([math.sin(theta_o) * math.cos(0.7), math.sin(theta_o) * math.sin(0.7), math.cos(theta_o)])
        domain = Domain(np.linspace(0.0, 2 * math.pi, 65), np.linspace(-1.0, 1.0, 33), kind="grid",
                        frame=mirror_frame(np.array([-wo[0], -wo[1], wo[2]])))
        regions = domain.integration_regions()[0]
        far = regions[regions[:, 4] < 0.0]
        with np.errstate(all="ignore"):
            sums = rule_sums(lambda h, wo=wo: dist.G1(wo[None, :], h) * np.maximum(0.0, h @ wo) * dist.D(h),
                             domain, far, 4, 1 << 13)
        assert len(far) and np.all(sums == 0.0) and not np.any(np.signbit(sums))
    monkeypatch.setattr(furnace, "_near_side_sums", lambda integrand, domain, kernel=None: None)
    assert json.dumps(furnace.weak_white_furnace(dist, material, wi, n_acc=20_000)) == json.dumps(near)


@pytest.mark.parametrize("material", ["ggx:alpha_u=0.3,alpha_v=0.6", "ggx:alpha_u=0.02,alpha_v=0.5",
                                      "beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf",
                                      "blinn:exponent_u=10,exponent_v=100"])
def test_weak_furnace_in_the_reference_kernel_gives_the_numpy_rows(monkeypatch, material):
    """The reference adapter's weak furnace runs in its kernel (every direction, the narrow lobe's domain
    included) and gives the rows of the numpy integration (option no_fast_path) to rounding."""
    ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
    if not ob.opencl_available():
        pytest.skip("no OpenCL device")
    calls = []
    real = ob.OpenCLSampler.integrate_weak_regions

    def spy(self, wo, frame, regions, order):
        calls.append(len(regions))
        return real(self, wo, frame, regions, order)

    monkeypatch.setattr(ob.OpenCLSampler, "integrate_weak_regions", spy)
    fast = _run("reference", material, "furnace", samples=20_000).details["weak_furnace"]
    n_fast = len(calls)
    slow = _run("reference", material, "furnace", samples=20_000, no_fast_path=True).details["weak_furnace"]
    assert n_fast > 0 and len(calls) == n_fast  # the kernel with the fast path, numpy without
    assert len(fast["directions"]) == len(slow["directions"]) == 11 and fast["passed"] == slow["passed"]
    for a, b in zip(fast["directions"], slow["directions"], strict=True):
        assert a["passed"] == b["passed"] and a["is_wi"] == b["is_wi"]
        assert abs(a["deviation"] - b["deviation"]) <= 1e-11
        assert a["error"] == pytest.approx(b["error"], rel=1e-6, abs=1e-15)


def test_weak_furnace_kernel_only_for_the_adapters_own_reference_distribution(monkeypatch):
    """``weak_furnace_regions`` computes the kernel's D and Lambda: it declines (None: numpy) any other
    distribution: another object, Walter's rational G1, a formula replaced on the instance, other parameters,
    ``backend = numpy``, a float32 kernel; and the convention wrapper hides it under a y-up frame."""
    ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
    if not ob.opencl_available():
        pytest.skip("no OpenCL device")
    from bsdfcheck.adapters.convention_wrapper import FRAME_BOUND
    from bsdfcheck.adapters.reference import ReferenceAdapter
    from bsdfcheck.domain import Domain
    from bsdfcheck.reference_impl.distributions import make_distribution

    material = {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.1}
    wo = np.array([0.6, 0.0, 0.8])
    regions = Domain(np.linspace(0.0, 2 * math.pi, 9), np.linspace(-1.0, 1.0, 5), kind="grid").integration_regions()[0]

    def sums(adapter, dist):
        return adapter.weak_furnace_regions(dist, wo, None, regions, 4)

    ad = ReferenceAdapter(material)
    assert sums(ad, ad.bsdf.dist) is not None
    assert sums(ad, make_distribution(ad.material)) is None  # not the adapter's own object
    walter = ReferenceAdapter(material)
    walter.bsdf.dist = make_distribution(walter.material, g1="walter")
    assert sums(walter, walter.bsdf.dist) is None
    patched = ReferenceAdapter(material)
    patched.bsdf.dist.D = lambda h: 1.05 * type(patched.bsdf.dist).D(patched.bsdf.dist, h)
    assert sums(patched, patched.bsdf.dist) is None
    moved = ReferenceAdapter(material)
    moved.bsdf.dist.ax = 0.31
    assert sums(moved, moved.bsdf.dist) is None
    numpy_only = ReferenceAdapter({**material, "backend": "numpy"})
    assert sums(numpy_only, numpy_only.bsdf.dist) is None
    single = ReferenceAdapter({**material, "precision": "float32"})
    assert sums(single, single.bsdf.dist) is None
    assert "weak_furnace_regions" in FRAME_BOUND


def test_blinn_furnace_uses_the_model_aware_bound():
    # Beckmann masking on AS-Blinn over-estimates the projected area at grazing (docs/math.md 3):
    # the albedo exceeds 1 there, within the bound W(wi) / wi_z that the weak furnace computes.
    r = _run("reference", "blinn:exponent_u=1,exponent_v=30", "furnace", wi=(85.0, 30.0), samples=100_000)
    assert r.passed, r.reason
    assert r.details["albedo_quadrature"] > 1.05
    assert r.details["energy_bound"] >= r.details["albedo_quadrature"]
    devs = [x["deviation"] for x in r.details["weak_furnace"]["directions"]]
    assert max(devs) > 0.1  # the documented ~21 % near theta_o = 1.5 rad is visible, not hidden
    g = _run("reference", "ggx:alpha=0.3", "furnace", wi=(85.0, 30.0), samples=100_000)
    assert g.passed and g.details["energy_bound"] == 1.0


def test_energy_gain_fails_the_furnace_even_with_a_consistent_sampler():
    r = _run("tests/planted_bugs.py:EnergyGain", "ggx:alpha_u=0.2,alpha_v=0.05", "furnace", samples=100_000,
             weak_furnace=False)
    assert not r.passed and "exceeds" in r.reason and r.details["albedo_mc"] > 1.0


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["--wi-theta", "181"], "--wi-theta"),
        (["--wi-theta", "-1"], "--wi-theta"),
        (["--samples", "0"], "--samples"),
        (["--samples", "-5"], "--samples"),
        (["--checks", "chi2,nosuch"], "--checks"),
        (["--checks", ""], "--checks"),
        (["--budget", "-3"], "--budget"),
        (["--budget", "soon"], "--budget"),
    ],
)
def test_bad_input_exits_2_naming_the_parameter(args, name):
    res = run_cli("check", "--material", "ggx:alpha=0.3", *args)
    assert res.returncode == 2, res.stdout + res.stderr
    assert name in res.stderr and "allowed" in res.stderr and "Traceback" not in res.stderr


def test_plan_with_wi_beyond_the_sphere_exits_2(tmp_path):
    plan = tmp_path / "p.toml"
    plan.write_text('materials = ["ggx:alpha=0.3"]\nchecks = ["weight"]\nwi = [[190, 0]]\n')
    res = run_cli("run", str(plan))
    assert res.returncode == 2 and "theta" in res.stderr


@pytest.mark.parametrize(
    ("args", "name"),
    [(["--seeds", "0"], "--seeds"), (["--seeds", "x"], "--seeds"), (["--checks", "weight"], "--checks"),
     (["--samples", "0"], "--samples"), (["--wi-theta", "181"], "--wi-theta")],
)
def test_calibrate_bad_input_exits_2(args, name):
    res = run_cli("calibrate", "--material", "ggx:alpha=0.3", *args)
    assert res.returncode == 2, res.stdout + res.stderr
    assert name in res.stderr


def test_calibrate_is_consistent_with_nominal_alpha_at_1e6(tmp_path):
    out = tmp_path / "cal.json"
    res = run_cli("calibrate", "--material", "ggx:alpha_u=0.2,alpha_v=0.05", "--samples", "1e6", "--seeds", "60",
                  "--alpha", "0.05", "--json", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    d = _json(out)
    s = d["calibration"][0]
    assert d["consistent"] and s["seeds"] == 60 and len(s["p_values"]) == 60
    lo, hi = s["rate_ci95"]
    assert lo <= 0.05 <= hi and s["ks_p_value"] > 0.01 and s["binomial_p_value"] > 0.01


def test_calibrate_detects_a_miscalibrated_sampler(tmp_path):
    # A subtly wrong sampler "fails falsely" far above alpha: calibration must say NOT consistent.
    out = tmp_path / "bad.json"
    res = run_cli("calibrate", "--adapter", "tests/planted_bugs.py:SubtleLobeRotation", "--material",
                  "ggx:alpha_u=0.2,alpha_v=0.05", "--samples", "2e5", "--seeds", "10", "--json", str(out))
    assert res.returncode == 1
    assert _json(out)["calibration"][0]["false_failure_rate"] > 0.5


def test_budget_picks_samples_and_reports_what_it_bought(tmp_path):
    out = tmp_path / "b.json"
    res = run_cli("check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05", "--checks", "chi2,weight", "--budget", "6",
                  "--json", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    d = _json(out)
    b = d["plan"]["budget"]
    assert b["budget_s"] == 6 and b["samples"] >= 20_000 and b["spent_s"] < 3 * 6
    for r in d["results"]:
        assert r["samples"] == b["samples"]
        assert r["details"]["budget"]["bought"] == r["detectable"] and r["details"]["budget"]["cost_s"] > 0
    assert "bought" in res.stdout


def test_plan_file_runs_the_new_checks_with_options_and_budget(tmp_path):
    plan = tmp_path / "p.toml"
    plan.write_text(
        'adapter = "tests/planted_bugs.py:MismatchedPdf"\nmaterials = ["ggx:alpha=0.3"]\n'
        'checks = ["weight", "reciprocity", "pdf-integral"]\nwi = [[30, 0]]\nsamples = 20000\n'
        "[options]\nweight_rtol = 0.1\n"
    )
    out = tmp_path / "r.json"
    res = run_cli("run", str(plan), "--budget", "4", "--json", str(out))
    d = _json(out)
    byc = {r["check"]: r for r in d["results"]}
    # 0.93 is a 7.5 % pdf mismatch: within the loosened rtol of 10 %, so weight passes.
    assert byc["weight"]["passed"] and byc["weight"]["detectable"]["rtol"] == 0.1
    assert res.returncode == 0, res.stdout + res.stderr
    assert d["n_tests"] == 1 and "budget" in d["plan"] and byc["reciprocity"]["details"]["budget"]["samples"] > 0
