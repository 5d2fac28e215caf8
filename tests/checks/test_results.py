"""Results: the Status enum, ``passed`` derived from it, typed details that write exactly the JSON
keys the checks wrote before they were typed, and old JSON that still loads."""

from __future__ import annotations

import json

import pytest

from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.executor import Task, run_task
from bsdfcheck.materials import parse_material_string
from bsdfcheck.results import (
    DETAIL_TYPES,
    CheckResult,
    Chi2Details,
    DeltaDetails,
    Details,
    DiffDetails,
    FurnaceDetails,
    GenericDetails,
    IncidentDirection,
    PdfIntegralDetails,
    ReciprocityDetails,
    RunResult,
    StabilityDetails,
    Status,
    WeightDetails,
    details_from_dict,
)
from tests.lobe_adapters import SPEC

# The ``details`` keys each check wrote into the JSON before the details were typed, in order: a
# contract (JSON field names do not change), so the typed classes must write exactly these.
JSON_KEYS = {
    "chi2": ["statistic_name", "domain", "pdf_integral", "pdf_integral_error", "valid_fraction",
             "integration_error_bound", "integration_converged", "integration_evaluations", "integration_tau",
             "observed_effect_size", "pooled_groups", "time_sampling_s", "time_integration_s", "fast_path",
             "histogram_backend",
             "integration_bound", "integration_noise_bound", "integration_noise_error", "integration_stop_reason",
             "integration_max_level", "p_value_range", "integration_cross_check"],
    "pdf-integral": ["pdf_integral", "pdf_integral_error", "valid_samples", "valid_fraction", "binomial_sd", "domain",
                     "integration_converged", "integration_evaluations", "integration_tau", "time_integration_s",
                     "fast_path",
                     "integration_bound", "integration_noise_bound", "integration_noise_error",
                     "integration_stop_reason", "integration_max_level", "binomial_p_at_integral",
                     "integration_cross_check"],
    "weight": ["checked_samples", "violators", "violator_share", "max_violation_share", "counts",
               "max_relative_error_pdf", "max_relative_error_weight", "worst_sample",
               # added by the float32-aware tolerances (extensions, not renames)
               "floor_rel", "peak_pdf", "peak_value", "abs_floor_pdf", "abs_floor", "precision", "precision_source",
               "condition_step", "max_precision_slack_pdf", "floored_samples",
               "channels", "channel"],
    "reciprocity": ["pairs", "violators", "violator_share", "non_finite_pairs", "max_relative_error", "worst_pair",
                    "floor_rel", "peak_value", "abs_floor", "peak_value_max", "abs_floor_range", "floored_pairs",
                    "max_relative_error_unfloored",
                    # added by the float32 rounding slack (extensions, not renames)
                    "precision", "precision_source", "condition_step", "slack_pairs", "max_precision_slack",
                    "channels", "channel"],
    "furnace": ["albedo_mc", "albedo_mc_se", "albedo_upper_confidence", "energy_bound", "albedo_quadrature",
                "albedo_quadrature_error", "domain", "weak_furnace", "channels", "channel"],
    "stability": ["counts", "examples", "rejected_materials", "sweep", "float32_map", "float32_map_summary",
                  "precision", "precision_source", "jump_ratio", "jump_threshold_abs", "noise_ratio", "precision_noise",
                  "float32_overflow", "float32_overflow_example", "extreme_cos_theta_i", "grazing_cos_theta_o",
                  "channels", "channel"],
    "diff": ["tolerance", "floor", "input_precision", "input_precision_source", "applied", "pairs", "grid_pairs",
             "sampled_pairs", "max_relative_error", "grid", "sampled", "worst_pair",
             "floor_rel", "peak_value", "abs_floor", "floored_pairs", "condition_step", "slack_pairs", "channels",
             "channel"],
    "delta": ["delta_samples", "delta_fraction", "declared_probability", "binomial_sd", "weight_violations",
              "wo_violations", "weight_range", "unit_tolerance", "examples"],
}
CLASSES = {"chi2": Chi2Details, "pdf-integral": PdfIntegralDetails, "weight": WeightDetails,
           "reciprocity": ReciprocityDetails, "furnace": FurnaceDetails, "stability": StabilityDetails,
           "diff": DiffDetails, "delta": DeltaDetails}
