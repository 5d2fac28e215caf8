"""SIGKILL of a real ``bsdfcheck check --json out.json`` process: out.json is never empty or partial.

out.json first holds a valid result. Each try starts a new run (another seed, so the new file
differs) and kills it with SIGKILL, either at a random time around the end of the run, or as soon
as anything in out.json's folder changes (a file appears, grows or is renamed): the moment a
writer is in the middle of its write. After every kill out.json must be byte-identical to the
previous file or a new complete results file. The JSON is ~1 MB (a 200x100 chi2 grid) so that
the write takes long enough to be hit.
"""

from __future__ import annotations

import os
import random
import re
import signal
import time
from pathlib import Path

from tests.faults.helpers import ISO, load_complete_results, popen_cli

ARGS = ("check", "--material", ISO, "--wi-theta", "0,45", "--samples", "2e4", "--grid", "200x100",
        "--no-progress", "--quiet")
TRIES = 20


def _snapshot(folder: Path) -> dict[str, tuple[int, int, int]]:
    out = {}
    for e in os.scandir(folder):
        try:
            st = e.stat()
        except FileNotFoundError:
            continue
        out[e.name] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


def _kill_on_change(proc, folder: Path, deadline: float) -> bool:
    """Busy-poll ``folder``; SIGKILL ``proc`` at the first change. True when it was killed running."""
    before = _snapshot(folder)
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if _snapshot(folder) != before:
            proc.send_signal(signal.SIGKILL)
            return True
    proc.send_signal(signal.SIGKILL)
    return True


def test_sigkill_never_leaves_a_partial_results_file(tmp_path):
    out = tmp_path / "out.json"
    t0 = time.monotonic()
    first = popen_cli(*ARGS, "--seed", "1", "--json", str(out))
    _, err = first.communicate(timeout=300)
    full = time.monotonic() - t0
    assert first.returncode == 0, err
    previous = out.read_bytes()
    load_complete_results(out)
    assert len(previous) > 500_000

    rng = random.Random(20260101)
    outcomes = {"previous": 0, "new": 0}
    killed_mid_write = 0
    for i in range(TRIES):
        proc = popen_cli(*ARGS, "--seed", str(100 + i), "--json", str(out))
        if i % 2 == 0:  # as soon as the folder changes: inside the write
            killed_mid_write += _kill_on_change(proc, tmp_path, time.monotonic() + 3 * full + 60)
        else:  # a random moment of the run's last part (start-up alone takes most of it)
            time.sleep(rng.uniform(0.5, 1.2) * full)
            proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=300)
        now = out.read_bytes()
        load_complete_results(out)  # never 0 bytes, never partial: the assertion of this test
        if now == previous:
            outcomes["previous"] += 1
        else:
            outcomes["new"] += 1
            previous = now
    print(f"after {TRIES} SIGKILLs: {outcomes}; {killed_mid_write} killed on a folder change")
    assert killed_mid_write >= TRIES // 4  # the watcher did catch processes in the middle of writing
    # A kill between creating and renaming the temporary file may leave it; nothing else appears.
    leftovers = {p.name for p in tmp_path.iterdir()} - {"out.json"}
    assert all(re.fullmatch(r"\.out\.json\.[0-9a-f]{8}\.tmp", n) for n in leftovers), leftovers
