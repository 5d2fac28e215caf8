"""Float32 adapters do not false-fail weight, reciprocity, diff, stability, furnace; real bugs still fail."""

from __future__ import annotations

import math

import pytest

from bsdfcheck.checks.stability import JUMP_ABS
from bsdfcheck.checks.tolerance import FLOAT32_EPS, FLOAT32_TINY, abs_floor, floored_relative_error, measured_precision
from bsdfcheck.executor import Task, run_task
from bsdfcheck.materials import parse_material_string

F32 = "tests/float32_adapters.py:"
BASE = "ggx:alpha_u=0.2,alpha_v=0.05"


def run(adapter: str, material: str, check: str, wi=(45.0, 30.0), samples: int = 100_000, seed: int = 7, **options):
    options.setdefault("weak_furnace", False)
    task = Task(adapter, parse_material_string(material), material, tuple(wi), check, samples, seed, 0.01, options)
    r = run_task(task)
    assert r.status != "error", r.reason
    return r


def test_floor_helpers():
    assert abs_floor(1e3) == pytest.approx(1e3 * FLOAT32_EPS)
    assert abs_floor(0.0) == FLOAT32_TINY
    e = floored_relative_error([9e-42, 1.0, 1.02, float("nan")], [0.0, 1.0, 1.0, 1.0], atol=1e-7)
    assert e[0] == 0.0 and e[1] == 0.0 and e[2] == pytest.approx(0.02 - 1e-7) and math.isinf(e[3])
    assert measured_precision([0.1, 0.25]) == "float64"
    assert measured_precision([float.fromhex("0x1.99999ap-4"), 0.25]) == "float32"


# --- reciprocity -----------------------------------------------------------------------------


def test_float32_reference_is_reciprocal_and_the_floor_is_reported():
    # Beckmann alpha 0.05: values fall to float32 denormals far from the lobe (7e-45 against 4e-45).
    r = run(F32 + "Float32Reference", "beckmann:alpha=0.05", "reciprocity", samples=200_000)
    d = r.details
    assert r.passed, r.reason
    assert d["max_relative_error_unfloored"] > 0.1  # the plain relative error (the old test) fails it
    assert d["floored_pairs"] > 0
    assert d["floor_rel"] == FLOAT32_EPS
    assert d["abs_floor"] == pytest.approx(max(FLOAT32_EPS * d["peak_value"], FLOAT32_TINY))
    assert d["peak_value"] > 1.0 and d["abs_floor_range"][0] >= FLOAT32_TINY
    assert d["max_relative_error"] < 1e-6  # normal values agree to float32 precision


@pytest.mark.parametrize("bug", ["AsymmetricFactor", "OneSidedLambda"])
def test_real_reciprocity_bugs_still_fail(bug):
    r = run(F32 + bug, "beckmann:alpha=0.05", "reciprocity", samples=200_000)
    assert not r.passed
    assert "f(wi,wo) != f(wo,wi)" in r.reason
    assert r.details["violator_share"] > 0.05


# --- weight ----------------------------------------------------------------------------------


def test_float32_weight_allows_for_the_rounding_of_wo():
    # pdf() at the float32-rounded wo moved by up to 2 % at grazing incidence and tiny alpha:
    # 12.7 % of samples violated before the conditioning slack.
    r = run(F32 + "Float32Reference", "ggx:alpha=1e-4", "weight", wi=(80.0, 30.0), samples=50_000)
    d = r.details
    assert r.passed, r.reason
    assert d["precision"] == "float32" and d["precision_source"].startswith("measured")
    assert d["floored_samples"] > 0 and d["max_precision_slack_pdf"] > 1e-3
    assert d["abs_floor"] == pytest.approx(max(FLOAT32_EPS * d["peak_value"], FLOAT32_TINY))
    assert d["abs_floor_pdf"] == pytest.approx(max(FLOAT32_EPS * d["peak_pdf"], FLOAT32_TINY))


