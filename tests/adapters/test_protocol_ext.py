"""The optional protocol declarations read by CheckedAdapter (adapters/protocol.py): sample_dimension,
the fourth ``delta`` array, (N, C) values and channel views, delta_probability / delta_only, ior,
adjoint, transmits, two_sided; NotApplicable in run_task; iter_samples' dimensions."""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.adapters.protocol import CheckedAdapter, SampleBatch, TrackedMaterial
from bsdfcheck.checks import CheckContext, NotApplicable
from bsdfcheck.checks.common import iter_samples
from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.results import IncidentDirection, Status


def _lambert(wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine-weighted hemisphere sample from the 2D sample ``u`` (N, 2) (Malley's method)."""
    r, phi = np.sqrt(u[:, 0]), 2.0 * np.pi * u[:, 1]
    z = np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))
    wo = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    return wo, z / np.pi


class Lambert:
    """A Lambertian BSDF with knobs for every optional declaration."""

    def __init__(self, material, **attrs):
        self.material = material
        self.seen_u: list[np.ndarray] = []
        self.delta_share = 0.0  # u[:,0] below it: a delta sample (mirror direction)
        self.rgb: np.ndarray | None = None
        self.delta_values: object | None = None
        for k, v in attrs.items():
            setattr(self, k, v)

    def _values(self, f: np.ndarray) -> np.ndarray:
        return f if self.rgb is None else f[:, None] * self.rgb[None, :]

    def sample(self, wi, u):
        self.seen_u.append(u.copy())
        dim = getattr(self, "sample_dimension", 2)
        wo, pdf = _lambert(wi, u[:, dim - 2:])
        weight = self._values(np.ones(len(wi)))
        if self.delta_share <= 0.0 and self.delta_values is None:
            return wo, pdf, weight
        delta = u[:, 0] < self.delta_share
        wo = np.where(delta[:, None], wi * np.array([-1.0, -1.0, 1.0]), wo)
        pdf = np.where(delta, self.delta_share, pdf)
        return wo, pdf, weight, (delta if self.delta_values is None else self.delta_values)

    def pdf(self, wi, wo):
        return np.maximum(wo[:, 2], 0.0) / np.pi

    def eval(self, wi, wo):
        return self._values(np.where(wo[:, 2] > 0, 1.0 / np.pi, 0.0))


def _wrap(material=None, **attrs) -> CheckedAdapter:
    tracked = TrackedMaterial(material or {"model": "lambert"})
    return CheckedAdapter(Lambert(tracked, **attrs), "test.py:Lambert", tracked, ("model",))


def _wi(n: int) -> np.ndarray:
    return np.broadcast_to(np.array([0.6, 0.0, 0.8]), (n, 3)).copy()


def _ctx(adapter, seed: int = 3) -> CheckContext:
    return CheckContext(adapter=adapter, adapter_spec="test.py:Lambert", material={"model": "lambert"},
                        material_spec="lambert", wi=IncidentDirection(30.0, 0.0), samples=100, seed=seed, alpha=0.01)


# ------------------------------------------------------------------------------------- sample_dimension


def test_sample_dimension_defaults_to_two_and_is_validated():
    assert _wrap().sample_dimension == 2
    assert _wrap(sample_dimension=3).sample_dimension == 3
    for bad in (1, 4, 2.0, True, "3"):
        with pytest.raises(AdapterError, match="sample_dimension"):
            _wrap(sample_dimension=bad)


def test_iter_samples_draws_sample_dimension_numbers_and_keeps_the_two_dim_stream():
    two, three = _wrap(), _wrap(sample_dimension=3)
    u2 = np.concatenate([u for _w, u, *_ in iter_samples(_ctx(two), 1000, chunk=300)])
    u3 = np.concatenate([u for _w, u, *_ in iter_samples(_ctx(three), 1000, chunk=300)])
    assert u2.shape == (1000, 2) and u3.shape == (1000, 3)
    # the two-dim stream is the one of before: rng.random((m, 2)) per chunk from the seed
    rng = np.random.default_rng(3)
    expected = np.concatenate([rng.random((m, 2)) for m in (300, 300, 300, 100)])
    assert np.array_equal(u2, expected)
    assert [u.shape[1] for u in three.inner.seen_u] == [3, 3, 3, 3]


# ------------------------------------------------------------------------------------------------ delta


