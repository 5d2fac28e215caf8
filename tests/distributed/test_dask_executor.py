"""``--executor dask``: a scheduler and two workers as real processes on 127.0.0.1, a LocalCluster,
a worker killed mid-run, chunked chi2 streams, and the flag's bad values (docs/distributed.md).

Every comparison is against the serial run of the same plan and seed: statuses, statistics,
p-values, dof and the histograms themselves must be equal, not close.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from .cluster import ROOT, _env, dask_cluster, run_cli, statistics  # noqa: E402

PLAN = """name = "distributed"
adapter = "reference"
samples = {samples}
seed = 7
alpha = 0.01
checks = {checks}
materials = ["ggx:alpha_u=0.3,alpha_v=0.3", "beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf"]
wi = {wi}
"""


def write_plan(tmp: Path, samples: int = 100_000, checks: str = '["chi2", "pdf-integral"]',
               wi: str = "[[0, 0], [45, 30]]", name: str = "plan.toml") -> Path:
    p = tmp / name
    p.write_text(PLAN.format(samples=samples, checks=checks, wi=wi))
    return p


def serial(plan: Path, tmp: Path, *extra: str) -> tuple[int, list[tuple]]:
    out = tmp / "serial.json"
    r = run_cli("run", str(plan), "--quiet", "--json", str(out), *extra)
    assert r.returncode in (0, 1), r.stderr
    return r.returncode, statistics(out)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with dask_cluster(tmp_path_factory.mktemp("dask")) as c:
        yield c


def test_plan_on_a_running_scheduler_equals_the_serial_run(cluster, tmp_path):
    plan = write_plan(tmp_path)
    code, expected = serial(plan, tmp_path)
    out = tmp_path / "dask.json"
    r = run_cli("run", str(plan), "--quiet", "--json", str(out), "--executor", cluster.url)
    assert r.returncode == code, r.stderr
    got = statistics(out)
    assert len(got) == 8
    assert got == expected
    with cluster.client() as c:  # the tasks ran on the cluster's workers (Dask keeps a log of each task)
        counts = c.run(lambda dask_worker: len(dask_worker.state.log))
    assert len(counts) == 2 and sum(counts.values()) > 0


def test_chunked_chi2_is_the_sum_of_its_chunks_and_the_same_on_every_executor(cluster, tmp_path):
    from bsdfcheck.checks import CheckContext
    from bsdfcheck.checks.chi2 import chunk_seed, chunk_sizes, histogram_chunk, sample_histogram, select_domain
    from bsdfcheck.executor import cached_adapter
    from bsdfcheck.plans import load_plan
    from bsdfcheck.results import IncidentDirection

    plan_path = write_plan(tmp_path, samples=230_000, checks='["chi2"]', wi="[[45, 30]]")
    chunk = "50000"
    runs = {}
    for name, extra in (("serial", ()), ("jobs2", ("--jobs", "2")), ("dask", ("--executor", cluster.url))):
        out = tmp_path / f"{name}.json"
        r = run_cli("run", str(plan_path), "--quiet", "--json", str(out), "--chunk-samples", chunk, *extra)
        assert r.returncode in (0, 1), r.stderr
        runs[name] = statistics(out)
    assert runs["serial"] == runs["jobs2"] == runs["dask"]
    assert [row[10] for row in runs["serial"]] == [5, 5]  # 4 x 50000 + 30000

    # The run's histogram is the sum of the chunks drawn one by one with their own seeds.
    data = json.loads((tmp_path / "serial.json").read_text())["results"]
    for task, res in zip(load_plan(plan_path).tasks(), data, strict=True):
        opts = {**task.options, "chunk_samples": 50_000}
        ctx = CheckContext(cached_adapter(task.adapter_spec, task.material), task.adapter_spec, task.material,
                           task.material_spec, IncidentDirection(*task.wi), task.samples, task.seed, task.alpha, opts)
        domain = select_domain(ctx)
        sizes = chunk_sizes(task.samples, 50_000)
        assert sizes == [50_000] * 4 + [30_000]
        total = np.zeros(domain.n_cells + 1, dtype=np.int64)
        for i, m in enumerate(sizes):
            c, _ = histogram_chunk(ctx, domain, i)
            one = dataclasses.replace(ctx, samples=m, seed=chunk_seed(task.seed, i), options=task.options)
            assert np.array_equal(c, sample_histogram(one, domain)[0])  # a chunk is histogram(wi, n_i, seed_i)
            total += c
        assert total.sum() == task.samples
        assert res["data"]["observed"] == total[:-1].tolist()
        assert res["data"]["absorbed_observed"] == int(total[-1])
        # ... and not the unchunked stream: the chunks have their own seeds.
        whole, _ = sample_histogram(dataclasses.replace(ctx, options=task.options), domain)
        assert not np.array_equal(whole, total)


def test_chunk_seeds_are_distinct_and_do_not_depend_on_the_chunk_count():
    from bsdfcheck.checks.chi2 import chunk_seed

    seeds = [chunk_seed(12345, i) for i in range(1000)]
    assert len(set(seeds)) == 1000
    spawned = np.random.SeedSequence(12345).spawn(3)
    assert [chunk_seed(12345, i) for i in range(3)] == [int(s.generate_state(1, dtype=np.uint32)[0]) for s in spawned]


def test_without_chunking_or_with_one_chunk_the_results_are_the_unchunked_ones(tmp_path):
    plan = write_plan(tmp_path, samples=60_000, checks='["chi2"]', wi="[[45, 30]]")
    _, default = serial(plan, tmp_path)
    _, one_chunk = serial(plan, tmp_path, "--chunk-samples", "60000")
    assert default == one_chunk
    assert [row[10] for row in default] == [None, None]


def test_calibrate_on_the_cluster_equals_the_serial_calibration(cluster, tmp_path):
    base = ["calibrate", "--material", "ggx:alpha=0.4", "--seeds", "6", "--samples", "50000"]
    local, remote = tmp_path / "local.json", tmp_path / "dask.json"
    r1 = run_cli(*base, "--json", str(local))
    r2 = run_cli(*base, "--json", str(remote), "--executor", cluster.url)
    assert r1.returncode == r2.returncode, (r1.stderr, r2.stderr)
    a, b = json.loads(local.read_text()), json.loads(remote.read_text())
    assert [s["p_values"] for s in a["calibration"]] == [s["p_values"] for s in b["calibration"]]
    assert len(a["calibration"][0]["p_values"]) == 6


def test_a_worker_killed_mid_run_loses_nothing(tmp_path):
    plan = write_plan(tmp_path, samples=400_000, checks='["chi2"]', wi="[[0, 0], [30, 10], [45, 30], [60, 200]]")
    code, expected = serial(plan, tmp_path, "--chunk-samples", "100000")
    with dask_cluster(tmp_path, n_workers=2) as c, c.client() as client:
        out = tmp_path / "dask.json"
        proc = subprocess.Popen([sys.executable, "-m", "bsdfcheck", "run", str(plan), "--quiet", "--json", str(out),
                                 "--executor", c.url, "--chunk-samples", "100000"], cwd=ROOT, env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        address_of = {pid: addr for addr, pid in client.run(os.getpid).items()}
        victim = c.workers[0]
        deadline = time.monotonic() + 240
        killed_while = None
        while time.monotonic() < deadline and proc.poll() is None:
            busy = client.processing().get(address_of[victim.pid], ())
            if any(str(k).startswith("bsdfcheck-") for k in busy):
                victim.send_signal(signal.SIGKILL)
                killed_while = list(busy)
                break
            time.sleep(0.05)
        assert killed_while, "the victim worker never ran a task"
        assert proc.poll() is None, "the run finished before the worker was killed"
        stdout, stderr = proc.communicate(timeout=300)
        assert victim.wait(10) == -signal.SIGKILL
        assert proc.returncode == code, stderr
        assert len(client.scheduler_info()["workers"]) == 1  # the other worker finished the run
    got = statistics(out)
    assert len(got) == 8 and [row[10] for row in got] == [4] * 8
    assert got == expected


def test_local_cluster_equals_the_serial_run(tmp_path):
    plan = write_plan(tmp_path, samples=50_000, checks='["chi2"]', wi="[[45, 30]]")
    code, expected = serial(plan, tmp_path)
    out = tmp_path / "dask.json"
    r = run_cli("run", str(plan), "--quiet", "--json", str(out), "--executor", "dask", "--jobs", "2")
    assert r.returncode == code, r.stderr
    assert statistics(out) == expected


@pytest.mark.parametrize("value", ["dusk", "dask:", "dask://", "dask://localhost", "dask://host:99999",
                                   "tcp://127.0.0.1:8786", "local2"])
def test_bad_executor_values_exit_2_naming_the_forms(value, tmp_path):
    r = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1000", "--executor", value)
    assert r.returncode == 2
    assert "--executor" in r.stderr and "local | dask | dask://HOST:PORT" in r.stderr, r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_exits_2_within_seconds():
    port = _free_port()
    t0 = time.monotonic()
    r = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "10000", "--executor",
                f"dask://127.0.0.1:{port}", timeout=120)
    elapsed = time.monotonic() - t0
    assert r.returncode == 2, r.stderr
    assert f"dask://127.0.0.1:{port}" in r.stderr and "running Dask scheduler" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert elapsed < 60


def test_task_timeout_and_bad_chunk_sizes_are_bad_input():
    r = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1000", "--executor", "dask",
                "--task-timeout", "5")
    assert r.returncode == 2 and "--task-timeout" in r.stderr and "--executor local" in r.stderr, r.stderr
    for bad in ("10", "abc", "0"):
        r = run_cli("check", "--material", "ggx:alpha=0.3", "--samples", "1000", "--chunk-samples", bad)
        assert r.returncode == 2 and "--chunk-samples" in r.stderr, r.stderr


def test_a_stop_event_stops_a_run_on_the_cluster_and_cancels_the_outstanding_tasks(cluster):
    """``run_plan(stop=...)`` (the service's job cancel and shutdown) on a Dask executor."""
    import threading

    from bsdfcheck.dask_executor import make_dask_executor, parse_executor
    from bsdfcheck.plans import plan_from_dict
    from bsdfcheck.runner import RunInterrupted, run_plan

    n = 40
    plan = plan_from_dict({"name": "stop-me", "adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3"],
                           "wi": [[i * 2, 7 * i] for i in range(n)], "checks": ["pdf-integral"], "samples": 2000,
                           "seed": 4})
    stop, seen, set_at = threading.Event(), [], []

    def on_result(r):
        seen.append(r)
        if len(seen) == 2:
            set_at.append(time.monotonic())
            stop.set()

    ex = make_dask_executor(parse_executor(cluster.url))
    try:
        with pytest.raises(RunInterrupted) as info:
            run_plan(plan, executor=ex, on_result=on_result, stop=stop)
        latency = time.monotonic() - set_at[0]
    finally:
        ex.shutdown()
    partial = info.value.partial
    assert partial.interrupted and 2 <= len(partial.results) == len(seen) < n, len(partial.results)
    assert latency < 5.0, latency
