"""Process faults with real processes: adapter exits, crashing and hung workers, exec process
groups, a closed stdout, seeds, and inputs the reference cannot handle."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.executor import Task, error_result, run_tasks, task_seed, usable_cpus
from tests.conftest import ROOT, run_cli

FAULTY = f"{Path(__file__).with_name('fault_adapter.py')}:Faulty"
MATS = ("--material", "ggx:alpha=0.3", "--material", "ggx:alpha=0.5")


def _run(tmp_path, fault: str, *extra: str, only_alpha: str | None = "0.3", timeout: float = 300):
    env = {"FAULT": fault}
    if only_alpha is not None:
        env["FAULT_ALPHA"] = only_alpha
    out = tmp_path / "r.json"
    junit = tmp_path / "r.xml"
    proc = run_cli("check", "--adapter", FAULTY, *MATS, "--samples", "1e4", "--checks", "chi2", "--json", str(out),
                   "--junit", str(junit), *extra, env=env, timeout=timeout)
    data = json.loads(out.read_text()) if out.exists() else None
    return proc, data, junit


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("where", ["module", "init", "sample"])
def test_sys_exit_in_adapter_code_is_an_adapter_error(tmp_path, where, jobs):
    proc, data, junit = _run(tmp_path, f"{where}-exit0", "--jobs", jobs)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert data is not None and junit.exists(), "outputs must be written"
    status = {r["material_spec"]: r["status"] for r in data["results"]}
    assert status["ggx:alpha=0.3"] == "error"
    # the module exit hits every material; the others only the faulty one
    assert status["ggx:alpha=0.5"] == ("error" if where == "module" else "passed")
    reason = next(r["reason"] for r in data["results"] if r["material_spec"] == "ggx:alpha=0.3")
    call = {"module": "the module body", "init": "__init__()", "sample": "sample()"}[where]
    assert f"called sys.exit(0) in {call}" in reason and "fault_adapter.py:Faulty" in reason


def test_base_exception_in_pdf_is_an_adapter_error(tmp_path):
    proc, data, _ = _run(tmp_path, "pdf-base")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    reason = next(r["reason"] for r in data["results"] if r["status"] == "error")
    assert "raised in pdf(): Custom: custom base exception" in reason


@pytest.mark.parametrize(("fault", "death"), [("sample-segv", "signal 11"), ("sample-oexit", "exited with status 1")])
def test_a_crashing_worker_loses_only_its_task(tmp_path, fault, death):
    proc, data, junit = _run(tmp_path, fault, "--jobs", "2", "--material", "ggx:alpha=0.7", "--checks", "chi2,weight")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert junit.exists()
    by = {(r["material_spec"], r["check"]): r for r in data["results"]}
    assert len(by) == 6
    for (spec, _check), r in by.items():
        if spec == "ggx:alpha=0.3":
            assert r["status"] == "error" and death in r["reason"] and "the other results are kept" in r["reason"]
        else:
            assert r["status"] == "passed", r


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_hung_task_is_killed_at_its_timeout(tmp_path, jobs):
    t0 = time.monotonic()
    proc, data, _ = _run(tmp_path, "sample-hang", "--jobs", jobs, "--task-timeout", "20")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert time.monotonic() - t0 < 120
    status = {r["material_spec"]: r for r in data["results"]}
    assert status["ggx:alpha=0.5"]["status"] == "passed"
    bad = status["ggx:alpha=0.3"]
    assert bad["status"] == "error" and "exceeded --task-timeout 20 s" in bad["reason"]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "x"])
def test_bad_task_timeout_is_bad_input(value):
    proc = run_cli("check", "--material", "ggx:alpha=0.3", "--task-timeout", value)
    assert proc.returncode == 2 and "--task-timeout" in proc.stderr


def test_jobs_above_the_cpu_count_are_capped(tmp_path):
    n = usable_cpus()
    proc = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1e3", "--jobs", str(n + 5))
    assert proc.returncode == 0, proc.stderr
    assert f"--jobs {n + 5} is more than the {n} CPU(s)" in proc.stderr and f"using {n} worker(s)" in proc.stderr


def test_the_submission_window_is_bounded():
    """A plan of many tasks never has more than ``window`` unfinished futures (a counting executor)."""

    class Counting(ThreadPoolExecutor):
        def __init__(self):
            super().__init__(max_workers=3)
            self.lock = threading.Lock()
            self.pending = 0
            self.most = 0

        def submit(self, fn, /, *args, **kwargs):
            with self.lock:
                self.pending += 1
                self.most = max(self.most, self.pending)

            def fake(task):  # no real check: an instant result that names the task
                time.sleep(0.001 * (task.seed % 3))
                return error_result(task, f"fake {task.seed}")

            fut = super().submit(fake, *args)

            def done(_f):
                with self.lock:
                    self.pending -= 1

            fut.add_done_callback(done)
            return fut

    tasks = [Task("reference", {"model": "ggx", "alpha": 0.3}, "ggx:alpha=0.3", (45.0, 30.0), "chi2", 100, i, 0.01)
             for i in range(500)]
    ex = Counting()
    seen = []
    try:
        results = run_tasks(tasks, ex, on_result=seen.append, window=6)
    finally:
        ex.shutdown()
    assert [r.reason for r in results] == [f"fake {i}" for i in range(500)]  # in task order
    assert [r.reason for r in seen] == [r.reason for r in results]
    assert 1 < ex.most <= 6


def test_seeds_use_64_bits_and_keep_the_32_bit_ones():
    key = "reference|ggx:alpha=0.3|45.0,30.0|chi2"
    assert task_seed(1, key) != task_seed(2**32 + 1, key)
    assert task_seed(2**64 - 1, key) != task_seed(2**32 - 1, key)
    import zlib

    for s in (0, 1, 12345, 2**32 - 1):  # the seeds of earlier releases are unchanged
        old = int(np.random.SeedSequence([s, zlib.crc32(key.encode())]).generate_state(1, dtype=np.uint32)[0])
        assert task_seed(s, key) == old
    with pytest.raises(ValueError):
        task_seed(2**64, key)


def test_seed_range_is_checked_in_the_cli(tmp_path):
    outs = []
    for seed in ("1", str(2**32 + 1)):
        out = tmp_path / f"{seed}.json"
        proc = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1e4", "--seed", seed, "--json", str(out))
        assert proc.returncode == 0, proc.stderr
        outs.append(json.loads(out.read_text())["results"][0])
    assert outs[0]["seed"] != outs[1]["seed"] and outs[0]["p_value"] != outs[1]["p_value"]
    for bad in (str(2**64), "-1"):
        proc = run_cli("check", "--material", "ggx:alpha=0.3", "--seed", bad)
        assert proc.returncode == 2 and "0..2**64-1" in proc.stderr


# --- exec: process groups -------------------------------------------------------------------
HANGER = """#!/bin/sh
sleep 1000 &
ps -o pgid= -p $$ | tr -d ' ' > "$PGID_FILE"
sleep 1000
"""


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_gone(pgid: int, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _group_alive(pgid):
            return True
        time.sleep(0.1)
    return False


@pytest.fixture
def hanger(tmp_path):
    prog = tmp_path / "hang.sh"
    prog.write_text(HANGER)
    prog.chmod(0o755)
    return prog, tmp_path / "pgid"


def test_exec_group_is_killed_on_timeout(hanger):
    prog, pgid_file = hanger
    proc = run_cli("check", "--adapter", f"exec:{prog}", "--material", "ggx:alpha=0.3", "--samples", "1e3",
                   env={"PGID_FILE": str(pgid_file), "BSDFCHECK_EXEC_TIMEOUT": "1"}, timeout=120)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    pgid = int(pgid_file.read_text())
    assert pgid != os.getpgid(0)  # its own group
    assert _wait_gone(pgid), "the exec program's background child outlived bsdfcheck"


def test_exec_group_is_killed_when_bsdfcheck_is_interrupted(hanger):
    prog, pgid_file = hanger
    env = dict(os.environ, PGID_FILE=str(pgid_file), BSDFCHECK_EXEC_TIMEOUT="600",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # SIGINT as a terminal's Ctrl-C finds it, whatever this test process inherited (a background job's is ignored)
    p = subprocess.Popen([sys.executable, "-m", "bsdfcheck", "check", "--adapter", f"exec:{prog}", "--material",
                          "ggx:alpha=0.3"], env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while not (pgid_file.exists() and pgid_file.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.1)
        pgid = int(pgid_file.read_text())
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130
    assert _wait_gone(pgid), "the exec program's group outlived an interrupted bsdfcheck"


def test_ctrl_c_received_by_another_thread_ends_the_wait_for_an_exec_child(hanger):
    """The kernel may hand a process's SIGINT to any of its threads that does not block it (an OpenCL
    runtime's, a helper thread's). Python then runs the handler in the main thread, but only once the
    main thread is back in Python: a wait for an ``exec:`` child that never answers returns every
    ``process.WAKE_S`` to let it (before, it slept through the signal until the child's timeout)."""
    from bsdfcheck.adapters.process import WAKE_S, ProcessAdapter

    prog, pgid_file = hanger
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    ready = threading.Event()

    def interrupt_from_here() -> None:
        ready.wait(30)
        time.sleep(0.5)  # the main thread is in the handshake's wait by now
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)  # to this thread, not the main one

    other = threading.Thread(target=interrupt_from_here)
    os.environ["PGID_FILE"] = str(pgid_file)
    try:
        other.start()
        ready.set()
        t0 = time.monotonic()
        waited = None
        try:
            ProcessAdapter(str(prog), {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3}, timeout_s=60.0)
        except KeyboardInterrupt:
            waited = time.monotonic() - t0  # (the half-built adapter's finalizer runs after this block)
    finally:
        signal.signal(signal.SIGINT, old)
        os.environ.pop("PGID_FILE", None)
        other.join(30)
    assert waited is not None and waited < 0.5 + 4 * WAKE_S + 1.0, waited  # not the child's 60 s
    import gc

    gc.collect()  # the half-built adapter's finalizer kills the child's group
    assert _wait_gone(int(pgid_file.read_text())), "the exec program's group outlived the interrupted handshake"