def test_float32_weight_still_catches_a_pdf_mismatch():
    r = run(F32 + "MismatchedPdf32", BASE, "weight", samples=50_000)
    assert not r.passed and r.details["counts"]["pdf_mismatch"] > 0.9 * r.details["checked_samples"]


# --- diff ------------------------------------------------------------------------------------


def test_float32_diff_measures_precision_and_reports_the_floor():
    r = run(F32 + "Float32Reference", "beckmann:alpha=0.05", "diff", samples=50_000)
    d = r.details
    assert r.passed, r.reason
    assert d["input_precision"] == "float32" and d["input_precision_source"].startswith("measured")
    for q in ("pdf", "eval"):
        assert d["abs_floor"][q] == pytest.approx(max(FLOAT32_EPS * d["peak_value"][q], FLOAT32_TINY))


# --- stability -------------------------------------------------------------------------------


def test_pbrt_float32_sampling_passes_stability_with_precision_noise_reported():
    r = run(F32 + "PbrtTrowbridgeReitz32", BASE, "stability", stability_sweep="material")
    d = r.details
    assert r.passed, r.reason
    assert d["precision"] == "float32" and d["precision_source"] == "declared (precision)"
    assert d["jump_threshold_abs"] == pytest.approx(4.0 * math.sqrt(FLOAT32_EPS))
    assert 0.0 < d["precision_noise"] < 1e-4


def test_pbrt_float32_jitter_fails_when_declared_float64():
    # The same float32 code declared float64: its 2-4e-4 jitter near u1 -> 1 is above 1e-4.
    r = run(F32 + "PbrtDeclaredFloat64", BASE, "stability", stability_sweep="material")
    assert not r.passed and r.details["counts"]["discontinuity"] > 0
    assert r.details["jump_threshold_abs"] == JUMP_ABS
    steps = r.details["examples"]["discontinuity"]["steps"]
    assert 1e-4 < max(steps) < 1e-3


@pytest.mark.parametrize("bug", ["PbrtJumpAtHalf", "QuarterPointFlip32"])
def test_real_discontinuities_still_fail_in_float32(bug):
    r = run(F32 + bug, BASE, "stability", stability_sweep="material")
    assert not r.passed
    assert r.details["counts"]["discontinuity"] > 0
    assert r.details["precision"] == "float32"
    assert "continuity along u" in r.reason


def test_nan_d_below_5e_12_is_found_by_the_extreme_probes():
    r = run(F32 + "NaNDBelow5e12", BASE, "stability", stability_sweep="material")
    assert not r.passed
    assert r.details["counts"]["nan_inf_eval"] > 0
    ex = r.details["examples"]["nan_inf_eval"]
    assert ex["wi"][2] < 1e-6 or ex["wo"][2] < 1e-6  # beyond the old probes (stopping at 1e-6)
    assert "cos theta" in r.reason and ex["probe"] in r.reason


def test_float32_reference_passes_stability_over_the_full_sweep():
    r = run(F32 + "Float32Reference", BASE, "stability")
    assert r.passed, r.reason
    assert r.details["precision"] == "float32"
    assert 0.0 in r.details["extreme_cos_theta_i"] and 2.2250738585072014e-308 in r.details["grazing_cos_theta_o"]


def test_reference_passes_the_extreme_probes():
    # Down to cos theta = 2.2e-308 and 0: the reference's Beckmann D (0/0 where hz^4 underflows)
    # and Blinn pdf (hz^B overflowing for B < 0) were NaN / Inf there before.
    for material in ("beckmann:alpha_u=0.2,alpha_v=0.05", "blinn:exponent=-1.9"):
        r = run("reference", material, "stability", stability_sweep="material")
        assert r.passed, r.reason


# --- furnace ---------------------------------------------------------------------------------


@pytest.mark.parametrize("material", [BASE, "beckmann:alpha=0.05"])
def test_float32_reference_passes_the_furnace(material):
    r = run(F32 + "Float32Reference", material, "furnace", samples=200_000)
    assert r.passed, r.reason
