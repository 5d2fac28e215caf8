"""Stability's shared rows (``CheckContext.memo``): the tasks of one plan material at other ``wi`` and
seeds reuse the seed-independent rows of the probes, and report what they report without a memo."""

from __future__ import annotations

import dataclasses
import json

import pytest

from bsdfcheck.executor import Task, run_task
from bsdfcheck.materials import parse_material_string
from tests.lobe_adapters import SPEC as LOBES

GGX = "ggx:alpha_u=0.2,alpha_v=0.05"
CASES = [
    ("reference", GGX, {}),
    ("reference", "beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf", {"stability_sweep": "material"}),
    ("tests/planted_bugs.py:QuarterPointFlip", GGX, {}),  # discontinuities (counts, examples)
    ("tests/planted_bugs.py:HorizonNaN", GGX, {}),  # NaN samples
    ("tests/planted_bugs.py:NaNAtGrazing", GGX, {}),  # NaN eval at the fixed probes
    (f"{LOBES}TwoLobeTwoNumbers", "twolobe:alpha=0.2", {"stability_sweep": "material"}),  # u (N, 3), slices by u0
]


def _comparable(result) -> str:
    """The result without its timing, as JSON text: NaN compares equal to NaN, and key order counts."""
    d = dataclasses.asdict(result)
    d.pop("runtime_s")
    return json.dumps(d, default=str)


@pytest.mark.parametrize(("adapter", "material", "options"), CASES, ids=[c[0].rsplit(":", 1)[-1] for c in CASES])
def test_shared_rows_report_the_same(adapter: str, material: str, options: dict) -> None:
    memo: dict = {}
    for k, (wi, seed) in enumerate([((0.0, 0.0), 3), ((45.0, 30.0), 4), ((80.0, 120.0), 5), ((45.0, 30.0), 4)]):
        task = Task(adapter, parse_material_string(material), material, wi, "stability", 1000, seed, 0.01, options)
        shared, alone = run_task(task, memo=memo), run_task(task)
        assert shared.status == alone.status != "error", alone.reason
        assert _comparable(shared) == _comparable(alone)
        rows = memo["stability.rows"][1]
        assert rows and all(rows.values())  # the rows were stored (and reused after the first task)
        if k == 0:
            first = {m: set(c) for m, c in rows.items()}
        else:
            assert {m: set(c) for m, c in rows.items()} == first  # reused, nothing new stored
    if "QuarterPointFlip" in adapter:
        assert shared.details.counts["discontinuity"] > 0


def test_rows_of_one_plan_material_only() -> None:
    """A new plan material replaces the rows held for the one before (the memory of one sweep)."""
    memo: dict = {}
    owners, held = [], []
    for material in (GGX, "ggx:alpha_u=0.3,alpha_v=0.6"):
        task = Task("reference", parse_material_string(material), material, (45.0, 30.0), "stability", 1000, 1, 0.01,
                    {"stability_sweep": "material"})
        run_task(task, memo=memo)
        owner, rows = memo["stability.rows"]
        owners.append(owner)
        held.append(rows)
        assert all(json.loads(m)["model"] == "ggx" for m in rows)
        assert json.dumps(task.material, sort_keys=True) in owner
    assert owners[0] != owners[1] and held[0] is not held[1]  # the first material's rows are dropped


@pytest.mark.parametrize(("adapter", "material", "options"), CASES, ids=[c[0].rsplit(":", 1)[-1] for c in CASES])
def test_batched_continuity_is_per_slice_continuity(adapter: str, material: str, options: dict,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """``_continuity_all`` (every slice of a material in one batch) gives, slice by slice, what
    ``_continuity`` gives: noise, counts and examples, bit for bit (as JSON text, key order included)."""
    from bsdfcheck.checks import stability

    calls = []
    batched = stability._continuity_all

    def spy(sts, jump_floor):
        out = batched(sts, jump_floor)
        calls.append((sts, jump_floor, out))
        return out

    monkeypatch.setattr(stability, "_continuity_all", spy)
    task = Task(adapter, parse_material_string(material), material, (45.0, 30.0), "stability", 1000, 2, 0.01,
                {**options, "stability_sweep": "material", "float32_map": False})
    result = run_task(task)
    assert result.status != "error", result.reason
    assert calls and sum(len(c[0]) for c in calls) > 1
    for sts, floor, out in calls:
        assert json.dumps(out, default=str) == json.dumps([stability._continuity(st, floor) for st in sts], default=str)
    if "QuarterPointFlip" in adapter:
        assert any(o["discontinuities"] for _s, _f, out in calls for o in out)


def test_slices_u_are_the_per_slice_draws() -> None:
    """``_slices_u`` (one array for a 2D adapter's slices) gives each slice's ``_slice_u`` rows and the rng's
    state after them; 3D slices (lobe selection numbers) keep the per-slice path."""
    import numpy as np

    from bsdfcheck.checks import stability

    for slices in ([(None, True)] * 5, [(0.25, True), (0.5, False), (0.75, False)]):
        rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
        us, whole = stability._slices_u(slices, rng_a)
        ref = [stability._slice_u(u0, first, rng_b) for u0, first in slices]
        assert len(us) == len(ref) and all(np.array_equal(a, b) for a, b in zip(us, ref, strict=True))
        assert (whole is None) == (slices[0][0] is not None)
        if whole is not None:
            assert np.array_equal(whole, np.concatenate(ref))
        assert rng_a.random() == rng_b.random()