# --- a closed stdout ------------------------------------------------------------------------
def test_closed_stdout_keeps_the_outputs_and_the_exit_code(tmp_path):
    out = tmp_path / "r.json"
    cmd = (f"{sys.executable} -m bsdfcheck check --material ggx:alpha=0.3 --material ggx:alpha=0.5 "
           f"--material ggx:alpha=0.7 --checks chi2,weight --samples 1e4 --json {out} | head -1; "
           "echo rc=${PIPESTATUS[0]} >&2")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(["bash", "-c", cmd], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert "rc=0" in proc.stderr, proc.stderr
    assert "Broken pipe" not in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stdout.splitlines()) == 1
    assert len(json.loads(out.read_text())["results"]) == 6


def test_echo_survives_a_closed_pipe():
    code = ("import os, sys\n"
            "from bsdfcheck.console import echo, safe_stdout\n"
            "r, w = os.pipe(); os.close(r); os.dup2(w, 1)\n"
            "with safe_stdout():\n"
            "    for i in range(3): echo('x' * 100000)\n"
            "    print('also print')\n"
            "sys.stderr.write('done\\n')\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stderr == "done\n", proc.stderr


# --- inputs the reference cannot handle -----------------------------------------------------
@pytest.mark.parametrize(("material", "param"), [("ggx:alpha=1e-300", "alpha"), ("ggx:alpha=1e300", "alpha"),
                                                 ("beckmann:alpha_u=1e-9,alpha_v=0.1", "alpha_u"),
                                                 ("blinn:exponent=1e300", "exponent"),
                                                 ("blinn:exponent=-1.9999999", "exponent")])
def test_absurd_materials_are_refused(material, param):
    proc = run_cli("check", "--material", material, "--samples", "1e3")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"invalid {param}" in proc.stderr and "allowed: a number in [" in proc.stderr


def test_too_few_samples_for_chi2_are_refused():
    proc = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1")
    assert proc.returncode == 2 and "invalid samples = 1" in proc.stderr and ">= 100" in proc.stderr
    proc = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "100", "--checks", "chi2,weight")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize("material", ["ggx:alpha=1e-6", "ggx:alpha=100", "beckmann:alpha=100",
                                      "blinn:exponent=1e12", "blinn:exponent=-1.999"])