MATERIAL = "ggx:alpha_u=0.3,alpha_v=0.15"


def _result(status, check="weight", **kw) -> CheckResult:
    return CheckResult(check=check, material={"model": "ggx"}, wi={"theta_deg": 30.0, "phi_deg": 0.0},
                       status=status, p_value=None, statistic=None, dof=None, samples=10, alpha=0.01,
                       runtime_s=0.0, **kw)


@pytest.fixture(scope="module")
def check_results() -> dict[str, CheckResult]:
    """One result of every registered check, on a small budget."""
    options = {"grid": (20, 10), "stability_sweep": "material", "float32_map": False, "diff_grid": (8, 4),
               "max_level": 6}
    out = {}
    for check in REGISTRY:
        # the delta check needs delta samples: a plastic (specular delta + Lambertian) of tests/lobe_adapters.py
        spec = SPEC + "Plastic" if check == "delta" else "reference"
        task = Task(spec, parse_material_string(MATERIAL), MATERIAL, (40.0, 20.0), check, 20_000, 5, 0.01,
                    dict(options))
        out[check] = run_task(task)
    return out


# ---------------------------------------------------------------------------------------------- Status


def test_status_values_and_string_compatibility():
    assert [s.value for s in Status] == ["passed", "failed", "error", "inconclusive", "not_applicable"]
    assert Status.ERROR == "error" and f"{Status.FAILED}" == "failed" and json.dumps(Status.PASSED) == '"passed"'


def test_status_semantics():
    failing = {s for s in Status if s.is_failure}
    assert failing == {Status.FAILED, Status.ERROR}
    assert {s for s in Status if s.counts_as_pass} == {Status.PASSED, Status.INCONCLUSIVE, Status.NOT_APPLICABLE}
    assert {s for s in Status if s.is_error} == {Status.ERROR}
    assert {s for s in Status if s.fails_gate()} == failing
    assert {s for s in Status if s.fails_gate(inconclusive_fails=True)} == failing | {Status.INCONCLUSIVE}
    assert not Status.NOT_APPLICABLE.fails_gate(inconclusive_fails=True)
    assert [s.summary_key for s in Status] == ["passed", "failed", "errors", "inconclusive", "not_applicable"]


def test_status_parse():
    assert Status.parse("failed") is Status.FAILED
    assert Status.parse("inconclusive", passed=False) is Status.INCONCLUSIVE  # the status wins
    assert Status.parse(None, passed=True) is Status.PASSED  # JSON from before statuses
    assert Status.parse("", passed=False) is Status.FAILED
    assert Status.parse(True) is Status.PASSED and Status.from_passed(False) is Status.FAILED
    with pytest.raises(ValueError, match="allowed: passed, failed"):
        Status.parse("skipped")
    with pytest.raises(ValueError, match="status"):
        Status.parse(None)


# ------------------------------------------------------------------------------------ passed from status


@pytest.mark.parametrize("status", list(Status))
def test_passed_is_derived_from_status(status):
    r = _result(status)
    assert r.passed is status.counts_as_pass
    d = r.to_dict()
    assert d["status"] == status.value and d["passed"] is status.counts_as_pass
    assert list(d)[:4] == ["check", "material", "wi", "passed"] and list(d)[-1] == "key"
    back = CheckResult.from_dict(json.loads(json.dumps(d)))
    assert back.status is status and back.passed is r.passed


def test_status_given_as_string_or_bool_is_coerced():
    assert _result("error").status is Status.ERROR
    assert _result(False).status is Status.FAILED


