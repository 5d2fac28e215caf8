"""weight, reciprocity, pdf-integral and furnace with an adapter that declares ``fresh_outputs`` (docs/adapters.md):
``checks.common.run_batches`` reduces a batch in a helper thread while the adapter works on the next.

The results are those of the loop one batch after the other (every field but the timings); the
adapter is called from the calling thread only and the reductions run in the helper; errors of
either side reach the caller; a wrong declaration is an adapter error. Reciprocity's memory does
not grow with its pair count (its pairs are made, evaluated and tallied block by block).
"""

from __future__ import annotations

import threading
import tracemalloc
from typing import Any

import numpy as np
import pytest

from bsdfcheck.adapters.protocol import CheckedAdapter
from bsdfcheck.checks import REGISTRY, furnace, pdf_integral, reciprocity, weight
from bsdfcheck.checks.base import CheckContext
from bsdfcheck.errors import AdapterError
from bsdfcheck.reference_impl.bsdf import make_bsdf
from bsdfcheck.reference_impl.params import parse_material
from bsdfcheck.results import IncidentDirection

MAT = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
CHECKS = ("weight", "reciprocity", "pdf-integral", "furnace")
#: Samples per check: more than one batch each (pdf-integral counts batches of 2^20)
N = {"weight": 300_001, "reciprocity": 300_001, "pdf-integral": 2_200_001, "furnace": 600_001}


class Oracle:
    """The numpy reference conductor as a plain Python adapter; the thread of every call is kept."""

    def __init__(self, fresh: bool = True, fail_at: int | None = None, bug: float = 1.0):
        self.bsdf = make_bsdf(parse_material(MAT))
        self.fresh_outputs = fresh
        self.fail_at, self.bug = fail_at, bug
        self.threads: list[str] = []

    def _called(self) -> None:
        self.threads.append(threading.current_thread().name)
        if self.fail_at is not None and len(self.threads) == self.fail_at:
            raise RuntimeError("planted failure in the adapter")

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        self._called()
        wo, pdf, weight = self.bsdf.sample(wi, u)[:3]
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        self._called()
        return self.bsdf.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        self._called()
        f = self.bsdf.eval(wi, wo)
        # a planted non-reciprocal factor where wi is the more grazing direction (1.0: none)
        return np.where(wi[:, 2] < wo[:, 2], f * self.bug, f)


def _run(check: str, adapter: Oracle, n: int = 300_001, wi: tuple[float, float] = (60.0, 30.0),
         reports: list[int] | None = None) -> dict[str, Any]:
    ctx = CheckContext(CheckedAdapter(adapter, "oracle"), "oracle", MAT, "", IncidentDirection(*wi), n, 7, 0.01, {},
                       progress=None if reports is None else reports.append)
    return REGISTRY[check].fn(ctx).to_dict()


def _without_timings(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _without_timings(v) for k, v in d.items() if "time" not in k and k != "runtime_s"}
    return d


def _reductions(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The threads that reduce batches: weight's and reciprocity's tallies, pdf-integral's counting, furnace's
    Monte Carlo terms."""
    threads: list[str] = []

    def recorded(fn):
        def wrapper(*a, **k):
            threads.append(threading.current_thread().name)
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(weight._Tally, "add", recorded(weight._Tally.add))
    monkeypatch.setattr(reciprocity._Tally, "add", recorded(reciprocity._Tally.add))
    monkeypatch.setattr(pdf_integral, "failed_mask", recorded(pdf_integral.failed_mask))
    monkeypatch.setattr(furnace, "_mc_terms_into", recorded(furnace._mc_terms_into))
    return threads


@pytest.mark.parametrize("check", CHECKS)
@pytest.mark.parametrize("bug", [1.0, 1.01])
def test_the_helper_gives_the_results_of_one_batch_after_the_other(check: str, bug: float,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    reduced = _reductions(monkeypatch)
    seq, ovl = Oracle(fresh=False, bug=bug), Oracle(fresh=True, bug=bug)
    seq_reports: list[int] = []
    ovl_reports: list[int] = []
    a = _run(check, seq, n=N[check], reports=seq_reports)
    in_main, reduced[:] = list(reduced), []
    b = _run(check, ovl, n=N[check], reports=ovl_reports)
    assert _without_timings(a) == _without_timings(b)
    # the planted factor on eval fails weight and reciprocity, the same way (pdf-integral does not call eval; 1 %
    # more energy in part of the lobe keeps furnace's albedo below 1)
    expected = "failed" if (bug != 1.0 and check in ("weight", "reciprocity")) else "passed"
    assert a["status"] == expected, a["reason"]
    assert seq_reports == ovl_reports and sum(ovl_reports) == N[check]
    me = threading.current_thread().name
    assert set(seq.threads) == set(ovl.threads) == {me} and len(seq.threads) == len(ovl.threads)
    assert set(in_main) == {me}
    assert len(reduced) > 1 and all(t.startswith("bsdfcheck-") for t in reduced)


@pytest.mark.parametrize("check", CHECKS)
def test_an_adapter_error_in_a_later_batch_reaches_the_caller(check: str) -> None:
    adapter = Oracle(fail_at=4)
    with pytest.raises(AdapterError, match="planted failure"):
        _run(check, adapter, n=N[check])
    assert len(adapter.threads) == 4  # nothing was called after the failure


def test_a_reduction_error_reaches_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []

    def add(self, *a):
        calls.append(threading.current_thread().name)
        if len(calls) == 2:
            raise RuntimeError("planted tally failure")

    monkeypatch.setattr(weight._Tally, "add", add)
    with pytest.raises(RuntimeError, match="planted tally failure"):
        _run("weight", Oracle())
    assert calls and all(c.startswith("bsdfcheck-weight") for c in calls)


class ReusesEval(Oracle):
    """Declares fresh_outputs but returns eval's values in one buffer, batch after batch."""

    def __init__(self):
        super().__init__()
        self.buf = np.empty(0)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        f = super().eval(wi, wo)
        if len(self.buf) < len(f):
            self.buf = np.empty(2 * len(f))
        out = self.buf[: len(f)]
        out[:] = f
        return out


@pytest.mark.parametrize("check", ["weight", "reciprocity", "furnace"])
def test_a_reused_eval_buffer_with_the_declaration_is_an_adapter_error(check: str) -> None:
    with pytest.raises(AdapterError, match="declares fresh_outputs = True, but .*eval.. returned arrays that share"):
        _run(check, ReusesEval())
    honest = ReusesEval()
    honest.fresh_outputs = False  # without it: one batch after the other, the oracle's result
    assert _without_timings(_run(check, honest)) == _without_timings(_run(check, Oracle(fresh=False)))


def test_reciprocity_memory_does_not_grow_with_its_pairs() -> None:
    """Peak traced memory (numpy reports its buffers to tracemalloc) at 2e5 and 1.6e6 pairs. Holding every pair
    (two (n, 3) directions, six (n,) tallies, the (n, 6) Sobol points) took ~125 bytes per pair: 73 and 202 MB
    here; the blocks of 2^17 rows keep it at ~30-60 MB for both."""
    peaks = []
    for n in (200_000, 1_600_000):
        tracemalloc.start()
        try:
            r = _run("reciprocity", Oracle(fresh=False), n=n)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert r["status"] == "passed" and r["details"]["pairs"] > 0.8 * n
    assert peaks[1] < 1.5 * peaks[0], peaks
    assert peaks[1] < 100e6, peaks  # a few blocks' arrays, not 1.6e6 pairs' (~200 MB)
