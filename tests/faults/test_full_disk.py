"""A full filesystem (a 64 KiB tmpfs): ``--json`` into it exits 2 naming the path and the reason,
and the previous results file stays intact and valid.

Needs root (``mount -t tmpfs``); skipped with the reason when the machine does not allow the mount.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.faults.helpers import FAST, ISO, load_complete_results, run_cli


@pytest.fixture
def tiny_fs():
    """A fresh 64 KiB tmpfs mount point; unmounted afterwards."""
    mount, umount = shutil.which("mount"), shutil.which("umount")
    if os.geteuid() != 0 or not mount or not umount:
        pytest.skip("mounting a tmpfs needs root and mount/umount (not available here)")
    folder = Path(tempfile.mkdtemp(prefix="bsdfcheck-fullfs-"))
    p = subprocess.run([mount, "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True,
                       text=True)
    if p.returncode != 0:
        folder.rmdir()
        pytest.skip(f"mount -t tmpfs is not permitted here: {p.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run([umount, str(folder)], capture_output=True, check=False)
        folder.rmdir()


def _fill(folder: Path) -> None:
    """Write a filler file until the filesystem refuses with ENOSPC."""
    with open(folder / "filler", "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
    with pytest.raises(OSError) as info:
        (folder / "probe").write_bytes(b"x" * 4096)
    assert info.value.errno == errno.ENOSPC
    (folder / "probe").unlink(missing_ok=True)


def test_full_disk_keeps_the_previous_results_and_exits_2(tiny_fs, tmp_path):
    p = run_cli("check", "--material", ISO, *FAST, "--seed", "1", "--json", str(tmp_path / "prev.json"))
    assert p.returncode == 0, p.stderr
    target = tiny_fs / "results.json"
    previous = (tmp_path / "prev.json").read_bytes()
    assert len(previous) < 32_000
    target.write_bytes(previous)
    _fill(tiny_fs)

    # The new run has more results (a bigger file than the one it replaces): a writer that truncated
    # the previous file first would run out of space half-way through.
    p = run_cli("check", "--material", ISO, *FAST, "--wi-theta", "0,30,45", "--seed", "2", "--json", str(target),
                "--junit", str(tmp_path / "junit.xml"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert str(target) in p.stderr and "No space left on device" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert target.read_bytes() == previous  # intact, byte for byte
    load_complete_results(target)
    assert (tmp_path / "junit.xml").stat().st_size > 0  # the other outputs are still written
    assert sorted(q.name for q in tiny_fs.iterdir()) == ["filler", "results.json"]  # no temporary file left
    assert "3/3 checks passed" in p.stdout