def test_three_arrays_are_all_smooth():
    batch = _wrap().sample_full(_wi(50), np.random.default_rng(1).random((50, 2)))
    assert isinstance(batch, SampleBatch) and batch.delta.dtype == np.bool_ and not batch.delta.any()


def test_delta_samples_are_failed_samples_in_the_smooth_view():
    a = _wrap(sample_dimension=3, delta_share=0.3)
    u = np.random.default_rng(2).random((400, 3))
    full = a.sample_full(_wi(400), u)
    wo, pdf, weight = a.sample(_wi(400), u)
    d = u[:, 0] < 0.3
    assert np.array_equal(full.delta, d) and 0 < d.sum() < 400
    assert np.all(full.pdf[d] == 0.3) and np.all(full.weight[d] == 1.0)  # the full view keeps them
    assert np.all(pdf[d] == 0.0) and np.all(weight[d] == 0.0)  # the smooth view fails them
    assert np.array_equal(pdf[~d], full.pdf[~d]) and np.array_equal(wo, full.wo)


def test_delta_given_as_zero_one_numbers_is_accepted_and_other_values_are_refused():
    u = np.full((4, 3), 0.5)
    ok = _wrap(sample_dimension=3, delta_values=np.array([0, 1, 1, 0]))
    assert ok.sample_full(_wi(4), u).delta.tolist() == [False, True, True, False]
    for bad, match in ((np.array([0, 2, 1, 0]), "0/1"), (np.zeros(3), "shape"), (np.array(["a"] * 4), "bool")):
        with pytest.raises(AdapterError, match=match):
            _wrap(sample_dimension=3, delta_values=bad).sample_full(_wi(4), u)


def test_smooth_view_zeroes_every_channel_of_a_delta_sample():
    a = _wrap(sample_dimension=3, delta_share=0.5, rgb=np.array([1.0, 0.5, 0.25]))
    u = np.random.default_rng(4).random((200, 3))
    _wo, _pdf, weight = a.sample(_wi(200), u)
    d = u[:, 0] < 0.5
    assert weight.shape == (200, 3) and np.all(weight[d] == 0.0) and np.all(weight[~d] == [1.0, 0.5, 0.25])


def test_is_delta_only_from_the_attribute_or_the_probe():
    assert _wrap(delta_only=True).is_delta_only(np.array([0.0, 0.0, 1.0]))
    assert not _wrap().is_delta_only(np.array([0.0, 0.0, 1.0]))
    assert not _wrap(sample_dimension=3, delta_share=0.5).is_delta_only(np.array([0.0, 0.0, 1.0]))
    everything = _wrap(sample_dimension=3, delta_share=1.1)  # u[:,0] < 1.1 always
    wi = np.array([0.6, 0.0, 0.8])
    assert everything.is_delta_only(wi)
    calls = len(everything.inner.seen_u)
    assert everything.is_delta_only(wi) and len(everything.inner.seen_u) == calls  # memoised per wi
    with pytest.raises(AdapterError, match="delta_only"):
        _wrap(delta_only="maybe").is_delta_only(wi)


def test_delta_probability_is_validated():
    a = _wrap(delta_probability=lambda wi: np.full(len(wi), 0.25))
    assert a.has("delta_probability") and not _wrap().has("delta_probability")
    assert np.all(a.delta_probability(_wi(7)) == 0.25)
    with pytest.raises(AdapterError, match="delta_probability"):
        _wrap(delta_probability=lambda wi: np.zeros(3)).delta_probability(_wi(7))


# --------------------------------------------------------------------------------------------- channels


def test_scalar_adapter_has_one_channel():
    a = _wrap()
    assert a.channels == 1 and a.channel(0).eval(_wi(3), _wi(3)).shape == (3,)
    with pytest.raises(ValueError, match="channel 1"):
        a.channel(1)


def test_rgb_values_are_detected_and_viewed_per_channel():
    a = _wrap(rgb=np.array([1.0, 0.5, 0.25]))
    wi = _wi(5)
    assert a.channels == 3  # detected by one eval
    assert a.eval(wi, wi).shape == (5, 3)
    for c, scale in enumerate((1.0, 0.5, 0.25)):
        view = a.channel(c)
        assert view.channel_index == c and view.inner is a.inner and view.sample_dimension == 2
        f = view.eval(wi, wi)
        assert f.shape == (5,) and np.allclose(f, scale / np.pi)
        _wo, _pdf, weight = view.sample(wi, np.full((5, 2), 0.3))
        assert weight.shape == (5,) and np.allclose(weight, scale)
    assert a.channel_index is None  # the view is a copy


