"""stability on a multi-channel adapter: one pass over the whole adapter tallies every channel, calls
``sample`` once per probe (not once per channel) and reports what the per-channel runs
(``executor.run_task``'s route for a ``per_channel`` check without ``one_pass``) reported."""

from __future__ import annotations

import dataclasses

import pytest

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.checks.stability import run_stability
from bsdfcheck.executor import Task, run_task
from bsdfcheck.results import IncidentDirection, worst_channel
from tests.lobe_adapters import SPEC, RgbCounted

MATERIAL = {"model": "lambert", "scale": 1.0}
OPTIONS = {"stability_sweep": "material"}


def _ctx(cls: str, seed: int = 7, memo: dict | None = None, adapter=None) -> CheckContext:
    adapter = adapter if adapter is not None else load_adapter(SPEC + cls, dict(MATERIAL))
    return CheckContext(adapter=adapter, adapter_spec=SPEC + cls, material=dict(MATERIAL),
                        material_spec="lambert:scale=1.0", wi=IncidentDirection(45.0, 30.0), samples=20_000,
                        seed=seed, alpha=0.01, options=dict(OPTIONS), memo=memo)


def _per_channel(ctx: CheckContext):
    """The route of a per-channel check: one run per channel view, then the worst channel."""
    n = ctx.adapter.channels
    return worst_channel([run_stability(dataclasses.replace(ctx, adapter=ctx.adapter.channel(c))) for c in range(n)],
                         n)


def _without_runtime(result) -> dict:
    d = result.to_dict()
    d.pop("runtime_s")
    return d


def test_nan_in_one_channel_at_an_extreme_is_caught_and_the_channel_named():
    r = run_task(Task(SPEC + "RgbNanBlueGrazing", dict(MATERIAL), "lambert:scale=1.0", (45.0, 30.0), "stability",
                      20_000, 7, 0.01, dict(OPTIONS)))
    assert r.status == "failed" and r.reason.startswith("channel 2 of 3: NaN/Inf eval()"), r.reason
    assert r.details.channels == 3 and r.details.channel == 2
    assert r.details.counts["nan_inf_eval"] > 0
    assert "grazing wo" in r.details.examples["nan_inf_eval"]["probe"]
    # red and green alone pass: only blue carries the NaN
    ctx = _ctx("RgbNanBlueGrazing")
    for c in (0, 1):
        assert run_stability(dataclasses.replace(ctx, adapter=ctx.adapter.channel(c))).status == "passed"


@pytest.mark.parametrize("cls", ["Rgb", "RgbWrongGreen", "RgbNanBlueGrazing", "RgbNanGreenWeight"])
def test_one_pass_reports_what_the_per_channel_runs_reported(cls):
    # RgbNanGreenWeight: NaN weights in green and zero weights in blue at cos theta_i < 1e-9, so every
    # channel has its own live samples (and pdf()/eval() probe directions)
    for seeds in ((7,), (1, 2)):  # (1, 2): the second seed reuses the first one's rows (the memo)
        memo_one, memo_per = {}, {}
        for seed in seeds:
            one = run_stability(_ctx(cls, seed, memo_one))
            per = _per_channel(_ctx(cls, seed, memo_per))
            assert _without_runtime(one) == _without_runtime(per), cls
            assert one.details.channels == 3 and one.details.channel in (0, 1, 2)
    if cls == "RgbNanGreenWeight":
        assert one.status == "failed" and one.details.channel == 1 and one.reason.startswith("channel 1 of 3:")
        assert one.details.counts["nan_inf_weight"] > 0


def test_run_task_takes_the_one_pass_and_gives_the_per_channel_result(monkeypatch):
    task = Task(SPEC + "RgbNanGreenWeight", dict(MATERIAL), "lambert:scale=1.0", (45.0, 30.0), "stability",
                20_000, 7, 0.01, dict(OPTIONS))
    assert REGISTRY["stability"].one_pass and REGISTRY["stability"].per_channel
    one = run_task(task)
    monkeypatch.setitem(REGISTRY, "stability", dataclasses.replace(REGISTRY["stability"], one_pass=False))
    per = run_task(task)
    assert _without_runtime(one) == _without_runtime(per)
    assert one.status == "failed" and one.details.channel == 1


def test_one_pass_samples_once_per_probe_instead_of_once_per_channel():
    ctx = _ctx("RgbCounted")
    counted = type(ctx.adapter.inner)  # the class of the module the loader imported from the file
    assert counted.__name__ == RgbCounted.__name__ and ctx.adapter.channels == 3  # learnt by an eval
    counted.SAMPLE_CALLS = 0
    one = run_stability(ctx)
    one_calls = counted.SAMPLE_CALLS
    counted.SAMPLE_CALLS = 0
    per = _per_channel(ctx)
    assert one_calls == 1 and counted.SAMPLE_CALLS == 3  # one swept material: one sample() call per pass
    assert _without_runtime(one) == _without_runtime(per)
    assert one.status == "failed" and one.details.channel == 2


def test_scalar_adapter_still_runs_one_channel():
    ctx = _ctx("TwoLobe")
    r = run_stability(ctx)
    assert r.details.channels == 1 and r.details.channel is None and not r.reason.startswith("channel")
