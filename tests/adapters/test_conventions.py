"""Renderer conventions: the presets, the knobs, the adapter wrapper and the reference they shape.

The renderer-style adapters are in tests/adapters/renderer_style_adapters.py (Python) and below
(a y-up C library built on the example GGX, through ``lib:``).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.adapters.convention_wrapper import ConventionAdapter, swap_yz
from bsdfcheck.adapters.examples.build import CFLAGS, HERE, compiler
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.conventions import reference_for
from bsdfcheck.errors import BadInputError
from bsdfcheck.lobe_domain import declared_alphas
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.distributions import Blinn, WalterBlinn
from bsdfcheck.reference_impl.geometry import spherical
from bsdfcheck.reference_impl.params import HARNESS_KEYS
from bsdfcheck.reference_impl.renderer_conventions import KNOBS, PRESETS, READ_KEYS, resolve_convention
from bsdfcheck.slope_domain import lobe_axes

SORT = "tests.adapters.renderer_style_adapters:SortStyle"
PBRT = "tests.adapters.renderer_style_adapters:PbrtStyle"
SORT_BLINN = "blinn:roughness_u=0.5,roughness_v=0.7"  # e = 2/r^4 - 2: 30 and 6.33
ALL = "chi2,weight,pdf-integral,diff"


def _run(cli, tmp_path, adapter, material, checks=ALL, theta="30,70", samples="1e5"):
    out = tmp_path / "r.json"
    proc = cli("check", "--adapter", adapter, "--material", material, "--wi-theta", theta, "--samples", samples,
               "--seed", "3", "--checks", checks, "--no-progress", "--json", str(out))
    data = json.loads(out.read_text()) if out.exists() else None
    return proc, data


def _by_check(data) -> dict[str, list[dict]]:
    by: dict[str, list[dict]] = {}
    for r in data["results"]:
        by.setdefault(r["check"], []).append(r)
    return by


# --- the SORT-style Python adapter --------------------------------------------------------
def test_sort_style_adapter_passes_every_check_with_convention_sort(cli, tmp_path):
    proc, data = _run(cli, tmp_path, SORT, SORT_BLINN + ",convention=sort")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    by = _by_check(data)
    assert set(by) == set(ALL.split(",")) and all(len(v) == 2 for v in by.values())
    applied = by["diff"][0]["details"]["applied"]
    assert applied["convention"] == "sort" and applied["frame"] == "y-up" and applied["eval_includes_cosine"]
    assert applied["exponent_u"] == pytest.approx(2 / 0.5**4 - 2) and applied["exponent_v"] == pytest.approx(
        2 / 0.7**4 - 2)
    assert applied["g1"] == "walter" and applied["shadowing"] == "separable"
    assert all(r["statistic"] < 1e-12 for r in by["diff"])  # the same model, after the conversions


def test_sort_style_adapter_fails_without_the_convention(cli, tmp_path):
    # The same lobe given as bsdfcheck's Blinn exponents, but the adapter's frame and cosine not declared.
    # (chi2 compares the sampler with the adapter's own pdf, which a change of frame leaves consistent.)
    proc, data = _run(cli, tmp_path, SORT, SORT_BLINN + ",exponent_u=30,exponent_v=" + repr(2 / 0.7**4 - 2),
                      checks="weight,diff", theta="30")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    by = _by_check(data)
    assert not by["weight"][0]["passed"] and not by["diff"][0]["passed"]


@pytest.mark.parametrize("override, quantity", [("eval_includes_cosine=false", "eval"), ("g1=exact", "eval"),
                                                ("shadowing=correlated", "eval"), ("roughness_remap=sqrt", None)])
def test_a_knob_given_alone_beats_the_preset(cli, tmp_path, override, quantity):
    proc, data = _run(cli, tmp_path, SORT, f"{SORT_BLINN},convention=sort,{override}", checks="diff", theta="60")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    r = data["results"][0]
    key = override.split("=")[0]
    assert r["details"]["applied"]["overridden"] == [key]
    assert str(r["details"]["applied"][key]).lower() == override.split("=")[1]
    assert r["statistic"] > 1e-3 and quantity in (None, r["details"]["worst_pair"]["quantity"])


@pytest.mark.parametrize("knobs, checks, passed", [("frame=y-up,eval_includes_cosine=true", "weight,diff", True),
                                                   ("frame=y-up", "weight", False),
                                                   ("eval_includes_cosine=true", "diff", False)])
def test_each_adapter_side_knob_is_needed(cli, tmp_path, knobs, checks, passed):
    # the cosine alone leaves weight == eval |cos| / pdf consistent in the adapter's frame; diff sees the frame
    # no preset: the model-side knobs given alone too
    model = "exponent_u=30,exponent_v=" + repr(2 / 0.7**4 - 2) + ",shadowing=separable,g1=walter"
    proc, data = _run(cli, tmp_path, SORT, f"{SORT_BLINN},{model},{knobs}", checks=checks, theta="45")
    assert proc.returncode == (0 if passed else 1), proc.stdout + proc.stderr
    assert all(r["passed"] is passed for r in data["results"])


# --- pbrt ---------------------------------------------------------------------------------
def test_pbrt_style_adapter_with_roughness_keys_passes_diff(cli, tmp_path):
    proc, data = _run(cli, tmp_path, PBRT, "ggx:roughness=0.04,vroughness=0.09,convention=pbrt", checks="diff",
                      theta="0,60,85")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    applied = data["results"][0]["details"]["applied"]
    assert (applied["alpha_u"], applied["alpha_v"]) == pytest.approx((0.2, 0.3))
    assert applied["roughness_keys"] == {"roughness": 0.04, "vroughness": 0.09}
    assert data["results"][0]["unused_material_keys"] == []


def test_remaproughness_false_changes_alpha(cli, tmp_path):
    material = "ggx:roughness=0.04,vroughness=0.09,convention=pbrt,remaproughness=false"
    proc, data = _run(cli, tmp_path, PBRT, material, checks="diff", theta="45")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    applied = data["results"][0]["details"]["applied"]
    assert (applied["alpha_u"], applied["alpha_v"]) == pytest.approx((0.04, 0.09))
    assert applied["roughness_remap"] == "none"
    # an explicit roughness_remap beats remaproughness: the adapter still maps alpha = r, so diff fails
    proc, data = _run(cli, tmp_path, PBRT, material + ",roughness_remap=sqrt", checks="diff", theta="45")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert data["results"][0]["details"]["applied"]["alpha_u"] == pytest.approx(0.2)


def test_pbrt_alpha_keys_are_still_remapped():
    _, applied = reference_for({"model": "ggx", "alpha_u": 0.04, "alpha_v": 0.09, "convention": "pbrt"})
    assert (applied["alpha_u"], applied["alpha_v"]) == pytest.approx((0.2, 0.3))
    _, applied = reference_for({"model": "ggx", "alpha": 0.04, "convention": "pbrt", "remaproughness": "false"})
    assert applied["alpha_u"] == pytest.approx(0.04)


# --- bad values ---------------------------------------------------------------------------
@pytest.mark.parametrize("key", sorted(KNOBS) + ["convention"])
def test_a_bad_knob_value_names_the_key_and_the_allowed_values(key):
    with pytest.raises(BadInputError) as err:
        load_adapter("reference", {"model": "ggx", "alpha": 0.3, key: "sideways"})
    assert err.value.parameter == key
    allowed = KNOBS.get(key, tuple(PRESETS))
    assert all(v in err.value.allowed for v in allowed if key != "eval_includes_cosine")
    assert key != "eval_includes_cosine" or err.value.allowed == "true | false"


def test_bad_values_exit_2(cli, tmp_path):
    proc, data = _run(cli, tmp_path, SORT, SORT_BLINN + ",convention=sort,frame=x-up", checks="chi2", theta="30")
    assert proc.returncode == 2 and "frame" in proc.stderr and "z-up | y-up" in proc.stderr, proc.stderr
    assert data is None
    for bad in (-0.1, "nan", True):
        with pytest.raises(BadInputError) as err:
            reference_for({"model": "ggx", "roughness": bad, "convention": "pbrt"})
        assert err.value.parameter == "roughness" and "> 0" in err.value.allowed
    with pytest.raises(BadInputError, match="not both"):
        reference_for({"model": "ggx", "roughness": 0.1, "alpha": 0.3, "convention": "pbrt"})
    with pytest.raises(BadInputError) as err:
        reference_for({"model": "ggx", "vroughness": 0.1, "convention": "pbrt"})
    assert err.value.parameter == "uroughness" and "roughness" in err.value.allowed


# --- the model side -----------------------------------------------------------------------
def test_presets_resolve_to_their_documented_knobs():
    assert resolve_convention({}).adapter_side is False
    sort = resolve_convention({"convention": "SORT"})
    assert (sort.frame, sort.eval_includes_cosine, sort.shadowing, sort.g1, sort.roughness_remap) == (
        "y-up", True, "separable", "walter", "square")
    pbrt = resolve_convention({"convention": "pbrt"})
    assert (pbrt.shadowing, pbrt.g1, pbrt.roughness_remap, pbrt.adapter_side) == ("correlated", "exact", "sqrt", False)
    mitsuba = resolve_convention({"convention": "mitsuba", "shadowing": "correlated"})
    assert (mitsuba.shadowing, mitsuba.g1, mitsuba.overridden) == ("correlated", "walter", ("shadowing",))
    # every knob but shadowing (an adapter key too) counts as read by every adapter
    assert set(READ_KEYS) - {"shadowing"} <= set(HARNESS_KEYS)


def test_walter_blinn_g1_is_walters_phong_form():
    # Walter et al. 2007: the Phong G1 is the Beckmann rational form with a = sqrt(0.5 e + 1) / tan(theta).
    e = 30.0
    t = np.linspace(0.05, 1.55, 300)
    w = spherical(np.cos(t), np.full_like(t, 0.7))
    h = np.tile([0.0, 0.0, 1.0], (len(t), 1))
    a = np.sqrt(0.5 * e + 1.0) / np.tan(t)
    expected = np.where(a < 1.6, (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a), 1.0)
    np.testing.assert_allclose(WalterBlinn(e, e).G1(w, h), expected, rtol=1e-12)
    rel = np.abs(WalterBlinn(e, e).G1(w, h) / Blinn(e, e).G1(w, h) - 1.0)
    assert 1e-4 < rel.max() < 3.5e-3  # a real approximation of the exact Smith G1


def test_sort_reference_is_the_sort_formulas():
    ref, applied = reference_for({"model": "beckmann", "roughness": 0.5, "convention": "sort"})
    assert type(ref.dist).__name__ == "WalterBeckmann" and applied["alpha_u"] == pytest.approx(0.25)
    ref, _ = reference_for({"model": "ggx", "roughness_u": 0.5, "roughness_v": 0.3, "convention": "sort"})
    assert (ref.dist.ax, ref.dist.ay) == pytest.approx((0.25, 0.09)) and ref.shadowing == "separable"


def test_lobe_size_of_the_chi2_domain_uses_the_remapped_alpha():
    assert lobe_axes({"model": "ggx", "roughness": 0.04, "convention": "pbrt"})[:2] == pytest.approx((0.2, 0.2))
    assert declared_alphas({"model": "ggx", "alpha": 0.04, "convention": "pbrt"}) == pytest.approx((0.2, 0.2))
    assert declared_alphas({"model": "blinn", "roughness_u": 0.5, "roughness_v": 0.3, "convention": "sort"}) == (
        pytest.approx((0.25, 0.09)))
    assert declared_alphas({"model": "ggx", "alpha": 0.04}) == pytest.approx((0.04, 0.04))


# --- the wrapper --------------------------------------------------------------------------
class _Declaring:
    """An adapter that declares the optional protocol attributes, in a y-up frame with f |cos|."""

    sample_dimension = 3
    channels = 3
    delta_only = False
    transmits = True
    two_sided = False
    ior = (1.0, 1.5)
    precision = "float64"

    def __init__(self, material=None):
        self.seen: list[np.ndarray] = []

    def sample(self, wi, u):
        self.seen.append(wi)
        n = len(wi)
        wo = np.tile([0.0, 0.8, 0.6], (n, 1))  # adapter frame: y is the normal
        return wo, np.ones(n), np.full((n, 3), 0.5), np.zeros(n, dtype=bool)

    def pdf(self, wi, wo):
        self.seen.append(wo)
        return np.ones(len(wi))

    def eval(self, wi, wo):
        return np.tile([1.0, 2.0, 3.0], (len(wi), 1)) * np.abs(wo[:, 1:2])

    def delta_probability(self, wi):
        return wi[:, 2]  # the adapter's z: the harness's y

    def histogram(self, wi, n, seed, domain):
        raise AssertionError("a y-up histogram must not be called")

    def diff_grid(self, wi):
        raise AssertionError("hidden")


def test_wrapper_converts_directions_and_values_and_forwards_the_rest():
    inner = _Declaring()
    conv = resolve_convention({"convention": "sort"})
    a = ConventionAdapter(inner, conv)
    wi = np.array([[0.1, 0.2, 0.97]])
    wo, pdf, weight, delta = a.sample(wi, np.zeros((1, 3)))
    np.testing.assert_array_equal(inner.seen[-1], [[0.1, 0.97, 0.2]])
    np.testing.assert_array_equal(wo, [[0.0, 0.6, 0.8]])
    assert weight.shape == (1, 3) and not delta.any()  # weight and delta pass unchanged
    a.pdf(wi, np.array([[0.3, 0.4, 0.866]]))
    np.testing.assert_array_equal(inner.seen[-1], [[0.3, 0.866, 0.4]])
    np.testing.assert_allclose(a.eval(wi, np.array([[0.6, 0.0, 0.8]])), [[1.0, 2.0, 3.0]])  # f |cos| / |cos|
    assert a.delta_probability(np.array([[0.0, 0.25, 0.5]]))[0] == 0.25
    for name in ("sample_dimension", "channels", "delta_only", "transmits", "two_sided", "ior", "precision"):
        assert getattr(a, name) == getattr(inner, name)
    assert not hasattr(a, "histogram") and not hasattr(a, "diff_grid") and not hasattr(a, "no_such_thing")
    z_up = ConventionAdapter(inner, resolve_convention({"eval_includes_cosine": "true"}))
    assert z_up.histogram == inner.histogram and z_up.diff_grid == inner.diff_grid  # z-up: fast paths kept
    np.testing.assert_array_equal(swap_yz(swap_yz(wi)), wi)


def test_wrapper_composes_with_the_protocol_checks():
    a = load_adapter("tests.adapters.test_conventions:_Declaring", {"model": "x", "convention": "sort"})
    assert isinstance(a.inner, ConventionAdapter)
    assert a.sample_dimension == 3 and a.channels == 3 and a.transmits and not a.two_sided
    assert a.ior() == (1.0, 1.5) and not a.is_delta_only(np.array([0.0, 0.0, 1.0]))
    wi = np.array([[0.1, 0.2, 0.97]])
    batch = a.sample_full(wi, np.zeros((1, 3)))
    np.testing.assert_array_equal(batch.wo, [[0.0, 0.6, 0.8]])
    assert batch.weight.shape == (1, 3) and not batch.delta.any()
    np.testing.assert_allclose(a.channel(2).eval(wi, np.array([[0.6, 0.0, 0.8]])), [3.0])
    assert a.has("delta_probability") and a.delta_probability(np.array([[0.0, 0.25, 0.5]]))[0] == 0.25
    assert not a.has("histogram")


def test_loader_wraps_only_when_the_convention_has_an_adapter_side_knob():
    plain = load_adapter("reference", {"model": "ggx", "alpha": 0.3, "convention": "pbrt"})
    assert not isinstance(plain.inner, ConventionAdapter) and plain.has("histogram")
    wrapped = load_adapter(SORT, {"model": "blinn", "roughness": 0.5, "convention": "sort"})
    assert isinstance(wrapped.inner, ConventionAdapter) and not wrapped.has("histogram")
    assert wrapped.unused_material_keys() == []


# --- through the C ABI: a y-up library whose eval includes the cosine ----------------------
Y_UP_C = r"""
/* A renderer in SORT's convention, through bsdfcheck.h: the example GGX (z-up) behind a y-up
 * interface -- (tangent u, normal, tangent v) vectors -- whose eval returns f |cos theta_o|. */