def test_the_range_edges_pass_the_reference(material):
    proc = run_cli("check", "--material", material, "--samples", "2e4", "--checks",
                   "chi2,weight,pdf-integral,furnace,stability,reciprocity")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_task_seeds_do_not_depend_on_the_adapter_files_folder(tmp_path):
    """The same adapter file run from two folders (a checkout elsewhere, a temporary copy) gets the
    same task seeds; the reference adapter's seeds are those of the plain key (earlier releases)."""
    from bsdfcheck.executor import spec_without_folders
    from bsdfcheck.plans import plan_from_dict

    def seeds(adapter: str) -> list[int]:
        plan = plan_from_dict({"adapter": adapter, "materials": ["ggx:alpha_u=0.2,alpha_v=0.05"], "wi": [[45, 30]],
                               "checks": ["chi2", "weight"], "samples": 1000, "seed": 7})
        return [t.seed for t in plan.tasks()]

    assert seeds(str(tmp_path / "a" / "bsdf.py:Cls")) == seeds("/elsewhere/src/bsdf.py:Cls") == seeds("bsdf.py:Cls")
    assert seeds("other.py:Cls") != seeds("bsdf.py:Cls")
    key = "reference|ggx:alpha_u=0.2,alpha_v=0.05|45.0,30.0|chi2"
    assert seeds("reference")[0] == task_seed(7, key)
    assert spec_without_folders("exec:/opt/r/prog") == "exec:prog"
    assert spec_without_folders("lib:./libfoo.so") == "lib:libfoo.so"
    assert spec_without_folders("pkg.mod:Cls") == "pkg.mod:Cls"


