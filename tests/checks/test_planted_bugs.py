"""Each planted bug is caught by the check meant for it and passed by the others where it should be."""

from __future__ import annotations

import pytest

from bsdfcheck.executor import Task, run_task
from bsdfcheck.materials import parse_material_string
from tests.planted_bugs import CATALOGUE

ALL_CHECKS = ("chi2", "pdf-integral", "weight", "reciprocity", "furnace", "stability")
ALPHA = 0.01
# Deterministic checks and the furnace do not need the chi2 sample counts to see their bugs.
OTHER_SAMPLES = 200_000


def run(adapter: str, material: str, check: str, wi=(45.0, 30.0), samples: int = 200_000, seed: int = 7, **options):
    """Run one check in-process and return its CheckResult."""
    options.setdefault("weak_furnace", False)  # the weak furnace is a model test (tests/checks/test_checks.py)
    task = Task(adapter, parse_material_string(material), material, tuple(wi), check, samples, seed, ALPHA, options)
    return run_task(task)


def _cases():
    for name, bug in CATALOGUE.items():
        for check in bug.caught_by:
            slow = [pytest.mark.slow] if bug.samples >= 5_000_000 and check in ("chi2", "pdf-integral") else []
            yield pytest.param(name, check, False, id=f"{name}-caught-by-{check}", marks=slow)
        for check in bug.passes:
            yield pytest.param(name, check, True, id=f"{name}-passes-{check}")


def test_catalogue_is_complete():
    assert len(CATALOGUE) >= 12
    for bug in CATALOGUE.values():
        assert bug.caught_by, bug.name
        assert not set(bug.caught_by) & set(bug.passes), bug.name
        assert set(bug.caught_by) | set(bug.passes) <= set(ALL_CHECKS)


@pytest.mark.parametrize(("name", "check", "should_pass"), list(_cases()))
def test_planted_bug(name, check, should_pass):
    bug = CATALOGUE[name]
    n = bug.samples if check in ("chi2", "pdf-integral") else min(bug.samples, OTHER_SAMPLES)
    r = run(f"tests/planted_bugs.py:{name}", bug.material, check, bug.wi, n)
    assert r.status != "error", r.reason
    if should_pass:
        assert r.passed, f"{name} should pass {check}: {r.reason}"
    else:
        assert not r.passed, f"{name} should fail {check}"
        assert r.reason, "a failure must say why"


@pytest.mark.parametrize("check", ALL_CHECKS)
def test_correct_planted_base_passes(check):
    # The pieces assembled without a bug pass everything: the catalogue's failures are the bugs'.
    r = run("tests/planted_bugs.py:Correct", "ggx:alpha_u=0.2,alpha_v=0.05", check)
    assert r.passed, r.reason


def test_collapse_needs_the_lobe_domain():
    # The uniform grid cannot see the collapsed lobe at alpha = 1e-4; the lobe-adapted domain can.
    common = ("tests/planted_bugs.py:CollapseTinyAlpha", "ggx:alpha=1e-4", "chi2")
    blind = run(*common, lobe_domain="never")
    seen = run(*common)
    assert blind.passed and blind.details["domain"]["kind"] == "sphere"
    assert not seen.passed and seen.details["domain"]["kind"] == "lobe"


@pytest.mark.slow
def test_pdf_too_large_by_0p3_percent_fails_at_1e7_and_the_detectable_figure_says_why():
    # 2e4 samples cannot resolve a 0.3 % mass error (and the result says so); 1e7 samples can.
    small = run("tests/planted_bugs.py:PdfTooLarge", "ggx:alpha_u=0.2,alpha_v=0.05", "pdf-integral", samples=20_000)
    big = run("tests/planted_bugs.py:PdfTooLarge", "ggx:alpha_u=0.2,alpha_v=0.05", "pdf-integral", samples=10**7)
    assert small.detectable["smallest_relative_mass_error"] > 0.003
    assert big.detectable["smallest_relative_mass_error"] < 0.003
    assert not big.passed and "valid-sample fraction" in big.reason
