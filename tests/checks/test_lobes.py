"""The issue-11 protocol end to end (tests/lobe_adapters.py): a two-lobe BSDF with the third random
number passes every check and its wrong-selection twin fails chi2; the same BSDF in two random
numbers false-fails stability; RGB values are checked per channel; a delta + smooth plastic passes
chi2 and delta and a twin lying about its delta probability fails delta; a delta-only mirror gets
``not_applicable`` for the smooth checks; ``diff`` on an external model is ``not_applicable``."""

from __future__ import annotations

import json

import pytest

from bsdfcheck.executor import Task, run_task
from tests.conftest import run_cli
from tests.lobe_adapters import SPEC

SMOOTH = ("chi2", "pdf-integral", "weight", "reciprocity", "furnace", "stability", "diff")
ALL = (*SMOOTH, "delta")
OPTIONS = {"grid": (32, 16), "stability_sweep": "material", "diff_grid": (8, 4), "max_level": 8}


def _run(cls: str, check: str, material: dict | None = None, samples: int = 20_000, seed: int = 7,
         wi: tuple[float, float] = (45.0, 30.0)):
    material = material or {"model": "twolobe", "alpha": 0.2}
    spec = ",".join(f"{k}={v}" for k, v in material.items() if k != "model")
    return run_task(Task(SPEC + cls, material, f"{material['model']}:{spec}", wi, check, samples, seed, 0.01,
                         dict(OPTIONS)))


def _cli(tmp_path, cls: str, material: str, checks: tuple[str, ...], *extra: str):
    out = tmp_path / "r.json"
    proc = run_cli("check", "--adapter", SPEC + cls, "--material", material, "--checks", ",".join(checks),
                   "--samples", "2e4", "--grid", "32x16", "--no-progress", "--json", str(out), *extra)
    data = json.loads(out.read_text()) if out.exists() else None
    return proc, data


# -------------------------------------------------------------------------------- two lobes, u (N, 3)


def test_two_lobe_adapter_passes_every_check_through_the_cli(tmp_path):
    proc, data = _cli(tmp_path, "TwoLobe", "twolobe:alpha=0.2", ALL)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    status = {r["check"]: r["status"] for r in data["results"]}
    assert status == {**dict.fromkeys(set(ALL) - {"diff", "delta"}, "passed"),
                      "diff": "not_applicable", "delta": "not_applicable"}, data["results"]
    stability = next(r for r in data["results"] if r["check"] == "stability")
    assert stability["details"]["counts"]["discontinuity"] == 0 and stability["samples"] > 100_000


@pytest.mark.parametrize("seed", [1, 2])
def test_wrong_lobe_selection_probability_fails_chi2(seed):
    good, bad = _run("TwoLobe", "chi2", seed=seed), _run("TwoLobeWrongSelection", "chi2", seed=seed)
    assert good.status == "passed", good.reason
    assert bad.status == "failed" and bad.p_value < 1e-10 and "do not follow pdf()" in bad.reason
    # the weight check cannot see it: sample() returns the (wrong) pdf() it evaluates
    assert _run("TwoLobeWrongSelection", "weight").status == "passed"


def test_two_random_numbers_false_fail_stability_three_do_not():
    old = _run("TwoLobeTwoNumbers", "stability")
    new = _run("TwoLobe", "stability")
    assert old.status == "failed" and old.details.counts["discontinuity"] > 100
    assert old.details.examples["discontinuity"]["u"][0] == 0.5  # the lobe boundary at u1 = 0.5
    assert new.status == "passed" and new.details.counts["discontinuity"] == 0, new.reason
    assert new.samples > 8 * old.samples  # the 2D grid at each of 18 lobe-selection numbers (random u once)


# ------------------------------------------------------------------------------------------------- RGB


def test_rgb_adapter_passes_per_channel_and_reports_the_channels():
    for check in ("weight", "reciprocity", "furnace", "stability"):
        r = _run("Rgb", check, {"model": "lambert", "scale": 1.0})
        assert r.status == "passed", (check, r.reason)
        assert r.details.channels == 3 and r.details.channel in (0, 1, 2)
    chi2 = _run("Rgb", "chi2", {"model": "lambert", "scale": 1.0})
    assert chi2.status == "passed" and "channels" not in chi2.to_dict()["details"]  # channel independent