#define bsdfcheck_sample example_zup_sample
#define bsdfcheck_eval example_zup_eval
#define bsdfcheck_pdf example_zup_pdf
#include "ggx_bsdf.c"
#undef bsdfcheck_sample
#undef bsdfcheck_eval
#undef bsdfcheck_pdf

static double *swapped(int64_t n, const double *v) {
    double *out = (double *)malloc(sizeof(double) * (size_t)(3 * n + 3));
    int64_t i;
    for (i = 0; out && i < n; i++) {
        out[3 * i] = v[3 * i];
        out[3 * i + 1] = v[3 * i + 2];
        out[3 * i + 2] = v[3 * i + 1];
    }
    return out;
}

int bsdfcheck_sample(bsdfcheck_state *s, int64_t n, const double *wi, const double *u,
                     double *wo, double *pdf, double *weight) {
    double *w = swapped(n, wi), *o = (double *)malloc(sizeof(double) * (size_t)(3 * n + 3)), *back;
    int rc = (w && o) ? example_zup_sample(s, n, w, u, o, pdf, weight) : 1;
    back = rc ? NULL : swapped(n, o);
    if (back) memcpy(wo, back, sizeof(double) * (size_t)(3 * n));
    free(w); free(o); free(back);
    return rc;
}

int bsdfcheck_eval(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *f) {
    double *a = swapped(n, wi), *b = swapped(n, wo);
    int64_t i;
    int rc = (a && b) ? example_zup_eval(s, n, a, b, f) : 1;
    for (i = 0; !rc && i < n; i++) f[i] *= fabs(wo[3 * i + 1]);
    free(a); free(b);
    return rc;
}

