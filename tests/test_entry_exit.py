"""How the console script ends the process (:func:`bsdfcheck.entry.exit_now`).

It skips the interpreter's finalization (module teardown, the last collections: ~0.1 s of a chi2
run) but keeps what a normal exit does that matters: the exit code, flushed output, the
:mod:`atexit` handlers; and it exits normally where the finalization has work to do (another
non-daemon thread, a database or Dask module loaded). Finalization is observed through an object's
``__del__``, which only the normal exit runs for a module global.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import atexit, sys, threading, time
from pathlib import Path
from bsdfcheck.entry import exit_now
out = Path(sys.argv[1])

class Finalized:
    def __del__(self):
        (out / "finalized").write_text("yes")

KEEP = Finalized()
atexit.register(lambda: (out / "atexit").write_text("yes"))
print("x" * 100000)  # buffered when stdout is a pipe: must still arrive whole
if "thread" in sys.argv:
    def late():
        time.sleep(0.3)
        (out / "thread").write_text("yes")
    threading.Thread(target=late).start()
if "sqlalchemy" in sys.argv:
    import sqlalchemy  # noqa: F401
exit_now(3)
"""


def _run(tmp_path: Path, *flags: str) -> tuple[subprocess.CompletedProcess, set[str]]:
    script = tmp_path / "exit_script.py"
    script.write_text(textwrap.dedent(SCRIPT))
    proc = subprocess.run([sys.executable, str(script), str(tmp_path), *flags], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    return proc, {p.name for p in tmp_path.iterdir() if p.suffix != ".py"}


def test_exit_now_keeps_the_code_the_output_and_the_exit_handlers_and_skips_finalization(tmp_path):
    proc, made = _run(tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == "x" * 100000 + "\n"
    assert made == {"atexit"}  # no finalization: the global's __del__ did not run


def test_exit_now_waits_for_a_running_thread_as_the_normal_exit_does(tmp_path):
    proc, made = _run(tmp_path, "thread")
    assert proc.returncode == 3, proc.stderr
    assert made == {"atexit", "thread", "finalized"}


def test_exit_now_finalizes_normally_with_a_database_module_loaded(tmp_path):
    proc, made = _run(tmp_path, "sqlalchemy")
    assert proc.returncode == 3, proc.stderr
    assert made == {"atexit", "finalized"}


def test_the_console_script_exit_codes_and_usage_errors(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
                         "--samples", "2e4", "--checks", "chi2", "--no-progress", "--json", str(tmp_path / "r.json")],
                        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "r.json").read_text().rstrip().endswith("}")
    assert "1/1 checks passed" in ok.stdout + ok.stderr
    bad = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--samples", "-5"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr, bad.stderr
    usage = subprocess.run([sys.executable, "-m", "bsdfcheck", "--help"], cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
    assert usage.returncode == 0 and "usage: bsdfcheck" in usage.stdout
