"""Every Mitsuba 3 BSDF plugin through the ``mitsuba`` adapter: ``mitsuba:PLUGIN,...`` and ``@bsdf.xml``.

Skipped cleanly where Mitsuba (or a libLLVM for its LLVM backend) is missing. One adapter per material
is built once (Mitsuba JIT-compiles each plugin's kernels) and reused by every test; sample counts are
small (the whole file runs in a few minutes on 2 cores).
"""

from __future__ import annotations

import functools
import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.materials import material_to_string, parse_material_string
from bsdfcheck.results import IncidentDirection

pytest.importorskip("mitsuba")
pytest.importorskip("drjit")

from bsdfcheck.adapters.mitsuba_adapter import MitsubaAdapter, find_libllvm  # noqa: E402

if find_libllvm() is None:
    pytest.skip("no libLLVM >= 16 for Mitsuba's LLVM backend", allow_module_level=True)

TWOSIDED_XML = """\
<bsdf type="twosided">
    <bsdf type="roughconductor">
        <string name="material" value="Au"/>
        <string name="distribution" value="ggx"/>
        <float name="alpha_u" value="0.15"/>
        <float name="alpha_v" value="0.35"/>
    </bsdf>
</bsdf>
"""
BLEND_XML = """\
<?xml version="1.0" encoding="utf-8"?>
<bsdf type="blendbsdf" version="3.0.0">
    <float name="weight" value="0.3"/>
    <bsdf type="diffuse">
        <rgb name="reflectance" value="0.2, 0.5, 0.8"/>
    </bsdf>
    <bsdf type="conductor">
        <string name="material" value="Cu"/>
    </bsdf>
</bsdf>
"""

#: name -> (material string, expected (delta_only, transmits, two_sided), relative eta or None).
#: A name ending in ``.xml`` is written from the XML above and loaded as ``@name``.
MATERIALS: dict[str, tuple[str, tuple[bool, bool, bool], float | None]] = {
    "diffuse": ("mitsuba:diffuse,reflectance=0.6", (False, False, False), None),
    "roughconductor-ggx-vndf": ("mitsuba:roughconductor,distribution=ggx,alpha_u=0.1,alpha_v=0.3,material=Au",
                                (False, False, False), None),
    "roughconductor-ggx-ndf": ("mitsuba:roughconductor,distribution=ggx,alpha_u=0.3,alpha_v=0.1,"
                               "sample_visible=false,material=Cu", (False, False, False), None),
    "roughconductor-beckmann-vndf": ("mitsuba:roughconductor,distribution=beckmann,alpha_u=0.2,alpha_v=0.4",
                                     (False, False, False), None),
    "roughconductor-beckmann-ndf": ("mitsuba:roughconductor,distribution=beckmann,alpha_u=0.4,alpha_v=0.2,"
                                    "sample_visible=false", (False, False, False), None),
    "roughdielectric-ggx-1.5": ("mitsuba:roughdielectric,distribution=ggx,alpha=0.3,int_ior=1.5,ext_ior=1",
                                (False, True, True), 1.5),
    "roughdielectric-ggx-1/1.5": ("mitsuba:roughdielectric,distribution=ggx,alpha=0.3,int_ior=1,ext_ior=1.5",
                                  (False, True, True), 1 / 1.5),
    "roughdielectric-beckmann-1.5": ("mitsuba:roughdielectric,distribution=beckmann,alpha=0.3,int_ior=1.5,"
                                     "ext_ior=1", (False, True, True), 1.5),
    "roughdielectric-beckmann-1/1.5": ("mitsuba:roughdielectric,distribution=beckmann,alpha=0.3,int_ior=1,"
                                       "ext_ior=1.5", (False, True, True), 1 / 1.5),
    "roughplastic": ("mitsuba:roughplastic,distribution=ggx,alpha=0.2,int_ior=1.5,ext_ior=1",
                     (False, False, False), 1.5),
    "plastic": ("mitsuba:plastic,int_ior=1.5,ext_ior=1", (False, False, False), 1.5),
    "principled": ("mitsuba:principled,roughness=0.4,metallic=0.3,anisotropic=0.5", (False, False, True), None),
    "blendbsdf.xml": ("@blendbsdf.xml", (False, False, False), None),
    "twosided.xml": ("@twosided.xml", (False, False, True), None),
    "conductor": ("mitsuba:conductor,material=Cu", (True, False, False), None),
    "dielectric": ("mitsuba:dielectric,int_ior=bk7", (True, True, True), 1.5046 / 1.000277),  # bk7 in air
    "thindielectric": ("mitsuba:thindielectric,int_ior=1.5,ext_ior=1", (True, True, True), 1.5),
}
XML = {"blendbsdf.xml": BLEND_XML, "twosided.xml": TWOSIDED_XML}
SMOOTH = [k for k, v in MATERIALS.items() if not v[1][0]]
WI = IncidentDirection(45, 30).vector


@functools.cache
def _xml_dir() -> Path:
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="bsdfcheck-mitsuba-xml-"))
    for name, text in XML.items():
        (d / name).write_text(text)
    return d


def material(name: str) -> dict:
    return parse_material_string(MATERIALS[name][0], base_dir=_xml_dir())


@functools.cache
def adapter(name: str) -> MitsubaAdapter:
    """One adapter per material for the whole file (Mitsuba compiles each plugin once)."""
    return MitsubaAdapter(material(name))


def pinned(condition, finding: str) -> None:
    """Assert the signature of a Mitsuba 3.9.1 finding; if it is gone, say what to update."""
    import mitsuba

    assert condition, (f"Mitsuba {mitsuba.__version__} no longer shows the finding '{finding}' pinned for 3.9.1: "
                       "if Mitsuba fixed it, update docs/adapters.md ('Findings on Mitsuba 3.9.1'), docs/checks.md "
                       "and plans/mitsuba_plugins.toml, and turn this test into a passing one")


