"""Mitsuba 3 scene reader: the fallback parser against hand-derived expectations, Mitsuba's loader and
first-hit buffer against analytic direction distributions, and the two paths against each other.

Scenes: tests/data/scenes/mitsuba (nested.xml includes materials.xml; plane_perspective.xml and
plane_ortho.xml are planes under known cameras). The Mitsuba-path tests skip without Mitsuba.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.errors import BadInputError
from bsdfcheck.scenes import mitsuba_xml
from bsdfcheck.scenes.mitsuba_scene import mitsuba_available, read_mitsuba_scene

DATA = Path(__file__).resolve().parents[1] / "data" / "scenes" / "mitsuba"
needs_mitsuba = pytest.mark.skipif(not mitsuba_available(), reason="needs Mitsuba 3 with a working LLVM variant")


def _by_id(scene):
    return {b.id: b for b in scene.bsdfs}


# ---------------------------------------------------------------------------------------------------
# the fallback parser, hand-derived expectations
# ---------------------------------------------------------------------------------------------------
def test_nested_scene_bsdfs_ids_kinds_used_and_materials():
    scene = read_mitsuba_scene(DATA / "nested.xml", {}, use_mitsuba=False)
    b = _by_id(scene)
    # leaves only (the blendbsdf and twosided containers are not cases), in document order, the
    # included file's BSDF first (the <include> comes before the others)
    assert [x.id for x in scene.bsdfs] == ["white", "metal", "spare", "roughplastic#1", "diffuse#1",
                                           "roughconductor#1"]
    assert [x.kind for x in scene.bsdfs] == ["diffuse", "roughconductor", "roughplastic", "roughplastic",
                                             "diffuse", "roughconductor"]
    assert {k: x.used for k, x in b.items()} == {"white": True, "metal": True, "spare": False,
                                                  "roughplastic#1": True, "diffuse#1": True,
                                                  "roughconductor#1": True}
    assert b["white"].source == "materials.xml:4" and b["metal"].source == "nested.xml:4"
    # <default name="rough" value="0.2"/> from the included file, substituted into $rough
    assert b["metal"].material == {"model": "mitsuba", "plugin": "roughconductor", "distribution": "ggx",
                                   "alpha": 0.2, "material": "none"}
    assert b["metal"].reference == {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.2, "sampling": "vndf",
                                    "convention": "mitsuba"}
    # Mitsuba's default distribution is Beckmann
    assert b["roughconductor#1"].reference["model"] == "beckmann"
    assert b["roughplastic#1"].material == {"model": "mitsuba", "plugin": "roughplastic", "alpha": 0.05}
    assert b["roughplastic#1"].reference is None
    # a colour is not a flat parameter: the XML form
    white = b["white"].material
    assert white["model"] == "mitsuba" and set(white) == {"model", "xml", "xml_path"}
    assert '<rgb name="reflectance" value="0.8, 0.7, 0.6"' in white["xml"] and 'version="3.0.0"' in white["xml"]
    assert b["spare"].coverage == 0.0 and len(b["spare"].wi) == 0
    assert any("unused" in n for n in b["spare"].notes)
    assert any("weight 0.25" in n for n in b["roughplastic#1"].notes)


def test_define_overrides_default():
    scene = read_mitsuba_scene(DATA / "nested.xml", {"rough": "0.45"}, use_mitsuba=False)
    metal = _by_id(scene)["metal"]
    assert metal.material["alpha"] == 0.45 and metal.reference["alpha_u"] == 0.45


def test_unknown_variable_and_unused_define_are_bad_input(tmp_path):
    p = tmp_path / "s.xml"
    p.write_text('<scene version="3.0.0"><bsdf type="diffuse" id="a"><float name="x" value="$nope"/></bsdf></scene>')
    with pytest.raises(BadInputError, match=r"\$nope"):
        mitsuba_xml.read_xml(p)
    with pytest.raises(BadInputError, match="-D"):
        mitsuba_xml.read_xml(DATA / "plane_ortho.xml", {"unused": "1"})


def test_blend_and_twosided_split_the_pixels():
    scene = read_mitsuba_scene(DATA / "nested.xml", {}, use_mitsuba=False)
    b = _by_id(scene)
    metal, plastic = b["metal"], b["roughplastic#1"]
    # blendbsdf weight 0.25: both leaves see the same pixels, with weights 0.75 and 0.25
    np.testing.assert_array_equal(metal.wi, plastic.wi)
    assert np.allclose(metal.weights, 0.75) and np.allclose(plastic.weights, 0.25)
    assert metal.coverage == pytest.approx(3 * plastic.coverage)
    # the disk shows its back side: twosided's second BSDF gets every pixel, mirrored to the front;
    # the first (white) gets none
    assert b["roughconductor#1"].coverage > 0 and np.all(b["roughconductor#1"].wi[:, 0] < 90)
    assert b["white"].coverage == 0.0
    # the id image names the dominant leaf per pixel, -1 elsewhere
    img = scene.id_image
    assert img.shape == (36, 48)
    ids = [x.id for x in scene.bsdfs]
    assert (img == ids.index("metal")).sum() == len(metal.wi)
    assert (img == ids.index("roughplastic#1")).sum() == 0
    assert (img == ids.index("roughconductor#1")).sum() == len(b["roughconductor#1"].wi)


def test_orthographic_plane_fallback_is_analytic():
    scene = read_mitsuba_scene(DATA / "plane_ortho.xml", {}, use_mitsuba=False)
    (tile,) = scene.bsdfs
    # the 1 x 1 square spans half the image's width and, foreshortened by cos 60, a quarter of its height
    assert tile.coverage == pytest.approx(0.125, abs=1e-12)
    assert np.allclose(tile.wi[:, 0], 60.0, atol=1e-6) and np.allclose(tile.wi[:, 1], 270.0, atol=1e-6)


def _perspective_theta_quantile(q: float, fov_deg: float = 60.0) -> float:
    """theta_i quantile of a square image looking straight down at a plane: tan theta = tan(fov/2) rho,
    rho uniform over the square [-1, 1]^2, so P(rho <= r) = pi r^2 / 4 for r <= 1."""
    return math.degrees(math.atan(math.tan(math.radians(fov_deg / 2)) * math.sqrt(4.0 * q / math.pi)))


@pytest.mark.parametrize("use_mitsuba", [False, pytest.param(True, marks=needs_mitsuba)])
def test_perspective_plane_wi_quantiles_are_analytic(use_mitsuba):
    scene = read_mitsuba_scene(DATA / "plane_perspective.xml", {}, use_mitsuba=use_mitsuba)
    (ground,) = scene.bsdfs
    assert ground.coverage == 1.0 and len(ground.wi) == 64 * 64
    for q in (0.1, 0.25, 0.5, 0.75):
        assert np.quantile(ground.wi[:, 0], q) == pytest.approx(_perspective_theta_quantile(q), abs=0.3), q
    # corners: tan theta = tan 30 sqrt(2) at the image's corners (pixel centres a little inside)
    corner = math.degrees(math.atan(math.tan(math.radians(30)) * math.sqrt(2) * 63 / 64))
    assert ground.wi[:, 0].max() == pytest.approx(corner, abs=0.05)
    # phi: the square is symmetric under quarter turns
    for q, phi in ((0.25, 90.0), (0.5, 180.0), (0.75, 270.0)):
        assert np.quantile(ground.wi[:, 1], q) == pytest.approx(phi, abs=3.0)


# ---------------------------------------------------------------------------------------------------
# textured roughness
# ---------------------------------------------------------------------------------------------------
def _write_texture(path: Path, values: np.ndarray) -> None:
    import OpenImageIO as oiio  # noqa: N813

    h, w = values.shape
    out = oiio.ImageOutput.create(str(path))
    fmt = "uint8" if path.suffix == ".png" else "float"
    out.open(str(path), oiio.ImageSpec(w, h, 1, fmt))
    out.write_image(values.astype(np.uint8 if fmt == "uint8" else np.float32).reshape(h, w, 1))
    out.close()


def _textured_scene(tmp_path: Path) -> Path:
    # alpha texels 0.05 .. 0.5: min 0.05, median of the 6 values (0.15 + 0.2) / 2, max 0.5
    _write_texture(tmp_path / "rough.exr", np.array([[0.3, 0.05, 0.2], [0.5, 0.1, 0.15]]))
    scene = (DATA / "plane_perspective.xml").read_text().replace(
        '<float name="alpha" value="0.3"/>',
        '<texture type="bitmap" name="alpha"><string name="filename" value="rough.exr"/></texture>')
    p = tmp_path / "textured.xml"
    p.write_text(scene)
    return p


@pytest.mark.parametrize("use_mitsuba", [False, pytest.param(True, marks=needs_mitsuba)])
def test_bitmap_roughness_gives_one_case_per_texture_level(tmp_path, use_mitsuba):
    scene = read_mitsuba_scene(_textured_scene(tmp_path), {}, use_mitsuba=use_mitsuba)
    assert [b.id for b in scene.bsdfs] == ["ground[alpha=min]", "ground[alpha=median]", "ground[alpha=max]"]
    alphas = [b.material["alpha"] for b in scene.bsdfs]
    assert alphas == pytest.approx([0.05, 0.175, 0.5])
    assert [b.reference["alpha_u"] for b in scene.bsdfs] == pytest.approx([0.05, 0.175, 0.5])
    assert all(b.material["plugin"] == "roughconductor" for b in scene.bsdfs)
    assert sum(b.coverage for b in scene.bsdfs) == pytest.approx(1.0)
    assert any("alpha texture rough.exr: min 0.05, median 0.175, max 0.5" in n for n in scene.bsdfs[0].notes)


@needs_mitsuba
def test_png_texture_values_are_mitsubas(tmp_path):
    # an 8-bit texture is sRGB-decoded by Mitsuba's bitmap unless raw: texture_values does the same
    from bsdfcheck.adapters.mitsuba_adapter import import_mitsuba

    mi, dr = import_mitsuba()
    texels = np.array([[0, 64, 128], [192, 230, 255]])
    _write_texture(tmp_path / "r.png", texels)
    u, v = np.meshgrid((np.arange(3) + 0.5) / 3, (np.arange(2) + 0.5) / 2)
    for raw in (False, True):
        tex = mi.load_dict({"type": "bitmap", "filename": str(tmp_path / "r.png"), "raw": raw,
                            "filter_type": "nearest"})
        si = dr.zeros(mi.SurfaceInteraction3f, 6)
        si.uv = mi.Point2f(u.ravel().astype(np.float32), v.ravel().astype(np.float32))
        theirs = np.sort(np.asarray(tex.eval_1(si), dtype=np.float64).reshape(-1))  # Mitsuba's values at the texels
        ours = np.sort(mitsuba_xml.texture_values(str(tmp_path / "r.png"), raw))
        np.testing.assert_allclose(ours, theirs, atol=2e-6)


@needs_mitsuba
def test_named_iors_are_mitsubas():
    from bsdfcheck.adapters.mitsuba_adapter import import_mitsuba

    mi, _ = import_mitsuba()
    for name in ("bk7", "water", "diamond", "acrylic glass"):
        bsdf = mi.load_dict({"type": "roughdielectric", "int_ior": name, "ext_ior": "air"})
        eta = float(np.asarray(mi.traverse(bsdf)["eta"]).reshape(-1)[0])
        assert eta == pytest.approx(mitsuba_xml.NAMED_IORS[name] / mitsuba_xml.NAMED_IORS["air"], rel=1e-6), name


def test_roughdielectric_reference():
    ref, why = mitsuba_xml.reference_of("roughdielectric", {"alpha": 0.2, "int_ior": "bk7",
                                                            "distribution": "ggx"}, True)
    assert why is None
    assert ref == {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.2, "sampling": "vndf", "bsdf": "dielectric",
                   "int_ior": 1.5046, "ext_ior": 1.000277, "convention": "mitsuba"}
    ref, why = mitsuba_xml.reference_of("roughconductor", {"alpha": 0.2}, True)  # default material Cu
    assert ref is None and "Fresnel" in why


# ---------------------------------------------------------------------------------------------------
# Mitsuba's loader and the fallback agree
# ---------------------------------------------------------------------------------------------------
@needs_mitsuba
@pytest.mark.parametrize("name,defines", [("nested.xml", {}), ("nested.xml", {"rough": "0.45"}),
                                          ("plane_perspective.xml", {}), ("plane_ortho.xml", {})])
def test_mitsuba_and_fallback_agree(name, defines):
    ours = read_mitsuba_scene(DATA / name, defines, use_mitsuba=False)
    theirs = read_mitsuba_scene(DATA / name, defines, use_mitsuba=True)
    key = [(b.id, b.kind, b.used, b.source, str(b.material), str(b.reference)) for b in ours.bsdfs]
    assert key == [(b.id, b.kind, b.used, b.source, str(b.material), str(b.reference)) for b in theirs.bsdfs]
    assert ours.resolution == theirs.resolution
    agree = np.mean(ours.id_image == theirs.id_image)
    assert agree > 0.995, agree  # a pixel may flip at a silhouette
    for a, b in zip(ours.bsdfs, theirs.bsdfs, strict=True):
        assert a.coverage == pytest.approx(b.coverage, abs=0.005), a.id
        if len(a.wi) and len(b.wi):
            for q in (0.0, 0.1, 0.5, 0.9, 1.0):
                assert np.quantile(a.wi[:, 0], q) == pytest.approx(np.quantile(b.wi[:, 0], q), abs=0.5), (a.id, q)
                assert np.quantile(a.wi[:, 1], q) == pytest.approx(np.quantile(b.wi[:, 1], q), abs=2.0), (a.id, q)


@needs_mitsuba
def test_mitsuba_path_renders_the_orthographic_plane():
    scene = read_mitsuba_scene(DATA / "plane_ortho.xml", {}, use_mitsuba=True)
    (tile,) = scene.bsdfs
    assert tile.coverage == pytest.approx(0.125, abs=1e-12)
    assert np.allclose(tile.wi[:, 0], 60.0, atol=1e-3) and np.allclose(tile.wi[:, 1], 270.0, atol=1e-3)
    assert any("rendered by Mitsuba" in n for n in tile.notes)
