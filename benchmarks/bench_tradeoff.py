"""The speed-for-accuracy trade: for N from 1e5 to 1e9, wall time, detectable effect and which
planted bugs are caught, for the reference sampler (docs/checks.md, "The trade").

Usage::

    PYTHONPATH=. python benchmarks/bench_tradeoff.py                 # N = 1e5 .. 1e8
    PYTHONPATH=. python benchmarks/bench_tradeoff.py --max-n 1e9     # add 1e9 (long)
    PYTHONPATH=. python benchmarks/bench_tradeoff.py --bugs-max-n 1e6 --json out/tradeoff.json

For each N it runs chi2 and pdf-integral on the reference GGX 0.2/0.05 at wi = (45, 30) (wall
time and the detectable figures they report), then every planted bug of tests/planted_bugs.py
with the check(s) meant for it, plus graded variants (lobe rotations of 0.3, 1, 3 degrees and
pdf scale errors of 0.03 %, 0.1 %, 0.3 %), up to ``--bugs-max-n`` (the planted adapters sample
with numpy, about 1-2e6 samples/s here).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bsdfcheck.adapters.loader import load_adapter  # noqa: E402
from bsdfcheck.adapters.protocol import CheckedAdapter  # noqa: E402
from bsdfcheck.checks import REGISTRY, CheckContext  # noqa: E402
from bsdfcheck.materials import parse_material_string  # noqa: E402
from bsdfcheck.results import IncidentDirection  # noqa: E402
from tests import planted_bugs  # noqa: E402

MATERIAL = "ggx:alpha_u=0.2,alpha_v=0.05"
WI = (45.0, 30.0)
ALPHA = 0.01


def graded_bugs() -> list[tuple[str, type, tuple[str, ...], str, tuple[float, float]]]:
    """(label, class, checks, material, wi) of the catalogue plus graded variants."""
    out = []
    for name, bug in planted_bugs.CATALOGUE.items():
        out.append((name, getattr(planted_bugs, name), bug.caught_by, bug.material, bug.wi))
    for deg in (0.3, 1.0, 3.0):
        angle = math.radians(deg)
        cls = type(f"LobeRotation{deg:g}deg", (planted_bugs.SubtleLobeRotation,), {"ANGLE": angle})
        out.append((cls.__name__, cls, ("chi2",), MATERIAL, WI))
    for pct in (0.03, 0.1, 0.3):
        cls = type(f"PdfTooLarge{pct:g}pct", (planted_bugs.PdfTooLarge,), {"SCALE": 1 + pct / 100})
        out.append((cls.__name__, cls, ("pdf-integral",), MATERIAL, WI))
    return out


def run_check(adapter, spec: str, material: str, wi, check: str, n: int, seed: int = 11):
    ctx = CheckContext(adapter=adapter, adapter_spec=spec, material=parse_material_string(material),
                       material_spec=material, wi=IncidentDirection(*wi), samples=n, seed=seed, alpha=ALPHA,
                       options={"weak_furnace": False, "keep_histograms": False})
    t0 = time.perf_counter()
    r = REGISTRY[check].fn(ctx)
    return r, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-n", type=float, default=1e8, help="largest N (default 1e8; 1e9 takes long)")
    ap.add_argument("--bugs-max-n", type=float, default=1e7, help="largest N for the planted bugs (default 1e7)")
    ap.add_argument("--json", help="write the table as JSON")
    args = ap.parse_args(argv)
    ns = [n for n in (10**5, 10**6, 10**7, 10**8, 10**9) if n <= args.max_n]
    ref = load_adapter("reference", parse_material_string(MATERIAL))
    bugs = graded_bugs()
    rows = []
    print(f"reference {MATERIAL} wi={WI}, alpha={ALPHA}; fast path: {getattr(ref.inner, 'fast_path', '-')}")
    print(f"{'N':>7} {'chi2 s':>8} {'pdf-int s':>9} {'chi2 mde w':>10} {'mass err':>9}  caught / tried  (missed)")
    for n in ns:
        c, tc = run_check(ref, "reference", MATERIAL, WI, "chi2", n)
        p, tp = run_check(ref, "reference", MATERIAL, WI, "pdf-integral", n)
        row = {"N": n, "chi2_s": tc, "pdf_integral_s": tp, "chi2_passed": c.passed, "pdf_integral_passed": p.passed,
               "chi2_mde_w": c.min_detectable_effect,
               "smallest_relative_mass_error": p.detectable["smallest_relative_mass_error"],
               "caught": [], "missed": []}
        if n <= args.bugs_max_n:
            for label, cls, checks, material, wi in bugs:
                adapter = CheckedAdapter(cls(parse_material_string(material)), label)
                caught = False
                for check in checks:
                    m = n if check in ("chi2", "pdf-integral", "furnace") else min(n, 10**6)
                    r, _ = run_check(adapter, label, material, wi, check, m)
                    caught |= not r.passed
                (row["caught"] if caught else row["missed"]).append(label)
        rows.append(row)
        tried = len(row["caught"]) + len(row["missed"])
        print(f"{n:7.0e} {tc:8.2f} {tp:9.2f} {row['chi2_mde_w']:10.4f} {row['smallest_relative_mass_error']:9.2e}  "
              f"{len(row['caught'])}/{tried}  ({', '.join(row['missed']) or '-'})"
              f"{'' if c.passed and p.passed else '  REFERENCE FAILED'}", flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