def test_declared_channels_and_n_by_one_values():
    assert _wrap(channels=3, rgb=np.ones(3)).channels == 3
    assert _wrap(rgb=np.ones(1)).channels == 1  # (N, 1) counts as (N,)
    assert _wrap(rgb=np.ones(1)).eval(_wi(4), _wi(4)).shape == (4,)
    for bad in (0, 1.5, True):
        with pytest.raises(AdapterError, match="channels"):
            _wrap(channels=bad)


def test_channel_count_must_agree_between_eval_and_weight():
    a = _wrap(channels=2, rgb=np.ones(3))
    with pytest.raises(AdapterError, match="3 channel"):
        a.eval(_wi(4), _wi(4))
    inner = Lambert({}, rgb=np.ones(3))
    inner.sample = lambda wi, u: (*_lambert(wi, u), np.ones(len(wi)))  # scalar weight, RGB eval
    b = CheckedAdapter(inner, "x")
    assert b.channels == 3
    with pytest.raises(AdapterError, match="sample.. weight has 1 channel"):
        b.sample(_wi(4), np.full((4, 2), 0.5))


# -------------------------------------------------------------------------------- ior, adjoint, sides


def test_ior_from_material_keys_attribute_or_default():
    assert _wrap().ior() == (1.0, 1.0)
    assert _wrap({"model": "x", "int_ior": 1.5}).ior() == (1.0, 1.5)
    assert _wrap({"model": "x", "ext_ior": "1.2", "int_ior": 1.8}).ior() == (1.2, 1.8)
    assert _wrap({"model": "x", "eta": 1.5, "ext_ior": 2.0}).ior() == (2.0, 3.0)
    assert _wrap({"model": "x", "eta": 1.5, "int_ior": 1.5}).ior() == (1.0, 1.5)
    assert _wrap(ior=(1.0, 1.33)).ior() == (1.0, 1.33)
    assert _wrap(ior=lambda: (1.1, 1.4)).ior() == (1.1, 1.4)
    assert _wrap({"model": "x", "int_ior": 1.7}, ior=(1.0, 1.33)).ior() == (1.0, 1.7)  # the material wins
    for material, match in (({"int_ior": -1}, "int_ior"), ({"eta": "glass"}, "eta"), ({"ext_ior": 0}, "ext_ior"),
                            ({"int_ior": 1.5, "eta": 1.4}, "eta")):
        with pytest.raises(BadInputError, match=match):
            _wrap({"model": "x", **material}).ior()
    for bad in ((1.0,), (1.0, -2.0), "glass"):
        with pytest.raises(AdapterError, match="ior"):
            _wrap(ior=bad).ior()


def test_protocol_keys_count_as_read():
    a = _wrap({"model": "x", "int_ior": 1.5, "adjoint": "true", "colour": "red"})
    assert a.unused_material_keys() == ["colour"]
    a.ior()
    assert a.material is not None and "int_ior" not in a.material.asked  # the harness's read, not the adapter's


def test_adjoint_transmits_two_sided():
    assert not _wrap().adjoint and not _wrap().transmits and not _wrap().two_sided
    assert _wrap(adjoint=True).adjoint and _wrap(transmits=True).transmits and _wrap(two_sided=1).two_sided
    assert _wrap({"model": "x", "adjoint": "true"}).adjoint
    assert not _wrap({"model": "x", "adjoint": "false"}, adjoint=True).adjoint  # the material key wins
    with pytest.raises(BadInputError, match="adjoint"):
        assert _wrap({"model": "x", "adjoint": "sometimes"}).adjoint
    with pytest.raises(AdapterError, match="transmits"):
        assert _wrap(transmits="perhaps").transmits


def test_old_adapters_pass_through_unchanged():
    a = _wrap()
    u = np.random.default_rng(9).random((64, 2))
    wo, pdf, weight = a.sample(_wi(64), u)
    ref_wo, ref_pdf = _lambert(_wi(64), u)
    assert np.array_equal(wo, ref_wo) and np.array_equal(pdf, ref_pdf) and np.array_equal(weight, np.ones(64))
    with pytest.raises(AdapterError, match="must return"):
        inner = Lambert({})
        inner.sample = lambda wi, u: (wi, np.ones(len(wi)))
        CheckedAdapter(inner, "x").sample(_wi(2), np.zeros((2, 2)))


# ------------------------------------------------------------------------------------------ NotApplicable


