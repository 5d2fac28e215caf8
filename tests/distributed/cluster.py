"""A Dask scheduler and workers started as real processes on 127.0.0.1 (tests/distributed)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


@dataclass
class Cluster:
    """A scheduler (``address``) and its worker processes (``workers``, one Dask worker each)."""

    address: str
    scheduler_file: Path
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen] = field(default_factory=list)

    @property
    def url(self) -> str:
        """The address as ``--executor`` takes it: ``dask://HOST:PORT``."""
        return "dask://" + self.address.removeprefix("tcp://")

    def client(self):
        """A ``distributed.Client`` on the scheduler (the caller closes it)."""
        from distributed import Client

        return Client(self.address, timeout="10s")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(OSError):
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@contextlib.contextmanager
def dask_cluster(tmp: Path, n_workers: int = 2, timeout: float = 120.0) -> Iterator[Cluster]:
    """``dask scheduler --port 0`` and ``n_workers`` x ``dask worker --nworkers 1 --nthreads 1 --no-nanny``
    (no nanny: a killed worker stays dead), all on 127.0.0.1; stopped on exit."""
    sfile = tmp / "scheduler.json"
    log = open(tmp / "scheduler.log", "wb")  # noqa: SIM115 - closed below
    sched = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(sfile)], cwd=ROOT, env=_env(),
                             stdout=log, stderr=subprocess.STDOUT)
    cluster = None
    try:
        deadline = time.monotonic() + timeout
        while not (sfile.exists() and sfile.stat().st_size > 0):
            if sched.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("dask scheduler did not start: " + (tmp / "scheduler.log").read_text())
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sfile.read_text())["address"]
        cluster = Cluster(address, sfile, sched)
        for i in range(n_workers):
            wlog = open(tmp / f"worker{i}.log", "wb")  # noqa: SIM115 - the process owns it
            cluster.workers.append(subprocess.Popen(
                [sys.executable, "-m", "dask", "worker", "--scheduler-file", str(sfile), "--nworkers", "1",
                 "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}"],
                cwd=ROOT, env=_env(), stdout=wlog, stderr=subprocess.STDOUT))
        with cluster.client() as c:
            c.wait_for_workers(n_workers, timeout=timeout)
        yield cluster
    finally:
        for w in cluster.workers if cluster is not None else []:
            _stop(w)
        _stop(sched)
        log.close()


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """``python -m bsdfcheck ARGS`` in the repository root."""
    return subprocess.run([sys.executable, "-m", "bsdfcheck", *args], cwd=ROOT, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


def statistics(path: Path) -> list[tuple]:
    """What must not depend on the executor: per result, in order, its identity, status and figures."""
    data = json.loads(Path(path).read_text())
    out = []
    for r in data["results"]:
        d = r.get("details", {})
        out.append((r["check"], r["material_spec"], r["wi"]["theta_deg"], r["wi"]["phi_deg"], r["seed"], r["samples"],
                    r["status"], r["statistic"], r["p_value"], r["dof"], d.get("chunks"),
                    json.dumps(r.get("data", {}).get("observed")), r.get("data", {}).get("absorbed_observed")))
    return out