def _batch(name: str, n: int, seed: int, wi=WI):
    a = adapter(name)
    rng = np.random.default_rng(seed)
    wis = np.tile(wi, (n, 1))
    u = rng.random((n, 3))
    return a, wis, u, a.sample(wis, u)


# --- material strings --------------------------------------------------------------------------------
def test_plugin_material_strings():
    m = parse_material_string("mitsuba:roughdielectric,distribution=ggx,alpha=0.1,int_ior=1.5")
    assert m == {"model": "mitsuba", "plugin": "roughdielectric", "distribution": "ggx", "alpha": 0.1, "int_ior": 1.5}
    assert parse_material_string(material_to_string(m)) == m
    assert material_to_string(m).startswith("mitsuba:roughdielectric,")
    assert parse_material_string("mitsuba:plugin=diffuse") == {"model": "mitsuba", "plugin": "diffuse"}
    with pytest.raises(BadInputError, match="bad item 'foo'"):  # a bare item only names a Mitsuba plugin
        parse_material_string("ggx:foo,alpha=0.1")
    with pytest.raises(BadInputError, match="bad item 'ggx'"):  # and only as the first item
        parse_material_string("mitsuba:alpha=0.1,ggx")


def test_xml_material_paths(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.xml").write_text(TWOSIDED_XML)
    monkeypatch.chdir(tmp_path)
    m = parse_material_string("@sub/b.xml")  # the command line: relative to the cwd
    assert m == {"model": "mitsuba", "xml": TWOSIDED_XML, "xml_path": str(tmp_path / "sub" / "b.xml")}
    assert material_to_string(m) == "@" + str(tmp_path / "sub" / "b.xml")
    assert parse_material_string("@b.xml", base_dir=tmp_path / "sub") == m  # a plan: relative to its folder
    with pytest.raises(BadInputError, match="readable XML file"):
        parse_material_string("@missing.xml")


def test_plan_xml_is_relative_to_the_plan(tmp_path, monkeypatch):
    from bsdfcheck.plans import load_plan

    (tmp_path / "plans").mkdir()
    (tmp_path / "plans" / "blend.xml").write_text(BLEND_XML)
    (tmp_path / "plans" / "p.toml").write_text(textwrap.dedent("""\
        adapter = "mitsuba"
        materials = ["@blend.xml", {model = "mitsuba", plugin = "roughconductor", sample_visible = false}]
        [[cases]]
        materials = ["@blend.xml"]
    """))
    monkeypatch.chdir(tmp_path)  # not the plan's folder
    plan = load_plan("plans/p.toml")
    for case in plan.cases:
        assert case.materials[0]["xml"] == BLEND_XML and case.material_specs[0] == "@blend.xml"
    assert plan.cases[0].materials[1]["sample_visible"] is False  # booleans: mitsuba tables only
    (tmp_path / "plans" / "q.toml").write_text('materials = [{model = "ggx", alpha = true}]\n')
    with pytest.raises(BadInputError, match="materials"):
        load_plan("plans/q.toml")


def test_xml_errors_are_clear(tmp_path):
    for text, match in (("<scene version='3.0.0'/>", "<bsdf> element as the root"), ("<bsdf", "well-formed")):
        with pytest.raises(BadInputError, match=match):
            MitsubaAdapter({"model": "mitsuba", "xml": text, "xml_path": str(tmp_path / "x.xml")})
    with pytest.raises(AdapterError, match="unreferenced property"):  # Mitsuba names the bad parameter
        MitsubaAdapter({"model": "mitsuba", "xml": "<bsdf type='diffuse'><float name='reflectanse' value='1'/></bsdf>"})
    with pytest.raises(AdapterError, match="unreferenced property"):
        MitsubaAdapter({"model": "mitsuba", "plugin": "diffuse", "reflectanse": 0.5})
    with pytest.raises(BadInputError, match="plugin"):
        MitsubaAdapter({"model": "mitsuba", "alpha": 0.5})


# --- the adapter's outputs ------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(MATERIALS))
def test_declarations_follow_the_plugin_flags(name):
    a = adapter(name)
    _, flags, eta = MATERIALS[name]
    assert a.sample_dimension == 3 and a.channels == 3
    assert (a.delta_only, a.transmits, a.two_sided) == flags
    if eta is None:
        assert not hasattr(a, "ior")
    else:
        assert a.ior[0] == 1.0 and a.ior[1] == pytest.approx(eta, rel=1e-3)


def test_named_ior_is_mitsubas():
    # int_ior=bk7 is not a number: CheckedAdapter.ior() takes the adapter's (Mitsuba's resolved eta);
    # numeric material keys stay the harness's own.
    from bsdfcheck.adapters.loader import load_adapter

    e, i = load_adapter("mitsuba", material("dielectric")).ior()
    assert e == 1.0 and i == pytest.approx(1.5046 / 1.000277, rel=1e-4)
    assert load_adapter("mitsuba", material("roughdielectric-ggx-1/1.5")).ior() == (1.5, 1.0)


@pytest.mark.parametrize("name", list(MATERIALS))
def test_outputs_are_mitsubas(name):
    # Shapes, and every value against a direct Mitsuba call: u[:,0] -> sample1, u[:,1:] -> sample2,
    # delta from bs.sampled_type, eval / |cos theta_o|.
    n = 4096
    a, wis, u, (wo, pdf, weight, delta) = _batch(name, n, 1)
    assert wo.shape == (n, 3) and pdf.shape == (n,) and weight.shape == (n, 3) and delta.shape == (n,)
    assert delta.dtype == bool
    mi, dr = a.mi, a.dr
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(*(wis.astype(np.float32).T))
    u32 = u.astype(np.float32)
    bs, w = a.bsdf.sample(a.ctx, si, mi.Float(u32[:, 0]), mi.Point2f(u32[:, 1], u32[:, 2]))
    # Mitsuba returns a literal of width 1 for a value equal in every lane (a conductor's pdf = 1)
    lanes = lambda x: np.broadcast_to(np.asarray(x, dtype=np.float64).reshape(-1), (n,))  # noqa: E731
    np.testing.assert_array_equal(wo, np.stack([lanes(bs.wo.x), lanes(bs.wo.y), lanes(bs.wo.z)], axis=1))
    np.testing.assert_array_equal(pdf, lanes(bs.pdf))
    np.testing.assert_array_equal(weight, np.broadcast_to(np.asarray(w, dtype=np.float64).T, (n, 3)))
    np.testing.assert_array_equal(delta, lanes(mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)) != 0)
    f = a.eval(wis, wo)
    assert f.shape == (n, 3) and np.all(np.isfinite(f)) and np.all(f >= 0)
    raw = np.broadcast_to(np.asarray(a.bsdf.eval(a.ctx, si, bs.wo), dtype=np.float64).T, (n, 3))
    np.testing.assert_allclose(f * np.abs(wo[:, 2:3]), raw, rtol=1e-6, atol=0)
    if MATERIALS[name][1][0]:  # delta only: every sample delta, no smooth density or value
        assert delta.all() and np.all(a.pdf(wis, wo) == 0) and np.all(f == 0)