def test_context_result_accepts_status_and_legacy_passed():
    ctx = CheckContext(adapter=None, adapter_spec="reference", material={"model": "ggx"}, material_spec="ggx",
                       wi=IncidentDirection(10.0, 0.0), samples=5, seed=1, alpha=0.05)
    common = dict(p_value=None, statistic=None, dof=None, runtime_s=0.0)
    assert ctx.result("weight", status=Status.NOT_APPLICABLE, **common).status is Status.NOT_APPLICABLE
    legacy = ctx.result("weight", passed=False, **common)
    assert legacy.status is Status.FAILED and not legacy.passed


# ----------------------------------------------------------------------------------------- typed details


def test_every_registered_check_has_a_typed_details_class():
    assert set(DETAIL_TYPES) == set(REGISTRY) == set(JSON_KEYS)
    for check, cls in CLASSES.items():
        assert DETAIL_TYPES[check] is cls and cls.check == check
        assert list(cls.field_names()) == JSON_KEYS[check]
        for name in cls.field_names():  # every field documented (numpy style, in the class docstring)
            assert name in (cls.__doc__ or ""), (cls.__name__, name)


def test_checks_build_their_typed_details(check_results):
    for check, r in check_results.items():
        assert r.status is not Status.ERROR, r.reason
        assert type(r.details) is CLASSES[check], check
        assert not r.details.extra, (check, r.details.extra)  # every key a check writes is a named field
        assert list(r.to_dict()["details"]) == JSON_KEYS[check]


def test_details_round_trip_through_json(check_results):
    for check, r in check_results.items():
        d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
        back = CheckResult.from_dict(d)
        assert type(back.details) is CLASSES[check]
        assert back.to_dict() == d, check
        assert back.details.to_dict() == d["details"]
        parsed = CLASSES[check].from_dict(d["details"])
        assert parsed.to_dict() == d["details"] and parsed == back.details


def test_attribute_and_mapping_access_agree(check_results):
    r = check_results["pdf-integral"].details
    assert isinstance(r, PdfIntegralDetails)
    assert r.valid_samples == r["valid_samples"] == r.get("valid_samples") > 0
    assert r.domain["kind"] in ("sphere", "lobe") and "fast_path" in r and "nope" not in r
    assert r.get("nope", 7) == 7 and len(r) == len(JSON_KEYS["pdf-integral"])
    with pytest.raises(KeyError):
        r["nope"]
    w = check_results["weight"].details
    assert isinstance(w, WeightDetails) and w.checked_samples > 0 and set(w.counts) == {
        "pdf_mismatch", "weight_mismatch", "non_finite"}
    f = check_results["furnace"].details
    assert isinstance(f, FurnaceDetails) and f.albedo_mc <= f.energy_bound and isinstance(f.weak_furnace, dict)


def test_annotations_go_to_extra_and_survive_a_round_trip(check_results):
    r = CheckResult.from_dict(check_results["chi2"].to_dict())
    r.details["baseline"] = {"status": "new_failure", "source": "run #1"}
    r.details["retest"] = {"outcome": "failed_again"}
    r.details["budget"] = {"samples": 3}
    assert r.details.extra == {"baseline": {"status": "new_failure", "source": "run #1"},
                               "retest": {"outcome": "failed_again"}, "budget": {"samples": 3}}
    assert r.details.get("baseline")["status"] == "new_failure" and "retest" in r.details
    d = json.loads(json.dumps(r.to_dict()))
    assert list(d["details"]) == JSON_KEYS["chi2"] + ["baseline", "retest", "budget"]
    back = CheckResult.from_dict(d)
    assert back.details.extra == r.details.extra and back.to_dict() == d
    # setting a named key sets the field, not extra
    back.details["pooled_groups"] = 3
    assert isinstance(back.details, Chi2Details) and back.details.pooled_groups == 3
    assert "pooled_groups" not in back.details.extra


