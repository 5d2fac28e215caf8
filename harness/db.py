"""The results database: every run of ``check``/``run`` can be recorded (``--db URL``).

SQLAlchemy 2.x; a SQLite file by default (``--db results.sqlite``, ``--db sqlite:///path``, or a
bare ``--db`` for ``results.sqlite``), PostgreSQL by URL for a team
(``postgresql+psycopg://user@host/db``; a plain ``postgresql://`` URL is read as psycopg 3).

Tables (schema versioned with Alembic; the migrations ship in :mod:`bsdfcheck.migrations` and run
programmatically before every write, or with ``bsdfcheck db upgrade --db URL``):

- ``runs``: commit, branch, time, machine, harness version, plan hash (SHA-256 of the plan
  without its seed), plan, alpha, pass/fail, gate findings;
- ``checks``: adapter, material, incident direction, check and settings (the check options);
  one row per distinct (key, settings);
- ``results``: statistic, dof, p-value, corrected alpha, passed, N, detectable effect, runtime,
  report path, baseline class, re-test record.

A run is written in one transaction: an interrupted or failing write leaves no rows behind.
The command-line face (``--db``, ``--commit``, ``--branch``, ``bsdfcheck db upgrade``) is
:mod:`bsdfcheck.db_cli`, which imports this module (and SQLAlchemy) only when it is used.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    create_engine,
    func,
    select,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

from .errors import BadInputError
from .results import CheckResult, RunResult, _plain

MIGRATIONS = Path(__file__).with_name("migrations")
DEFAULT_DB = "results.sqlite"


class Base(DeclarativeBase):
    """Declarative base of the results schema."""


class RunRow(Base):
    """One invocation of ``check`` or ``run``."""

    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    created: Mapped[_dt.datetime] = mapped_column(DateTime(timezone=True))
    commit: Mapped[str | None] = mapped_column(String(64))
    branch: Mapped[str | None] = mapped_column(String(255))
    machine: Mapped[str | None] = mapped_column(String(255))
    harness_version: Mapped[str | None] = mapped_column(String(32))
    plan_hash: Mapped[str] = mapped_column(String(64))
    plan_name: Mapped[str | None] = mapped_column(String(255))
    plan: Mapped[Any] = mapped_column(JSON, nullable=True)
    alpha: Mapped[float | None] = mapped_column(Float)
    n_tests: Mapped[int | None] = mapped_column(Integer)
    n_results: Mapped[int] = mapped_column(Integer)
    passed: Mapped[bool] = mapped_column(Boolean)
    runtime_s: Mapped[float | None] = mapped_column(Float)
    gate: Mapped[Any] = mapped_column(JSON, nullable=True)
    results: Mapped[list[ResultRow]] = relationship(back_populates="run", cascade="all, delete-orphan")


class CheckRow(Base):
    """A check configuration: adapter, material, incident direction, check, settings."""

    __tablename__ = "checks"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    identity: Mapped[str] = mapped_column(String(64), unique=True)
    key: Mapped[str] = mapped_column(Text, index=True)
    adapter: Mapped[str] = mapped_column(Text)
    material: Mapped[str] = mapped_column(Text)
    material_params: Mapped[Any] = mapped_column(JSON, nullable=True)
    theta_deg: Mapped[float] = mapped_column(Float)
    phi_deg: Mapped[float] = mapped_column(Float)
    check: Mapped[str] = mapped_column(String(64))
    settings: Mapped[Any] = mapped_column(JSON, nullable=True)


class ResultRow(Base):
    """The outcome of one check in one run."""

    __tablename__ = "results"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    check_id: Mapped[int] = mapped_column(ForeignKey("checks.id"), index=True)
    status: Mapped[str] = mapped_column(String(16))
    passed: Mapped[bool] = mapped_column(Boolean)
    statistic: Mapped[float | None] = mapped_column(Float)
    dof: Mapped[int | None] = mapped_column(Integer)
    p_value: Mapped[float | None] = mapped_column(Float)
    alpha: Mapped[float] = mapped_column(Float)
    samples: Mapped[int] = mapped_column(BigInteger)
    min_detectable_effect: Mapped[float | None] = mapped_column(Float)
    runtime_s: Mapped[float | None] = mapped_column(Float)
    seed: Mapped[int | None] = mapped_column(BigInteger)
    reason: Mapped[str | None] = mapped_column(Text)
    report_path: Mapped[str | None] = mapped_column(Text)
    baseline_status: Mapped[str | None] = mapped_column(String(32))
    retest: Mapped[Any] = mapped_column(JSON, nullable=True)
    details: Mapped[Any] = mapped_column(JSON, nullable=True)
    run: Mapped[RunRow] = relationship(back_populates="results")
    check: Mapped[CheckRow] = relationship()


# --- connection ----------------------------------------------------------------------------
def normalize_url(value: str | os.PathLike | None) -> str:
    """A SQLAlchemy URL from ``--db``: a URL as given, a file path as a SQLite file.

    ``postgresql://`` and ``postgres://`` use the psycopg 3 driver.

    Raises
    ------
    BadInputError
        The value is neither a SQLAlchemy URL nor a file path.
    """
    text = str(value) if value is not None else DEFAULT_DB
    if not text.strip():
        raise BadInputError("--db", value, "a SQLAlchemy URL (sqlite:///file, postgresql+psycopg://...) or a file")
    if "://" not in text:
        return f"sqlite:///{Path(text).expanduser().resolve()}"
    for plain in ("postgresql://", "postgres://"):
        if text.startswith(plain):
            text = "postgresql+psycopg://" + text[len(plain):]
    try:
        make_url(text)
    except Exception:  # noqa: BLE001 - sqlalchemy raises ArgumentError for bad URLs
        raise BadInputError("--db", value, "a SQLAlchemy URL (sqlite:///file, postgresql+psycopg://...)") from None
    return text


def safe_url(url: str) -> str:
    """The URL with its password hidden (for messages)."""
    return make_url(url).render_as_string(hide_password=True)


_ENGINES: dict[str, Engine] = {}


def get_engine(url: str, migrate: bool = True) -> Engine:
    """An engine for ``url`` (cached); the schema is upgraded to the newest revision first."""
    url = normalize_url(url)
    eng = _ENGINES.get(url)
    if eng is None:
        u = make_url(url)
        if u.get_backend_name() == "sqlite" and u.database:
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        try:
            eng = create_engine(url, future=True)
        except Exception as exc:  # noqa: BLE001 - unknown dialect or driver
            raise BadInputError("--db", safe_url(url), f"a URL of an installed SQLAlchemy driver ({exc})") from None
        if migrate:
            upgrade(eng)
        _ENGINES[url] = eng
    return eng


def _alembic_config(engine_or_conn: Any):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = engine_or_conn
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Run the Alembic migrations up to ``revision`` (in one transaction)."""
    from alembic import command

    with engine.begin() as conn:
        command.upgrade(_alembic_config(conn), revision)