@pytest.mark.parametrize("name", SMOOTH)
def test_smooth_samples_are_consistent(name):
    # weight = f |cos_o| / pdf and pdf() = the sampled pdf on the smooth samples Mitsuba did not
    # discard (weight 0 marks a failed sample in the protocol).
    # pdf() recomputes the half vector from the float32 wi + wo; next to total internal reflection
    # (eta < 1) that can cross the step of the Fresnel term, which is the reflection probability:
    # a relative difference of ~7e-4 in 1 of 20000 samples there, 1e-4 elsewhere.
    a, wis, _, (wo, pdf, weight, delta) = _batch(name, 20000, 2)
    ok = ~delta & (pdf > 0) & np.any(weight > 0, axis=1)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(a.pdf(wis[ok], wo[ok]), pdf[ok], rtol=1e-3)
    assert np.mean(np.abs(a.pdf(wis[ok], wo[ok]) / pdf[ok] - 1.0) > 1e-4) < 1e-3
    expected = a.eval(wis[ok], wo[ok]) * np.abs(wo[ok, 2:3]) / pdf[ok, None]
    np.testing.assert_allclose(weight[ok], expected, rtol=1e-3)
    assert np.mean(np.any(np.abs(weight[ok] / np.maximum(expected, 1e-30) - 1.0) > 2e-4, axis=1)) < 1e-3


@pytest.mark.parametrize("name", [n for n in SMOOTH if n != "roughplastic"])  # roughplastic: pinned below
def test_pdf_integrates_to_the_smooth_fraction(name):
    # The integral of pdf() over the sphere equals the fraction of valid (non-delta, non-failed)
    # samples: what chi2's failed-sample bin tests (docs/adapters.md, "Optional declarations").
    # Midpoint rule in (phi, cos theta);
    # its error is estimated from a grid of half the resolution.
    a = adapter(name)

    def integral(k: int) -> float:
        phi = (np.arange(2 * k) + 0.5) * (2 * math.pi / (2 * k))
        z = -1.0 + (np.arange(k) + 0.5) * (2.0 / k)
        P, Z = np.meshgrid(phi, z)
        s = np.sqrt(1.0 - Z**2)
        wo = np.stack([s * np.cos(P), s * np.sin(P), Z], axis=-1).reshape(-1, 3)
        return float(a.pdf(np.tile(WI, (len(wo), 1)), wo).mean() * 4.0 * math.pi)

    fine, coarse = integral(1024), integral(512)
    n = 200_000
    _, _, _, (_, pdf, weight, delta) = _batch(name, n, 3)
    valid = ~delta & (pdf > 0) & np.any(weight > 0, axis=1)
    p = valid.mean()
    tol = 5.0 * math.sqrt(max(p * (1 - p), 1.0 / n) / n) + 2.0 * abs(fine - coarse)
    assert abs(fine - p) <= tol, (fine, coarse, p, tol)


def test_mitsuba_roughplastic_pdf_below_the_horizon():
    # A Mitsuba 3.9.1 defect (docs/adapters.md, "Mitsuba findings"): roughplastic's pdf() is
    # positive for wo below the horizon, where eval() is 0 and sample() never goes. Its pdf() masks
    # cos_theta_o > 0 into `active` but returns the unmasked result, which only matters in the
    # vectorized (llvm_/cuda_) variants. The upper hemisphere alone integrates to the sampled
    # fraction; the whole sphere to ~4% more, so chi2 and pdf_integral fail on it.
    a = adapter("roughplastic")
    # below the horizon, around the specular direction's azimuth (210 degrees), and one above
    wo = np.stack([IncidentDirection(100, 210).vector, IncidentDirection(110, 190).vector,
                   IncidentDirection(60, 210).vector])
    wis = np.tile(WI, (3, 1))
    pdf, f = a.pdf(wis, wo), a.eval(wis, wo)
    assert pdf[2] > 0 and np.all(f[2] > 0) and np.all(f[:2] == 0)
    pinned(np.all(pdf[:2] > 0.01), "roughplastic's pdf() is positive below the horizon")
    _, _, _, (wo_s, pdf_s, weight, _) = _batch("roughplastic", 20000, 9)
    valid = (pdf_s > 0) & np.any(weight > 0, axis=1)
    assert np.all(wo_s[valid, 2] > 0)
    conductor = adapter("roughconductor-ggx-vndf")  # roughconductor masks its pdf: 0 below
    assert np.all(conductor.pdf(wis[:2], wo[:2]) == 0)


