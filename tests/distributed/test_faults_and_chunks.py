"""A task that keeps killing its Dask worker (``KilledWorker``), and chunking on the ``sample()`` path
and for fixed-sample adapters (docs/distributed.md)."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from .cluster import ROOT, _env  # noqa: E402

FAULTY = f"{ROOT / 'tests' / 'faults' / 'fault_adapter.py'}:Faulty"


def test_a_task_that_keeps_killing_workers_is_an_error_and_the_rest_is_kept(tmp_path):
    import subprocess
    import sys

    env = {**_env(), "FAULT": "sample-oexit", "FAULT_ALPHA": "0.3",
           "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}  # KilledWorker at the first death
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--adapter", FAULTY, "--material",
                           "ggx:alpha=0.3", "--material", "ggx:alpha=0.5", "--samples", "1e4", "--checks", "chi2",
                           "--json", str(out), "--executor", "dask", "--jobs", "1"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    by = {r["material_spec"]: r for r in json.loads(out.read_text())["results"]}
    assert by["ggx:alpha=0.5"]["status"] == "passed"
    bad = by["ggx:alpha=0.3"]
    assert bad["status"] == "error" and "Dask workers died" in bad["reason"], bad["reason"]
    assert "the other results are kept" in bad["reason"]


def _ctx(spec: str, material: dict, samples: int, options: dict):
    from bsdfcheck.checks import CheckContext
    from bsdfcheck.executor import cached_adapter
    from bsdfcheck.results import IncidentDirection

    return CheckContext(cached_adapter(spec, material), spec, material, "", IncidentDirection(45.0, 30.0), samples,
                        1234, 0.01, options)


def test_chunks_on_the_sample_path_add_up_and_the_issues_too():
    from bsdfcheck.checks.chi2 import chunk_seed, run_chi2, sample_counts, sample_histogram, select_domain

    opts = {"no_fast_path": True, "chunk_samples": 4000}
    ctx = _ctx("reference", {"model": "ggx", "alpha": 0.4, "backend": "numpy"}, 10_000, opts)
    domain = select_domain(ctx)
    counts, issues = sample_counts(ctx, domain)
    parts = [sample_histogram(dataclasses.replace(ctx, samples=m, seed=chunk_seed(1234, i),
                                                  options={"no_fast_path": True}), domain)[0]
             for i, m in enumerate((4000, 4000, 2000))]
    assert np.array_equal(counts, sum(parts)) and counts.sum() == 10_000 and issues == {}
    r = run_chi2(ctx)
    assert r.details["chunks"] == 3 and r.details["chunk_samples"] == 4000
    assert r.data["observed"] == counts[:-1].tolist()


def test_an_adapter_with_fixed_samples_is_never_chunked(tmp_path):
    from bsdfcheck.adapters.sample_file import dump_samples
    from bsdfcheck.checks.chi2 import chunk_samples, sample_counts, sample_histogram, select_domain
    from bsdfcheck.executor import cached_adapter

    path = tmp_path / "s.npz"
    ref = cached_adapter("reference", {"model": "ggx", "alpha": 0.4, "backend": "numpy"})
    wi = np.array([np.sin(np.radians(45)) * np.cos(np.radians(30)), np.sin(np.radians(45)) * np.sin(np.radians(30)),
                   np.cos(np.radians(45))])
    dump_samples(path, ref.inner, [wi], 5000, seed=3)
    spec = f"file:{path}"
    ctx = _ctx(spec, {"model": "ggx", "alpha": 0.4}, 5000, {"chunk_samples": 1000})
    assert chunk_samples(ctx) is None
    domain = select_domain(ctx)
    assert np.array_equal(sample_counts(ctx, domain)[0], sample_histogram(ctx, domain)[0])
    assert os.path.exists(path) and Path(path).stat().st_size > 0