def test_task_seeds_do_not_depend_on_the_material_files_folder(tmp_path):
    """An ``@file.xml`` material named by an absolute path (a CI runner's checkout folder) draws the
    streams of the same file named relatively; other files and the plain materials keep their own."""
    from bsdfcheck.executor import Task

    def seed(material_spec: str) -> int:
        t = Task("mitsuba", {}, material_spec, (45.0, 30.0), "chi2", 1000, 0, 0.01)
        return task_seed(7, t.seed_key)

    assert seed(f"@{tmp_path}/a/bsdf.xml") == seed("@/ci/run/plans/bsdf.xml") == seed("@bsdf.xml")
    assert seed("@other.xml") != seed("@bsdf.xml")
    plain = Task("reference", {}, "ggx:alpha=0.2", (45.0, 30.0), "chi2", 1000, 0, 0.01)
    assert plain.seed_key == plain.key == "reference|ggx:alpha=0.2|45.0,30.0|chi2"


# --- a worker that dies while it writes its result ------------------------------------------
# The faulty adapter for alpha=0.3 tears its worker's result message (tests/faults/fault_adapter.py,
# tear_results): the length and half the bytes, then the worker waits, holding the result queue's
# write lock. A worker killed there (the OOM killer, a SIGKILL, a --task-timeout kill landing as the
# task ends) leaves the pool's manager thread reading the rest of a message that never comes; the live
# workers and this process hold write ends of the pipe, so it never sees EOF and the pool never breaks.
TORN_MATS = ("--material", "ggx:alpha=0.3", "--material", "ggx:alpha=0.5", "--material", "ggx:alpha=0.7",
             "--material", "ggx:alpha=0.9")


def _torn_run(tmp_path: Path, *extra: str, kill: bool) -> tuple[int, str, str, dict, float]:
    """Run the four chi2 checks of :data:`TORN_MATS` with the alpha=0.3 task's worker tearing its result;
    with ``kill`` SIGKILL that worker once it has torn it. Returns the exit code, stdout, stderr, the
    results JSON and the seconds from the tear to the exit. A run that has not exited 90 s after the tear
    gets SIGABRT (its threads' stacks, PYTHONFAULTHANDLER) and the test fails with them."""
    marker, out = tmp_path / "torn", tmp_path / "r.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "GITHUB_ACTIONS": "", "PYTHONFAULTHANDLER": "1",
           "FAULT": "init-torn", "FAULT_ALPHA": "0.3", "FAULT_MARKER": str(marker)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bsdfcheck", "check", "--adapter", FAULTY, *TORN_MATS, "--samples", "2e4",
         "--checks", "chi2", "--no-progress", "--json", str(out), *extra],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)  # its own group: a hung run's workers and fork server can be killed with it
    try:
        deadline = time.monotonic() + 120
        while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if not marker.exists():
            proc.kill()
            pytest.fail("no worker tore its result:\n" + "".join(proc.communicate()))
        torn_at = time.monotonic()
        if kill:
            os.kill(int(marker.read_text()), signal.SIGKILL)
        try:
            stdout, stderr = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the stacks of the hung run (faulthandler), then fail
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(30)
            os.killpg(proc.pid, signal.SIGKILL)  # its workers hold its stdout and stderr open
            stdout, stderr = proc.communicate(timeout=30)
            pytest.fail(f"the run did not exit within 90 s of the torn result; its output and stacks:\n{stdout}\n"
                        f"{stderr[-20000:]}")
        waited = time.monotonic() - torn_at
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # what is left of its group (a worker of a failed run)
        proc.wait()
    return proc.returncode, stdout, stderr, json.loads(out.read_text()), waited