def test_mitsuba_principled_pdf_for_wi_below_the_horizon():
    # A Mitsuba 3.9.1 defect (docs/adapters.md, "Mitsuba findings"): principled flags its specular
    # lobe BackSide (so wi below the horizon is tested), and at such a wi (spec_trans = 0) sample()
    # draws nothing and eval() is 0, but pdf() is positive on the mirrored lobe below the horizon
    # (1.6 at the mirror direction), integrating to ~0.97: chi2 and pdf-integral fail at wi (135, 30).
    a = adapter("principled")
    assert a.two_sided and not a.transmits
    wi = IncidentDirection(135, 30).vector
    _, _, _, (_, pdf_s, weight, _) = _batch("principled", 20000, 10, wi=wi)
    pinned(not np.any((pdf_s > 0) & np.any(weight > 0, axis=1)), "principled's sample() draws nothing for wi below "
           "the horizon (spec_trans = 0) while its pdf() is positive there")
    wo = np.stack([IncidentDirection(t, p).vector for t in (60, 120, 150) for p in (0, 210)])
    wis = np.tile(wi, (len(wo), 1))
    pdf, f = a.pdf(wis, wo), a.eval(wis, wo)
    assert np.all(f == 0) and np.all(pdf[wo[:, 2] > 0] == 0)
    pinned(pdf[(wo[:, 2] < 0)].max() > 1.0, "principled's pdf() is positive for wi below the horizon, where "
           "sample() draws nothing")


def test_mitsuba_ggx_vndf_nan_at_sample2_x_zero_through_the_plugins():
    # Mitsuba 3.9.1's GGX visible-normal sampler returns a NaN direction at sample2.x = 0 exactly
    # (test_adapters_mitsuba.py::test_mitsuba_ggx_vndf_nan_at_u1_zero): through the plugins it is
    # what fails stability on roughconductor (GGX), roughplastic and principled (where their
    # specular lobe is picked) and twosided; roughdielectric keeps a finite wo (weight 0, NaN pdf),
    # so it passes. sample2.x = 1e-7 is fine everywhere.
    for name, u0 in (("roughconductor-ggx-vndf", 0.3), ("roughplastic", 0.0), ("principled", 0.9),
                     ("twosided.xml", 0.3), ("roughdielectric-ggx-1.5", 0.3)):
        a = adapter(name)
        wo, _, weight, _ = a.sample(np.tile(WI, (2, 1)), np.array([[u0, 0.0, 0.5], [u0, 1e-7, 0.5]]))
        assert np.all(np.isfinite(wo[1])) and np.all(weight[0] == 0), name
        nan_wo = not np.all(np.isfinite(wo[0]))
        if name == "roughdielectric-ggx-1.5":
            assert not nan_wo
        else:
            pinned(nan_wo, f"GGX VNDF NaN direction at sample2.x = 0 ({name})")


def test_mitsuba_beckmann_vndf_nan_direction_at_the_horizon():
    # A Mitsuba 3.9.1 defect (docs/adapters.md, "Mitsuba findings"): Beckmann visible-normal sampling
    # at wi exactly on the horizon (cos theta_i = 0: stability's 0 and, in float32, 1e-100) returns a
    # NaN direction and pdf (weight 0) for every u; at cos theta_i = 1e-30 it returns failed samples
    # with finite wo, and GGX visible-normal sampling and Beckmann NDF sampling keep wo finite at 0.
    u = np.array([[0.3, 0.2, 0.7], [0.3, 0.5, 0.5], [0.3, 0.9, 0.1]])
    horizon = np.tile([0.8253356, 0.5646425, 0.0], (3, 1))
    near = np.tile([0.8253356, 0.5646425, 1e-30], (3, 1))
    beck = adapter("roughconductor-beckmann-vndf")
    wo, pdf, weight, _ = beck.sample(horizon, u)
    assert np.all(weight == 0)
    pinned(not np.any(np.all(np.isfinite(wo), axis=1)) and np.all(np.isnan(pdf)),
           "Beckmann VNDF NaN direction at cos theta_i = 0")
    assert np.all(np.isfinite(beck.sample(near, u)[0]))
    for other in ("roughconductor-ggx-vndf", "roughconductor-beckmann-ndf"):
        assert np.all(np.isfinite(adapter(other).sample(horizon, u)[0])), other


def test_mitsuba_beckmann_ndf_quarter_point_flip():
    # A Mitsuba 3.9.1 defect: the anisotropic NDF sampler draws phi = atan((alpha_v / alpha_u)
    # tan(2 pi sample2.y)) with a quadrant fix for both distributions, so sample2.y = 0.25 exactly
    # lands in the wrong half-plane for Beckmann as for GGX (docs/math.md 7; the GGX case is
    # test_adapters_mitsuba.py::test_mitsuba_ggx_ndf_quarter_point_flip); 0.75 is fine.
    a = adapter("roughconductor-beckmann-ndf")
    d = 2.0**-20
    wi = np.tile(IncidentDirection(40, 0).vector, (3, 1))
    wo = a.sample(wi, np.array([[0.3, 0.3, 0.25 - d], [0.3, 0.3, 0.25], [0.3, 0.3, 0.25 + d]]))[0]
    assert np.linalg.norm(wo[0] - wo[2]) < 1e-4
    pinned(np.linalg.norm(wo[1] - wo[0]) > 0.1 and np.sign(wo[1, 1]) != np.sign(wo[0, 1]),
           "Beckmann NDF quarter-point flip at sample2.y = 0.25")
    wo = a.sample(wi, np.array([[0.3, 0.3, 0.75 - d], [0.3, 0.3, 0.75], [0.3, 0.3, 0.75 + d]]))[0]
    assert np.linalg.norm(wo[1] - wo[0]) < 1e-4 and np.linalg.norm(wo[1] - wo[2]) < 1e-4


