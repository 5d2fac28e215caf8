"""Worker processes of ``--jobs N`` run with ``cores // N`` threads of pocl, OpenMP and BLAS, and
``--jobs`` gives the results of ``--jobs 1``."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from bsdfcheck.executor import WorkerPool, usable_cpus
from bsdfcheck.worker_env import THREAD_VARS, init_worker, report, thread_limits, threads_per_worker
from tests.conftest import run_cli


def _report_with_numpy() -> dict:
    """In a worker: load numpy (and its OpenBLAS) the way a check does, then report the limits."""
    import numpy as np

    np.dot(np.ones((64, 64)), np.ones((64, 64)))
    return report()


def test_threads_per_worker_divides_the_cores():
    assert threads_per_worker(16, 4) == 4
    assert threads_per_worker(2, 2) == 1
    assert threads_per_worker(2, 3) == 1  # never zero
    assert threads_per_worker(8, 1) == 8


def test_thread_limits_keep_what_the_user_set():
    limits = thread_limits(3, environ={"OMP_NUM_THREADS": "7"})
    assert "OMP_NUM_THREADS" not in limits
    assert limits["POCL_MAX_PTHREAD_COUNT"] == limits["OPENBLAS_NUM_THREADS"] == "3"
    assert set(limits) == set(THREAD_VARS) - {"OMP_NUM_THREADS"}


@pytest.mark.parametrize("threads", [1, 2])
def test_a_worker_reports_its_thread_limits(monkeypatch, threads):
    for k in THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    pool = WorkerPool(1, threads=threads)
    try:
        got = pool.submit(_report_with_numpy).result(timeout=120)
    finally:
        pool.shutdown()
    assert got["pid"] != os.getpid()
    assert got["env"] == {k: str(threads) for k in THREAD_VARS}
    assert got["blas_threads"] and set(got["blas_threads"]) == {threads}


def test_the_default_limit_is_the_cores_over_the_workers(monkeypatch):
    for k in THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    pool = WorkerPool(2)
    try:
        assert pool.threads == max(1, usable_cpus() // 2)
        got = pool.submit(report).result(timeout=120)
    finally:
        pool.shutdown()
    assert got["env"]["POCL_MAX_PTHREAD_COUNT"] == str(max(1, usable_cpus() // 2))


def test_a_user_setting_reaches_the_worker_unchanged(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "5")
    pool = WorkerPool(1, threads=2)
    try:
        got = pool.submit(report).result(timeout=120)
    finally:
        pool.shutdown()
    assert got["env"]["OMP_NUM_THREADS"] == "5" and got["env"]["POCL_MAX_PTHREAD_COUNT"] == "2"


def test_init_worker_limits_an_openblas_loaded_before_it(monkeypatch):
    import numpy  # noqa: F401 - loaded first, as by a parent __main__ that imports numpy

    from bsdfcheck.worker_env import blas_threads, set_blas_threads

    before = blas_threads()
    assert before, "numpy's OpenBLAS is mapped into this process"
    try:
        monkeypatch.setattr(os, "environ", dict(os.environ))  # init_worker writes the environment
        init_worker({"OPENBLAS_NUM_THREADS": "1"})
        assert set(blas_threads()) == {1}
    finally:
        set_blas_threads(before[0])


def test_jobs_give_the_results_of_one_job(tmp_path):
    """Same seeds -> the same statistics, p-values and counts on any number of workers."""
    def run(j: str) -> list[dict]:
        out = tmp_path / f"r{j}.json"
        proc = run_cli("check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05", "--material", "beckmann:alpha=0.3",
                       "--wi-theta", "0,60", "--checks", "chi2,weight", "--samples", "2e4", "--grid", "20x10",
                       "--no-progress", "--quiet", "--jobs", j, "--json", str(out))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return json.loads(out.read_text())["results"]

    one, many = run("1"), run("2")
    keep = ("check", "material_spec", "wi", "status", "p_value", "statistic", "dof", "seed", "samples")
    assert [{k: r[k] for k in keep} for r in one] == [{k: r[k] for k in keep} for r in many]
    assert len(one) == 8


#: A small plan with every check of the suite, Beckmann VNDF and AS-Blinn among its materials.
SMALL_PLAN = """
name = "jobs determinism"
adapter = "reference"
samples = 30_000
seed = 3
alpha = 0.01
checks = ["chi2", "pdf-integral", "weight", "reciprocity", "furnace", "stability"]
materials = ["beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf", "blinn:exponent_u=10,exponent_v=100"]
wi = [[45, 30]]
"""
#: Fields that measure the run rather than the plan's results.
TIMING_FIELDS = frozenset({"created", "runtime_s", "time_sampling_s", "time_integration_s"})


def _without_timing(value):
    if isinstance(value, dict):
        return {k: _without_timing(v) for k, v in value.items() if k not in TIMING_FIELDS}
    if isinstance(value, list):
        return [_without_timing(v) for v in value]
    return value


def test_a_plan_gives_the_same_bits_with_one_and_two_jobs(tmp_path):
    """Every value of a plan's results JSON (all but the timings) is the same text, so the same
    float bits, in-process with the machine's threads and in --jobs 2 workers limited to one thread."""
    plan = tmp_path / "plan.toml"
    plan.write_text(SMALL_PLAN)
    many_threads = str(max(2, usable_cpus()))

    def run(jobs: str, threads: str) -> str:
        out = tmp_path / f"r{jobs}.json"
        proc = run_cli("run", str(plan), "--jobs", jobs, "--no-progress", "--quiet", "--json", str(out),
                       env={k: threads for k in THREAD_VARS})
        assert proc.returncode == 0, proc.stdout + proc.stderr
        data = json.loads(out.read_text())
        assert len(data["results"]) == 12 and {r["check"] for r in data["results"]} >= {"furnace", "stability"}
        return json.dumps(_without_timing(data), sort_keys=True)

    assert run("1", many_threads) == run("2", "1")


