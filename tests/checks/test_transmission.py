"""Transmission and wi anywhere on the sphere (docs/math.md 10): an analytic Lambertian transmitter
passes every check from above and below the horizon, its planted twins fail the check meant to
catch them, and a one-sided BSDF below the horizon is not applicable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bsdfcheck.checks import REGISTRY
from bsdfcheck.checks.transmission import energy_scale, reciprocity_scales, refract_macro
from bsdfcheck.errors import BadInputError
from bsdfcheck.executor import Task, run_task
from bsdfcheck.materials import parse_material_string
from bsdfcheck.plans import parse_wi
from bsdfcheck.results import Status
from tests.conftest import run_cli
from tests.transmitters import LambertianTransmitter

SMOOTH = ("chi2", "pdf-integral", "weight", "reciprocity", "furnace", "stability")
ADAPTER = "tests/transmitters.py:"
ETAS = ("1.5", str(1 / 1.5))
WIS = ((40.0, 30.0), (135.0, 20.0))


def _run(cls, material, check, wi, samples=100_000, seed=3, **options):
    task = Task(ADAPTER + cls, parse_material_string(material), material, tuple(wi), check, samples, seed, 0.01,
                options)
    return run_task(task)


@pytest.mark.parametrize("eta", ETAS)
@pytest.mark.parametrize("wi", WIS)
@pytest.mark.parametrize("mode", ("", ",adjoint=true"))
def test_lambertian_transmitter_passes_every_check(eta, wi, mode):
    for check in SMOOTH:
        r = _run("LambertianTransmitter", f"lt:eta={eta}{mode}", check, wi)
        assert r.status is Status.PASSED, (check, r.reason)
        if check == "reciprocity":
            # Pairs on both sides of the surface, and across it.
            assert r.details["transport"]["transmits"] and r.details["pairs"] > 90_000
        if check == "furnace":
            assert r.details["albedo_quadrature"] == pytest.approx(1.0, abs=1e-6)
            assert r.details["domain"]["kind"] == "sphere"


def test_radiance_albedo_from_the_dense_side_needs_the_eta_factor():
    """The raw radiance albedo from inside glass exceeds 1 (radiance gain); the furnace's eta-unscaled one is 1."""
    a = LambertianTransmitter({"eta": 1.5})
    wi = np.array([[0.0, 0.0, -1.0]])
    rng = np.random.default_rng(5)
    v = rng.normal(size=(200_000, 3))
    wo = v / np.linalg.norm(v, axis=1, keepdims=True)
    w = np.repeat(wi, len(wo), axis=0)
    f = a.eval(w, wo) * np.abs(wo[:, 2]) * 4 * np.pi
    assert f.mean() > 1.1
    assert (f * energy_scale(w, wo, 1.0, 1.5, False)).mean() == pytest.approx(1.0, abs=0.01)
    r = _run("LambertianTransmitter", "lt:eta=1.5", "furnace", (180.0, 0.0))
    assert r.status is Status.PASSED and r.details["albedo_quadrature"] == pytest.approx(1.0, abs=1e-6)


def test_reciprocity_scales_follow_the_transport_mode():
    wi = np.array([[0.0, 0.6, 0.8]])
    wo = np.array([[0.0, 0.0, -1.0]])
    f_rad = lambda a, b: np.where(a[:, 2] > 0, 1.0, 1.5) ** 2  # noqa: E731 - radiance: eta(wi)^2 times a symmetric part
    s1, s2 = reciprocity_scales(wi, wo, 1.0, 1.5, False)
    assert s1 * f_rad(wi, wo) == pytest.approx(s2 * f_rad(wo, wi))
    t1, t2 = reciprocity_scales(wi, wo, 1.0, 1.5, True)
    assert t1 * f_rad(wi, wo) != pytest.approx(t2 * f_rad(wo, wi))
    same = np.array([[0.6, 0.0, 0.8]])
    assert reciprocity_scales(wi, same, 1.0, 1.5, False) == (pytest.approx(1.0), pytest.approx(1.0))