def test_mitsuba_roughplastic_nan_at_the_horizon():
    # A Mitsuba 3.9.1 defect (docs/adapters.md, "Mitsuba findings"): roughplastic's pdf() is NaN at
    # cos theta_i = 0 (it ignores its `active` mask, as below the horizon) where roughconductor's
    # is 0, and its eval() (Mitsuba's own value, before the adapter's division by cos theta_o) is
    # NaN at the mirror direction for cos theta_i = cos theta_o = 1e-30, finite from 1e-19 on (its square a
    # float32 normal number). Between, at 1e-20 (its square a float32 denormal), it depends on the CPU: finite
    # on AVX-512 machines, NaN on an AVX2 one (docs/checks.md), so the finite side is taken at 1e-18.
    a, c = adapter("roughplastic"), adapter("roughconductor-ggx-vndf")
    for z, nan_expected in ((0.0, "pdf"), (1e-30, "eval"), (1e-18, None)):
        wi = np.array([[0.8253356, 0.5646425, z]] * 2)
        wo = np.array([[1.0, 0.0, 0.0], [-0.8253356, -0.5646425, z]])
        pdf = a.pdf(wi, wo)
        raw = np.asarray(a.bsdf.eval(a.ctx, a._si(wi), a._vec3(wo)), dtype=np.float64)
        assert np.all(np.isfinite(c.pdf(wi, wo))) and np.all(np.isfinite(c.eval(wi, wo)))
        if nan_expected == "pdf":
            pinned(np.all(np.isnan(pdf)), "roughplastic pdf() NaN at cos theta_i = 0")
        elif nan_expected == "eval":
            assert np.all(np.isfinite(pdf))
            pinned(np.all(np.isnan(raw[:, 1])), "roughplastic eval() NaN at cos theta = 1e-30")
        else:
            assert np.all(np.isfinite(pdf)) and np.all(np.isfinite(raw))


def test_blend_delta_fraction_is_the_blend_weight():
    # blendbsdf weight 0.3 picks the conductor (a delta) with probability 0.3 by sample1.
    n = 100_000
    _, _, u, (_, _, _, delta) = _batch("blendbsdf.xml", n, 4)
    assert abs(delta.mean() - 0.3) < 5 * math.sqrt(0.21 / n)
    np.testing.assert_array_equal(delta, u[:, 0].astype(np.float32) < 0.3)  # the lobe choice is u[:,0]


def test_plastic_has_delta_and_smooth_samples():
    _, _, _, (_, pdf, weight, delta) = _batch("plastic", 50_000, 5)
    assert 0.02 < delta.mean() < 0.5
    assert np.all(np.isfinite(weight)) and np.all(weight >= 0) and np.all(pdf[delta] > 0)


def test_roughdielectric_generalized_reciprocity_and_adjoint():
    # Veach 1997, section 5.2: f_s(a -> b) / eta_b^2 = f_s(b -> a) / eta_a^2 for light flowing from
    # a to b. Mitsuba's eval(wi, wo) in Radiance mode transports light from wo to wi (wi points to
    # the camera), so f(wi, wo) / eta(wi)^2 = f(wo, wi) / eta(wo)^2: the relation Mitsuba satisfies.
    # The adjoint (TransportMode.Importance) is the transpose: f_imp(wi, wo) = f(wo, wi).
    for name in ("roughdielectric-ggx-1.5", "roughdielectric-beckmann-1/1.5"):
        a = adapter(name)
        imp = MitsubaAdapter({**material(name), "adjoint": "true"})
        assert imp.adjoint and not a.adjoint
        _, wis, _, (wo, pdf, weight, delta) = _batch(name, 4000, 6)
        ok = (pdf > 0) & np.any(weight > 0, axis=1) & (wo[:, 2] < -0.05)  # refraction
        wis, wo = wis[ok], wo[ok]
        eta = np.where(wo[:, 2] > 0, a.ior[0], a.ior[1])
        eta_i = np.where(wis[:, 2] > 0, a.ior[0], a.ior[1])
        f, b = a.eval(wis, wo), a.eval(wo, wis)
        assert np.all(f > 0)
        np.testing.assert_allclose(f[:, 0] / eta_i**2, b[:, 0] / eta**2, rtol=2e-3)
        assert np.median(np.abs(f[:, 0] / eta**2 / (b[:, 0] / eta_i**2) - 1.0)) > 0.5  # the other order fails
        np.testing.assert_allclose(imp.eval(wis, wo), b, rtol=2e-3)


@pytest.mark.parametrize("name", ["plastic", "roughdielectric-ggx-1.5", "blendbsdf.xml", "dielectric"])
def test_kernel_histogram_agrees_with_numpy_binning(name):
    # The Dr.Jit fast path (three PCG32 numbers, delta samples counted as failed) and numpy binning
    # of sample() batches draw the same distribution: a two-sample chi-square test.
    from scipy.stats import chi2_contingency

    from bsdfcheck.domain import sphere_domain

    a = adapter(name)
    domain = sphere_domain(16, 8)
    n = 200_000
    k = a.histogram(WI, n, 7, domain)
    m = a._numpy_histogram(WI, n, 8, domain)
    assert k.sum() == n and m.sum() == n
    if MATERIALS[name][1][0]:
        assert k[-1] == n and m[-1] == n
        return
    table = np.stack([k, m])
    table = table[:, table.sum(axis=0) > 0]
    assert chi2_contingency(table)[1] > 1e-4


# --- through the harness (CheckedAdapter's optional declarations: sample_dimension, delta, RGB) ------------------
def _has_protocol_extension() -> bool:
    from bsdfcheck.adapters.protocol import CheckedAdapter

    return hasattr(CheckedAdapter, "sample_full")


needs_protocol = pytest.mark.skipif(not _has_protocol_extension(), reason="needs the protocol's optional declarations")
#: Samples of the checks other than chi2 and pdf-integral in these runs.
SAMPLES_OTHER = 100_000


def _run_plan(cli, tmp_path, names, checks, samples=1_000_000, wi="[[45, 30]]"):
    mats = [MATERIALS[n][0] for n in names]
    mats = [f"@{_xml_dir() / m[1:]}" if m.startswith("@") else m for m in mats]
    plan = tmp_path / "p.toml"
    plan.write_text(f'adapter = "mitsuba"\nmaterials = {json.dumps(mats)}\nchecks = {json.dumps(checks)}\n'
                    f"samples = {samples}\nwi = {wi}\nseed = 1\n")
    out = tmp_path / "r.json"
    proc = cli("run", str(plan), "--json", str(out), "--quiet")
    data = json.loads(out.read_text()) if out.exists() else None
    by = {} if data is None else {(r["material_spec"], r["check"]): r for r in data["results"]}
    return proc, by, dict(zip(names, mats, strict=True))


