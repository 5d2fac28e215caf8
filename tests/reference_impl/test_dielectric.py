"""The reference rough dielectric (Walter et al. 2007; docs/math.md 11): Fresnel, pdf, chi2, weight,
reciprocity, energy, the smooth limit, material keys and the reference adapter."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from scipy import stats

from bsdfcheck.adapters.reference import ReferenceAdapter
from bsdfcheck.errors import BadInputError
from bsdfcheck.reference_impl.bsdf import ConductorBSDF, DielectricBSDF, fresnel_dielectric, make_bsdf
from bsdfcheck.reference_impl.geometry import reflect, refract
from bsdfcheck.reference_impl.params import MaterialError, model_keys, parse_material
from tests.conftest import run_cli

GGX_A = {"model": "ggx", "bsdf": "dielectric", "alpha_u": 0.3, "alpha_v": 0.15}
# (material, theta_i in degrees): eta 1.5 and 1/1.5, wi above and below the horizon, every model.
CASES = [
    ({**GGX_A, "int_ior": 1.5}, 45.0),
    ({**GGX_A, "int_ior": 1.5}, 135.0),
    ({**GGX_A, "eta": 1 / 1.5, "sampling": "vndf"}, 45.0),
    ({**GGX_A, "eta": 1 / 1.5, "sampling": "vndf"}, 135.0),
    ({**GGX_A, "int_ior": 1.5, "sampling": "vndf"}, 170.0),
    ({"model": "beckmann", "bsdf": "dielectric", "alpha_u": 0.25, "alpha_v": 0.4, "sampling": "vndf"}, 60.0),
    ({"model": "beckmann", "bsdf": "dielectric", "alpha_u": 0.25, "alpha_v": 0.4, "sampling": "vndf"}, 120.0),
    ({"model": "beckmann", "bsdf": "dielectric", "alpha": 0.3, "ext_ior": 1.33, "int_ior": 1.0}, 20.0),
    ({"model": "blinn", "bsdf": "dielectric", "exponent_u": 30, "exponent_v": 10, "int_ior": 1.33}, 50.0),
    ({"model": "blinn", "bsdf": "dielectric", "exponent_u": 30, "exponent_v": 10, "int_ior": 1.33}, 130.0),
]


def _id(case) -> str:
    m, theta = case
    shape = m.get("alpha", m.get("alpha_u", m.get("exponent_u")))
    ior = m.get("eta", m.get("int_ior", 1.5) / m.get("ext_ior", 1.0))
    return f"{m['model']}-{shape:g}-{m.get('sampling', 'ndf')}-eta{ior:.3g}-{theta:g}"


def _dir(theta_deg: float, phi_deg: float = 30.0, n: int = 1) -> np.ndarray:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.tile([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], (n, 1))


def _grid(nz: int = 64, nphi: int = 128, sub: int = 12):
    """Midpoints of a (z, phi) grid over the sphere, ``sub x sub`` per coarse cell; d omega = dz dphi."""
    z = -1.0 + (np.arange(nz * sub) + 0.5) * (2.0 / (nz * sub))
    phi = (np.arange(nphi * sub) + 0.5) * (2 * np.pi / (nphi * sub))
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    s = np.sqrt(1.0 - zz * zz)
    w = np.stack([s * np.cos(pp), s * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    return w, (2.0 / (nz * sub)) * (2 * np.pi / (nphi * sub))


def _cells(values: np.ndarray, nz: int = 64, nphi: int = 128, sub: int = 12) -> np.ndarray:
    return values.reshape(nz, sub, nphi, sub).sum(axis=(1, 3))


def _bin(wo: np.ndarray, nz: int = 64, nphi: int = 128) -> np.ndarray:
    iz = np.clip(((wo[:, 2] + 1.0) * 0.5 * nz).astype(int), 0, nz - 1)
    phi = np.mod(np.arctan2(wo[:, 1], wo[:, 0]), 2 * np.pi)
    ip = np.clip((phi / (2 * np.pi) * nphi).astype(int), 0, nphi - 1)
    return np.bincount(iz * nphi + ip, minlength=nz * nphi).reshape(nz, nphi)


def _chi2_pvalue(bsdf, wi1: np.ndarray, n: int, seed: int) -> float:
    """Histogram of ``n`` samples vs ``n`` times the pdf's cell integrals, failed samples in one more cell."""
    w, d_omega = _grid()
    expected = n * _cells(bsdf.pdf(np.broadcast_to(wi1, w.shape), w) * d_omega).ravel()
    wi = np.broadcast_to(wi1, (n, 3)).copy()
    wo, pdf, _ = bsdf.sample(wi, np.random.default_rng(seed).random((n, 3)))
    ok = pdf > 0
    observed = _bin(wo[ok]).ravel()
    if np.any(observed[expected == 0] > 0):
        return 0.0
    exp = np.append(expected, max(n - expected.sum(), 0.0))
    obs = np.append(observed, np.count_nonzero(~ok)).astype(float)
    small = exp < 5
    exp = np.append(exp[~small], exp[small].sum())
    obs = np.append(obs[~small], obs[small].sum())
    keep = exp > 0
    chi2 = np.sum((obs[keep] - exp[keep]) ** 2 / exp[keep])
    return float(stats.chi2.sf(chi2, np.count_nonzero(keep) - 1))


