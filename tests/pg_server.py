"""A throwaway PostgreSQL 15 server for the database tests (Debian's binaries).

``postgres_url`` (session fixture) runs ``initdb`` and ``pg_ctl start`` on a unix socket in a
fresh temporary folder, yields a ``postgresql+psycopg://`` URL, and stops and deletes the
cluster afterwards. As root, the server runs as the ``postgres`` user that the Debian package
creates (PostgreSQL refuses to run as root). Without the binaries the tests fail when
``CI=true`` (``scripts/setup.sh`` installs the package there) and are skipped elsewhere.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

PG_BIN_GLOBS = ("/usr/lib/postgresql/15/bin", "/usr/lib/postgresql/*/bin")


def find_pg_bin() -> Path | None:
    """Folder holding ``initdb`` and ``pg_ctl``: ``$BSDFCHECK_PG_BIN`` when set, else Debian's."""
    env = os.environ.get("BSDFCHECK_PG_BIN")
    candidates = [env] if env else []
    if not env:
        for pattern in PG_BIN_GLOBS:
            candidates += sorted(glob.glob(pattern), reverse=True)
    for c in candidates:
        if c and (Path(c) / "initdb").is_file() and (Path(c) / "pg_ctl").is_file():
            return Path(c)
    return None


def _as_postgres(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    runuser = shutil.which("runuser")
    if runuser is None:
        raise RuntimeError("running as root needs runuser to start PostgreSQL as the postgres user")
    return [runuser, "-u", "postgres", "--", *cmd]


@pytest.fixture(scope="session")
def postgres_url():
    """URL of a fresh PostgreSQL database on a unix socket; torn down after the session."""
    bindir = find_pg_bin()
    if bindir is None:
        msg = "PostgreSQL server binaries (initdb, pg_ctl) not found: apt-get install postgresql"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    base = Path(tempfile.mkdtemp(prefix="bsdfcheck-pg-"))
    data, sock = base / "data", base / "sock"
    data.mkdir()
    sock.mkdir()
    if os.geteuid() == 0:
        import pwd

        pw = pwd.getpwnam("postgres")
        for p in (base, data, sock):
            os.chown(p, pw.pw_uid, pw.pw_gid)
    os.chmod(base, 0o755)
    log = base / "server.log"
    subprocess.run(_as_postgres([str(bindir / "initdb"), "-D", str(data), "-U", "postgres", "-A", "trust",
                                 "-E", "UTF8", "--no-sync"]), check=True, capture_output=True, timeout=120)
    opts = f"-k {sock} -c listen_addresses='' -c fsync=off -c full_page_writes=off"
    start = subprocess.run(_as_postgres([str(bindir / "pg_ctl"), "-D", str(data), "-o", opts, "-l", str(log),
                                         "-w", "-t", "60", "start"]), capture_output=True, text=True, timeout=120)
    if start.returncode != 0:
        text = log.read_text() if log.exists() else ""
        shutil.rmtree(base, ignore_errors=True)
        pytest.fail(f"PostgreSQL did not start: {start.stdout}{start.stderr}\n{text}")
    try:
        yield f"postgresql+psycopg://postgres@/postgres?host={sock}"
    finally:
        from bsdfcheck.db import dispose_engines

        dispose_engines()
        subprocess.run(_as_postgres([str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"]),
                       capture_output=True, timeout=120)
        shutil.rmtree(base, ignore_errors=True)


@contextlib.contextmanager
def scratch_database(server_url: str, prefix: str) -> Iterator[str]:
    """A new, empty database on the server of :func:`postgres_url` (its URL), dropped afterwards."""
    import uuid

    from sqlalchemy import create_engine, text

    from bsdfcheck import db

    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield server_url.replace("/postgres?", f"/{name}?")
    finally:
        db.dispose_engines()
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE "{name}" WITH (FORCE)'))
        admin.dispose()



@contextlib.contextmanager
def backend_database(request, backend: str, sqlite_file: Path, prefix: str) -> Iterator[str]:
    """A fresh, empty database of ``backend`` (its URL): the SQLite file ``sqlite_file``, or a
    :func:`scratch_database` on the ``postgres_url`` fixture's server (named ``prefix_...``)."""
    from bsdfcheck import db

    if backend == "sqlite":
        try:
            yield f"sqlite:///{sqlite_file}"
        finally:
            db.dispose_engines()
        return
    with scratch_database(request.getfixturevalue("postgres_url"), prefix) as url:
        yield url