@needs_protocol
def test_every_smooth_plugin_through_chi2_and_pdf_integral(cli, tmp_path):
    # One run of every plugin with a smooth component (Mitsuba's kernel histogram, three random numbers,
    # delta samples in the failed bin): all pass but roughplastic, whose pdf() below the horizon
    # (test_mitsuba_roughplastic_pdf_below_the_horizon) makes both checks fail.
    checks = ["chi2", "pdf-integral"]
    proc, by, spec = _run_plan(cli, tmp_path, SMOOTH, checks)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    for name in SMOOTH:
        for check in checks:
            r = by[(spec[name], check)]
            if name == "roughplastic":
                assert r["status"] == "failed" and r["p_value"] < 1e-6, (name, check, r["reason"])
            else:
                assert r["status"] == "passed", (name, check, r["reason"])
    assert by[(spec["plastic"], "chi2")]["details"]["fast_path"]


@needs_protocol
def test_wi_below_the_horizon(cli, tmp_path):
    # The transmitting and two-sided plugins from below (wi (135, 30)): roughdielectric (both
    # distributions, eta 1.5 and 1/1.5) and twosided pass; principled fails (its pdf() for wi below,
    # test_mitsuba_principled_pdf_for_wi_below_the_horizon); one-sided diffuse is not_applicable.
    names = ["roughdielectric-ggx-1.5", "roughdielectric-beckmann-1/1.5", "twosided.xml", "principled", "diffuse"]
    checks = ["chi2", "pdf-integral"]
    proc, by, spec = _run_plan(cli, tmp_path, names, checks, wi="[[135, 30]]")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    expected = {"principled": "failed", "diffuse": "not_applicable"}
    for name in names:
        for check in checks:
            r = by[(spec[name], check)]
            assert r["status"] == expected.get(name, "passed"), (name, check, r["reason"])


#: The checks other than chi2 and pdf-integral (those run at 1e6 samples above), at fewer samples.
OTHER_CHECKS = ["weight", "reciprocity", "furnace", "stability", "delta", "diff"]
#: Plugins diff compares with a reference (MitsubaAdapter.reference_material); every other one is not_applicable.
DIFF_APPLIES = ("roughconductor-beckmann-vndf", "roughconductor-beckmann-ndf", "roughdielectric-ggx-1.5",
                "roughdielectric-ggx-1/1.5", "roughdielectric-beckmann-1.5", "roughdielectric-beckmann-1/1.5")
#: Plugins whose samples include delta components (the delta check applies; elsewhere not_applicable).
WITH_DELTA = ("plastic", "blendbsdf.xml")


#: stability at wi (45, 30): the plugins that fail it and a phrase of each reason (the Mitsuba 3.9.1 findings
#: pinned above: GGX VNDF NaN at sample2.x = 0, Beckmann VNDF NaN at the horizon, the NDF quarter-point flip,
#: roughplastic's NaN pdf() and eval() at the horizon).
STABILITY_FAILS = {
    "roughconductor-ggx-vndf": ["non-finite wo"],
    "roughconductor-ggx-ndf": ["discontinuity of wo at a special u"],
    "roughconductor-beckmann-vndf": ["non-finite wo"],
    "roughconductor-beckmann-ndf": ["discontinuity of wo at a special u"],
    "roughplastic": ["non-finite wo", "NaN/Inf pdf()", "NaN/Inf eval()"],
    "principled": ["non-finite wo"],
    "twosided.xml": ["non-finite wo"],
}


def _expected_other(name: str, check: str) -> str:
    """The verdict of an OTHER_CHECKS check on a smooth plugin at wi (45, 30)."""
    if check == "stability" and name in STABILITY_FAILS:
        return "failed"
    if check == "delta":
        return "passed" if name in WITH_DELTA else "not_applicable"  # no delta sample, no declared probability
    if check == "diff":  # roughconductor with F = 1 (material=none) and roughdielectric map to the reference
        return "passed" if name in DIFF_APPLIES else "not_applicable"
    return "passed"


@needs_protocol
def test_every_smooth_plugin_through_the_other_checks(cli, tmp_path):
    # weight, reciprocity (with its float32 rounding slack), furnace, stability, delta and diff on every
    # plugin with a smooth component: all pass (roughplastic too: its pdf() below the horizon is seen
    # only by chi2 and pdf-integral), delta where there are delta samples, but stability fails on the
    # plugins with Mitsuba 3.9.1's sampler defects (STABILITY_FAILS, each pinned above).
    proc, by, spec = _run_plan(cli, tmp_path, SMOOTH, OTHER_CHECKS, samples=SAMPLES_OTHER)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    for name in SMOOTH:
        for check in OTHER_CHECKS:
            r = by[(spec[name], check)]
            if check == "stability" and name in STABILITY_FAILS:
                pinned(r["status"] == "failed" and all(k in r["reason"] for k in STABILITY_FAILS[name]),
                       f"stability on {name}: {STABILITY_FAILS[name]} ({r['reason'][:200]})")
            assert r["status"] == _expected_other(name, check), (name, check, r["reason"])
            if check in ("weight", "reciprocity", "furnace", "stability"):
                assert r["details"]["channels"] == 3, (name, check)
    for name in ("roughdielectric-ggx-1.5", "roughdielectric-beckmann-1/1.5"):
        d = by[(spec[name], "reciprocity")]["details"]
        assert d["precision"] == "float32" and d["condition_step"] > 0 and d["transport"]["transmits"]
    for name in WITH_DELTA:
        assert 0.0 < by[(spec[name], "delta")]["details"]["delta_fraction"] < 1.0