def _clean_results(tmp_path: Path) -> dict[str, dict]:
    """The four checks without the fault (in-process), by material."""
    out = tmp_path / "clean.json"
    proc = run_cli("check", "--adapter", FAULTY, *TORN_MATS, "--samples", "2e4", "--checks", "chi2",
                   "--no-progress", "--json", str(out), env={"FAULT": ""})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return {r["material_spec"]: r for r in json.loads(out.read_text())["results"]}


def _assert_the_others_are_the_clean_results(tmp_path: Path, data: dict) -> None:
    clean = _clean_results(tmp_path)
    others = [r for r in data["results"] if r["material_spec"] != "ggx:alpha=0.3"]
    assert len(others) == 3
    for r in others:  # re-run on the new pool with the same seeds: the same results
        c = clean[r["material_spec"]]
        assert r["status"] == "passed", r
        assert (r["seed"], r["statistic"], r["p_value"]) == (c["seed"], c["statistic"], c["p_value"])


def _torn_run_ended(tmp_path, *args: str, kill: bool, bound_s: float) -> tuple[dict, dict]:
    """A :func:`_torn_run` that ended within ``bound_s`` with exit code 3, no traceback and all four results;
    its JSON and the torn task's result (an error)."""
    code, stdout, stderr, data, waited = _torn_run(tmp_path, *args, kill=kill)
    assert code == 3, stdout + stderr
    assert "Traceback" not in stderr, stderr
    assert waited < bound_s, waited
    by = {r["material_spec"]: r for r in data["results"]}
    assert len(by) == 4 and not data["interrupted"]
    bad = by["ggx:alpha=0.3"]
    assert bad["status"] == "error", bad
    return data, bad


def test_a_worker_killed_while_writing_its_result_is_a_crash_not_a_hang(tmp_path):
    """``--jobs 2``: the worker that tore its result is SIGKILLed while the other lives (and waits for
    the result queue's lock the dead one held). The run notices the dead worker its pool never reported,
    stops the pool and re-runs the lost tasks; the torn task is the crash it is (exit code 3)."""
    data, bad = _torn_run_ended(tmp_path, "--jobs", "2", kill=True, bound_s=60)
    assert bad["reason"] == ("adapter error: worker process died (signal 9, SIGKILL) while running chi2 for "
                             f"ggx:alpha=0.3 wi=(45,30) (adapter '{FAULTY}'); the other results are kept")
    _assert_the_others_are_the_clean_results(tmp_path, data)


def test_a_task_timeout_that_kills_a_worker_writing_its_result_is_a_timeout_not_a_hang(tmp_path):
    """``--task-timeout`` (one worker: nothing else shares its pool, so the timeout of the torn task is
    the only one that can expire): the timeout kills the worker inside the write of its result. The run
    reports the timeout and runs the other tasks on a new pool."""
    data, bad = _torn_run_ended(tmp_path, "--task-timeout", "20", kill=False, bound_s=80)
    assert "exceeded --task-timeout 20 s" in bad["reason"], bad
    _assert_the_others_are_the_clean_results(tmp_path, data)


def _tasks(adapter: str, alphas: tuple[float, ...]) -> list[Task]:
    from bsdfcheck.plans import plan_from_dict

    plan = plan_from_dict({"adapter": adapter, "materials": [f"ggx:alpha={a}" for a in alphas], "wi": [[45, 30]],
                           "checks": ["chi2"], "samples": 10000, "seed": 3})
    return plan.tasks()


