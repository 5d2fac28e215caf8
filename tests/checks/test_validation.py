"""Inputs that say what is wrong: the plan schema, material keys, exit codes.

Plan mistakes run through the real CLI (``python -m bsdfcheck run bad.toml`` in a subprocess): exit 2,
the key named with its path and the closest match, no traceback.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from bsdfcheck import cli, errors
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.adapters.protocol import TrackedMaterial
from bsdfcheck.errors import BadInputError
from bsdfcheck.plans import CASE_KEYS, CHECK_OPTIONS, PLAN_KEYS, load_plan, plan_from_dict, schema_markdown
from bsdfcheck.reference_impl.renderer_conventions import READ_KEYS
from tests.conftest import ROOT, run_cli

GOOD = 'materials = ["ggx:alpha=0.3"]\nchecks = ["weight"]\nsamples = 200\nwi = [[45, 0]]\n'

ADAPTER = '''
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.params import parse_material


class LooksUpKeys:
    """Reads model, alpha and sampling by name, so a misspelt key stays unread."""

    def __init__(self, material):
        m = {"model": material["model"], "alpha": material.get("alpha", 0.3),
             "sampling": material.get("sampling", "ndf")}
        self.bsdf = ConductorBSDF(parse_material(m))

    def sample(self, wi, u):
        return self.bsdf.sample(wi, u)

    def pdf(self, wi, wo):
        return self.bsdf.pdf(wi, wo)

    def eval(self, wi, wo):
        return self.bsdf.eval(wi, wo)
'''


def _plan(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def _assert_bad(res, *needles: str) -> None:
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "Traceback" not in out and "internal error" not in out, out
    for n in needles:
        assert n in res.stderr, (n, res.stderr)


# --- plan files through the CLI ---------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("sample = 1000\n" + GOOD, ("`sample`", "did you mean `samples`?", "allowed: name, adapter")),
        (GOOD + "[options]\nweight_rtol_typo = 1\n", ("`options.weight_rtol_typo`", "did you mean `weight_rtol`?")),
        (GOOD.replace("samples = 200", 'samples = "abc"'), ("invalid samples = 'abc'", "an integer in [1")),
        (GOOD.replace("wi = [[45, 0]]", "wi = 3"), ("invalid wi = 3", "[theta_deg, phi_deg]")),
        (GOOD.replace('checks = ["weight"]', "checks = 5"), ("invalid checks = 5", "chi2 | delta | diff")),
        ('alpha = "x"\n' + GOOD, ("invalid alpha = 'x'", "(0, 1)")),
        ("seed = 1.5\n" + GOOD, ("invalid seed = 1.5", "an integer in 0..2**64-1")),
        (GOOD + '[[cases]]\nsamples = 10\n[[cases]]\nsamples = "abc"\n', ("invalid cases[1].samples = 'abc'",)),
        (GOOD + "[[cases]]\nsampels = 10\n", ("`cases[0].sampels`", "did you mean `samples`?")),
        (GOOD + '[options]\nweight_rtol = "a"\n', ("invalid options.weight_rtol = 'a'", "a number in (0, 10]")),
    ],
    ids=["sample", "options-typo", "samples-abc", "wi-3", "checks-5", "alpha-x", "seed-1.5", "case-samples",
         "case-key-typo", "option-type"],
)
def test_plan_mistakes_exit_2_naming_the_key(tmp_path, text, needles):
    _assert_bad(run_cli("run", str(_plan(tmp_path, text)), "--no-progress"), *needles)


@pytest.mark.parametrize(
    ("d", "name", "hint"),
    [
        ({"materials": ["ggx:alpha=0.3"], "options": {"grid": 5}}, "options.grid", None),
        ({"materials": ["ggx:alpha=0.3"], "options": {"max_level": "a"}}, "options.max_level", None),
        ({"materials": ["ggx:alpha=0.3"], "options": {"statistic": "pearsn"}}, "options.statistic", "pearson"),
        ({"materials": ["ggx:alpha=0.3"], "options": {"no_fast_path": 1}}, "options.no_fast_path", None),
        ({"materials": ["ggx:alpha=0.3"], "options": {"diff_grid": [64, 32.5]}}, "options.diff_grid", None),
        ({"materials": ["ggx:alpha=0.3"], "options": 3}, "options", None),
        ({"materials": ["ggx:alpha=0.3"], "checks": ["wieght"]}, "checks", "weight"),
        ({"materials": ["ggx:alpha=0.3"], "seed": True}, "seed", None),
        ({"materials": ["ggx:alpha=0.3"], "samples": True}, "samples", None),
        ({"materials": ["ggx:alpha=0.3"], "name": 3}, "name", None),
        ({"materials": ["ggx:alpha=0.3"], "adapter": 5}, "adapter", None),
        ({"materials": ["ggx:alpha=0.3"], "strict_material": "yes"}, "strict_material", None),
        ({"materials": ["ggx:alpha=0.3"], "wi": [[45, 0], [1, "a"]]}, "wi[1]", None),
        ({"materials": 5}, "materials", None),
        ({"materials": [{"model": 3}]}, "materials[0].model", None),
        ({"materials": [{"model": "ggx", "alpha": [1]}]}, "materials[0].alpha", None),
        ({"materials": ["ggx:alpha=0.3,alpha=0.4"]}, "materials[0]", None),
        ({"materials": ["ggx:alpha=0.3"], "cases": 3}, "cases", None),
        ({"materials": ["ggx:alpha=0.3"], "cases": [3]}, "cases[0]", None),
        ({"cases": [{"materials": ["ggx:alpha=0.3"]}, {"samples": 5}]}, "cases[1].materials", None),
        ({"materials": ["ggx:alpha=0.3"], "cases": [{"seed": 2}]}, "cases[0].seed", None),
        ({"materials": ["ggx:alpha=0.3"], "cases": [{"options": {"weight_rtl": 0.1}}]},
         "cases[0].options.weight_rtl", "weight_rtol"),
    ],
)
def test_every_wrong_type_is_bad_input_naming_the_key(d, name, hint):
    with pytest.raises(BadInputError) as err:
        plan_from_dict(d)
    assert name in err.value.parameter
    if hint:
        assert f"did you mean `{hint}`?" in str(err.value)


@pytest.mark.parametrize("path", ["plans/reference.toml", "plans/mitsuba.toml"])
def test_the_shipped_plans_validate(path):
    plan = load_plan(ROOT / path)
    assert plan.tasks() and not plan.strict_material


def test_docs_example_validates_and_cases_override_key_by_key():
    text = (ROOT / "docs/plans.md").read_text()
    example = re.search(r"```toml\n(.*?)```", text, re.S).group(1)
    plan = plan_from_dict(tomllib.loads(example))
    top, lobe, ref = plan.cases
    assert plan.strict_material and [c.adapter for c in plan.cases][2] == "reference"
    assert lobe.samples == 10_000_000 and lobe.options == {"grid": (100, 50), "weight_rtol": 1e-3,
                                                          "integration_tau": 0.05}
    assert top.options == ref.options == {"grid": (100, 50), "weight_rtol": 1e-3}


def test_docs_schema_is_the_schema():
    text = (ROOT / "docs/plans.md").read_text()
    block = text.split("<!-- schema:begin -->\n", 1)[1].split("<!-- schema:end -->", 1)[0]
    assert block == schema_markdown()
    for key in [*PLAN_KEYS, *CHECK_OPTIONS]:
        assert f"| `{key}` |" in block
    assert set(CASE_KEYS) < set(PLAN_KEYS)


def _options_read_by_the_code() -> set[str]:
    """Option names the package reads: ``options.get("x"``, ``options["x"]``, diff's ``_option(ctx, "x"``."""
    pattern = re.compile(r"""options(?:\.get\(|\[)\s*["']([A-Za-z0-9_]+)["']"""
                         r"""|_option\(\s*ctx\s*,\s*["']([A-Za-z0-9_]+)""")
    found: set[str] = set()
    for folder in ("harness", "adapters", "reports", "reference_impl"):
        for path in (ROOT / folder).rglob("*.py"):
            for m in pattern.finditer(path.read_text()):
                found.add(m.group(1) or m.group(2))
    return found


def test_every_option_a_check_reads_is_declared_and_every_declared_one_is_read():
    read = _options_read_by_the_code()
    assert {"grid", "weight_rtol", "diff_tolerance", "lobe_domain"} <= read  # the grep itself works
    assert read - set(CHECK_OPTIONS) == set(), "declare these in bsdfcheck.plans.CHECK_OPTIONS"
    assert set(CHECK_OPTIONS) - read == set(), "no check reads these declared options"


def test_options_are_normalized():
    plan = plan_from_dict({"materials": ["ggx:alpha=0.3"], "options": {"grid": "20x10", "statistic": "G",
                                                                         "diff_samples": 1e3}})
    assert plan.cases[0].options == {"grid": (20, 10), "statistic": "g", "diff_samples": 1000}


# --- material keys ------------------------------------------------------------------------
def test_reference_refuses_an_unknown_material_key_with_the_closest_match():
    res = run_cli("check", "--material", "ggx:alpha=0.3,samplng=vndf", "--checks", "weight", "--samples", "200")
    _assert_bad(res, "samplng", "did you mean `sampling`?", "alpha_u", "shadowing")
    assert "PASS" not in res.stdout


def test_reference_accepts_the_keys_the_harness_puts_into_materials():
    m = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.1, "sampling": "vndf", "fresnel": 0.9, "convention": "mitsuba",
         "shadowing": "separable", "backend": "numpy", "precision": "float64", "remaproughness": "false",
         "frame": "z-up", "eval_includes_cosine": "false", "g1": "walter", "roughness_remap": "none"}
    a = load_adapter("reference", m)
    assert a.unused_material_keys() == []
    conventions = "".join((ROOT / f).read_text() for f in ("harness/conventions.py",
                                                           "reference_impl/renderer_conventions.py"))
    read_there = set(re.findall(r"""\b(?:m|material)\.get\(\s*["']([a-z_]+)["']""", conventions))
    assert read_there and read_there <= set(m)  # every key the conventions read is accepted above
    assert set(READ_KEYS) <= set(m)  # ... and every knob
    with pytest.raises(BadInputError) as err:
        load_adapter("reference", {"model": "blinn", "exponent": 10, "alpha_u": 0.2})
    assert err.value.parameter == "alpha_u" and "exponent_u" in err.value.allowed