def current_revision(engine: Engine) -> str | None:
    """The schema revision the database is at (``None`` when unversioned)."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def dispose_engines() -> None:
    """Close every cached engine (tests, long-lived processes)."""
    for eng in _ENGINES.values():
        eng.dispose()
    _ENGINES.clear()


# --- provenance ----------------------------------------------------------------------------
def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def detect_commit(flag: str | None = None) -> str | None:
    """The commit: ``--commit``, else ``GITHUB_SHA``/``CI_COMMIT_SHA``, else ``git rev-parse HEAD``."""
    return flag or os.environ.get("GITHUB_SHA") or os.environ.get("CI_COMMIT_SHA") or _git("rev-parse", "HEAD")


def detect_branch(flag: str | None = None) -> str | None:
    """The branch: ``--branch``, else the CI's variables, else ``git rev-parse --abbrev-ref HEAD``."""
    for v in (flag, os.environ.get("GITHUB_HEAD_REF"), os.environ.get("GITHUB_REF_NAME"),
              os.environ.get("CI_COMMIT_BRANCH"), os.environ.get("CI_COMMIT_REF_NAME")):
        if v:
            return v
    b = _git("rev-parse", "--abbrev-ref", "HEAD")
    return None if b == "HEAD" else b


def plan_hash(plan: dict[str, Any]) -> str:
    """SHA-256 of the plan's canonical JSON without its seed (same plan, any seed -> same hash)."""
    d = {k: v for k, v in _plain(plan).items() if k != "seed"}
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def _settings_for(run: RunResult, r: CheckResult) -> dict[str, Any]:
    from .runner import options_for_result

    try:
        opts = options_for_result(run.plan, r)
    except BadInputError:
        opts = {}
    return _plain({k: v for k, v in opts.items() if k != "progress"})