@needs_protocol
def test_reciprocity_float32_slack_is_needed_and_a_missing_eta_still_fails():
    # Mitsuba's roughdielectric has pairs beyond rtol near the critical angle that only the float32
    # rounding slack excuses (docs/math.md 10); the same plugin in importance mode declared radiance
    # (a dielectric missing its eta^2 factor, tests/mitsuba_twins.py) fails on ~30% of the pairs.
    from bsdfcheck.executor import Task, run_task

    spec = MATERIALS["roughdielectric-ggx-1.5"][0]
    for wi in ((45.0, 30.0), (135.0, 30.0)):
        ok = run_task(Task("mitsuba", material("roughdielectric-ggx-1.5"), spec, wi, "reciprocity", 200_000, 1, 0.01,
                           {}))
        assert ok.status.value == "passed", ok.reason
        assert ok.details["slack_pairs"] > 0 and ok.details["floored_pairs"] >= ok.details["slack_pairs"]
        bad = run_task(Task("tests/mitsuba_twins.py:MitsubaNoEtaFactor", material("roughdielectric-ggx-1.5"), spec,
                            wi, "reciprocity", 20_000, 1, 0.01, {}))
        assert bad.status.value == "failed" and "eta(wi)^2" in bad.reason, bad.reason
        assert bad.details["violator_share"] > 0.2, bad.reason


@needs_protocol
def test_wi_below_the_horizon_other_checks(cli, tmp_path):
    # The transmitting and two-sided plugins from below, the other checks: roughdielectric and
    # twosided pass; principled fails weight (sample() draws nothing there while pdf() is positive:
    # test_mitsuba_principled_pdf_for_wi_below_the_horizon); one-sided diffuse is not_applicable;
    # the delta-only dielectric is not_applicable but for delta. Stability is left out: its sweep
    # does not depend on the check's wi (it already covers wi below the horizon for these plugins,
    # test_every_smooth_plugin_through_the_other_checks).
    names = ["roughdielectric-ggx-1.5", "roughdielectric-beckmann-1/1.5", "twosided.xml", "principled", "diffuse",
             "dielectric"]
    checks = ["weight", "reciprocity", "furnace", "delta"]
    proc, by, spec = _run_plan(cli, tmp_path, names, checks, samples=SAMPLES_OTHER, wi="[[135, 30]]")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    for name in names:
        for check in checks:
            r = by[(spec[name], check)]
            expected = "passed" if name != "diffuse" else "not_applicable"
            if check == "delta":
                expected = "passed" if name == "dielectric" else "not_applicable"
            elif name == "dielectric":
                expected = "not_applicable"
            elif name == "principled" and check == "weight":
                expected = "failed"
                pinned(r["status"] == "failed" and "no valid samples" in r["reason"],
                       "principled's sample() draws nothing for wi below the horizon")
            assert r["status"] == expected, (name, check, r["reason"])


@needs_protocol
def test_delta_only_plugins_are_not_applicable_to_smooth_checks(cli, tmp_path):
    # conductor, dielectric, thindielectric: every smooth check not_applicable, the delta check passes
    # (finite weights >= 0, unit wo; no declared probability, so the fraction, 1, is reported only).
    names = [n for n in MATERIALS if MATERIALS[n][1][0]]
    smooth = ["chi2", "pdf-integral", "weight", "reciprocity", "furnace", "stability", "diff"]
    proc, by, spec = _run_plan(cli, tmp_path, names, [*smooth, "delta"], samples=100_000)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in names:
        for c in smooth:
            r = by[(spec[name], c)]
            assert r["status"] == "not_applicable" and "delta component" in r["reason"], (name, c, r["reason"])
        d = by[(spec[name], "delta")]
        assert d["status"] == "passed", (name, d["reason"])
        assert d["details"]["delta_fraction"] == 1.0 and d["details"]["weight_violations"] == 0


@needs_protocol
def test_diff_maps_roughconductor_to_the_reference():
    # MitsubaAdapter.reference_material: roughconductor with F = 1 is our conductor under
    # convention=mitsuba (alphas as Mitsuba holds them, sample_visible -> sampling); diff agrees with
    # it, and fails it under convention=none (the height-correlated G2 is not Mitsuba's G1 G1). A
    # named conductor (complex IOR) and other plugins are not_applicable with the reason.
    from bsdfcheck.executor import Task, run_task

    plain = "mitsuba:roughconductor,distribution=ggx,alpha_u=0.1,alpha_v=0.3"
    m = MitsubaAdapter(parse_material_string(plain)).reference_material()
    assert isinstance(m, dict) and m["model"] == "ggx" and m["sampling"] == "vndf" and m["convention"] == "mitsuba"
    assert m["alpha_u"] == pytest.approx(0.1, rel=1e-6) and m["alpha_v"] == pytest.approx(0.3, rel=1e-6)
    assert adapter("roughconductor-beckmann-ndf").reference_material()["sampling"] == "ndf"  # type: ignore[index]
    assert "complex IOR" in str(adapter("roughconductor-ggx-vndf").reference_material())
    assert "no reference model" in str(adapter("roughplastic").reference_material())
    rd = adapter("roughdielectric-ggx-1/1.5").reference_material()  # Mitsuba's relative eta, ext_ior = 1
    assert isinstance(rd, dict) and rd["bsdf"] == "dielectric" and rd["int_ior"] == pytest.approx(1 / 1.5, rel=1e-6)

    def diff(spec):
        return run_task(Task("mitsuba", parse_material_string(spec), spec, (45.0, 30.0), "diff", 20_000, 1, 0.01, {}))

    ok = diff(plain)
    assert ok.status.value == "passed" and ok.statistic < 1e-5, ok.reason
    assert ok.details["applied"]["reference_material"]["model"] == "ggx"
    wrong = diff(plain + ",convention=none")
    assert wrong.status.value == "failed" and "eval()" in wrong.reason, wrong.reason
    au = diff(MATERIALS["roughconductor-ggx-vndf"][0])
    assert au.status.value == "not_applicable" and "complex IOR" in au.reason


