"""The verdict table per Mitsuba 3 plugin: runs ``plans/mitsuba_plugins.toml`` and prints markdown.

Usage (from the repository root)::

    .venv/bin/python benchmarks/mitsuba_plugins_table.py [--samples N] [--checks a,b] [--json out.json]

One row per material and incident direction: the plugin, the material string, wi, the checks
run, each check's verdict (pass / FAIL / n/a / error / inconclusive) and the wall time of its
tasks (the sum of their ``runtime_s``). The run's exit code is printed below the table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "plans" / "mitsuba_plugins.toml"
#: Short verdicts, worst first.
ORDER = {"failed": "FAIL", "error": "error", "inconclusive": "inconclusive", "not_applicable": "n/a", "passed": "pass"}


def plugin_of(spec: str, material: dict) -> str:
    """The plugin a material names: ``mitsuba:PLUGIN,...`` or the root ``type`` of an ``@file.xml``."""
    if "plugin" in material:
        return str(material["plugin"])
    if "xml" in material:
        import xml.etree.ElementTree as ET

        try:
            root = ET.fromstring(material["xml"])
            inner = [c.get("type") for c in root if c.tag == "bsdf"]
            return str(root.get("type")) + (f" ({', '.join(map(str, inner))})" if inner else "")
        except ET.ParseError:
            return "?"
    return str(material.get("model", "?"))


def table(data: dict) -> str:
    """The markdown table of a results JSON."""
    rows: dict[str, dict] = {}
    for r in data["results"]:
        spec = (r.get("material_spec") or json.dumps(r["material"])).replace(f"@{ROOT}/plans/", "@")
        wi = f"({r['wi']['theta_deg']:g}, {r['wi']['phi_deg']:g})"
        row = rows.setdefault(f"{spec}|{wi}", {"plugin": plugin_of(spec, r["material"]), "spec": spec, "wi": wi,
                                                "checks": {}, "time": 0.0})
        status = r.get("status") or ("passed" if r["passed"] else "failed")
        prev = row["checks"].get(r["check"])
        if prev is None or list(ORDER).index(status) < list(ORDER).index(prev):
            row["checks"][r["check"]] = status
        row["time"] += float(r.get("runtime_s") or 0.0)
    lines = ["| plugin | material | wi | checks run | verdicts | wall time (s) |", "|---|---|---|---|---|---|"]
    for row in rows.values():
        verdicts = ", ".join(f"{c}: {ORDER.get(s, s)}" for c, s in row["checks"].items())
        lines.append(f"| {row['plugin']} | `{row['spec']}` | {row['wi']} | {len(row['checks'])} | {verdicts} "
                     f"| {row['time']:.2f} |")
    return "\n".join(lines)


def plan_with_checks(checks: str, folder: Path) -> Path:
    """A copy of the plan with other checks (``@file.xml`` paths made absolute), written to ``folder``."""
    import tomllib

    def absolute(materials: list[str]) -> list[str]:
        return [f"@{(PLAN.parent / m[1:]).resolve()}" if m.startswith("@") else m for m in materials]

    def lines(table: dict) -> str:  # strings, numbers and lists of them: their JSON is TOML
        return "".join(f"{k} = {json.dumps(v)}\n" for k, v in table.items())

    d = tomllib.loads(PLAN.read_text())
    d["checks"] = [c.strip() for c in checks.split(",") if c.strip()]
    d["materials"] = absolute(d["materials"])
    cases = d.pop("cases", [])
    text = lines(d) + "".join("[[cases]]\n" + lines({**c, "materials": absolute(c["materials"])}) for c in cases)
    path = folder / "mitsuba_plugins.toml"
    path.write_text(text)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", default=None, help="override the plan's samples per task")
    ap.add_argument("--checks", default=None, help="comma-separated checks instead of the plan's")
    ap.add_argument("--json", default=None, help="keep the results JSON here")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bsdfcheck-mitsuba-"))
    out = Path(args.json) if args.json else tmp / "plugins.json"
    plan = plan_with_checks(args.checks, tmp) if args.checks else PLAN
    cmd = [sys.executable, "-m", "bsdfcheck", "run", str(plan), "--json", str(out), "--quiet"]
    if args.samples:
        cmd += ["--samples", args.samples]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if not out.exists():
        print(proc.stdout + proc.stderr, file=sys.stderr)
        return proc.returncode or 3
    data = json.loads(out.read_text())
    print(table(data))
    print(f"\nbsdfcheck run exit code {proc.returncode}; total wall time {data.get('runtime_s', 0.0):.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
