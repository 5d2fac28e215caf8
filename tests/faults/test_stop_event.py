"""``run_plan(stop=event)``: a run stopped from another thread (the service's job cancel and shutdown).

The event stops the run at a task boundary as Ctrl-C does: :class:`RunInterrupted` with the finished
results, marked interrupted; in-process exactly the tasks that finished before it was set, on worker
processes the pending tasks are dropped.
"""

from __future__ import annotations

import threading
import time

import pytest

from bsdfcheck.plans import plan_from_dict
from bsdfcheck.runner import RunInterrupted, run_plan

N = 24


def _plan():
    # pdf-integral at a few thousand samples: about 0.1-0.2 s per check here
    return plan_from_dict({"name": "stop-me", "adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3"],
                           "wi": [[i * 3, 7 * i] for i in range(N)], "checks": ["pdf-integral"], "samples": 2000,
                           "seed": 4})


def test_a_set_event_stops_an_in_process_run_after_the_running_task():
    stop, seen = threading.Event(), []

    def on_result(r):
        seen.append(r)
        if len(seen) == 2:
            stop.set()

    with pytest.raises(RunInterrupted) as info:
        run_plan(_plan(), on_result=on_result, stop=stop)
    partial = info.value.partial
    assert len(partial.results) == 2 == len(seen)
    assert partial.interrupted
    assert partial.interrupt_reason == f"run interrupted by a stop request after 2 of {N} checks"


def test_an_event_set_before_the_run_runs_nothing():
    stop = threading.Event()
    stop.set()
    with pytest.raises(RunInterrupted) as info:
        run_plan(_plan(), stop=stop)
    assert info.value.partial.results == []


def test_without_the_event_set_the_run_is_unchanged():
    stop = threading.Event()
    run = run_plan(_plan(), stop=stop)
    assert len(run.results) == N and not run.interrupted
    assert [r.statistic for r in run.results] == [r.statistic for r in run_plan(_plan()).results]


def test_a_set_event_stops_a_worker_pool_run_and_drops_the_pending_tasks():
    stop, seen = threading.Event(), []
    set_at: list[float] = []

    def on_result(r):
        seen.append(r)
        if len(seen) == 2:
            set_at.append(time.monotonic())
            stop.set()

    with pytest.raises(RunInterrupted) as info:
        run_plan(_plan(), jobs=2, on_result=on_result, stop=stop)
    latency = time.monotonic() - set_at[0]
    partial = info.value.partial
    # the loop polls every 0.1 s; the workers' running tasks are abandoned, not waited for
    assert 2 <= len(partial.results) < N and len(partial.results) == len(seen), len(partial.results)
    assert partial.interrupted and latency < 5.0, latency