@needs_protocol
@pytest.mark.parametrize("name", ["roughdielectric-ggx-1.5", "roughdielectric-beckmann-1/1.5"])
def test_roughdielectric_agrees_with_the_reference_dielectric_under_mitsubas_convention(name):
    # Mitsuba's roughdielectric against the reference rough dielectric (Walter 2007, docs/math.md 11),
    # reflection and transmission, from above and below: the diff check passes with the mapping's
    # convention=mitsuba (separable shadowing) and fails with the height-correlated one.
    from bsdfcheck.executor import Task, run_task

    spec = MATERIALS[name][0]
    for wi in ((45.0, 30.0), (135.0, 30.0)):
        r = run_task(Task("mitsuba", material(name), spec, wi, "diff", 50_000, 1, 0.01, {}))
        assert r.status.value == "passed", (name, wi, r.reason)
        d = r.details
        assert d["applied"]["reference_material"]["bsdf"] == "dielectric"
        assert d["grid_pairs"] == 2 * 64 * 32  # the default diff grid over both hemispheres: it transmits
    bad = run_task(Task("mitsuba", {**material(name), "convention": "none"}, spec + ",convention=none", (45.0, 30.0),
                        "diff", 50_000, 1, 0.01, {}))
    assert bad.status.value == "failed" and "correlated shadowing" in bad.reason, bad.reason



# --- lobe grids binned inside Dr.Jit (MitsubaAdapter._edges_histogram) ----------------------------------------------
@pytest.mark.parametrize("name", ["roughconductor-ggx-vndf", "plastic", "roughdielectric-ggx-1.5"])
def test_lobe_grid_histogram_in_drjit_equals_numpy_binning(name):
    # The same random numbers and sample kernel as _numpy_histogram, binned in Dr.Jit: the same counts exactly
    # (delta samples and zero weights failed, as there), over several chunks and a partial one.
    from bsdfcheck.lobe_domain import lobe_domain

    a = adapter(name)
    dom = lobe_domain(WI, 0.05, 0.1)
    n = 3 * (1 << 15) + 17
    k = a._edges_histogram(WI, n, 3, dom, chunk=1 << 15)
    assert np.array_equal(k, a._numpy_histogram(WI, n, 3, dom, chunk=1 << 15))
    assert np.array_equal(a.histogram(WI, n, 3, dom), a._numpy_histogram(WI, n, 3, dom))  # the path histogram takes


def test_legacy_lobe_grid_histogram_in_drjit_equals_numpy_binning():
    from bsdfcheck.lobe_domain import lobe_domain

    a = MitsubaAdapter({"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05})
    dom = lobe_domain(WI, 0.05, 0.2)
    assert np.array_equal(a.histogram(WI, 100_003, 9, dom), a._numpy_histogram(WI, 100_003, 9, dom))


def test_drjit_edge_binning_on_edges_poles_and_wrap():
    # Float32 directions on and one float32 ulp next to every edge, the poles, signed zeros at the phi = 0 / 2 pi
    # wrap: Dr.Jit's cells equal numpy's (Domain.numpy_histogram) on the same directions; some go to the host.
    from bsdfcheck.lobe_domain import lobe_domain

    a = adapter("roughconductor-ggx-vndf")
    mi = a.mi
    dom = lobe_domain(WI, 0.02, 0.05)
    phi = np.concatenate([dom.phi_edges, 0.5 * (dom.phi_edges[1:] + dom.phi_edges[:-1])])
    z = np.concatenate([dom.z_edges, 0.5 * (dom.z_edges[1:] + dom.z_edges[:-1])])
    pp, zz = np.meshgrid(phi, z)
    s = np.sqrt(np.clip(1.0 - zz.ravel() ** 2, 0.0, 1.0))
    w = np.stack([s * np.cos(pp.ravel()), s * np.sin(pp.ravel()), zz.ravel()], -1).astype(np.float32)
    moved = [w]
    for axis in range(3):
        for to in (np.float32(np.inf), np.float32(-np.inf)):
            m = w.copy()
            m[:, axis] = np.nextafter(m[:, axis], to)
            moved.append(m)
    special = np.array([[0, 0, 1], [0, 0, -1], [-0.0, -0.0, 1], [1, 0, 0], [1, -0.0, 0], [-1, 0, 0], [-1, -0.0, 0],
                        [1, 1e-30, 0], [1, -1e-30, 0], [1, -1e-45, 0], [0, 0, 0]], dtype=np.float32)
    v = np.concatenate([*moved, special]).astype(np.float64)
    failed = np.zeros(len(v), dtype=bool)
    failed[::11] = True
    x, y, zc = (mi.Float64(np.ascontiguousarray(v[:, i])) for i in range(3))
    counts, host = a._dr_bin(x, y, zc, mi.Bool(failed), dom)
    assert np.array_equal(counts, dom.numpy_histogram(v, failed))
    assert 0 < host < len(v) // 2


def test_histogram_reports_progress_per_chunk(monkeypatch):
    # The protocol's optional progress argument: each chunk once its counts are back (Dr.Jit's sphere grid,
    # the lobe grid binned in Dr.Jit), adding up to n; the counts are those without it.
    import bsdfcheck.adapters.mitsuba_adapter as ma
    from bsdfcheck.domain import sphere_domain
    from bsdfcheck.lobe_domain import lobe_domain

    a = MitsubaAdapter({"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05})
    monkeypatch.setattr(ma, "HISTOGRAM_CHUNK", 1 << 15)
    n = 3 * (1 << 15) + 17
    for dom, chunk in ((sphere_domain(20, 10), 1 << 15), (lobe_domain(WI, 0.05, 0.2), 1 << 20)):
        got: list[int] = []
        counts = a.histogram(WI, n, 9, dom, progress=got.append)
        assert np.array_equal(counts, a.histogram(WI, n, 9, dom))
        assert sum(got) == n and got == [min(chunk, n - k) for k in range(0, n, chunk)]
