"""The results database on the command line: ``--db``/``--commit``/``--branch`` and ``bsdfcheck db``.

Kept apart from :mod:`bsdfcheck.db` so that building the parser does not import SQLAlchemy:
the functions here import it when a database is actually used.
"""

from __future__ import annotations

import argparse
from typing import Any

from .results import RunResult
from .safetext import say

DEFAULT_DB = "results.sqlite"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The database flags of ``check`` and ``run``."""
    g = p.add_argument_group("results database")
    g.add_argument("--db", nargs="?", const=DEFAULT_DB, default=None, metavar="URL",
                   help=f"record the run: a SQLite file (bare --db: {DEFAULT_DB}) or a SQLAlchemy URL "
                        "(postgresql+psycopg://user@host/db)")
    g.add_argument("--commit", default=None, help="commit to record (default: $GITHUB_SHA, $CI_COMMIT_SHA, git)")
    g.add_argument("--branch", default=None, help="branch to record (default: the CI's variables, git)")


def add_command(sub: argparse._SubParsersAction) -> None:
    """The ``db`` command (``bsdfcheck db upgrade --db URL``)."""
    p = sub.add_parser("db", help="results database maintenance")
    dsub = p.add_subparsers(dest="db_command", metavar="ACTION", required=True)
    up = dsub.add_parser("upgrade", help="migrate the schema to the newest revision")
    up.add_argument("--db", default=DEFAULT_DB, metavar="URL", help=f"database (default {DEFAULT_DB})")
    up.set_defaults(func=cmd_upgrade)


def cmd_upgrade(args: argparse.Namespace) -> int:
    """``bsdfcheck db upgrade``: migrate the schema to the newest revision."""
    from pathlib import Path

    from sqlalchemy.engine import make_url

    from . import db

    url = db.normalize_url(args.db)
    eng = db.get_engine(url, migrate=False)
    try:
        if make_url(url).get_backend_name() == "sqlite":
            Path(make_url(url).database).parent.mkdir(parents=True, exist_ok=True)
        with db.database_errors(url, "upgrade the schema of"):
            db.upgrade(eng)  # serialized: a concurrent upgrader waits, then finds the schema current
            revision = db.current_revision(eng)
        say(f"bsdfcheck: {db.safe_url(url)} at schema revision {revision}")
    finally:
        db.dispose_engines()
    return 0


def check_before_run(args: argparse.Namespace, plan: Any) -> None:
    """Refuse up front (exit 2) what the ``--db`` record could not store: a bad URL, long or NUL values.

    Runs before the plan executes: :func:`bsdfcheck.db.normalize_url` on ``--db`` and
    ``--baseline-db``, then :func:`bsdfcheck.db.validate_record_values` on the commit, branch and plan.
    SQLAlchemy is imported only when one of the two flags is given.
    """
    if not getattr(args, "db", None) and not getattr(args, "baseline_db", None):
        return
    from . import db

    if getattr(args, "baseline_db", None):
        db.normalize_url(args.baseline_db)
    if not getattr(args, "db", None):
        return
    db.normalize_url(args.db)
    db.validate_record_values(commit=db.detect_commit(getattr(args, "commit", None)),
                              branch=db.detect_branch(getattr(args, "branch", None)),
                              plan=plan.to_dict() if hasattr(plan, "to_dict") else plan)


def planned_checks(plan: dict[str, Any]) -> int:
    """Number of checks a plan dict (``Plan.to_dict()``) asks for."""
    return sum(len(c.get("materials", [])) * len(c.get("wi", [])) * len(c.get("checks", []))
               for c in plan.get("cases", []))


def record(
    run: RunResult,
    url: str,
    commit: str | None = None,
    branch: str | None = None,
    report_path: str | None = None,
    gate: dict[str, Any] | None = None,
) -> int | None:
    """The ``--db`` output: record a complete run; returns its id (``None``: not recorded).

    ``commit`` and ``branch`` default to the CI's variables and git (:func:`bsdfcheck.db.detect_commit`).
    An incomplete run (interrupted) is not recorded: a partial run would distort the history.
    """
    from . import db

    url = db.normalize_url(url)
    planned = planned_checks(run.plan)
    if run.interrupted or (planned and len(run.results) < planned):
        say(f"bsdfcheck: run incomplete ({len(run.results)} of {planned} checks): not recorded in "
              f"{db.safe_url(url)}", flush=True)
        return None
    run_id = db.record_run(url, run, commit=db.detect_commit(commit), branch=db.detect_branch(branch),
                           report_path=report_path, gate=gate)
    say(f"bsdfcheck: recorded run #{run_id} in {db.safe_url(url)}", flush=True)
    return run_id
