"""pbrt-v4 scenes: parsing (includes, named materials, scoping, unused materials, roughness remapping),
first-hit directions against an analytic camera, the plan written for them."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.plans import plan_from_dict
from bsdfcheck.scenes.directions import choose_wi, weighted_quantile
from bsdfcheck.scenes.errors import SceneError
from bsdfcheck.scenes.pbrt import parse_pbrt, read_pbrt_scene, tokenize
from bsdfcheck.scenes.plan import materials_table, plan_document, scene_cases

DATA = Path(__file__).resolve().parents[1] / "data" / "scenes" / "pbrt"


def by_id(scene):
    return {b.id: b for b in scene.bsdfs}


def test_tokenizer_reads_strings_numbers_brackets_comments_and_lines():
    toks = tokenize('Shape "sphere" # a comment "not a string"\n  "float radius" [ 1.5e0 ] true\n', "x.pbrt")
    assert [(t.kind, t.value, t.line) for t in toks] == [
        ("word", "Shape", 1), ("str", "sphere", 1), ("str", "float radius", 2), ("[", "[", 2),
        ("num", 1.5, 2), ("]", "]", 2), ("str", "true", 2)]


def test_room_includes_named_materials_and_remaproughness_both_ways():
    s = by_id(read_pbrt_scene(DATA / "room.pbrt"))
    # uroughness 0.04 / vroughness 0.16: remaproughness true (default) -> alpha = sqrt(r); false -> alpha = r
    assert s["gold"].material == {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf",
                                  "convention": "pbrt", "remaproughness": "false"}
    assert s["raw"].material["alpha_u"] == 0.04 and s["raw"].material["alpha_v"] == 0.16
    assert s["gold"].source.endswith("materials.pbrt:2") and s["gold"].adapter == "reference"
    # the two spheres are mirror images of each other: same coverage
    assert s["gold"].coverage == pytest.approx(s["raw"].coverage) and s["gold"].coverage > 0.05
    # defined in the include, referred to by no shape
    assert not s["glass"].used and not s["never"].used
    # the wall after the attribute blocks has pbrt-v4's default material (diffuse): listed, not tested
    assert s["diffuse#0"].used and s["diffuse#0"].coverage > 0.5 and s["diffuse#0"].adapter == ""


def test_scoping_include_relative_to_the_including_file_and_ply():
    scene = read_pbrt_scene(DATA / "scoped.pbrt")
    s = by_id(scene)
    assert set(s) == {"diffuse#0", "conductor#0", "brushed", "spare"}
    # inside the first block: roughness 0.25 without remapping
    assert s["conductor#0"].material["alpha_u"] == 0.25 and s["conductor#0"].material["alpha_v"] == 0.25
    # NamedMaterial before its MakeNamedMaterial (inside the include, relative path to ../quad.ply)
    assert s["brushed"].material["alpha_u"] == pytest.approx(0.1) and s["brushed"].material["alpha_v"] == 0.5
    assert s["brushed"].source.endswith("sub/aniso.pbrt:2") and s["brushed"].coverage > 0.1
    # after AttributeEnd the outer diffuse is back: the floor disk is diffuse
    assert s["diffuse#0"].coverage > 0.3
    assert not s["spare"].used
    assert sum(b.coverage for b in scene.bsdfs) == pytest.approx(1.0)  # every ray hits the big floor
    # the id image agrees with the coverage
    img = scene.id_image
    ids = list(s)
    for i, name in enumerate(ids):
        assert (img == i).mean() == pytest.approx(s[name].coverage)


def test_with_adapter_conductors_get_a_diff_case_and_others_carry_pbrt_parameters():
    s = by_id(read_pbrt_scene(DATA / "room.pbrt", adapter="my_pbrt.py:PbrtBSDF"))
    gold = s["gold"]
    assert gold.adapter == "my_pbrt.py:PbrtBSDF"
    assert gold.material == {"model": "conductor", "uroughness": 0.04, "vroughness": 0.16}
    assert gold.reference == {"model": "ggx", "alpha_u": 0.04, "alpha_v": 0.16, "sampling": "vndf",
                              "convention": "pbrt", "remaproughness": "true"}
    assert s["raw"].reference["remaproughness"] == "false"
    assert s["diffuse#0"].adapter == "my_pbrt.py:PbrtBSDF" and s["diffuse#0"].material == {"model": "diffuse"}
    assert s["never"].material == {"model": "coateddiffuse", "reflectance": "0.2 0.3 0.4", "roughness": 0.1}


def _square_theta_cdf(theta_deg: float, t: float) -> float:
    """Share of a uniform [-t, t]^2 screen within tan(theta) of its centre (disc-square intersection area)."""
    r = math.tan(math.radians(theta_deg))
    if r <= t:
        return math.pi * r * r / (4 * t * t)
    seg = r * r * math.acos(t / r) - t * math.sqrt(r * r - t * t)  # one circular segment beyond a side
    return min((math.pi * r * r - 4 * seg) / (4 * t * t), 1.0)


def _analytic_quantile(q: float, t: float) -> float:
    from scipy.optimize import brentq

    return brentq(lambda th: _square_theta_cdf(th, t) - q, 0.0, math.degrees(math.atan(t * math.sqrt(2))))


def test_looking_straight_down_the_theta_quantiles_are_analytic():
    scene = read_pbrt_scene(DATA / "lookdown.pbrt")
    (b,) = scene.bsdfs
    assert b.coverage == 1.0 and len(b.wi) == 120 * 120
    t = math.tan(math.radians(30.0))  # fov 60 on a square film: the screen is [-t, t]^2
    chosen = choose_wi(b.wi, b.weights)
    thetas = [w[0] for w in chosen]
    expected = [_analytic_quantile((k + 0.5) / 4, t) for k in range(4)]
    # 120 x 120 pixel centres: the discrete quantiles are within a fraction of a pixel's angle (~0.5 deg)
    assert thetas[:4] == pytest.approx(expected, abs=0.3)
    # the most grazing direction seen: the corner pixel's centre
    corner = math.degrees(math.atan(math.sqrt(2) * t * (1 - 1 / 120)))
    assert thetas[-1] == pytest.approx(corner, abs=0.01)
    # the disk's tangent is azimuthal: wi (towards the camera above the centre) has phi = 90 everywhere
    assert np.allclose(b.wi[:, 1], 90.0, atol=1e-6)
    assert all(abs(w[1] - 90.0) < 1e-6 for w in chosen)


def test_choose_wi_weighted_quantiles_and_grazing():
    rng = np.random.default_rng(3)
    theta = rng.uniform(0, 60, 4000)
    wi = np.stack([theta, np.full_like(theta, 45.0)], axis=1)
    out = choose_wi(wi, np.ones(len(wi)), n=4)
    assert [w[0] for w in out[:4]] == pytest.approx([7.5, 22.5, 37.5, 52.5], abs=1.0)
    assert out[-1][0] == pytest.approx(theta.max(), abs=0.01)
    # weights move the quantiles: the directions above 30 deg weigh 3x as much
    w = np.where(theta > 30, 3.0, 1.0)
    heavy = choose_wi(wi, w, n=4)
    assert heavy[0][0] > out[0][0] + 5
    assert weighted_quantile(np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.0, 2.0]), 0.5) == 2.0
    # zero-weight directions are never chosen, not even as the most grazing
    w0 = np.where(theta > 50, 0.0, 1.0)
    assert max(x[0] for x in choose_wi(wi, w0)) <= 50.0
    assert choose_wi(np.zeros((0, 2)), np.zeros(0)) == []


def test_plan_of_the_room_loads_and_says_why():
    scene = read_pbrt_scene(DATA / "room.pbrt")
    cases = scene_cases(scene)
    text = plan_document(scene, cases, {}, name="room")
    plan = plan_from_dict(tomllib.loads(text))
    assert [c.materials[0]["alpha_u"] for c in plan.cases] == [0.2, 0.04]
    assert all(c.adapter == "reference" for c in plan.cases)
    assert "gold (conductor, defined at" in text and "% of the pixels, theta_i" in text
    assert "skipped: never (coateddiffuse" in text and "unused: no shape refers to it" in text
    table = materials_table(scene, cases, {})
    assert "not tested: unused" in table and "gold" in table.splitlines()[1]


def test_plan_with_adapter_has_a_diff_case_per_conductor():
    scene = read_pbrt_scene(DATA / "room.pbrt", adapter="my_pbrt.py:PbrtBSDF")
    plan = plan_from_dict(tomllib.loads(plan_document(scene, scene_cases(scene), {}, name="room")))
    kinds = [(c.materials[0]["model"], tuple(c.checks)) for c in plan.cases]
    assert kinds.count(("ggx", ("diff",))) == 2
    assert ("diffuse", ("chi2", "pdf-integral", "weight", "reciprocity")) in kinds


@pytest.mark.parametrize("text, where, words", [
    ('WorldBegin\nShape "sphere" "float radius" [ 1\n', ":2", "unclosed '['"),
    ('WorldBegin\nFoo "x"\n', ":2", "unknown directive"),
    ('WorldBegin\nNamedMaterial "nope"\nShape "sphere"\n', ":2", "is not defined"),
    ('WorldBegin\nAttributeEnd\n', ":2", "AttributeEnd without"),
    ('Include "missing.pbrt"\n', ":1", "no such file"),
    ('WorldBegin\nShape "sphere" "float radius" "big"\n', ":2", "takes numbers"),
    ('LookAt 0 0 1 0 0\n', ":1", "LookAt takes 9 numbers"),
])
def test_bad_scenes_name_file_and_line(tmp_path, text, where, words):
    p = tmp_path / "bad.pbrt"
    p.write_text(text)
    with pytest.raises(SceneError) as e:
        parse_pbrt(p)
    assert f"bad.pbrt{where}" in str(e.value) and words in str(e.value)
    assert e.value.exit_code == 2


def test_mix_splits_its_pixels_between_its_components(tmp_path):
    (tmp_path / "mix.pbrt").write_text(
        'LookAt 0 0 2 0 0 0 0 1 0\nCamera "perspective" "float fov" 30\n'
        'Film "rgb" "integer xresolution" 100 "integer yresolution" 100\nWorldBegin\n'
        'MakeNamedMaterial "a" "string type" "conductor" "float roughness" 0.1\n'
        'MakeNamedMaterial "b" "string type" "conductor" "float roughness" 0.4\n'
        'MakeNamedMaterial "m" "string type" "mix" "string materials" [ "a" "b" ] "float amount" 0.25\n'
        'NamedMaterial "m"\nShape "disk" "float radius" 100\n')
    s = by_id(read_pbrt_scene(tmp_path / "mix.pbrt"))
    assert s["m"].coverage == 0.0 and s["m"].used and s["a"].used and s["b"].used
    # pbrt-v4 MixMaterial picks materials[1] with probability amount
    assert s["b"].coverage == pytest.approx(0.25, abs=0.02)
    assert s["a"].coverage + s["b"].coverage == pytest.approx(1.0)
