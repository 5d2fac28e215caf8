"""The numpy oracle: normalization, sample/pdf/eval consistency, quarter points, validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.distributions import GGX, Beckmann, Blinn
from bsdfcheck.reference_impl.params import MaterialError, parse_material
from tests.materials import MATERIALS

PARAMS = [
    GGX(0.2, 0.05), GGX(1.5, 2.0), GGX(0.01, 0.3), GGX(0.5, 0.5),
    Beckmann(0.3, 0.1), Beckmann(1.2, 0.4), Beckmann(0.05, 0.05),
    Blinn(10, 100), Blinn(-1.9, 5), Blinn(0, 0), Blinn(500, 20),
]


@pytest.mark.parametrize("dist", PARAMS, ids=lambda d: f"{d.name}-{d.ax:g}-{d.ay:g}")
def test_projected_ndf_integrates_to_one(dist):
    # The integral of D(h) cos(theta_h) over the hemisphere is 1 (docs/math.md 2), to 1e-6.
    def f(z, phi):
        s = np.sqrt(1.0 - z * z)
        h = np.array([[s * np.cos(phi), s * np.sin(phi), z]])
        return dist.pdf_h(h)[0]

    # Split z near the pole where narrow lobes live.
    total = 0.0
    for z0, z1 in ((0.0, 0.9), (0.9, 0.999), (0.999, 1.0)):
        v, _ = integrate.dblquad(f, 0.0, 2 * np.pi, z0, z1, epsabs=1e-10, epsrel=1e-10)
        total += v
    assert abs(total - 1.0) < 1e-6




def _wi(theta_deg, phi_deg, n):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.tile([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], (n, 1))


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: f"{m['model']}-{m.get('sampling', 'ndf')}")
@pytest.mark.parametrize("theta", [0.0, 45.0, 89.0])
def test_sample_pdf_eval_consistent(material, theta):
    bsdf = ConductorBSDF(material)
    rng = np.random.default_rng(7)
    n = 20000
    wi = _wi(theta, 30.0, n)
    wo, pdf, weight = bsdf.sample(wi, rng.random((n, 2)))
    ok = pdf > 0
    assert ok.mean() > 0.3
    assert np.all(np.isfinite(wo)) and np.allclose(np.linalg.norm(wo, axis=1), 1.0, atol=1e-12)
    assert np.all(wo[ok, 2] > 0)
    np.testing.assert_allclose(bsdf.pdf(wi[ok], wo[ok]), pdf[ok], rtol=1e-10)
    f = bsdf.eval(wi[ok], wo[ok])
    np.testing.assert_allclose(weight[ok], f * wo[ok, 2] / pdf[ok], rtol=1e-10)
    assert np.all(weight[~ok] == 0)


@pytest.mark.parametrize("material", MATERIALS, ids=lambda m: f"{m['model']}-{m.get('sampling', 'ndf')}")
def test_reciprocal(material):
    bsdf = ConductorBSDF(material)
    rng = np.random.default_rng(3)
    z = rng.random((5000, 2))
    p = rng.random((5000, 2)) * 2 * np.pi
    s = np.sqrt(1 - z**2)
    wi = np.stack([s[:, 0] * np.cos(p[:, 0]), s[:, 0] * np.sin(p[:, 0]), z[:, 0]], 1)
    wo = np.stack([s[:, 1] * np.cos(p[:, 1]), s[:, 1] * np.sin(p[:, 1]), z[:, 1]], 1)
    np.testing.assert_allclose(bsdf.eval(wi, wo), bsdf.eval(wo, wi), rtol=1e-12, atol=0)


@pytest.mark.parametrize("dist", [GGX(0.2, 0.05), Beckmann(0.3, 0.1), Blinn(10, 100)], ids=lambda d: d.name)
def test_quarter_points_are_continuous(dist):
    # At u1 = 0, 0.25, 0.5, 0.75 the vector phi form gives the axis directions exactly, and a
    # neighbour one ulp away lands next to it (docs/math.md 7).
    u2 = 0.3
    for u1, axis in ((0.0, (1, 0)), (0.25, (0, 1)), (0.5, (-1, 0)), (0.75, (0, -1))):
        h = dist.sample_h(np.array([[u1, u2]]))[0]
        s = np.hypot(h[0], h[1])
        np.testing.assert_allclose(h[:2] / s, axis, atol=1e-12)
        for nb in (np.nextafter(u1, 1.0), np.nextafter(u1, -1.0) if u1 > 0 else 1.0 - 2.0**-53):
            hn = dist.sample_h(np.array([[nb, u2]]))[0]
            assert np.linalg.norm(hn - h) < 1e-7
    top = dist.sample_h(np.array([[1.0 - 2.0**-24, u2]]))[0]
    first = dist.sample_h(np.array([[0.0, u2]]))[0]
    assert np.linalg.norm(top - first) < 1e-5


def test_horizon_microfacets_fail_cleanly():
    bsdf = ConductorBSDF({"model": "ggx", "alpha": 0.5})
    u = np.array([[0.1, 1.0 - 2.0**-53], [0.7, np.nextafter(1.0, 0.0)]])
    wo, pdf, weight = bsdf.sample(_wi(60, 0, 2), u)
    assert np.all(np.isfinite(wo)) and np.all(np.isfinite(pdf)) and np.all(np.isfinite(weight))


@pytest.mark.parametrize(
    "material, parameter",
    [
        ({"model": "ggx", "alpha_u": 0.0, "alpha_v": 0.1}, "alpha_u"),
        ({"model": "ggx", "alpha_u": 0.1, "alpha_v": float("nan")}, "alpha_v"),
        ({"model": "beckmann", "alpha_u": -1, "alpha_v": 0.1}, "alpha_u"),
        ({"model": "blinn", "exponent_u": -2, "exponent_v": 1}, "exponent_u"),
        ({"model": "blinn", "exponent_u": 1, "exponent_v": float("inf")}, "exponent_v"),
        ({"model": "blinn", "exponent": 1, "sampling": "vndf"}, "sampling"),
        ({"model": "phong", "alpha": 1}, "model"),
        ({"model": "ggx"}, "alpha_u"),
    ],
)
def test_material_validation_names_parameter(material, parameter):
    with pytest.raises(MaterialError) as err:
        parse_material(material)
    assert err.value.parameter == parameter
    assert "allowed" in str(err.value)
