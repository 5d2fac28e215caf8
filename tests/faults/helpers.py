"""Shared helpers of the fault-injection tests: real ``bsdfcheck`` processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ISO = "ggx:alpha_u=0.3,alpha_v=0.3"
FAST = ("--samples", "2e4", "--grid", "20x10", "--no-progress")


def cli_env(**extra: str) -> dict[str, str]:
    """The environment of a CLI subprocess: this checkout on PYTHONPATH, no GitHub variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("GITHUB_")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def popen_cli(*args: str, env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """Start ``python -m bsdfcheck ARGS`` (stdout/stderr captured as text)."""
    return subprocess.Popen([sys.executable, "-m", "bsdfcheck", *args], cwd=ROOT, env=env or cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def run_cli(*args: str, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m bsdfcheck ARGS`` to completion."""
    return subprocess.run([sys.executable, "-m", "bsdfcheck", *args], cwd=ROOT, env=env or cli_env(),
                          capture_output=True, text=True, timeout=timeout)


def load_complete_results(path: Path) -> dict:
    """The results JSON at ``path``; fails the test unless it is a complete bsdfcheck results file."""
    data = path.read_bytes()
    assert data, f"{path} is empty (0 bytes)"
    doc = json.loads(data)  # raises on a partial file
    assert isinstance(doc, dict) and isinstance(doc.get("results"), list) and "passed" in doc, \
        f"{path} is JSON but not a complete results file"
    assert doc["summary"]["total"] == len(doc["results"])
    return doc
