"""An interrupted run (SIGINT, SIGTERM) with real processes: what finished is written and marked.

Each test starts ``bsdfcheck run`` on a plan of slowish chi2 checks, waits for the first result
line on stdout, sends the signal, and reads what the run left: exit 130, a results JSON with
``interrupted: true`` and ``passed: false`` holding the finished checks, a JUnit file (valid
against the schema) with a ``bsdfcheck.interrupted`` error testcase, and a Markdown summary and
terminal line that say "interrupted". SIGINT is reset to its default disposition in the child
(a background job of a shell starts with it ignored, and Python then leaves it ignored).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import junitparser
import pytest
import xmlschema

from bsdfcheck.results import RunResult
from bsdfcheck.runner import SignalInterrupt, interrupt_signals
from tests.conftest import ROOT

SCHEMA = Path(__file__).parents[1] / "data" / "junit.xsd"
N_CHECKS = 8
# 8 chi2 checks of about 1-2 s each here (4e6 samples): the signal lands after the first one.
PLAN = """name = "interrupt-me"
adapter = "reference"
samples = 4000000
seed = 5
checks = ["chi2"]
materials = ["ggx:alpha_u=0.3,alpha_v=0.3", "beckmann:alpha_u=0.2,alpha_v=0.2"]
wi = [[10, 0], [30, 0], [50, 0], [70, 0]]
"""


def _interrupted_run(tmp_path: Path, sig: signal.Signals, jobs: int, whole_group: bool):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    out = {"json": tmp_path / "r.json", "junit": tmp_path / "j.xml", "md": tmp_path / "s.md"}
    # PYTHONFAULTHANDLER: a run that hangs after the signal is sent SIGABRT, which makes it print every
    # thread's stack, so that the failure says where it hung.
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "GITHUB_ACTIONS": "", "PYTHONFAULTHANDLER": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bsdfcheck", "run", str(plan), "--no-progress", "--jobs", str(jobs),
         "--json", str(out["json"]), "--junit", str(out["junit"]), "--summary-md", str(out["md"])],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        start_new_session=whole_group,  # its own process group: a Ctrl-C reaches the workers too
    )
    try:
        first = proc.stdout.readline()
        assert first.startswith("PASS"), first + proc.stderr.read()
        if whole_group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        try:
            rest, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the stacks of the hung run (faulthandler), then fail
            rest, err = proc.communicate(timeout=30)
            pytest.fail(f"the run did not exit within 120 s of the signal; its stacks:\n{err[-20000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, first + rest, err, out


@pytest.mark.parametrize(("sig", "jobs", "whole_group"), [
    (signal.SIGINT, 1, False),
    (signal.SIGTERM, 1, False),
    (signal.SIGINT, 2, True),  # Ctrl-C in a terminal: the parent and its workers get SIGINT
    (signal.SIGTERM, 2, False),  # a CI runner cancelling the job
], ids=["sigint", "sigterm", "sigint-jobs2-group", "sigterm-jobs2"])
def test_interrupted_run_writes_what_finished_marked_interrupted(tmp_path, sig, jobs, whole_group):
    code, stdout, stderr, out = _interrupted_run(tmp_path, sig, jobs, whole_group)
    assert code == 130, stdout + stderr
    assert "Traceback" not in stderr, stderr  # neither the parent nor a worker prints one

    d = json.loads(out["json"].read_text())
    assert d["interrupted"] is True and d["passed"] is False
    n = len(d["results"])
    assert 1 <= n < N_CHECKS
    assert d["summary"]["total"] == n
    first_key = d["results"][0]["key"]
    assert "wi=(10,0)" in stdout.splitlines()[0] and "theta=10.0,phi=0.0" in first_key
    reason = f"run interrupted by {sig.name} after {n} of {N_CHECKS} checks"
    assert d["interrupt_reason"] == reason
    run = RunResult.from_dict(d)
    assert run.interrupted and not run.passed and run.interrupt_reason == reason

    xmlschema.XMLSchema(str(SCHEMA)).validate(str(out["junit"]))
    (suite,) = list(junitparser.JUnitXml.fromfile(str(out["junit"])))
    cases = list(suite)
    assert len(cases) == n + 1 and suite.errors == 1 and suite.failures == 0
    (stop,) = [c for c in cases if (c.classname, c.name) == ("bsdfcheck", "interrupted")]
    assert isinstance(stop.result[0], junitparser.Error)
    assert stop.result[0].message == reason and stop.result[0].type == "Interrupted"
    finished = [c for c in cases if c is not stop]
    assert {p.value for c in finished for props in c.iterchildren(junitparser.Properties) for p in props
            if p.name == "key"} == {r["key"] for r in d["results"]}

    md = out["md"].read_text()
    assert md.startswith("## :stop_sign: bsdfcheck: interrupt-me INTERRUPTED")
    assert reason in md and ":white_check_mark:" not in md
    summary = stdout.strip().splitlines()[-1]
    assert summary.startswith("bsdfcheck: ") and reason in summary


# A quick chi2, then one of 1e10 samples in the OpenCL histogram kernel (40-90 s on pocl's CPU device
# here; the CPU device, so that a GPU does not finish it before the signal).
LONG_PLAN = """name = "interrupt-the-kernel"
adapter = "reference"
seed = 5
checks = ["chi2"]
options = { device = "cpu" }