def test_rgb_weight_wrong_in_one_channel_fails_and_names_it(tmp_path):
    proc, data = _cli(tmp_path, "RgbWrongGreen", "lambert:scale=1", ("weight", "chi2"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    weight = next(r for r in data["results"] if r["check"] == "weight")
    assert weight["status"] == "failed" and weight["reason"].startswith("channel 1 of 3:")
    assert weight["details"]["channels"] == 3 and weight["details"]["channel"] == 1
    assert weight["details"]["counts"]["weight_mismatch"] == weight["details"]["checked_samples"]
    assert next(r for r in data["results"] if r["check"] == "chi2")["status"] == "passed"
    scalar = _run("TwoLobe", "weight")
    assert scalar.details.channels == 1 and scalar.details.channel is None


# ----------------------------------------------------------------------------------------------- delta


def test_plastic_passes_chi2_and_delta():
    material = {"model": "plastic", "f0": 0.04}
    for wi in ((45.0, 30.0), (80.0, 0.0)):
        chi2 = _run("Plastic", "chi2", material, wi=wi)
        assert chi2.status == "passed", chi2.reason
        delta = _run("Plastic", "delta", material, wi=wi)
        assert delta.status == "passed" and delta.p_value > 0.01, delta.reason
        d = delta.details
        assert d.delta_samples > 0 and d.declared_probability == pytest.approx(d.delta_fraction, abs=5 * d.binomial_sd)
        assert d.weight_range == [1.0, 1.0] and d.weight_violations == d.wo_violations == 0
        # chi2's absorbed cell sees the delta samples as failed: its valid fraction is 1 - P
        assert chi2.details.valid_fraction == pytest.approx(1.0 - d.delta_fraction, abs=0.01)


def test_lying_delta_probability_fails_delta():
    r = _run("PlasticLying", "delta", {"model": "plastic", "f0": 0.04})
    assert r.status == "failed" and r.p_value < 1e-10 and "disagrees with delta_probability" in r.reason


def test_delta_not_applicable_without_delta_samples():
    r = _run("TwoLobe", "delta")
    assert r.status == "not_applicable" and "no delta samples" in r.reason


@pytest.mark.parametrize("cls", ["Mirror", "MirrorDeclared"])
def test_delta_only_adapter_smooth_checks_are_not_applicable(tmp_path, cls):
    proc, data = _cli(tmp_path, cls, "mirror:f0=1", ALL)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    by = {r["check"]: r for r in data["results"]}
    for check in SMOOTH:
        assert by[check]["status"] == "not_applicable", by[check]
        assert "every sampled direction is a delta component" in by[check]["reason"]
    assert by["delta"]["status"] == "passed" and by["delta"]["details"]["delta_fraction"] == 1.0
    assert data["passed"] and data["summary"]["not_applicable"] == len(SMOOTH)


# -------------------------------------------------------------------------------------- not applicable


def test_diff_on_an_external_model_is_not_applicable_and_json_is_written(tmp_path):
    proc, data = _cli(tmp_path, "TwoLobe", "twolobe:alpha=0.2", ("diff",))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (r,) = data["results"]
    assert r["status"] == "not_applicable" and "no reference model" in r["reason"] and r["passed"]
    # a reference model with a bad parameter is still bad input (exit 2)
    bad = run_cli("check", "--adapter", SPEC + "TwoLobe", "--material", "ggx:alpha=-1", "--checks", "diff",
                  "--samples", "100")
    assert bad.returncode == 2, bad.stdout + bad.stderr


def test_weak_furnace_without_a_reference_distribution_is_not_applicable():
    material = {"model": "ggx", "roughness": 0.3}  # a reference model name, its roughness under another key
    r = run_task(Task(SPEC + "TwoLobe", material, "ggx:roughness=0.3", (45.0, 30.0), "furnace", 20_000, 3, 0.01,
                      {**OPTIONS, "weak_furnace": True}))
    assert r.status == "passed", r.reason
    assert isinstance(r.details.weak_furnace, str) and r.details.weak_furnace.startswith("not applicable")