def _finite(v: Any) -> float | None:
    if v is None or isinstance(v, str):
        return None
    f = float(v)
    return f if f == f else None  # NaN -> NULL; +-inf are valid floats in SQLite and PostgreSQL


def _created(run: RunResult) -> _dt.datetime:
    if run.created:
        try:
            return _dt.datetime.fromisoformat(run.created)
        except ValueError:
            pass
    return _dt.datetime.now(_dt.UTC)


def _result_row(run_row: RunRow, check_row: CheckRow, r: CheckResult, report_path: str | None) -> ResultRow:
    details = _plain({k: v for k, v in r.details.items() if k not in ("retest",)})
    return ResultRow(
        run=run_row,
        check=check_row,
        status=r.status,
        passed=bool(r.passed),
        statistic=_finite(r.statistic),
        dof=r.dof,
        p_value=_finite(r.p_value),
        alpha=float(r.alpha),
        samples=int(r.samples),
        min_detectable_effect=_finite(r.min_detectable_effect),
        runtime_s=_finite(r.runtime_s),
        seed=r.seed,
        reason=r.reason or None,
        report_path=report_path,
        baseline_status=(r.details.get("baseline") or {}).get("status"),
        retest=_plain(r.details.get("retest")),
        details=details,
    )


def record_run(
    url: str,
    run: RunResult,
    commit: str | None = None,
    branch: str | None = None,
    machine: str | None = None,
    report_path: str | None = None,
    on_row: Callable[[int], None] | None = None,
    gate: dict[str, Any] | None = None,
) -> int:
    """Write a run with all its results in one transaction; returns the run's id.

    ``gate`` is the gate's report as plain data (``GateReport.to_dict()``), stored with the run.
    ``on_row(i)`` is called after each result row is added (progress; tests use it to interrupt
    a write half-way and check that nothing was committed).
    """
    engine = get_engine(url)
    with Session(engine) as session, session.begin():
        run_row = RunRow(
            created=_created(run),
            commit=commit,
            branch=branch,
            machine=machine or f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cpus)",
            harness_version=run.harness_version,
            plan_hash=plan_hash(run.plan),
            plan_name=str(run.plan.get("name", "")) or None,
            plan=_plain(run.plan),
            alpha=run.alpha,
            n_tests=run.n_tests,
            n_results=len(run.results),
            passed=bool(run.passed),
            runtime_s=run.runtime_s,
            gate=_plain(gate) if gate is not None else None,
        )
        session.add(run_row)
        cache: dict[str, CheckRow] = {}
        for i, r in enumerate(run.results):
            settings = _settings_for(run, r)
            identity = hashlib.sha256(f"{r.key}\n{json.dumps(settings, sort_keys=True)}".encode()).hexdigest()
            check_row = cache.get(identity)
            if check_row is None:
                check_row = session.scalar(select(CheckRow).where(CheckRow.identity == identity))
            if check_row is None:
                check_row = CheckRow(
                    identity=identity,
                    key=r.key,
                    adapter=r.adapter,
                    material=r.material_spec or json.dumps(r.material, sort_keys=True),
                    material_params=_plain(r.material),
                    theta_deg=float(r.wi["theta_deg"]),
                    phi_deg=float(r.wi["phi_deg"]),
                    check=r.check,
                    settings=settings,
                )
                session.add(check_row)
            cache[identity] = check_row
            session.add(_result_row(run_row, check_row, r, report_path))
            session.flush()
            if on_row is not None:
                on_row(i)
        session.flush()
        return run_row.id


