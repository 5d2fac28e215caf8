"""One-command demo of the CI gate and the regression dashboard: ``python -m bsdfcheck.demo``.

Records a handful of runs of a small plan into a SQLite database, as a CI job would on
successive commits of a renderer, and builds the dashboard:

1. commits 1-3: the renderer's adapter is correct;
2. commit 4: a planted regression, the sampler swaps ``alpha_u`` and ``alpha_v`` (the adapter
   file :data:`PLANTED`, written into the output folder like the correct one): the anisotropic
   materials fail, the gate (``--baseline-db``, ``--fail-on new``) reports them as new failures and
   exits 1;
3. commit 5: the fix; the gate reports them as fixed.

Each run is a separate ``bsdfcheck run`` process, so the adapter file can change between runs
while its spec, and so every check's key, stays the same. Small sample counts keep it fast.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

from .fileio import write_text_atomic

GOOD = "from bsdfcheck.adapters.reference import ReferenceAdapter as RendererBSDF  # noqa: F401  (a correct sampler)\n"
#: The renderer's adapter at commit 4: pdf and eval right, the sampler with the roughness axes swapped.
PLANTED = '''\
"""The demo renderer's adapter at commit 4: its sampler swaps the roughness axes (planted bug)."""

from bsdfcheck.adapters.reference import ReferenceAdapter, numpy_histogram
from bsdfcheck.reference_impl.bsdf import ConductorBSDF
from bsdfcheck.reference_impl.params import parse_material


class RendererBSDF(ReferenceAdapter):
    """Reference pdf and eval; sample and histogram with alpha_u <-> alpha_v (exponent_u <-> exponent_v)."""

    def __init__(self, material):
        super().__init__(material)
        wrong = dict(material)
        for a, b in (("alpha_u", "alpha_v"), ("exponent_u", "exponent_v")):
            if a in material or b in material:
                wrong[a], wrong[b] = material.get(b, material.get(a)), material.get(a, material.get(b))
        self.wrong = ConductorBSDF(parse_material(wrong), shadowing=self.bsdf.shadowing)

    def sample(self, wi, u):
        return self.wrong.sample(wi, u)

    def histogram(self, wi, n, seed, domain):
        return numpy_histogram(self.wrong, wi, n, seed, domain)
'''

PLAN = """\
name = "demo renderer"
adapter = "{adapter}"
samples = {samples}
alpha = 0.01
checks = ["chi2"]
materials = [
  "ggx:alpha_u=0.2,alpha_v=0.05",
  "beckmann:alpha_u=0.3,alpha_v=0.1,sampling=vndf",
  "ggx:alpha_u=0.3,alpha_v=0.3",
  "blinn:exponent_u=10,exponent_v=100",
]
wi = [[0, 0], [45, 30], [75, 120]]

[options]
grid = [40, 20]
"""

#: (commit message, planted?) of the demo's history
HISTORY = [
    ("initial GGX/Beckmann/Blinn conductors", False),
    ("faster VNDF sampling", False),
    ("refactor: shared microfacet frame", False),
    ("refactor: anisotropic roughness in tangent space (planted bug)", True),
    ("fix: alpha_u/alpha_v order in the sampler", False),
]


def fake_sha(i: int, message: str) -> str:
    """A stable 40-hex commit id for the demo history."""
    return hashlib.sha1(f"{i}:{message}".encode()).hexdigest()


def main(argv: list[str] | None = None) -> int:
    """Record the demo runs and build the dashboard; returns 0 when it all worked."""
    ap = argparse.ArgumentParser(prog="python -m bsdfcheck.demo", description=__doc__.split("\n")[0])
    ap.add_argument("-o", "--output", default="demo-dashboard", help="folder for everything (default demo-dashboard)")
    ap.add_argument("--samples", default="20000", help="samples per check (default 2e4: seconds per run)")
    ap.add_argument("--db", default=None, help="database URL (default OUTPUT/results.sqlite, recreated)")
    args = ap.parse_args(argv)
    out = Path(args.output).resolve()
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    if args.db is None:
        db_file = out / "results.sqlite"
        if db_file.exists():
            db_file.unlink()
        db_url = f"sqlite:///{db_file}"
    else:
        db_url = args.db
    adapter_py = out / "renderer_bsdf.py"
    write_text_atomic(adapter_py, GOOD)
    plan = out / "plan.toml"
    write_text_atomic(plan, PLAN.format(adapter=f"{adapter_py}:RendererBSDF", samples=int(float(args.samples))))
    env = dict(os.environ)
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("GITHUB_ACTIONS", None)
    t0 = time.perf_counter()
    codes = []
    for i, (message, planted) in enumerate(HISTORY, start=1):
        write_text_atomic(adapter_py, PLANTED if planted else GOOD)
        sha = fake_sha(i, message)
        cmd = [sys.executable, "-m", "bsdfcheck", "run", str(plan), "--seed", str(i), "--quiet", "--no-progress",
               "--db", db_url, "--commit", sha, "--branch", "main",
               "--json", str(out / "runs" / f"run-{i}.json"), "--junit", str(out / "runs" / f"junit-{i}.xml")]
        if i > 1:
            cmd += ["--baseline-db", db_url, "--baseline-branch", "main"]
        print(f"demo: commit {i} {sha[:8]} {message}", flush=True)
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        for line in proc.stdout.splitlines():
            if line.startswith(("bsdfcheck", "RETEST")):
                print(f"      {line}", flush=True)
        if proc.returncode not in (0, 1):
            print(proc.stderr, file=sys.stderr)
            return proc.returncode
        codes.append(proc.returncode)
        print(f"      exit code {proc.returncode}{' (the gate caught the regression)' if proc.returncode else ''}",
              flush=True)
    from bsdfcheck.reports.dashboard import build_dashboard

    page = build_dashboard(db_url, out / "site", title="bsdfcheck demo: a planted regression at commit 4")
    print(f"demo: {len(HISTORY)} runs recorded in {db_url} in {time.perf_counter() - t0:.1f}s; exit codes {codes}")
    print(f"demo: dashboard at {page}")
    expected = [1 if planted else 0 for _, planted in HISTORY]
    if codes != expected:
        print(f"demo: unexpected exit codes {codes} (expected {expected})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
