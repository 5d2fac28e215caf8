"""A bounded load test of ``bsdfcheck serve`` on 127.0.0.1 (run by hand; prints figures).

    PYTHONPATH=. python benchmarks/bench_service.py [--clients 8] [--runs 500] [--resend 0.1] [--db URL]

Starts a real server (uvicorn) on a fresh SQLite file (default) or the given database, creates a
write token, and lets ``--clients`` threads upload ``--runs`` runs between them with the
``--upload`` client (:func:`bsdfcheck.service.client.upload`, multipart, a client-chosen run id
each); a share ``--resend`` of the uploads is sent a second time, as a retried CI job would. Then
the server is asked for its runs: every run id must be there exactly once (0 lost, 0 duplicated).
Prints the throughput and the p50/p99 latency of the uploads; exits 1 when a run is lost or
duplicated or an upload failed.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bsdfcheck import db
from bsdfcheck.service import client
from bsdfcheck.service.auth import create_token
from tests.service.conftest import small_run_dict
from tests.service.server import Server


def bench(clients: int, runs: int, resend: float, db_url: str | None, seed: int = 1) -> dict:
    """Run the load test; returns the figures (``lost``, ``duplicated``, ``failed``, ``throughput``, ...)."""
    work = Path(tempfile.mkdtemp(prefix="bsdfcheck-bench-service-"))
    url = db_url or f"sqlite:///{work / 'results.sqlite'}"
    server = Server(url, work / "serve")
    try:
        token = create_token(url, "bench", "write")[0]
        body = json.dumps(small_run_dict(), indent=1, allow_nan=False).encode()
        rng = random.Random(seed)
        ids = [f"bench-{seed}-{i}" for i in range(runs)]
        jobs = [(i, False) for i in range(runs)] + [(i, True) for i in range(runs) if rng.random() < resend]
        rng.shuffle(jobs)
        lock = threading.Lock()
        latencies: list[float] = []
        failed: list[str] = []
        answers: dict[str, set[int]] = {}

        def worker(k: int) -> None:
            for i, _again in jobs[k::clients]:
                t0 = time.perf_counter()
                try:
                    out = client.upload(body, server.url, {"run_id": ids[i], "branch": "bench"}, token=token)
                except client.UploadError as exc:
                    with lock:
                        failed.append(str(exc))
                    continue
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    answers.setdefault(ids[i], set()).add(int(out["id"]))

        threads = [threading.Thread(target=worker, args=(k,)) for k in range(clients)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        import httpx

        listed: list[str] = []
        offset = 0
        while True:
            page = httpx.get(f"{server.url}/api/v1/runs", params={"limit": 1000, "offset": offset},
                             headers={"Authorization": f"Bearer {token}"}, timeout=60).json()
            listed += [r["run_id"] for r in page["runs"]]
            offset += len(page["runs"])
            if not page["runs"] or offset >= page["total"]:
                break
        lat = np.asarray(latencies) * 1000.0
        return {
            "clients": clients, "runs": runs, "uploads": len(jobs), "failed": len(failed),
            "lost": len(set(ids) - set(listed)), "duplicated": len(listed) - len(set(listed)),
            "inconsistent": sum(1 for v in answers.values() if len(v) != 1),
            "wall_s": wall, "throughput": len(latencies) / wall if wall > 0 else 0.0,
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
            "database": db.safe_url(url), "first_failure": failed[0] if failed else None,
        }
    finally:
        server.stop()
        db.dispose_engines()


def main(argv: list[str] | None = None) -> int:
    """Print the figures; exit 1 when a run was lost or duplicated or an upload failed."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--resend", type=float, default=0.1, help="share of uploads sent twice (default 0.1)")
    ap.add_argument("--db", default=None, metavar="URL", help="database (default: a temporary SQLite file)")
    a = ap.parse_args(argv)
    r = bench(a.clients, a.runs, a.resend, a.db)
    print(f"bench_service: {r['database']}: {r['clients']} clients, {r['runs']} runs, {r['uploads']} uploads "
          f"(with re-sends) in {r['wall_s']:.1f} s")
    print(f"  lost {r['lost']}, duplicated {r['duplicated']}, failed {r['failed']}, "
          f"inconsistent {r['inconsistent']}")
    print(f"  throughput {r['throughput']:.1f} uploads/s; latency p50 {r['p50_ms']:.0f} ms, p99 {r['p99_ms']:.0f} ms")
    if r["first_failure"]:
        print(f"  first failure: {r['first_failure']}")
    ok = r["lost"] == 0 and r["duplicated"] == 0 and r["failed"] == 0 and r["inconsistent"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
