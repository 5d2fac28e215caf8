"""chi2's sample-and-bin loop with an adapter that declares ``fresh_outputs`` (docs/adapters.md):
a helper thread draws the next batch and bins the last one while the adapter samples.

The counts, the protocol issues, the random numbers and the progress reports are those of the
sequential loop; the adapter is called from the calling thread only; errors of either side reach
the caller.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from bsdfcheck import binning
from bsdfcheck.adapters.protocol import CheckedAdapter
from bsdfcheck.checks.base import CheckContext
from bsdfcheck.checks.chi2 import sample_histogram
from bsdfcheck.checks.common import draw_inputs
from bsdfcheck.domain import sphere_domain
from bsdfcheck.errors import AdapterError
from bsdfcheck.reference_impl.bsdf import make_bsdf
from bsdfcheck.reference_impl.params import parse_material
from bsdfcheck.results import IncidentDirection

MAT = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.1}
N, CHUNK = 70_001, 1 << 14  # 5 batches, the last one short


class Oracle:
    """The numpy reference conductor as a plain Python adapter; every sample() call's thread is kept."""

    fresh_outputs = True

    def __init__(self, fresh: bool = True, fail_at: int | None = None, bad_pdf_every: int = 0):
        self.bsdf = make_bsdf(parse_material(MAT))
        self.fresh_outputs = fresh
        self.fail_at, self.bad_pdf_every = fail_at, bad_pdf_every
        self.threads: list[str] = []
        self.inputs: list[np.ndarray] = []

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        self.threads.append(threading.current_thread().name)
        self.inputs.append(u.copy())
        if self.fail_at is not None and len(self.threads) == self.fail_at:
            raise RuntimeError("planted failure in sample()")
        wo, pdf, weight = self.bsdf.sample(wi, u)[:3]
        if self.bad_pdf_every:
            pdf = np.array(pdf, dtype=np.float64)
            pdf[:: self.bad_pdf_every] = -1.0  # a protocol issue the binning counts
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.pdf(wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self.bsdf.eval(wi, wo)


def _run(adapter: Oracle, binning_mode: str = "opencl", reports: list[int] | None = None, n: int = N) -> Any:
    options: dict[str, Any] = {"binning": binning_mode}
    if reports is not None:
        options["progress"] = reports.append
    ctx = CheckContext(CheckedAdapter(adapter, "oracle"), "oracle", MAT, "", IncidentDirection(45, 30), n, 7, 0.01,
                       options)
    return sample_histogram(ctx, sphere_domain(), chunk=CHUNK)


@pytest.mark.parametrize("mode", ["opencl", "numpy"])
def test_overlapped_loop_gives_the_sequential_counts_issues_and_random_numbers(mode: str,
                                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    bins: list[str] = []
    add = binning.Binner.add
    monkeypatch.setattr(binning.Binner, "add",
                        lambda self, *a: bins.append(threading.current_thread().name) or add(self, *a))
    seq, ovl = Oracle(fresh=False, bad_pdf_every=997), Oracle(fresh=True, bad_pdf_every=997)
    seq_reports: list[int] = []
    ovl_reports: list[int] = []
    counts_s, issues_s = _run(seq, mode, seq_reports)
    main_bins, bins[:] = list(bins), []
    counts_o, issues_o = _run(ovl, mode, ovl_reports)
    assert np.array_equal(counts_s, counts_o) and issues_s == issues_o and issues_o["negative_pdf"] > 0
    assert int(counts_o.sum()) == N
    assert all(np.array_equal(a, b) for a, b in zip(seq.inputs, ovl.inputs, strict=True))
    # the random numbers of the checks' sample stream (the numbers every other check draws)
    draw = draw_inputs(np.random.default_rng(7), 2, IncidentDirection(45, 30).vector)
    assert all(np.array_equal(draw(len(b))[1], b) for b in ovl.inputs)
    assert seq_reports == ovl_reports == [CHUNK] * 4 + [N - 4 * CHUNK]
    # the adapter runs in the calling thread only; the binning moved to the helper for a fresh_outputs adapter
    me = threading.current_thread().name
    assert set(seq.threads) == set(ovl.threads) == {me}
    assert set(main_bins) == {me} and bins and all(b.startswith("bsdfcheck-binning") for b in bins)


def test_one_batch_is_not_overlapped(monkeypatch: pytest.MonkeyPatch) -> None:
    created = []
    import concurrent.futures

    real = concurrent.futures.ThreadPoolExecutor
    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", lambda *a, **k: created.append(1) or real(*a, **k))
    counts, _ = _run(Oracle(), n=CHUNK)
    assert int(counts.sum()) == CHUNK and created == []


def test_an_adapter_error_in_a_later_batch_reaches_the_caller() -> None:
    adapter = Oracle(fail_at=3)
    with pytest.raises(AdapterError, match="planted failure"):
        _run(adapter)
    assert len(adapter.threads) == 3  # no batch was sampled after the failure


def test_a_binning_error_reaches_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def add(self, *a):
        calls.append(threading.current_thread().name)
        if len(calls) == 2:
            raise RuntimeError("planted binning failure")

    monkeypatch.setattr(binning.Binner, "add", add)
    with pytest.raises(RuntimeError, match="planted binning failure"):
        _run(Oracle())
    assert all(c.startswith("bsdfcheck-binning") for c in calls)


class Reuses(Oracle):
    """Declares fresh_outputs but writes every batch into one buffer (the declaration is wrong)."""

    def __init__(self, alias_input: bool = False):
        super().__init__()
        self.alias_input = alias_input
        self.buf: np.ndarray | None = None

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        wo, pdf, weight = super().sample(wi, u)
        if self.alias_input:  # wo written into the wi it was given
            wi[:] = wo
            return wi, pdf, weight
        if self.buf is None or len(self.buf) != len(wo):
            self.buf = np.empty_like(wo)
        self.buf[:] = wo
        return self.buf, pdf, weight


@pytest.mark.parametrize("alias_input", [False, True])
def test_a_wrong_fresh_outputs_declaration_is_an_adapter_error(alias_input: bool) -> None:
    with pytest.raises(AdapterError, match="declares fresh_outputs = True, but sample.. returned arrays that share"):
        _run(Reuses(alias_input))
    # the same adapter without the declaration runs (one batch after the other) and gets the oracle's counts
    honest = Reuses(alias_input)
    honest.fresh_outputs = False
    assert np.array_equal(_run(honest)[0], _run(Oracle())[0])
