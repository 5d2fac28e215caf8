"""The Mitsuba 3 adapter, for real (scripts/setup.sh installs libllvm19 and the mitsuba extra).

Nothing here is skipped: a machine without Mitsuba fails these tests, as CI must.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.adapters.mitsuba_adapter import find_libllvm
from bsdfcheck.checks import REGISTRY
from bsdfcheck.conventions import reference_for
from bsdfcheck.results import IncidentDirection

GGX = "ggx:alpha_u=0.2,alpha_v=0.05,convention=mitsuba"


def _run(cli, tmp_path, material, checks, theta="45", samples="1e6", seed="1", adapter="mitsuba"):
    out = tmp_path / "r.json"
    proc = cli("check", "--adapter", adapter, "--material", material, "--wi-theta", theta, "--samples", samples,
               "--seed", seed, "--checks", checks, "--json", str(out))
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_libllvm_is_found():
    path = find_libllvm()
    assert path is not None and "LLVM" in path


def test_adapter_matches_separable_reference_pointwise():
    # eval (divided by cos_o), pdf and weight against the float64 reference, float32 tolerance.
    m = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf", "convention": "mitsuba"}
    a = load_adapter("mitsuba", m)
    ref, applied = reference_for(m)
    assert applied["shadowing"] == "separable"
    rng = np.random.default_rng(2)
    wi = np.tile(IncidentDirection(45, 30).vector, (20000, 1)).astype(np.float32).astype(np.float64)
    wo, pdf, weight = a.sample(wi, rng.random((20000, 2)))
    ok = (pdf > 0) & (weight > 0)
    assert ok.mean() > 0.9
    wo = wo[ok]
    wi = wi[ok]
    np.testing.assert_allclose(a.pdf(wi, wo), ref.pdf(wi, wo), rtol=1e-4)
    np.testing.assert_allclose(a.eval(wi, wo), ref.eval(wi, wo), rtol=1e-4)
    np.testing.assert_allclose(weight[ok], ref.eval(wi, wo) * wo[:, 2] / ref.pdf(wi, wo), rtol=1e-4)


@pytest.mark.parametrize("material", [
    "ggx:alpha_u=0.2,alpha_v=0.05,sampling=vndf,convention=mitsuba",
    "ggx:alpha_u=0.2,alpha_v=0.05,sampling=ndf,convention=mitsuba",
    "beckmann:alpha_u=0.3,alpha_v=0.1,sampling=ndf,convention=mitsuba",
])
def test_mitsuba_passes_chi2_and_diff(cli, tmp_path, material):
    proc, data = _run(cli, tmp_path, material, "chi2,diff", theta="0,45,80", samples="1e6", seed="2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert data["passed"] and len(data["results"]) == 6
    chi2 = [r for r in data["results"] if r["check"] == "chi2"]
    assert all(r["details"]["fast_path"] for r in chi2)  # sampled and binned inside Dr.Jit


@pytest.mark.parametrize("sampling", ["vndf", "ndf"])
def test_every_registered_check_passes_on_mitsuba(cli, tmp_path, sampling):
    # Every check but stability, which finds real defects of Mitsuba 3.9.1's GGX samplers at the
    # special random numbers (pinned below: test_mitsuba_ggx_vndf_nan_at_u1_zero and
    # test_mitsuba_ggx_ndf_quarter_point_flip).
    names = sorted(set(REGISTRY) - {"stability"})
    proc, data = _run(cli, tmp_path, f"ggx:alpha_u=0.3,alpha_v=0.15,sampling={sampling},convention=mitsuba",
                      ",".join(names), theta="40", samples="3e5", seed="3")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert {r["check"] for r in data["results"]} == set(names)


def test_mitsuba_ggx_vndf_nan_at_u1_zero(cli, tmp_path):
    # Found by the stability check: Mitsuba 3.9.1's GGX visible-normal sampler returns a NaN
    # direction and pdf at u1 = 0 exactly (a valid random number in [0, 1)), at any wi. Its
    # neighbour u1 = 1e-7 is fine, and Beckmann is fine. Pinned so a fix in Mitsuba shows up here.
    a = load_adapter("mitsuba", {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.15, "sampling": "vndf"})
    wi = np.tile(IncidentDirection(40, 0).vector, (2, 1))
    wo, pdf, _ = a.sample(wi, np.array([[0.0, 0.5], [1e-7, 0.5]]))
    assert np.isnan(pdf[0]) and not np.all(np.isfinite(wo[0]))
    assert np.isfinite(pdf[1]) and np.all(np.isfinite(wo[1]))
    proc, data = _run(cli, tmp_path, "ggx:alpha_u=0.3,alpha_v=0.15,sampling=vndf,convention=mitsuba", "stability",
                      theta="40", samples="3e5", seed="3")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "non-finite wo" in data["results"][0]["reason"]
    b = load_adapter("mitsuba", {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.15, "sampling": "vndf"})
    _, pdf_b, _ = b.sample(wi, np.array([[0.0, 0.5], [1e-7, 0.5]]))
    assert np.all(np.isfinite(pdf_b))


def test_mitsuba_ggx_ndf_quarter_point_flip(cli, tmp_path):
    # Found by the stability check: Mitsuba 3.9.1's anisotropic GGX NDF sampler (it draws phi from
    # u2) puts u2 = 0.25 exactly into the wrong half-plane, the atan(tan) quarter-point flip of
    # docs/math.md 7; its neighbours 2^-20 away agree with each other.
    a = load_adapter("mitsuba", {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.15, "sampling": "ndf"})
    d = 2.0**-20
    wi = np.tile(IncidentDirection(40, 0).vector, (3, 1))
    wo, _, _ = a.sample(wi, np.array([[0.3, 0.25 - d], [0.3, 0.25], [0.3, 0.25 + d]]))
    assert np.linalg.norm(wo[0] - wo[2]) < 1e-4
    assert np.linalg.norm(wo[1] - wo[0]) > 0.1 and np.sign(wo[1, 1]) != np.sign(wo[0, 1])
    proc, data = _run(cli, tmp_path, "ggx:alpha_u=0.3,alpha_v=0.15,sampling=ndf,convention=mitsuba", "stability",
                      theta="40", samples="3e5", seed="3")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "discontinuity of wo at a special u" in data["results"][0]["reason"]


def test_diff_sees_the_shadowing_convention(cli, tmp_path):
    # Mitsuba's G1 G1 is not the height-correlated G2: without convention=mitsuba, diff fails on eval.
    proc, data = _run(cli, tmp_path, "ggx:alpha_u=0.2,alpha_v=0.05", "diff", theta="80")
    assert proc.returncode == 1
    r = data["results"][0]
    assert r["details"]["worst_pair"]["quantity"] == "eval" and r["statistic"] > 0.05
    assert r["details"]["max_relative_error"]["pdf"] < 1e-3
    assert len(r["data"]["relative_error_eval"]) == 32


BUGGY = textwrap.dedent('''
    from bsdfcheck.adapters.mitsuba_adapter import MitsubaAdapter

    class SwappedAlphaPdf(MitsubaAdapter):
        """Mitsuba's sampler, but a pdf for swapped alphas: the planted bug."""

        def __init__(self, material):
            super().__init__(material)
            self._wrong = MitsubaAdapter({**material, "alpha_u": material["alpha_v"],
                                          "alpha_v": material["alpha_u"]})

        def pdf(self, wi, wo):
            return self._wrong.pdf(wi, wo)
