"""Progress within checks: ``CheckContext.progress`` is called per chunk of samples, the run passes
``on_progress`` to in-process tasks, and the CLI's bar (:class:`bsdfcheck.console.SampleProgress`)
advances in samples within a task and jumps to the task's end with its result."""

from __future__ import annotations

import dataclasses
import sys

import pytest

from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY, CheckContext
from bsdfcheck.console import SampleProgress
from bsdfcheck.plans import plan_from_dict
from bsdfcheck.results import IncidentDirection
from bsdfcheck.runner import run_plan

MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}


def _ctx(n: int, calls: list[int], **material) -> CheckContext:
    mat = dict(MATERIAL, **material)
    return CheckContext(load_adapter("reference", mat), "reference", mat, "", IncidentDirection(45, 30), n, 5, 0.01,
                        {}, progress=calls.append)


@pytest.mark.parametrize("check", ["weight", "stability", "reciprocity"])
def test_sampling_checks_report_each_chunk(check: str) -> None:
    calls: list[int] = []
    n = 600_000  # three chunks of the checks' sample stream
    result = REGISTRY[check].fn(_ctx(n, calls))
    assert len(calls) >= 2 and all(m > 0 for m in calls)
    assert sum(calls) >= 0.5 * n
    assert result.status.value == "passed"


def test_weight_reports_exactly_its_samples() -> None:
    calls: list[int] = []
    REGISTRY["weight"].fn(_ctx(600_000, calls))
    assert calls == [1 << 18, 1 << 18, 600_000 - (2 << 18)]


@pytest.mark.parametrize("fast_path", [True, False])
def test_chi2_reports_its_histogram(fast_path: bool) -> None:
    calls: list[int] = []
    ctx = _ctx(300_000, calls)
    ctx.options["no_fast_path"] = not fast_path
    assert REGISTRY["chi2"].fn(ctx).status.value == "passed"
    # the adapter's histogram is one call; sample() + numpy bins report each chunk
    assert calls == ([300_000] if fast_path else [1 << 18, 300_000 - (1 << 18)])


def test_chi2_fast_path_reports_within_the_histogram() -> None:
    """The reference's kernel histogram reports its launches as the device finishes them (several
    reports before the result at 1e7: launches of 2^22 samples), adding up to N; the result is the
    one without a callback."""
    n = 10**7
    calls: list[int] = []
    with_bar = REGISTRY["chi2"].fn(_ctx(n, calls))
    silent = REGISTRY["chi2"].fn(dataclasses.replace(_ctx(n, []), progress=None))
    assert len(calls) >= 2 and all(m > 0 for m in calls) and sum(calls) == n
    assert with_bar.p_value == silent.p_value and with_bar.statistic == silent.statistic