[[cases]]
materials = ["ggx:alpha=0.2"]
samples = 100000
wi = [[10, 0]]

[[cases]]
materials = ["ggx:alpha=0.2"]
samples = 10000000000
wi = [[45, 30]]
"""
#: Seconds from the signal to the exit that the test allows: measured 0.1-0.25 s here (the kernel queue
#: holds ~0.1 s of work, opencl_backend.IN_FLIGHT_SAMPLES), so generous for a loaded machine; a queue of
#: every launch up to the next read-back (2^31 samples, 6-20 s here) is over it.
PROMPT_EXIT_S = 4.0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_a_signal_stops_a_long_opencl_histogram_promptly(tmp_path, sig):
    """In-process (``--jobs 1``): the signal lands inside a 1e10-sample kernel histogram and the
    run exits 130 within seconds, not after the queued launches, with the first check written."""
    from bsdfcheck.reference_impl.opencl_backend import opencl_available, resolve_device

    try:
        if not opencl_available() or resolve_device("cpu") is None:
            pytest.skip("no OpenCL CPU device")
    except LookupError:
        pytest.skip("no OpenCL CPU device")
    plan = tmp_path / "plan.toml"
    plan.write_text(LONG_PLAN)
    out = tmp_path / "r.json"
    # PYTHONFAULTHANDLER: a run that hangs after the signal is sent SIGABRT, which makes it print every
    # thread's stack, so that the failure says where it hung.
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "GITHUB_ACTIONS": "", "PYTHONFAULTHANDLER": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bsdfcheck", "run", str(plan), "--no-progress", "--jobs", "1", "--json", str(out)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        first = proc.stdout.readline()
        assert first.startswith("PASS"), first + proc.stderr.read()
        time.sleep(0.5)  # the long check's kernels are running
        assert proc.poll() is None
        proc.send_signal(sig)
        sent = time.monotonic()
        rest, err = proc.communicate(timeout=120)
        waited = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, first + rest + err
    assert waited < PROMPT_EXIT_S, f"exited {waited:.1f} s after {sig.name}"
    assert "Traceback" not in err, err
    d = json.loads(out.read_text())
    assert d["interrupted"] is True and d["passed"] is False
    assert d["interrupt_reason"] == f"run interrupted by {sig.name} after 1 of 2 checks"
    (done,) = d["results"]
    assert done["samples"] == 100000 and "theta=10.0,phi=0.0" in done["key"] and done["status"] == "passed"


def test_interrupt_signals_raise_and_restore():
    before_int, before_term = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(SignalInterrupt) as exc, interrupt_signals():
        assert signal.getsignal(signal.SIGTERM) is not before_term
        signal.raise_signal(signal.SIGTERM)
    assert isinstance(exc.value, KeyboardInterrupt) and exc.value.signal_name == "SIGTERM"
    assert signal.getsignal(signal.SIGINT) is before_int and signal.getsignal(signal.SIGTERM) is before_term


def test_an_ignored_sigint_stays_ignored():
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupt_signals():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            signal.raise_signal(signal.SIGINT)  # ignored: nothing raised
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)


def test_interrupted_is_always_in_the_json_and_read_back():
    plain = RunResult(results=[], alpha=0.01, n_tests=0)
    assert plain.to_dict()["interrupted"] is False and "interrupt_reason" not in plain.to_dict()
    assert plain.passed
    stopped = RunResult(results=[], alpha=0.01, n_tests=0, interrupted=True, interrupt_reason="run interrupted by "
                        "SIGINT after 0 of 3 checks")
    d = stopped.to_dict()
    assert d["interrupted"] is True and d["passed"] is False
    back = RunResult.from_dict(json.loads(json.dumps(d)))
    assert back.interrupted and back.interrupt_reason == stopped.interrupt_reason and not back.passed
    assert not RunResult.from_dict({"results": []}).interrupted  # files from before the key existed


# --- a worker killed while it writes its result --------------------------------------------------
# A worker that the interrupt's SIGTERM ends between the two writes of its result (its length, then
# ~60 KB of bytes; or within the second, while it waits for room in the pipe) leaves the pool's
# manager thread reading a message whose bytes never come. These tests leave that pipe on purpose
# (tests/faults/fault_adapter.py, tear_results): the worker writes the length and half the bytes,
# then waits for the signal.

def _wait_for(path: Path, seconds: float = 120.0) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists():
        assert time.monotonic() < deadline, f"{path.name} did not appear within {seconds:g} s"
        time.sleep(0.05)


def test_stopping_a_pool_ends_the_read_of_a_result_its_killed_worker_tore(tmp_path):
    """stop_executor (the interrupt path) leaves no thread behind: the manager thread that waits
    for the rest of the torn result ends (the pool is broken), so the process can exit."""
    from concurrent.futures.process import BrokenProcessPool

    from bsdfcheck.executor import PoolParts, WorkerPool
    from bsdfcheck.runner import stop_executor
    from tests.faults.fault_adapter import torn_result

    marker = tmp_path / "torn"
    pool = WorkerPool(1, threads=1)
    fut = pool.submit(torn_result, str(marker))
    parts = PoolParts.of(pool)
    try:
        _wait_for(marker)
        (manager,) = parts.managers
        assert manager.is_alive()
        stop_executor(pool)
        assert not manager.is_alive(), "the pool's manager thread still waits for the torn result"
        assert isinstance(fut.exception(timeout=0), BrokenProcessPool)
    finally:  # without the fix: release the thread, so that this process can exit
        for writer in parts.writers:
            writer.close()
        for m in parts.managers:
            m.join(10)


def test_a_ctrl_c_while_a_worker_writes_its_result_still_exits(tmp_path):
    """The whole group of a ``--jobs 2`` run gets SIGINT while a worker is inside the write of its
    result: the run writes what finished, prints its summary and exits 130 (it hung at exit, joining
    the pool's manager thread)."""
    marker = tmp_path / "torn"
    out = tmp_path / "r.json"
    faulty = f"{Path(__file__).with_name('fault_adapter.py')}:Faulty"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "GITHUB_ACTIONS": "", "PYTHONFAULTHANDLER": "1",
           "FAULT": "init-torn", "FAULT_ALPHA": "0.3", "FAULT_MARKER": str(marker)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bsdfcheck", "check", "--adapter", faulty, "--material", "ggx:alpha=0.3",
         "--material", "ggx:alpha=0.5", "--samples", "2e4", "--checks", "chi2", "--jobs", "2", "--no-progress",
         "--json", str(out)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), start_new_session=True,
    )
    try:
        try:
            _wait_for(marker)
        except AssertionError:
            proc.kill()
            raise AssertionError("no worker tore its result:\n" + "".join(proc.communicate())) from None
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the parent, its workers and the fork server
        try:
            stdout, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the stacks of the hung run (faulthandler), then fail
            stdout, stderr = proc.communicate(timeout=30)
            pytest.fail(f"the run did not exit within 60 s of the signal; its output and stacks:\n{stdout}\n"
                        f"{stderr[-20000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr, stderr
    d = json.loads(out.read_text())
    assert d["interrupted"] is True and d["passed"] is False
    # The torn task (alpha=0.3, the first) never finished; the other one may have.
    assert all(r["material_spec"] == "ggx:alpha=0.5" and r["status"] == "passed" for r in d["results"]), d["results"]
    reason = f"run interrupted by SIGINT after {len(d['results'])} of 2 checks"
    assert d["interrupt_reason"] == reason
    assert stdout.strip().splitlines()[-1].startswith("bsdfcheck: ") and reason in stdout