# --- Fresnel ---------------------------------------------------------------------------------
def test_fresnel_known_values():
    f, cos_t = fresnel_dielectric(np.array([1.0]), np.array([1.5]))
    assert f[0] == pytest.approx(0.04, rel=1e-12) and cos_t[0] == pytest.approx(1.0)
    # Brewster's angle tan(theta_B) = eta: r_p = 0, F = r_s^2 / 2.
    tb = np.arctan(1.5)
    f, cos_t = fresnel_dielectric(np.array([np.cos(tb)]), np.array([1.5]))
    rs = (np.cos(tb) - 1.5 * cos_t[0]) / (np.cos(tb) + 1.5 * cos_t[0])
    assert f[0] == pytest.approx(0.5 * rs * rs, rel=1e-12)
    # Total internal reflection beyond the critical angle sin(theta_c) = 1/1.5, and F -> 1 at grazing.
    c_crit = np.sqrt(1.0 - (1 / 1.5) ** 2)
    f, cos_t = fresnel_dielectric(np.array([c_crit * 0.999, 0.0]), np.array([1 / 1.5, 1 / 1.5]))
    assert np.all(f == 1.0) and np.all(cos_t == 0.0)
    f, _ = fresnel_dielectric(np.array([c_crit * 1.01, 1e-9]), np.array([1 / 1.5, 1.5]))
    assert f[0] < 1.0 and f[1] == pytest.approx(1.0, abs=1e-8)