@pytest.mark.parametrize("check", ["pdf-integral", "reciprocity", "furnace"])
def test_checks_report_exactly_their_samples(check: str) -> None:
    """pdf-integral on the histogram fast path reports N; reciprocity its N pairs, one report per block
    of Sobol rows (the direction x direction half's blocks, then the sampled half's, sampled and
    evaluated); furnace its N Monte Carlo samples per chunk."""
    calls: list[int] = []
    n = 600_000
    result = REGISTRY[check].fn(_ctx(n, calls))
    assert result.status.value == "passed"
    assert sum(calls) == n and all(m > 0 for m in calls)
    assert len(calls) > {"pdf-integral": 0, "reciprocity": 2, "furnace": 2}[check]
    if check == "reciprocity":
        from bsdfcheck.checks.reciprocity import CHUNK

        half = [CHUNK, CHUNK, n // 2 - 2 * CHUNK]  # 300000 = 2 CHUNK + 37856 rows in each half
        assert calls == half + half


def test_no_callback_no_calls() -> None:
    mat = dict(MATERIAL)
    ctx = CheckContext(load_adapter("reference", mat), "reference", mat, "", IncidentDirection(45, 30), 1000, 5, 0.01)
    assert ctx.progress is None
    assert REGISTRY["weight"].fn(ctx).status.value == "passed"


def test_run_plan_passes_progress_to_in_process_tasks() -> None:
    plan = plan_from_dict({"adapter": "reference", "samples": 300_000, "seed": 1,
                           "materials": ["ggx:alpha_u=0.2,alpha_v=0.05"], "wi": [[45, 30]],
                           "checks": ["weight", "chi2"]})
    calls: list[int] = []
    order: list[str] = []
    run = run_plan(plan, jobs=1, on_progress=lambda m: (calls.append(m), order.append("p")),
                   on_result=lambda r: order.append("r"), check_adapters=False)
    assert run.passed
    assert sum(calls) == 2 * 300_000
    assert order[-1] == "r" and order.count("r") == 2 and order.index("r") > 0  # progress before each result


class FakeBar:
    def __init__(self) -> None:
        self.n = 0
        self.postfix = ""
        self.lines: list[str] = []
        self.closed = False

    def update(self, k: int) -> None:
        assert k > 0
        self.n += k

    def set_postfix_str(self, s: str, refresh: bool = True) -> None:
        self.postfix = s

    def write(self, line: str) -> None:
        self.lines.append(line)

    def close(self) -> None:
        self.closed = True


def test_sample_progress_advances_within_and_caps_at_each_task() -> None:
    bar = FakeBar()
    p = SampleProgress(bar, [100, 50, 0])
    p.advance(30)
    assert bar.n == 30
    p.advance(200)  # a check drawing more than planned stays within its share
    assert bar.n == 100
    p.finished()
    assert bar.n == 100 and bar.postfix == "1/3 checks"
    p.advance(10)
    p.finished()  # drew fewer than planned: the result completes the share
    assert bar.n == 150 and bar.postfix == "2/3 checks"
    p.advance(5)  # a task without samples (an integration-only check)
    p.finished()
    assert bar.n == 150 and bar.postfix == "3/3 checks"
    p.advance(5)  # after the last task: ignored
    assert bar.n == 150
    p.write("PASS ...")
    p.close()
    assert bar.lines == ["PASS ..."] and bar.closed


def test_sample_progress_counts_each_task_when_several_run_at_once() -> None:
    bar = FakeBar()
    p = SampleProgress(bar, [100, 50, 80])
    p.advance(40, task=2)  # a worker draws for task 2 while task 0 runs elsewhere
    p.advance(30, task=0)
    p.advance(500, task=2)  # capped at task 2's share
    assert bar.n == 30 + 80
    p.finished()  # task 0: the rest of its share
    assert bar.n == 100 + 80 and bar.postfix == "1/3 checks"
    p.advance(10, task=0)  # a late report of a finished task: ignored
    p.advance(20, task=1)
    p.finished()
    assert bar.n == 150 + 80
    p.finished()  # task 2 drew its share already: nothing more to add
    assert bar.n == 230 and bar.postfix == "3/3 checks"


def test_workers_report_progress_per_task() -> None:
    """``--jobs 2``: the workers report the samples of each task as they draw them (weight per
    chunk), before the task's result, and ``on_progress`` gets the same samples."""
    plan = plan_from_dict({"adapter": "reference", "samples": 600_000, "seed": 1,
                           "materials": ["ggx:alpha_u=0.2,alpha_v=0.05"], "wi": [[45, 30], [0, 0]],
                           "checks": ["weight", "chi2"]})
    per_task: dict[int, list[int]] = {}
    plain: list[int] = []
    finished: list[int] = []

    def on_task_progress(i: int, m: int) -> None:
        assert i not in finished  # reports come before the task's result
        per_task.setdefault(i, []).append(m)

    run = run_plan(plan, jobs=2, on_progress=plain.append, on_task_progress=on_task_progress,
                   on_result=lambda r: finished.append(len(finished)), check_adapters=False)
    assert run.passed and len(run.results) == 4
    checks = [t.check for t in plan.tasks()]
    weights = [i for i, c in enumerate(checks) if c == "weight"]
    for i in weights:  # weight reports every chunk (test_weight_reports_exactly_its_samples)
        assert per_task[i] == [1 << 18, 1 << 18, 600_000 - (2 << 18)]
    assert sum(plain) == sum(sum(v) for v in per_task.values())


def test_cli_bar_redraws_small_steps_after_a_large_one(monkeypatch) -> None:
    """The CLI's bar redraws for each step (at most every 0.1 s), however large the first one was: a
    fast path that reported 1e7 samples at once does not hold it still for the next 1e7 samples
    (tqdm's default, dynamic ``miniters``, learns that many from its first step)."""
    import io
    import time

    from bsdfcheck import cli

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    bar = cli._progress([10**7, 10**7], enabled=True)
    assert bar is not None
    time.sleep(0.15)
    bar.advance(10**7)  # the first task's fast path, in one report
    bar.finished()
    for _ in range(2):
        time.sleep(0.15)
        before = len(err.getvalue())
        bar.advance(1 << 18)  # the next task's chunks
        assert len(err.getvalue()) > before  # redrawn
    assert "10.5M/20.0M" in err.getvalue()
    bar.close()


@pytest.mark.skipif(sys.platform == "win32", reason="needs a pty (POSIX)")
def test_cli_bar_draws_on_a_terminal_that_reports_no_size() -> None:
    """On a pty whose size is not set (0 x 0, as ``docker exec -t`` has it before its first resize) the bar still
    draws, with its rate: tqdm alone would draw nothing there (0 rows)."""
    import os
    import pty
    import re

    pid, fd = pty.fork()
    if pid == 0:  # the child: the CLI with the pty as its terminal (only exec here)
        os.execv(sys.executable, [sys.executable, "-m", "bsdfcheck", "check", "--material", "ggx:alpha=0.2",
                                  "--samples", "3e6", "--checks", "weight"])
    out = b""
    try:
        assert tuple(os.get_terminal_size(fd)) == (0, 0)  # what the test is about
        while True:
            try:
                chunk = os.read(fd, 1 << 16)
            except OSError:  # EIO: the child closed the pty
                break
            if not chunk:
                break
            out += chunk
    finally:
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0, out.decode(errors="replace")
    assert b"PASS" in out
    assert re.search(rb"\d[\d.]*[kMG]?sample/s", out), out.decode(errors="replace")