def test_partial_details_do_not_gain_keys_and_infinities_come_back():
    d = {"pdf_integral": 0.5, "pdf_integral_error": "inf", "legacy_key": [1, 2]}
    p = PdfIntegralDetails.from_dict(d)
    assert p.pdf_integral_error == float("inf") and p.extra == {"legacy_key": [1, 2]}
    assert p.to_dict() == d and list(p) == ["pdf_integral", "pdf_integral_error", "legacy_key"]
    assert p != PdfIntegralDetails(pdf_integral=0.5, pdf_integral_error=float("inf"), extra={"legacy_key": [1, 2]})
    p["valid_samples"] = 4
    assert p.to_dict()["valid_samples"] == 4


def test_unknown_checks_get_generic_details():
    d = {"runs": 200, "ks_statistic": 0.061}
    g = details_from_dict("calibrate", d)
    assert type(g) is GenericDetails and g.extra == d and g.to_dict() == d and dict(g) == d
    r = _result("passed", check="calibrate", details=d)
    assert isinstance(r.details, GenericDetails) and r.to_dict()["details"] == d
    assert isinstance(_result("passed").details, Details) and _result("passed").to_dict()["details"] == {}


# -------------------------------------------------------------------------------------------- old JSON


def test_old_format_json_still_loads():
    old = {
        "schema_version": 1, "passed": False, "alpha": 0.01, "n_tests": 2,
        "summary": {"total": 2, "passed": 1, "failed": 1, "errors": 0},
        "results": [
            {"check": "weight", "material": {"model": "ggx"}, "wi": {"theta_deg": 0, "phi_deg": 0}, "passed": True,
             "p_value": None, "statistic": 0.0, "dof": None, "samples": 5, "alpha": 0.01, "runtime_s": 0.1,
             "details": {"checked_samples": 5, "violators": 0, "retest": {"outcome": "passed_on_retest"}},
             "key": "ignored"},
            {"check": "chi2", "material": {"model": "ggx"}, "wi": {"theta_deg": 0, "phi_deg": 0}, "passed": False,
             "status": "", "p_value": 1e-9, "statistic": 99.0, "dof": 10, "samples": 5, "alpha": 0.01,
             "runtime_s": 0.1},
        ],
    }
    run = RunResult.from_dict(old)
    a, b = run.results
    assert a.status is Status.PASSED and b.status is Status.FAILED and not run.passed
    assert isinstance(a.details, WeightDetails) and a.details.violators == 0
    assert a.details.to_dict() == old["results"][0]["details"]  # nothing invented, nothing lost
    assert isinstance(b.details, Chi2Details) and b.details.to_dict() == {}
    assert run.to_dict()["summary"] == {"total": 2, "passed": 1, "failed": 1, "errors": 0, "inconclusive": 0,
                                        "not_applicable": 0}


# ------------------------------------------------------------------------------------------- summary


def test_summary_counts_and_run_verdict(tmp_path):
    statuses = [Status.PASSED, Status.PASSED, Status.FAILED, Status.ERROR, Status.INCONCLUSIVE,
                Status.NOT_APPLICABLE, Status.NOT_APPLICABLE]
    run = RunResult(results=[_result(s) for s in statuses], alpha=0.01, n_tests=3)
    s = run.to_dict()["summary"]
    assert s == {"total": 7, "passed": 2, "failed": 1, "errors": 1, "inconclusive": 1, "not_applicable": 2}
    assert sum(v for k, v in s.items() if k != "total") == s["total"]
    assert not run.passed and run.has_error and run.to_dict()["passed"] is False
    soft = RunResult(results=[_result(s) for s in (Status.PASSED, Status.INCONCLUSIVE, Status.NOT_APPLICABLE)],
                     alpha=0.01, n_tests=1)
    assert soft.passed and not soft.has_error  # neither inconclusive nor not_applicable fails by default
    failed = RunResult(results=[_result(Status.PASSED), _result(Status.FAILED)], alpha=0.01, n_tests=1)
    assert not failed.passed and not failed.has_error
    path = tmp_path / "run.json"
    run.write_json(path)
    again = RunResult.read_json(path)
    assert [r.status for r in again.results] == statuses and again.to_dict() == run.to_dict()