int bsdfcheck_pdf(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *pdf) {
    double *a = swapped(n, wi), *b = swapped(n, wo);
    int rc = (a && b) ? example_zup_pdf(s, n, a, b, pdf) : 1;
    free(a); free(b);
    return rc;
}
"""


@pytest.fixture(scope="module")
def y_up_lib(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("y_up")
    src, out = d / "y_up.c", d / "liby_up.so"
    src.write_text("#include <string.h>\n" + Y_UP_C)
    proc = subprocess.run([compiler(), *CFLAGS, "-shared", "-fPIC", "-I", str(HERE), "-o", str(out), str(src), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


def test_lib_adapter_in_a_y_up_frame_with_the_cosine_passes_with_the_knobs(cli, tmp_path, y_up_lib):
    material = "ggx:alpha_u=0.2,alpha_v=0.05,frame=y-up,eval_includes_cosine=true"
    proc, data = _run(cli, tmp_path, f"lib:{y_up_lib}", material, checks="chi2,weight,diff", theta="30,70")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert all(r["statistic"] < 1e-9 for r in data["results"] if r["check"] == "diff")
    proc, data = _run(cli, tmp_path, f"lib:{y_up_lib}", "ggx:alpha_u=0.2,alpha_v=0.05", checks="weight,diff",
                      theta="30")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert not any(r["passed"] for r in data["results"])


def test_lib_adapter_values_match_the_reference_after_the_wrapper(y_up_lib):
    a = load_adapter(f"lib:{y_up_lib}", {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "convention": "sort",
                                         "roughness_remap": "none", "shadowing": "separable"})
    ref = ConductorBSDF({"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}, shadowing="separable")
    rng = np.random.default_rng(5)
    wi = np.tile(spherical(np.array([np.cos(0.9)]), np.array([0.4])), (2000, 1))
    wo, _, _ = ref.sample(wi, rng.random((2000, 2)))
    np.testing.assert_allclose(a.eval(wi, wo), ref.eval(wi, wo), rtol=1e-12, atol=0)
    np.testing.assert_allclose(a.pdf(wi, wo), ref.pdf(wi, wo), rtol=1e-12, atol=0)