def test_a_pool_that_reports_its_deaths_never_trips_the_watch_for_unreported_ones(monkeypatch):
    """A run on a healthy pool, and one whose worker segfaults (the pool reports that itself), end
    without the watch for dead workers the pool did not report (_Scheduler._check_deaths): the normal
    exits at shutdown come after the loop, and a reported crash is recovered the way it always was."""
    from bsdfcheck.executor import WorkerPool, _Scheduler

    for fault, alphas in (("", (0.5, 0.7, 0.9)), ("sample-segv", (0.3, 0.5, 0.7, 0.9))):
        monkeypatch.setenv("FAULT", fault)
        monkeypatch.setenv("FAULT_ALPHA", "0.3")
        tasks = _tasks(FAULTY, alphas)
        pool = WorkerPool(2, threads=1)
        try:
            sched = _Scheduler(tasks, pool, None, 3)
            results = sched.run()
        finally:
            pool.shutdown()
        assert sched.unreported_deaths == 0
        for r in results:
            if r.material_spec == "ggx:alpha=0.3":
                assert r.status == "error" and "signal 11" in r.reason, r.reason
            else:
                assert r.status == "passed", r.reason
        assert not pool.exited()  # the pool's workers at the end of the run: the new pool's, all alive


def _square(x: int) -> int:
    return x * x


def test_a_retiring_worker_leaves_its_pool_well_within_the_grace():
    """A worker that ends after ``max_tasks_per_child`` tasks (WorkerPool does not set it) is dropped from
    its pool's processes as the manager reads its last message: it never lies dead in the pool for
    anything like the grace after which the run treats a dead worker as a crash."""
    from concurrent.futures import ProcessPoolExecutor

    from bsdfcheck.executor import _Scheduler, exited_workers, worker_context

    ex = ProcessPoolExecutor(2, mp_context=worker_context(), max_tasks_per_child=1)
    first_dead: dict[int, float] = {}
    longest = 0.0
    try:
        futs = [ex.submit(_square, i) for i in range(12)]
        while not all(f.done() for f in futs):
            now = time.monotonic()
            for pid in exited_workers(ex._processes):
                longest = max(longest, now - first_dead.setdefault(pid, now))
            time.sleep(0.005)
        assert [f.result() for f in futs] == [i * i for i in range(12)]
    finally:
        ex.shutdown()
    assert longest < _Scheduler.death_grace_s / 3, longest


def test_exited_workers_sees_a_killed_worker_without_reaping_it():
    from bsdfcheck.executor import WorkerPool

    pool = WorkerPool(2, threads=1)
    try:
        pids = {pool.submit(os.getpid).result(timeout=120) for _ in range(4)}
        assert pids and not pool.exited()
        victim = min(pids)
        os.kill(victim, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while victim not in pool.exited() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert victim in pool.exited() and pool.exited() <= pids
        deadline = time.monotonic() + 30
        while pool.exitcode(victim) is None and time.monotonic() < deadline:  # the pool's manager reaps it
            time.sleep(0.02)
        assert pool.broken() and pool.exitcode(victim) == -signal.SIGKILL  # the status was left to it
    finally:
        pool.shutdown()


@pytest.mark.parametrize("method", ["forkserver", "spawn"])
def test_a_pool_that_cannot_see_a_torn_death_is_ended_by_stop_after_death(tmp_path, method):
    """The pool's view of a worker killed inside the write of its result: the worker has exited, the
    pool is not broken and the task's future never completes. stop_after_death stops the other worker
    and ends the result reads: the pool breaks and every future completes."""
    import multiprocessing
    from concurrent.futures.process import BrokenProcessPool

    from bsdfcheck.executor import WorkerPool
    from bsdfcheck.runner import stop_executor
    from tests.faults.fault_adapter import torn_result

    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} on this platform")
    marker = tmp_path / "torn"
    pool = WorkerPool(2, threads=1, start_method=method)
    try:
        torn = pool.submit(torn_result, str(marker))
        deadline = time.monotonic() + 120
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        victim = int(marker.read_text())
        other = pool.submit(time.sleep, 1000)  # the other worker lives
        os.kill(victim, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while victim not in pool.exited() and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(1.0)  # what the pool does with the death on its own: nothing
        assert pool.exited() == {victim} and not pool.broken() and not torn.done() and not other.done()
        stopped, ended = pool.stop_after_death({victim})
        assert ended and pool.broken() and len(stopped) == 1 and victim not in stopped
        assert isinstance(torn.exception(timeout=0), BrokenProcessPool)
        assert isinstance(other.exception(timeout=0), BrokenProcessPool)
        assert pool.exitcode(victim) == -signal.SIGKILL and pool.exitcode(stopped.pop()) == -signal.SIGTERM
    finally:  # a failed test leaves no worker or blocked manager thread behind
        stop_executor(pool)