''')


def test_planted_bug_in_mitsuba_wrapper_fails(cli, tmp_path):
    path = tmp_path / "buggy_mitsuba.py"
    path.write_text(BUGGY)
    proc, data = _run(cli, tmp_path, GGX, "chi2,diff", theta="45", samples="1e6",
                      adapter=f"{path}:SwappedAlphaPdf")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    by = {r["check"]: r for r in data["results"]}
    assert not by["chi2"]["passed"] and by["chi2"]["p_value"] < 1e-12
    assert not by["diff"]["passed"] and by["diff"]["details"]["worst_pair"]["quantity"] == "pdf"


def test_blinn_is_refused_clearly(cli):
    proc = cli("check", "--adapter", "mitsuba", "--material", "blinn:exponent_u=10,exponent_v=100", "--samples", "1e3")
    assert proc.returncode == 2
    assert "Blinn" in proc.stderr and "ggx | beckmann" in proc.stderr and "Traceback" not in proc.stderr


def test_missing_libllvm_is_a_clear_adapter_error(cli, tmp_path):
    proc = cli("check", "--adapter", "mitsuba", "--material", GGX, "--samples", "1e3",
               env={"DRJIT_LIBLLVM_PATH": str(tmp_path / "libLLVM-missing.so")})
    assert proc.returncode == 3
    assert "DRJIT_LIBLLVM_PATH" in proc.stderr and "libllvm19" in proc.stderr


def test_diff_finds_mitsubas_approximate_beckmann_visible_pdf():
    # Mitsuba 3.9's Beckmann visible-normal pdf uses Walter's approximate G1(wi) while its sampler
    # draws the exact visible normals: a constant pdf factor of up to 0.35% at grazing wi (exact
    # where Walter's a >= 1.6, i.e. steep wi). A real finding: chi2 sees it too, at 1e7 samples.
    m = {"model": "beckmann", "alpha_u": 0.3, "alpha_v": 0.6, "sampling": "vndf", "convention": "mitsuba"}
    a = load_adapter("mitsuba", m)
    ref, _ = reference_for(m)
    rng = np.random.default_rng(4)
    for theta, lo, hi in ((80, 1e-3, 3.5e-3), (30, 0.0, 1e-4)):
        wi = np.tile(IncidentDirection(theta, 30).vector, (5000, 1)).astype(np.float32).astype(np.float64)
        wo, pdf, _ = ref.sample(wi, rng.random((5000, 2)))
        ok = (pdf > 0) & (wo[:, 2] > 1e-3)
        wo = wo[ok].astype(np.float32).astype(np.float64)
        ratio = a.pdf(wi[ok], wo) / ref.pdf(wi[ok], wo)
        assert lo <= np.median(np.abs(ratio - 1.0)) <= hi
        assert np.ptp(ratio) < 1e-4  # a constant factor, as a wrong G1(wi) gives


def test_mitsuba_plan_runs(cli, tmp_path):
    out = tmp_path / "plan.json"
    proc = cli("run", "plans/mitsuba.toml", "--samples", "1e6", "--json", str(out), "--quiet")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(out.read_text())
    assert data["passed"] and data["summary"]["total"] == 18 and data["n_tests"] == 9  # diff: not statistical


def test_llvm_version_parsing_and_variant_validation():
    from bsdfcheck.adapters.mitsuba_adapter import _llvm_version

    assert _llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert _llvm_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert _llvm_version("/usr/lib/llvm-19/lib/libLLVM.so.1") == 19
    from bsdfcheck.errors import BadInputError

    with pytest.raises(BadInputError, match="vectorized"):
        load_adapter("mitsuba:scalar_rgb", {"model": "ggx", "alpha": 0.3})