def test_fresnel_is_the_same_from_both_sides():
    # F(theta_i, eta) = F(theta_t, 1/eta): the reflectance of a refraction pair (docs/math.md 11).
    c = np.linspace(0.01, 1.0, 200)
    for eta in (1.5, 1 / 1.5, 2.4):
        f, cos_t = fresnel_dielectric(c, np.full_like(c, eta))
        ok = f < 1.0
        f_back, cos_back = fresnel_dielectric(cos_t[ok], np.full(ok.sum(), 1 / eta))
        np.testing.assert_allclose(f_back, f[ok], rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(cos_back, c[ok], rtol=1e-10)


def test_refract_obeys_snell():
    rng = np.random.default_rng(3)
    m = np.tile([0.0, 0.0, 1.0], (100, 1))
    wi = _dir(60.0, 10.0, 100) + 0.0 * rng.random((100, 3))
    f, cos_t = fresnel_dielectric(wi[:, 2], np.full(100, 1.5))
    wt = refract(wi, m, np.full(100, 1.5), cos_t)
    np.testing.assert_allclose(np.linalg.norm(wt, axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(np.hypot(wt[:, 0], wt[:, 1]) * 1.5, np.hypot(wi[:, 0], wi[:, 1]), rtol=1e-13)
    assert np.all(wt[:, 2] < 0)
    np.testing.assert_allclose(np.cross(wi, wt)[:, 2], 0.0, atol=1e-15)  # in the plane of incidence


# --- pdf, chi2, weight --------------------------------------------------------------------------
@pytest.mark.parametrize("case", CASES, ids=_id)
def test_pdf_integral_is_the_valid_fraction(case):
    # The pdf's integral over the whole sphere is the probability that sample() returns a direction:
    # 1 minus the failed samples (back-facing microfacets, reflections below, refractions above).
    material, theta = case
    bsdf = DielectricBSDF(material)
    wi1 = _dir(theta)[0]
    w, d_omega = _grid()
    total = float(np.sum(bsdf.pdf(np.broadcast_to(wi1, w.shape), w)) * d_omega)
    n = 200_000
    _, pdf, _ = bsdf.sample(np.broadcast_to(wi1, (n, 3)).copy(), np.random.default_rng(11).random((n, 3)))
    frac = float(np.mean(pdf > 0))
    assert total <= 1.0 + 1e-4
    assert frac > 0.8
    assert abs(total - frac) < 5.0 * np.sqrt(frac * (1 - frac) / n) + 2e-4, (total, frac)


@pytest.mark.parametrize("case", CASES, ids=_id)
def test_histogram_matches_pdf(case):
    material, theta = case
    assert _chi2_pvalue(DielectricBSDF(material), _dir(theta)[0], 200_000, seed=5) > 1e-4


class WrongJacobian(DielectricBSDF):
    """A planted bug: the transmission pdf with eta_i^2 in place of eta_o^2 (cf. pbrt-v4 dfa11074)."""

    def pdf(self, wi, wo):
        p = super().pdf(wi, wo)
        _, eta_i, eta_t = self._sides(wi)
        return np.where(wi[..., 2] * wo[..., 2] < 0, p * (eta_i / eta_t) ** 2, p)


@pytest.mark.parametrize("theta", [45.0, 135.0])
def test_histogram_test_catches_a_wrong_jacobian(theta):
    material = {**GGX_A, "int_ior": 1.5}
    assert _chi2_pvalue(WrongJacobian(material), _dir(theta)[0], 200_000, seed=5) < 1e-8


@pytest.mark.parametrize("shadowing", ["correlated", "separable"])
@pytest.mark.parametrize("case", CASES, ids=_id)
def test_weight_is_f_cos_over_pdf(case, shadowing):
    material, theta = case
    bsdf = DielectricBSDF({**material, "adjoint": shadowing == "separable"}, shadowing=shadowing)
    n = 20_000
    wi = _dir(theta, 30.0, n)
    wo, pdf, weight = bsdf.sample(wi, np.random.default_rng(2).random((n, 3)))
    ok = pdf > 0
    assert np.all(np.isfinite(wo)) and np.allclose(np.linalg.norm(wo, axis=1), 1.0, atol=1e-12)
    assert np.any(ok & (wo[:, 2] * wi[:, 2] < 0)) and np.any(ok & (wo[:, 2] * wi[:, 2] > 0))  # both lobes
    np.testing.assert_allclose(bsdf.pdf(wi[ok], wo[ok]), pdf[ok], rtol=1e-8)
    f = bsdf.eval(wi[ok], wo[ok])
    np.testing.assert_allclose(weight[ok], f * np.abs(wo[ok, 2]) / pdf[ok], rtol=1e-8)
    assert np.all(weight[~ok] == 0) and np.all(weight >= 0) and np.all(np.isfinite(weight))


def test_sample_needs_three_random_numbers():
    bsdf = DielectricBSDF({**GGX_A})
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        bsdf.sample(_dir(45.0, 0.0, 4), np.zeros((4, 2)))


def test_lobe_choice_uses_the_first_number():
    # u[:, 0] below F(wi.h) reflects, above it refracts; the 2D part alone fixes the microfacet.
    bsdf = DielectricBSDF({**GGX_A, "sampling": "vndf"})
    n = 1000
    wi = _dir(40.0, 30.0, n)
    u = np.random.default_rng(4).random((n, 3))
    lo, hi = u.copy(), u.copy()
    lo[:, 0], hi[:, 0] = 0.0, 1.0 - 1e-12
    wo_r, p_r, _ = bsdf.sample(wi, lo)
    wo_t, p_t, _ = bsdf.sample(wi, hi)
    assert np.all(wo_r[p_r > 0, 2] > 0) and np.all(wo_t[p_t > 0, 2] < 0)
    both = (p_r > 0) & (p_t > 0)
    assert both.mean() > 0.9
    # Same microfacet: the reflection's half vector equals the refraction's generalized half vector.
    h_r = wi[both] + wo_r[both]
    h_r /= np.linalg.norm(h_r, axis=1, keepdims=True)
    h_t = -(wi[both] + 1.5 * wo_t[both])
    h_t /= np.linalg.norm(h_t, axis=1, keepdims=True)
    np.testing.assert_allclose(h_r, h_t, atol=1e-9)


# --- reciprocity ----------------------------------------------------------------------------------
def _random_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.random.default_rng(seed).normal(size=(2, n, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return v[0], v[1]


@pytest.mark.parametrize("shadowing", ["correlated", "separable"])
@pytest.mark.parametrize("material", [m for m, _ in CASES[::2]], ids=lambda m: _id((m, 0)))
def test_generalized_reciprocity(material, shadowing):
    # Radiance BSDF with wi the camera side: f(wi, wo) / eta(wi)^2 == f(wo, wi) / eta(wo)^2; the
    # adjoint: f(wi, wo) / eta(wo)^2 == f(wo, wi) / eta(wi)^2 (Veach 1997, 5.2; docs/math.md 10 and 11).
    wi, wo = _random_pairs(40_000, 8)
    rad = DielectricBSDF(material, shadowing=shadowing)
    adj = DielectricBSDF({**material, "adjoint": "true"}, shadowing=shadowing)
    ext, int_ = rad.ior
    eta_i, eta_o = np.where(wi[:, 2] > 0, ext, int_), np.where(wo[:, 2] > 0, ext, int_)
    f_io, f_oi = rad.eval(wi, wo), rad.eval(wo, wi)
    a_io, a_oi = adj.eval(wi, wo), adj.eval(wo, wi)
    trans = (wi[:, 2] * wo[:, 2] < 0) & (f_io > 0)
    refl = (wi[:, 2] * wo[:, 2] > 0) & (f_io > 0)
    assert trans.sum() > 1000 and refl.sum() > 1000
    # rtol 1e-6: near the critical angle the Fresnel term from the two sides is ill-conditioned (~1e-8).
    np.testing.assert_allclose(f_io / eta_i**2, f_oi / eta_o**2, rtol=1e-6, atol=1e-300)
    np.testing.assert_allclose(a_io / eta_o**2, a_oi / eta_i**2, rtol=1e-6, atol=1e-300)
    # The two transport modes differ in the transmission by (eta_i / eta_o)^2 and agree in reflection.
    np.testing.assert_allclose(f_io[trans], a_io[trans] * (eta_i[trans] / eta_o[trans]) ** 2, rtol=1e-12,
                               atol=1e-300)  # Beckmann tails are denormal
    np.testing.assert_array_equal(f_io[refl], a_io[refl])
    # The radiance BSDF is not symmetric in transmission (the check above is not vacuous).
    assert np.max(np.abs(f_io[trans] / f_oi[trans] - 1.0)) > 0.5


# --- energy and the smooth limit ------------------------------------------------------------------
@pytest.mark.parametrize("shadowing", ["correlated", "separable"])
@pytest.mark.parametrize("case", CASES, ids=_id)
def test_albedo_of_the_adjoint_bsdf_is_at_most_one(case, shadowing):
    # The eta-unscaled (adjoint) BSDF conserves energy: the integral of f |cos_o| over wo is <= 1.
    material, theta = case
    bsdf = DielectricBSDF({**material, "adjoint": True}, shadowing=shadowing)
    wi1 = _dir(theta)[0]
    w, d_omega = _grid(32, 64, 16)
    albedo = float(np.sum(bsdf.eval(np.broadcast_to(wi1, w.shape), w) * np.abs(w[:, 2])) * d_omega)
    assert 0.5 < albedo <= 1.0 + 1e-4, albedo


def _close_to(wo: np.ndarray, target: np.ndarray) -> None:
    # Angles to the smooth direction; GGX has long tails, so quantiles: a few alpha (1e-4) at most.
    angle = np.arccos(np.clip(wo @ target, -1.0, 1.0))
    assert np.median(angle) < 1e-3 and np.quantile(angle, 0.9) < 5e-3, (np.median(angle), np.quantile(angle, 0.9))


@pytest.mark.parametrize("model", ["ggx", "beckmann"])
@pytest.mark.parametrize("theta, eta", [(45.0, 1.5), (10.0, 1.5), (80.0, 1.5), (160.0, 1.5), (135.0, 1.5),
                                        (45.0, 1 / 1.5), (160.0, 1 / 1.5)])
def test_smooth_limit_is_the_fresnel_split(model, theta, eta):
    # alpha -> 0: the reflected fraction is F(cos theta_i), wo the mirror or Snell direction, the adjoint
    # albedo 1 and the radiance transmission weight (eta_i / eta_t)^2 (docs/math.md 11).
    n = 100_000
    material = {"model": model, "bsdf": "dielectric", "alpha_u": 2e-4, "alpha_v": 1e-4, "eta": eta,
                "sampling": "vndf"}
    wi = _dir(theta, 30.0, n)
    u = np.random.default_rng(9).random((n, 3))
    rad, adj = DielectricBSDF(material), DielectricBSDF({**material, "adjoint": True})
    wo, pdf, w_rad = rad.sample(wi, u)
    _, _, w_adj = adj.sample(wi, u)
    assert np.mean(pdf > 0) > 0.999
    eta_i, eta_t = (1.0, eta) if wi[0, 2] > 0 else (eta, 1.0)
    s = np.sign(wi[0, 2])
    n_up = np.array([0.0, 0.0, s])
    f_smooth, cos_t = fresnel_dielectric(np.array([abs(wi[0, 2])]), np.array([eta_t / eta_i]))
    is_r = wo[:, 2] * wi[:, 2] > 0
    assert abs(is_r.mean() - f_smooth[0]) <= 5 * np.sqrt(f_smooth[0] * (1 - f_smooth[0]) / n) + 1e-9
    assert abs(np.mean(w_adj) - 1.0) < 1e-3
    assert abs(np.sum(w_adj[is_r]) / n - is_r.mean()) < 1e-3
    mirror = reflect(wi[:1] * s, n_up[None] * s)[0] * s
    _close_to(wo[is_r], mirror)
    if f_smooth[0] < 1.0:
        straight = refract(wi[:1] * s, np.array([[0.0, 0.0, 1.0]]), np.array([eta_t / eta_i]), cos_t)[0] * s
        _close_to(wo[~is_r], straight)
        np.testing.assert_allclose(w_rad[~is_r], w_adj[~is_r] * (eta_i / eta_t) ** 2, rtol=1e-12)
        assert abs(np.mean(w_adj[~is_r]) - 1.0) < 1e-3


# --- material keys and the adapter ---------------------------------------------------------------
def test_material_keys_and_defaults():
    m = parse_material({"model": "ggx", "bsdf": "dielectric", "alpha": 0.2})
    assert (m.bsdf, m.ext_ior, m.int_ior, m.adjoint) == ("dielectric", 1.0, 1.5, False)
    m = parse_material({"model": "ggx", "bsdf": "dielectric", "alpha": 0.2, "eta": 1.33, "ext_ior": 1.1})
    assert m.int_ior == pytest.approx(1.33 * 1.1) and m.eta == pytest.approx(1.33)
    assert parse_material(m.to_dict()) == m
    assert parse_material({**GGX_A, "eta": 1.5, "int_ior": 1.5}).int_ior == 1.5  # both, agreeing
    assert parse_material({**GGX_A, "adjoint": "yes"}).adjoint
    assert parse_material({"model": "ggx", "alpha": 0.2}).bsdf == "conductor"
    assert "int_ior" in model_keys("ggx", "dielectric") and "fresnel" not in model_keys("ggx", "dielectric")
    assert "int_ior" not in model_keys("ggx")


@pytest.mark.parametrize("extra, key", [
    ({"int_ior": 1.0}, "int_ior"),                 # eta = 1: an index-matched interface
    ({"eta": 1.0}, "eta"),
    ({"int_ior": 0.0}, "int_ior"),
    ({"ext_ior": -1.0}, "ext_ior"),
    ({"int_ior": float("inf")}, "int_ior"),
    ({"eta": float("nan")}, "eta"),
    ({"eta": 1.4, "int_ior": 1.5}, "eta"),
    ({"ext_ior": 1.33}, "ext_ior"),                # ambiguous: the harness would read int_ior = 1
    ({"fresnel": 0.5}, "fresnel"),
    ({"adjoint": "maybe"}, "adjoint"),
    ({"bsdf": "plastic"}, "bsdf"),
    ({"sampling": "vndf", "model": "blinn", "exponent": 10}, "sampling"),
])
def test_material_errors(extra, key):
    with pytest.raises(MaterialError) as e:
        parse_material({"model": "ggx", "bsdf": "dielectric", "alpha": 0.2, **extra})
    assert e.value.parameter == key


def test_conductor_refuses_a_dielectric_material():
    with pytest.raises(ValueError, match="bsdf=conductor"):
        ConductorBSDF({**GGX_A})
    assert isinstance(make_bsdf({**GGX_A}), DielectricBSDF)
    assert isinstance(make_bsdf({"model": "ggx", "alpha": 0.1}), ConductorBSDF)


def test_reference_adapter_builds_the_dielectric():
    a = ReferenceAdapter({**GGX_A, "int_ior": 1.33, "shadowing": "separable"})
    assert isinstance(a.bsdf, DielectricBSDF) and a.bsdf.shadowing == "separable"
    assert (a.sample_dimension, a.transmits, a.ior, a.adjoint) == (3, True, (1.0, 1.33), False)
    assert a.fast_path == "numpy"
    assert ReferenceAdapter({"model": "ggx", "alpha": 0.3}).sample_dimension == 2

    class Sphere:  # the uniform sphere grid of harness/domain.py, in miniature
        frame = None
        kind = "sphere"
        n_cells = 64 * 128

        def histogram(self, wo, failed):
            counts = np.zeros(self.n_cells + 1, dtype=np.int64)
            counts[:-1] = _bin(wo[~failed]).ravel()
            counts[-1] = np.count_nonzero(failed)
            return counts

    counts = a.histogram(_dir(135.0)[0], 10_000, 3, Sphere())
    assert a.last_backend == "numpy" and counts.sum() == 10_000
    assert counts[:-1].reshape(64, 128)[32:].sum() > 0 and counts[:-1].reshape(64, 128)[:32].sum() > 0


@pytest.mark.parametrize("extra, key", [({"backend": "opencl"}, "backend"), ({"precision": "float32"}, "precision")])
def test_reference_adapter_refuses_opencl_for_the_dielectric(extra, key):
    with pytest.raises(BadInputError) as e:
        ReferenceAdapter({**GGX_A, **extra})
    assert e.value.parameter == key


def test_reference_adapter_names_the_dielectric_keys():
    with pytest.raises(MaterialError, match=r"bsdf=dielectric.*int_ior.*did you mean `int_ior`"):
        ReferenceAdapter({**GGX_A, "int_iro": 1.5})
    with pytest.raises(MaterialError, match="fresnel"):
        ReferenceAdapter({**GGX_A, "fresnel": 1.0})


# --- stability -------------------------------------------------------------------------------------
@pytest.mark.parametrize("material", [
    {"model": "ggx", "alpha_u": 1e-6, "alpha_v": 100.0},
    {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1, "sampling": "vndf", "eta": 1 / 1.5},
    {"model": "beckmann", "alpha": 1.0, "sampling": "vndf"},
    {"model": "beckmann", "alpha_u": 1e-6, "alpha_v": 1e-6},
    {"model": "blinn", "exponent_u": -1.999, "exponent_v": 1e12},
], ids=lambda m: "-".join(str(v) for v in m.values()))
def test_extremes_stay_finite(material):
    # Grazing wi down to the smallest normal double and exactly 0, on both sides, and special u.
    bsdf = DielectricBSDF({**material, "bsdf": "dielectric"})
    special = [0.0, 0.25, 0.5, 0.75, 1.0 - 2.0**-53, 1e-300, 1.0 - 1e-9]
    u = np.vstack([np.array(list(itertools.product(special, repeat=3))), np.random.default_rng(1).random((500, 3))])
    for cos_i in (1.0, 0.5, 1e-8, 1e-300, 2.2250738585072014e-308, 0.0):
        for side in (1.0, -1.0):
            wi1 = np.array([np.sqrt(1 - cos_i**2) * 0.8, np.sqrt(1 - cos_i**2) * 0.6, side * cos_i])
            wi = np.broadcast_to(wi1, u.shape).copy()
            with np.errstate(all="ignore"):  # extremes raise floating-point warnings by design
                wo, pdf, weight = bsdf.sample(wi, u)
                p_eval, f_eval = bsdf.pdf(wi, wo), bsdf.eval(wi, wo)
            for a in (pdf, weight, p_eval, f_eval):
                assert np.all(np.isfinite(a)) and np.all(a >= 0.0), (cos_i, side)
            assert np.all(np.isfinite(wo)) and np.allclose(np.linalg.norm(wo, axis=1), 1.0, atol=1e-9)
            if cos_i == 0.0:
                assert np.all(pdf == 0.0) and np.all(weight == 0.0)


# --- the harness's checks on the reference dielectric ----------------------------------------------
def _harness(material: str, checks: str, tmp_path) -> None:
    """``bsdfcheck check`` from wi 45 and 135 degrees: exit 0, every result passed."""
    out = tmp_path / "r.json"
    r = run_cli("check", "--adapter", "reference", "--material", material, "--checks", checks,
                "--wi-theta", "45,135", "--samples", "200000", "--seed", "7", "--no-progress", "--quiet",
                "--json", str(out))
    results = json.loads(out.read_text())["results"]
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(results) == 2 * len(checks.split(","))
    assert all(x["status"] == "passed" for x in results), [(x["check"], x["wi"], x["reason"]) for x in results]


@pytest.mark.slow
@pytest.mark.parametrize("material", [
    "ggx:bsdf=dielectric,alpha_u=0.3,alpha_v=0.1,int_ior=1.5",
    "beckmann:bsdf=dielectric,alpha_u=0.2,alpha_v=0.4,eta=0.6666666666666666,sampling=vndf,shadowing=separable",
])
def test_harness_checks_pass_from_both_sides(material, tmp_path):
    _harness(material, "chi2,pdf-integral,weight,reciprocity,furnace,diff", tmp_path)


@pytest.mark.slow
def test_harness_stability_passes_from_both_sides(tmp_path):
    # The full sweep (alphas 1e-6..100, grazing wi on both sides, special u per dimension): ~100 s.
    _harness("ggx:bsdf=dielectric,alpha_u=0.3,alpha_v=0.1,int_ior=1.5", "stability", tmp_path)


@pytest.mark.parametrize("model", ["ggx", "beckmann"])
@pytest.mark.parametrize("int_ior", [1.5, 1 / 1.5])
def test_agrees_with_mitsuba_roughdielectric(model, int_ior):
    # Mitsuba 3's roughdielectric (radiance mode, visible-normal sampling, separable G1 G1, Walter's
    # Beckmann G1) against the reference under the same convention, on random pairs over the sphere.
    pytest.importorskip("mitsuba")
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.reference_impl.distributions import WalterBeckmann

    mi = load_adapter("mitsuba", {"model": "mitsuba", "plugin": "roughdielectric", "distribution": model,
                                  "alpha_u": 0.3, "alpha_v": 0.1, "int_ior": int_ior, "ext_ior": 1.0})
    ref = DielectricBSDF({"model": model, "bsdf": "dielectric", "alpha_u": 0.3, "alpha_v": 0.1, "int_ior": int_ior,
                          "sampling": "vndf"}, shadowing="separable")
    if model == "beckmann":
        ref.dist = WalterBeckmann(0.3, 0.1)
    wi, wo = _random_pairs(20_000, 1)
    f_mi = np.asarray(mi.eval(wi, wo), dtype=np.float64).reshape(len(wi), -1)[:, 0]
    p_mi = np.asarray(mi.pdf(wi, wo), dtype=np.float64)
    f_ref, p_ref = ref.eval(wi, wo), ref.pdf(wi, wo)
    big_f, big_p = f_ref > 1e-3, p_ref > 1e-3
    assert np.count_nonzero(big_f & (wi[:, 2] * wo[:, 2] < 0)) > 200  # transmission pairs from both sides
    np.testing.assert_allclose(f_mi[big_f], f_ref[big_f], rtol=1e-3)  # Mitsuba runs in float32
    # Beckmann: Mitsuba's VNDF pdf uses Walter's rational G1 for the projected area, 0.35 % off (docs/math.md 3).
    np.testing.assert_allclose(p_mi[big_p], p_ref[big_p], rtol=1e-3 if model == "ggx" else 5e-3)