def test_the_furnace_gives_the_same_bits_with_any_blas_threads():
    """The furnace's Monte Carlo albedo and its standard error do not depend on the threads of the
    process's OpenBLAS (a threaded BLAS dot splits its sum by the thread count)."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks import REGISTRY, CheckContext
    from bsdfcheck.results import IncidentDirection
    from bsdfcheck.worker_env import blas_threads, set_blas_threads

    material = {"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf"}

    def furnace(threads: int) -> dict:
        set_blas_threads(threads)
        if set(blas_threads()) != {threads}:
            pytest.skip(f"this OpenBLAS does not run {threads} threads")
        ctx = CheckContext(load_adapter("reference", material), "reference", material, "", IncidentDirection(45, 30),
                           100_000, 7, 0.01, {})
        return _without_timing(REGISTRY["furnace"].fn(ctx).to_dict())

    before = blas_threads()
    try:
        one, two, four = furnace(1), furnace(2), furnace(4)
    finally:
        set_blas_threads(before[0] if before else 1)
    assert one["details"]["albedo_mc_se"] > 0
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True) == json.dumps(four, sort_keys=True)


FAULTY = f"{Path(__file__).with_name('fault_adapter.py')}:Faulty"


def _segv(tmp_path, *extra: str):
    out = tmp_path / "r.json"
    proc = run_cli("check", "--adapter", FAULTY, "--material", "ggx:alpha=0.3", "--material", "ggx:alpha=0.5",
                   "--samples", "1e4", "--no-progress", "--json", str(out), *extra,
                   env={"FAULT": "sample-segv", "FAULT_ALPHA": "0.3"})
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_an_in_process_segfault_ends_the_run_with_the_python_stack(tmp_path):
    """--jobs 1 runs adapters in-process: a segfault there cannot be contained (documented); the
    process dies of SIGSEGV and faulthandler prints the stack, naming the adapter call."""
    proc, data = _segv(tmp_path)
    assert proc.returncode == -signal.SIGSEGV, proc.stdout + proc.stderr
    assert data is None
    assert "Segmentation fault" in proc.stderr and "fault_adapter.py" in proc.stderr and "in sample" in proc.stderr


@pytest.mark.parametrize("isolate", [("--jobs", "2"), ("--task-timeout", "600")])
def test_workers_contain_a_segfault(tmp_path, isolate):
    """--jobs >= 2 (or --task-timeout, which runs even one job in a worker) isolates the adapter."""
    proc, data = _segv(tmp_path, *isolate)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    status = {r["material_spec"]: (r["status"], r["reason"]) for r in data["results"]}
    assert status["ggx:alpha=0.5"][0] == "passed"
    assert status["ggx:alpha=0.3"][0] == "error" and "signal 11" in status["ggx:alpha=0.3"][1]


def _getenv(name: str) -> str | None:
    return os.environ.get(name)


def test_workers_fork_from_a_preloaded_server_and_see_the_parents_environment(monkeypatch):
    """Where the platform has a fork server, workers are forked from it; a variable the parent sets
    after the server started (it keeps its first environment) still reaches a new pool's workers."""
    import multiprocessing

    from bsdfcheck.executor import WORKER_PRELOAD, worker_context

    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork server on this platform")
    assert worker_context().get_start_method() == "forkserver"
    assert "bsdfcheck.checks" in WORKER_PRELOAD and "numpy" in WORKER_PRELOAD
    first = WorkerPool(1)
    try:
        assert first.start_method == "forkserver"
        assert first.submit(_getenv, "BSDFCHECK_TEST_LATE").result(timeout=120) is None
    finally:
        first.shutdown()
    monkeypatch.setenv("BSDFCHECK_TEST_LATE", "set after the server started")
    second = WorkerPool(1)
    try:
        assert second.submit(_getenv, "BSDFCHECK_TEST_LATE").result(timeout=120) == "set after the server started"
    finally:
        second.shutdown()