def test_not_applicable_becomes_a_result(monkeypatch):
    from bsdfcheck import checks
    from bsdfcheck.checks.base import CheckSpec
    from bsdfcheck.executor import Task, run_task

    def never(ctx):
        raise NotApplicable("does not apply to this adapter")

    monkeypatch.setitem(checks.REGISTRY, "never", CheckSpec("never", never))
    r = run_task(Task("reference", {"model": "ggx", "alpha": 0.3}, "ggx:alpha=0.3", (30.0, 0.0), "never", 10, 1,
                      0.01))
    assert r.status is Status.NOT_APPLICABLE and r.passed and r.reason == "does not apply to this adapter"
    assert r.check == "never" and r.wi["theta_deg"] == 30.0 and r.to_dict()["status"] == "not_applicable"


# --- histogram's optional progress argument ----------------------------------------------------------------------
class _Histograms:
    """``histogram`` fast paths of each shape the protocol allows: without ``progress``, with it (reporting
    ``steps``), with ``**kwargs``; ``n`` samples all in cell 0."""

    def __init__(self, material, steps=()):
        self.material, self.steps = material, list(steps)

    def sample(self, wi, u):
        return _lambert(wi, u) + (np.ones(len(u)),)

    def pdf(self, wi, wo):
        return np.maximum(wo[:, 2], 0.0) / np.pi

    def eval(self, wi, wo):
        return np.full(len(wo), 1.0 / np.pi)

    def _counts(self, n, domain):
        c = np.zeros(domain.n_cells + 1, dtype=np.int64)
        c[0] = n
        return c


class _Plain(_Histograms):
    def histogram(self, wi, n, seed, domain):
        return self._counts(n, domain)


class _Reporting(_Histograms):
    def histogram(self, wi, n, seed, domain, progress=None):
        for m in self.steps if progress is not None else ():
            progress(m)
        return self._counts(n, domain)


class _Keywords(_Histograms):
    def histogram(self, wi, n, seed, domain, **kwargs):
        self.kwargs = kwargs
        return self._counts(n, domain)


class _Raising(_Histograms):
    def histogram(self, wi, n, seed, domain, progress=None):
        progress(10)
        raise RuntimeError("device lost")


@pytest.mark.parametrize(("cls", "steps", "expected"), [
    (_Plain, (), [1000]),  # no progress argument: the harness reports all n once the counts are back
    (_Reporting, (300, 300), [300, 300, 400]),  # the adapter's reports, then the rest
    (_Reporting, (600, 600, 5), [600, 400]),  # capped at n: the bar never runs past the check's share
    (_Reporting, (0, -5, 1000), [1000]),  # nothing for steps <= 0
    (_Keywords, (), [1000]),
])
def test_histogram_progress_adds_up_to_n(cls, steps, expected) -> None:
    from bsdfcheck.domain import sphere_domain

    a = CheckedAdapter(cls({}, steps), cls.__name__)
    got: list[int] = []
    counts = a.histogram(np.array([0.0, 0.0, 1.0]), 1000, 1, sphere_domain(4, 2), progress=got.append)
    assert got == expected and int(counts.sum()) == 1000
    if cls is _Keywords:
        assert callable(a.inner.kwargs["progress"])  # **kwargs takes it
    got.clear()
    a.histogram(np.array([0.0, 0.0, 1.0]), 1000, 1, sphere_domain(4, 2))  # no callback: none passed on
    assert got == [] and (cls is not _Keywords or a.inner.kwargs == {})


def test_histogram_error_after_a_report_is_the_adapters() -> None:
    from bsdfcheck.domain import sphere_domain

    got: list[int] = []
    a = CheckedAdapter(_Raising({}), "raising")
    with pytest.raises(AdapterError, match="raised in histogram\\(\\): RuntimeError: device lost"):
        a.histogram(np.array([0.0, 0.0, 1.0]), 1000, 1, sphere_domain(4, 2), progress=got.append)
    assert got == [10]  # what it reported before it failed stays reported, nothing more


def test_takes_progress() -> None:
    from bsdfcheck.adapters.protocol import takes_progress

    def positional_only(wi, n, seed, domain, progress, /):
        pass

    assert takes_progress(_Reporting({}).histogram) and takes_progress(_Keywords({}).histogram)
    assert not takes_progress(_Plain({}).histogram) and not takes_progress(positional_only)
    assert not takes_progress(len)  # a builtin: Python knows its signature, which has no progress