def test_tracked_material_records_lookups_and_wholesale_reads():
    m = TrackedMaterial({"model": "ggx", "alpha": 0.3, "samplng": "vndf", "ior": 1.5})
    assert m.get("alpha") == 0.3 and "sampling" not in m
    assert m.unread(("model",)) == ["samplng", "ior"]
    assert m.suggestion("samplng") == "sampling"  # asked for and missing
    assert m["ior"] == 1.5 and m.unread(("model",)) == ["samplng"]
    for take_all in (dict, lambda x: {**x}, lambda x: x.items(), json.dumps, lambda x: [k for k in x]):
        t = TrackedMaterial({"model": "ggx", "a": 1})
        take_all(t)
        assert t.unread() == []


def _adapter(tmp_path: Path) -> str:
    path = tmp_path / "looks_up_keys.py"
    path.write_text(ADAPTER)
    return f"{path}:LooksUpKeys"


def test_python_adapter_unread_key_warns_once_and_is_in_every_result(tmp_path):
    out = tmp_path / "r.json"
    res = run_cli("check", "--adapter", _adapter(tmp_path), "--material", "ggx:alpha=0.3,samplng=vndf",
                  "--checks", "weight,reciprocity", "--wi-theta", "30,60", "--samples", "2000", "--no-progress",
                  "--json", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    warning = "bsdfcheck: warning: material key(s) `samplng` were not read by adapter"
    assert res.stderr.count(warning) == 1 and "did you mean `sampling`?" in res.stderr
    results = json.loads(out.read_text())["results"]
    assert len(results) == 4 and all(r["unused_material_keys"] == ["samplng"] for r in results)


def test_python_adapter_reading_every_key_reports_none(tmp_path):
    out = tmp_path / "r.json"
    res = run_cli("check", "--adapter", _adapter(tmp_path), "--material", "ggx:alpha=0.3,sampling=vndf",
                  "--checks", "weight", "--samples", "2000", "--no-progress", "--json", str(out),
                  "--strict-material")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "warning" not in res.stderr
    assert json.loads(out.read_text())["results"][0]["unused_material_keys"] == []


def test_strict_material_exits_2_before_the_run(tmp_path):
    spec = _adapter(tmp_path)
    res = run_cli("check", "--adapter", spec, "--material", "ggx:alpha=0.3,samplng=vndf", "--checks", "weight",
                  "--samples", "2000", "--strict-material")
    _assert_bad(res, "samplng", "--strict-material", "did you mean `sampling`?")
    assert "PASS" not in res.stdout and "checks passed" not in res.stdout
    plan = _plan(tmp_path, f'adapter = "{spec}"\nstrict_material = true\nmaterials = ["ggx:alpha=0.3,samplng=vndf"]\n'
                           'checks = ["weight"]\nsamples = 2000\n')
    res = run_cli("run", str(plan))
    _assert_bad(res, "samplng", "did you mean `sampling`?")
    assert "PASS" not in res.stdout


def test_keys_the_harness_reads_count_as_read_for_any_adapter(tmp_path):
    a = load_adapter(_adapter(tmp_path), {"model": "ggx", "alpha": 0.3, "convention": "mitsuba", "shadowng": "x"})
    assert a.unused_material_keys() == ["shadowng"]
    assert a.unused_material_hints() == {"shadowng": "shadowing"}


# --- exit codes ---------------------------------------------------------------------------
def _exit_constants() -> dict[str, int]:
    return {k: v for k, v in vars(errors).items() if k.startswith("EXIT_") and isinstance(v, int)}


def test_every_exit_code_is_documented():
    codes = _exit_constants()
    assert {0, 1, 2, 3, 4, 130} <= set(codes.values())
    assert set(errors.EXIT_CODES) == set(codes.values())
    epilog = cli.build_parser().epilog
    docs = (ROOT / "docs/exit-codes.md").read_text()
    readme = (ROOT / "README.md").read_text()
    for name, code in codes.items():
        assert re.search(rf"^\s+{code}\s+\S", epilog, re.M), (name, epilog)
        assert re.search(rf"^\| {code} \| `{name}` \|", docs, re.M), name
        assert re.search(rf"^\| {code} \| \S", readme, re.M), name


def test_an_internal_error_exits_4_and_says_how_to_see_the_traceback(monkeypatch, capsys):
    def broken(_args):
        raise ZeroDivisionError("planted")

    monkeypatch.delenv("BSDFCHECK_DEBUG", raising=False)
    monkeypatch.setattr(cli, "_cmd_list_checks", broken)
    assert cli.main(["list-checks"]) == errors.EXIT_INTERNAL == 4
    err = capsys.readouterr().err
    assert "internal error" in err and "BSDFCHECK_DEBUG=1" in err and "planted" in err