def test_a_command_that_ends_on_bad_input_stops_the_fork_server(capsys):
    """Bad input found after the fork server started (``--samples 0``): the command stops the server
    before it returns, so a server still importing does not hold stdout/stderr open after the exit;
    the next pool starts a new one."""
    import multiprocessing
    from multiprocessing import forkserver

    from bsdfcheck.cli import main
    from bsdfcheck.executor import start_worker_server

    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork server on this platform")
    start_worker_server()
    pid = forkserver._forkserver._forkserver_pid
    assert pid is not None
    plan = str(Path(__file__).parents[2] / "plans" / "reference.toml")
    assert main(["run", plan, "--jobs", "2", "--task-timeout", "600", "--samples", "0"]) == 2
    assert "invalid --samples" in capsys.readouterr().err
    assert forkserver._forkserver._forkserver_pid is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped: gone
    pool = WorkerPool(1, threads=1)
    try:
        assert pool.submit(report).result(timeout=120)["pid"] != os.getpid()
    finally:
        pool.shutdown()
    assert forkserver._forkserver._forkserver_pid not in (None, pid)


def test_a_command_that_ran_its_workers_stops_the_fork_server(capsys):
    """A successful ``--jobs 2`` run stops the fork server before ``main`` returns, so that the server does
    not hold stdout/stderr open through its own finalization after this process exits."""
    import multiprocessing
    from multiprocessing import forkserver

    from bsdfcheck.cli import main

    if "forkserver" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork server on this platform")
    seen = []

    def server_pid(_r) -> None:
        seen.append(forkserver._forkserver._forkserver_pid)

    from bsdfcheck import runner

    run_plan = runner.run_plan

    def watched(*args, **kwargs):
        return run_plan(*args, **{**kwargs, "on_result": server_pid})

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runner, "run_plan", watched)
        assert main(["check", "--material", "ggx:alpha=0.3", "--wi-theta", "30", "--wi-theta", "60", "--samples",
                     "20000", "--checks", "chi2", "--jobs", "2", "--no-progress", "--quiet"]) == 0
    assert seen and seen[0] is not None  # the run had a server
    assert forkserver._forkserver._forkserver_pid is None
    with pytest.raises(ProcessLookupError):
        os.kill(seen[0], 0)  # stopped and reaped
    capsys.readouterr()


def test_spawn_is_still_available():
    pool = WorkerPool(1, threads=1, start_method="spawn")
    try:
        got = pool.submit(report).result(timeout=120)
    finally:
        pool.shutdown()
    assert pool.start_method == "spawn" and got["pid"] != os.getpid()
    with pytest.raises(ValueError, match="forkserver or spawn"):
        WorkerPool(1, start_method="fork")