def test_refraction_through_the_macro_surface_obeys_snell():
    w = np.array([[np.sin(0.5), 0.0, np.cos(0.5)], [np.sin(1.2), 0.0, -np.cos(1.2)]])
    t, ok = refract_macro(w, 1.0, 1.5)
    assert ok.tolist() == [True, False]  # 1.2 rad inside glass is beyond the critical angle (0.73 rad)
    assert np.sin(0.5) == pytest.approx(1.5 * np.hypot(t[0, 0], t[0, 1])) and t[0, 2] < 0
    assert np.allclose(t[1], w[1] * np.array([-1.0, -1.0, 1.0]))


def test_missing_eta_factor_fails_reciprocity():
    for wi in WIS:
        r = _run("NoEtaTransmitter", "lt:eta=1.5", "reciprocity", wi)
        assert r.status is Status.FAILED and "eta(wi)^2" in r.reason, r.reason
        assert _run("NoEtaTransmitter", "lt:eta=1.5", "weight", wi).status is Status.PASSED
        assert _run("NoEtaTransmitter", "lt:eta=1.5", "chi2", wi).status is Status.PASSED


def test_pdf_without_the_transmission_probability_fails_chi2():
    for wi in WIS:
        r = _run("UnweightedTransmissionPdf", "lt:eta=1.5", "chi2", wi)
        assert r.status is Status.FAILED, r.reason
        assert _run("UnweightedTransmissionPdf", "lt:eta=1.5", "weight", wi).status is Status.PASSED


def test_adjoint_declared_without_swapping_the_factor_fails_reciprocity():
    for wi in WIS:
        r = _run("AdjointDeclaredRadiance", "lt:eta=1.5", "reciprocity", wi)
        assert r.status is Status.FAILED and "(adjoint)" in r.reason, r.reason
    # The same values declared as radiance are the correct transmitter.
    assert _run("LambertianTransmitter", "lt:eta=1.5", "reciprocity", WIS[1]).status is Status.PASSED


def test_parse_wi_accepts_the_whole_sphere():
    assert parse_wi(180, 0) == (180.0, 0.0) and parse_wi(135.5, 10) == (135.5, 10.0)
    for bad in (181, -0.5, float("nan")):
        with pytest.raises(BadInputError, match=r"\[0, 180\]"):
            parse_wi(bad, 0, "--wi-theta")


def test_one_sided_conductor_below_the_horizon_is_not_applicable(tmp_path):
    out = tmp_path / "r.json"
    checks = ",".join(sorted(REGISTRY))
    res = run_cli("check", "--material", "ggx:alpha=0.3", "--wi-theta", "120", "--checks", checks,
                  "--samples", "1e4", "--json", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    results = json.loads(out.read_text())["results"]
    assert {r["check"] for r in results} == set(REGISTRY)
    for r in results:
        assert r["status"] == "not_applicable" and "one-sided BSDF, wi below the horizon" in r["reason"], r


def test_cli_transmitter_below_the_horizon(tmp_path):
    out = tmp_path / "r.json"
    res = run_cli("check", "--adapter", ADAPTER + "LambertianTransmitter", "--material", "lt:eta=1.5",
                  "--wi-theta", "135", "--checks", ",".join(SMOOTH), "--samples", "1e5", "--json", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    results = json.loads(out.read_text())["results"]
    assert len(results) == len(SMOOTH) and all(r["status"] == "passed" for r in results)
    assert all(r["wi"]["vector"][2] < 0 for r in results)


def test_cli_wi_theta_beyond_180_exits_2():
    res = run_cli("check", "--material", "ggx:alpha=0.3", "--wi-theta", "181")
    assert res.returncode == 2, res.stdout + res.stderr
    assert "--wi-theta" in res.stderr and "[0, 180]" in res.stderr and "Traceback" not in res.stderr