# --- queries -------------------------------------------------------------------------------
def latest_run_id(url: str, branch: str | None = None) -> int | None:
    """Id of the newest recorded run (on ``branch`` when given)."""
    engine = get_engine(url)
    q = select(RunRow.id).order_by(RunRow.created.desc(), RunRow.id.desc()).limit(1)
    if branch:
        q = q.where(RunRow.branch == branch)
    with Session(engine) as s:
        return s.scalar(q)


def baseline_rows(url: str, branch: str | None = None) -> tuple[list[dict[str, Any]] | None, str | None]:
    """The latest run's results as plain rows for a baseline, and a description of that run.

    Each row has ``key``, ``passed``, ``p_value``, ``status`` and ``commit``
    (:func:`bsdfcheck.gate.baseline_from_rows` turns them into baseline entries).
    ``(None, None)`` when the database holds no run (on that branch) yet: the first CI job.
    """
    run_id = latest_run_id(url, branch)
    if run_id is None:
        return None, None
    engine = get_engine(url)
    with Session(engine) as s:
        run = s.get(RunRow, run_id)
        if run is None:  # deleted since latest_run_id looked
            return None, None
        rows = s.execute(
            select(CheckRow.key, ResultRow.passed, ResultRow.p_value, ResultRow.status)
            .join(ResultRow.check)
            .where(ResultRow.run_id == run_id)
        ).all()
        entries = [{"key": k, "passed": bool(p), "p_value": pv, "status": st, "commit": run.commit}
                   for k, p, pv, st in rows]
        where = f"run #{run_id}" + (f" ({run.commit[:12]}" if run.commit else " (") + \
            (f" on {run.branch})" if run.branch else ")")
    return entries, f"{safe_url(normalize_url(url))} {where}"


def load_history(url: str, limit_runs: int | None = None) -> dict[str, Any]:
    """Every run and result as plain data, oldest run first (for the dashboard)."""
    engine = get_engine(url)
    with Session(engine) as s:
        q = select(RunRow).order_by(RunRow.created.desc(), RunRow.id.desc())
        if limit_runs:
            q = q.limit(limit_runs)
        runs = list(reversed(s.scalars(q).all()))
        ids = [r.id for r in runs]
        rows = s.execute(
            select(ResultRow, CheckRow).join(ResultRow.check).where(ResultRow.run_id.in_(ids))
        ).all() if ids else []
        out_runs = [
            {"id": r.id, "created": r.created.isoformat() if r.created else "", "commit": r.commit,
             "branch": r.branch, "machine": r.machine, "harness_version": r.harness_version,
             "plan_hash": r.plan_hash, "plan_name": r.plan_name, "passed": r.passed, "n_results": r.n_results,
             "alpha": r.alpha, "runtime_s": r.runtime_s}
            for r in runs
        ]
        checks: dict[int, dict[str, Any]] = {}
        results = []
        for res, chk in rows:
            checks.setdefault(chk.id, {"id": chk.id, "key": chk.key, "adapter": chk.adapter, "material": chk.material,
                                       "theta_deg": chk.theta_deg, "phi_deg": chk.phi_deg, "check": chk.check,
                                       "settings": chk.settings})
            results.append({"run_id": res.run_id, "check_id": res.check_id, "status": res.status,
                            "passed": res.passed, "statistic": res.statistic, "dof": res.dof,
                            "p_value": res.p_value, "alpha": res.alpha, "samples": res.samples,
                            "min_detectable_effect": res.min_detectable_effect, "runtime_s": res.runtime_s,
                            "seed": res.seed, "reason": res.reason, "report_path": res.report_path,
                            "baseline_status": res.baseline_status, "retested": res.retest is not None})
    return {"runs": out_runs, "checks": sorted(checks.values(), key=lambda c: c["key"]), "results": results}


def count_rows(url: str) -> dict[str, int]:
    """Row counts of the three tables."""
    engine = get_engine(url)
    with Session(engine) as s:
        return {t.__tablename__: s.scalar(select(func.count()).select_from(t)) or 0
                for t in (RunRow, CheckRow, ResultRow)}