def test_bad_input_in_the_preflight_stops_the_pool(monkeypatch):
    """The pool is made before the preflight; a material the adapter refuses (exit 2) shuts it down."""
    from bsdfcheck import runner
    from bsdfcheck.errors import BadInputError
    from bsdfcheck.plans import plan_from_dict

    made = []

    def make(*args, **kwargs):
        made.append(WorkerPool(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(runner, "make_executor", make)
    plan = plan_from_dict({"adapter": "reference", "materials": ["ggx:alpha=0.3,backend=cuda"], "wi": [[45, 30]],
                           "checks": ["chi2"], "samples": 10_000})
    with pytest.raises(BadInputError, match="backend"):
        runner.run_plan(plan, jobs=2)
    assert len(made) == 1
    with pytest.raises(RuntimeError, match="shutdown"):
        made[0].submit(report)


def test_longest_tasks_are_handed_out_first():
    from bsdfcheck.executor import Task, longest_first, task_cost

    def task(check: str, samples: int) -> Task:
        return Task("reference", {"model": "ggx", "alpha": 0.3}, "ggx:alpha=0.3", (45.0, 30.0), check, samples, 1,
                    0.01)

    tasks = [task("chi2", 10**6), task("weight", 10**6), task("chi2", 10**7), task("weight", 10**5),
             task("weight", 10**6)]
    assert task_cost(tasks[1]) > task_cost(tasks[0])  # chi2 bins in the kernel: cheaper per sample
    assert longest_first(tasks) == [2, 1, 4, 0, 3]  # ties keep the task order


def test_a_worker_gets_the_tasks_of_the_materials_it_has_set_up():
    from bsdfcheck.executor import Task, pick_warm, task_cost, warm_key

    def task(material: str, check: str, theta: float) -> Task:
        return Task("reference", {"spec": material}, material, (theta, 0.0), check, 10**6, 1, 0.01)

    tasks = [task(m, c, th) for c in ("weight", "chi2") for m in ("ggx:a", "beckmann:b", "blinn:c")
             for th in (0.0, 45.0)]
    costs, keys = [task_cost(t) for t in tasks], [warm_key(t) for t in tasks]
    assert keys[0] == keys[1] == keys[6] != keys[2]  # the material's key: not the check, not the direction
    assert keys[0] != warm_key(Task("other.py:A", {"spec": "ggx:a"}, "ggx:a", (0.0, 0.0), "weight", 10**6, 1, 0.01))
    todo = list(range(len(tasks)))  # longest first: the weights, then the chi2s
    # the worker about to take a task has set up beckmann: its weight comes first
    assert pick_warm(costs, keys, todo, warm={keys[2]}, claimed={keys[0], keys[2]}) == 2
    # none of its materials left among the longest tasks: a material no worker has, not another's
    assert pick_warm(costs, keys, [3, 4, 5, 6], warm={keys[0]}, claimed={keys[2], keys[0]}) == 1
    # the order by cost holds: a warm chi2 does not jump the weights
    assert pick_warm(costs, keys, [4, 5, 6, 7], warm={keys[0]}, claimed={keys[0], keys[4]}) == 0
    # every material taken: the first task, as without a choice; the scan is bounded
    assert pick_warm(costs, keys, todo, warm=set(), claimed=set(keys)) == 0
    assert pick_warm(costs, keys, todo, warm={keys[4]}, claimed=set(keys), scan=2) == 0
    assert pick_warm(costs, keys, todo, warm={keys[4]}, claimed=set(keys), scan=5) == 4


def test_a_pool_queues_one_task_more_than_its_workers_and_keeps_the_task_order():
    from bsdfcheck.executor import SerialExecutor, Task, WorkerPool, _window_for, run_tasks

    pool = WorkerPool(2)
    try:
        # one task waits for the first worker free; the next is chosen once it is taken
        assert _window_for(pool) == 3 and _window_for(SerialExecutor()) == 2 * usable_cpus()
        tasks = [Task("reference", {"model": "ggx", "alpha": a}, f"ggx:alpha={a}", (th, 0.0), "weight", 20_000, 1,
                      0.01) for a in (0.2, 0.5) for th in (0.0, 30.0, 60.0)]
        seen = []
        results = run_tasks(tasks, pool, on_result=seen.append)
        assert [r.material_spec for r in results] == [t.material_spec for t in tasks]  # in task order
        assert [r.wi["theta_deg"] for r in seen] == [t.wi[0] for t in tasks]
        assert all(r.status == "passed" for r in results), [r.reason for r in results]
    finally:
        pool.shutdown()


@pytest.mark.parametrize(("flags", "starts"), [
    ({"jobs": 1}, False), ({"jobs": None}, False), ({"jobs": 2}, usable_cpus() > 1),
    ({"jobs": 1, "task_timeout": 5.0}, True), ({"jobs": 2, "executor": "dask"}, False),
    ({"jobs": 2, "executor": "nonsense://x"}, False),
])
def test_the_cli_starts_the_fork_server_as_soon_as_it_knows_it_needs_workers(monkeypatch, flags, starts):
    import argparse

    from bsdfcheck import cli, executor

    calls = []
    monkeypatch.setattr(executor, "start_worker_server",
                        lambda method=None, checks=None: calls.append(method) or "forkserver")
    args = argparse.Namespace(**{"executor": "local", "task_timeout": None, **flags})
    cli.start_workers_early(args)
    assert bool(calls) == starts


def test_the_fork_servers_imports_follow_the_checks():
    """scipy.stats (and what it loads) is preloaded only for the checks that import it."""
    from bsdfcheck.checks import REGISTRY
    from bsdfcheck.executor import CHECK_PRELOAD, WORKER_PRELOAD, worker_preload

    assert set(CHECK_PRELOAD) <= set(REGISTRY)
    light = worker_preload({"chi2", "weight"})
    assert light == list(WORKER_PRELOAD) and "scipy.stats" not in light and "bsdfcheck.checks" in light
    assert "scipy.stats" in worker_preload({"chi2", "reciprocity"})
    assert worker_preload(None) == worker_preload(REGISTRY)
    assert worker_preload({"no-such-check"}) == list(WORKER_PRELOAD)


_IMPORTS_OF_CHECKS = """
import json, sys
from bsdfcheck.executor import Task, run_task
out = {}
for check in sys.argv[1:]:
    t = Task("reference", {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.2}, "ggx:alpha_u=0.3,alpha_v=0.2",
             (30.0, 20.0), check, 20_000, 1, 0.01)
    r = run_task(t, memo={})
    out[check] = [r.status.value, "scipy.stats" in sys.modules]
print(json.dumps(out))
"""


@pytest.mark.parametrize("checks", [("chi2", "weight", "stability", "diff"), ("reciprocity",), ("furnace",),
                                    ("pdf-integral",)])
def test_check_preload_names_the_checks_that_import_scipy_stats(checks):
    """The checks without a CHECK_PRELOAD entry run without scipy.stats; the ones with it import it (in a fresh
    process, one after the other), so the fork server's lighter imports cost those checks nothing."""
    import json
    import subprocess
    import sys

    from bsdfcheck.executor import CHECK_PRELOAD

    proc = subprocess.run([sys.executable, "-c", _IMPORTS_OF_CHECKS, *checks], capture_output=True, text=True,
                          timeout=300, check=True)
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    for check in checks:
        assert got[check][0] != "error", got
    assert got[checks[-1]][1] == ("scipy.stats" in CHECK_PRELOAD.get(checks[-1], ())), got
    assert not any(got[c][1] for c in checks[:-1]), got


def test_the_cli_preloads_the_checks_of_the_command(tmp_path):
    from bsdfcheck import cli

    plan = tmp_path / "p.toml"
    plan.write_text('adapter = "reference"\nmaterials = ["ggx:alpha=0.3"]\nwi = [[45, 30]]\n'
                    'checks = ["chi2", "reciprocity"]\nsamples = 10000\n')
    parser = cli.build_parser()
    assert cli.planned_checks(parser.parse_args(["run", str(plan), "--jobs", "2"])) == {"chi2", "reciprocity"}
    assert cli.planned_checks(parser.parse_args(["run", str(tmp_path / "missing.toml")])) is None
    args = parser.parse_args(["check", "--adapter", "reference", "--material", "ggx:alpha=0.3", "--checks",
                              "chi2,weight", "--jobs", "2"])
    assert cli.planned_checks(args) == {"chi2", "weight"}


def _memo_keys() -> list[str]:
    from bsdfcheck.executor import worker_memo

    return sorted(str(k[0]) for k in worker_memo())


def test_a_worker_keeps_its_memo_across_tasks_with_the_same_results():
    """A pool's worker keeps the seed-independent work of its tasks (chi2's cell integrals) for the
    next ones, as the in-process run does: the results equal those of separate in-process runs."""
    import dataclasses

    from bsdfcheck.executor import Task, _run_in_worker, run_task

    task = Task("reference", {"model": "ggx", "alpha": 0.3}, "ggx:alpha=0.3", (45.0, 30.0), "chi2", 20_000, 1, 0.01)
    again = dataclasses.replace(task, seed=2)
    pool = WorkerPool(1)
    try:
        assert pool.submit(_memo_keys).result(timeout=120) == []
        first = pool.submit(_run_in_worker, task, 0).result(timeout=120)
        keys = pool.submit(_memo_keys).result(timeout=120)
        second = pool.submit(_run_in_worker, again, 1).result(timeout=120)
    finally:
        pool.shutdown()
    assert keys, "the worker kept nothing of its chi2 task"
    for got, t in ((first, task), (second, again)):
        want = run_task(t)
        assert (got.status, got.p_value, got.statistic, got.dof) == (want.status, want.p_value, want.statistic,
                                                                     want.dof)
