"""The results database: every run of ``check``/``run`` can be recorded (``--db URL``).

SQLAlchemy 2.x; a SQLite file by default (``--db results.sqlite``, ``--db sqlite:///path``, or a
bare ``--db`` for ``results.sqlite``), PostgreSQL by URL for a team
(``postgresql+psycopg://user@host/db``; a plain ``postgresql://`` URL is read as psycopg 3).

Tables (schema versioned with Alembic; the migrations ship in :mod:`bsdfcheck.migrations` and run
programmatically before every write, or with ``bsdfcheck db upgrade --db URL``):

- ``runs``: project (``bsdfcheck serve``), commit, commit message, author, branch, time, machine,
  harness version, plan hash (SHA-256 of the plan without its seed), plan, alpha, pass/fail, gate findings;
- ``checks``: adapter, material, incident direction, check and settings (the check options);
  one row per distinct (key, settings);
- ``results``: statistic, dof, p-value, corrected alpha, passed, N, detectable effect, runtime,
  report path, baseline class, re-test record.

A run is written in one transaction: an interrupted or failing write leaves no rows behind.
The command-line face (``--db``, ``--commit``, ``--branch``, ``bsdfcheck db upgrade``) is
:mod:`bsdfcheck.db_cli`, which imports this module (and SQLAlchemy) only when it is used.

Concurrency (many CI jobs recording into one database at once): the shared ``checks`` rows are
got-or-created with ``INSERT ... ON CONFLICT (identity) DO NOTHING`` and a ``SELECT`` (PostgreSQL
and SQLite), and a transaction that still hits a unique violation, a serialization failure, a
deadlock or a locked SQLite file is retried (bounded, with backoff). SQLite connections wait up
to :data:`SQLITE_BUSY_TIMEOUT_S` for the file lock and take it at ``BEGIN IMMEDIATE`` for
writes (the rollback journal is kept: WAL needs shared memory, which a database on a network
filesystem does not have). Schema upgrades are serialized with a PostgreSQL advisory lock (and
SQLite's write lock): a second upgrader finds the schema current and does nothing.

Values PostgreSQL would refuse (NUL characters, strings longer than a ``VARCHAR`` column) are
checked before a run with :func:`validate_record_values`. Error messages never show a password:
:func:`safe_url` masks the userinfo even of a URL that cannot be parsed.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import platform
import random
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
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
    UniqueConstraint,
    create_engine,
    event,
    func,
    select,
)
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, relationship

from .errors import EXIT_BAD_INPUT, BadInputError, BsdfcheckError, mask_credentials
from .provenance import detect_branch, detect_commit  # noqa: F401 - re-exported: db.detect_commit
from .results import CheckResult, RunResult, _plain

MIGRATIONS = Path(__file__).with_name("migrations")
DEFAULT_DB = "results.sqlite"
#: Seconds a SQLite connection waits for another writer's lock before giving up.
SQLITE_BUSY_TIMEOUT_S = 30.0
#: Tries of a write transaction that hit a transient conflict (unique violation, serialization
#: failure, deadlock, locked file); the waits between them grow from 0.05 s, doubling, with jitter.
WRITE_TRIES = 6
#: Key of the PostgreSQL advisory lock that serializes schema upgrades (any constant of this app).
UPGRADE_LOCK_KEY = 0x6273646663686B  # "bsdfchk"


class DatabaseError(BsdfcheckError):
    """The results database could not be read or written (exit 2; the message has no password)."""

    exit_code = EXIT_BAD_INPUT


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
    #: The service's project (``NULL``: recorded with ``--db``, shown under :data:`DEFAULT_PROJECT`).
    project_id: Mapped[int | None] = mapped_column(ForeignKey("projects.id"), nullable=True, index=True)
    commit_message: Mapped[str | None] = mapped_column(Text, nullable=True)
    author: Mapped[str | None] = mapped_column(String(255), nullable=True)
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


class ProjectRow(Base):
    """A project of ``bsdfcheck serve``: its runs, tokens and jobs; ``public``: anyone may read it."""

    __tablename__ = "projects"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    public: Mapped[bool] = mapped_column(Boolean, default=False)
    created: Mapped[_dt.datetime] = mapped_column(DateTime(timezone=True))


class TokenRow(Base):
    """An API token: a project, a role, a lookup prefix and the argon2 hash of the whole token."""

    __tablename__ = "tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id"), index=True)
    role: Mapped[str] = mapped_column(String(16))
    prefix: Mapped[str] = mapped_column(String(32), unique=True)
    hash: Mapped[str] = mapped_column(Text)
    name: Mapped[str | None] = mapped_column(String(255), nullable=True)
    created: Mapped[_dt.datetime] = mapped_column(DateTime(timezone=True))
    revoked: Mapped[_dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class UploadRow(Base):
    """An upload of a run to the service, keyed by the client's run id (idempotency)."""

    __tablename__ = "uploads"
    __table_args__ = (UniqueConstraint("project_id", "client_id", name="uq_uploads_project_client"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id"))
    client_id: Mapped[str] = mapped_column(String(128))
    body_sha256: Mapped[str] = mapped_column(String(64))
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    report_dir: Mapped[str | None] = mapped_column(Text, nullable=True)
    created: Mapped[_dt.datetime] = mapped_column(DateTime(timezone=True))


class JobRow(Base):
    """A plan run on the server (``POST /api/v1/jobs``): its request, status, progress and run."""

    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    project_id: Mapped[int] = mapped_column(ForeignKey("projects.id"), index=True)
    status: Mapped[str] = mapped_column(String(16))
    request: Mapped[Any] = mapped_column(JSON)
    done: Mapped[int] = mapped_column(Integer, default=0)
    total: Mapped[int | None] = mapped_column(Integer, nullable=True)
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created: Mapped[_dt.datetime] = mapped_column(DateTime(timezone=True))
    started: Mapped[_dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished: Mapped[_dt.datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


#: The project of the runs recorded with ``--db`` (``runs.project_id`` NULL); migration 0002 creates it.
DEFAULT_PROJECT = "default"


@dataclass(frozen=True)
class UploadKey:
    """What makes an upload idempotent: written with the run, in the same transaction."""

    project_id: int
    client_id: str
    body_sha256: str
    report_dir: str | None = None


class DuplicateUpload(Exception):  # noqa: N818 - a signal to the caller, not an error
    """The client's run id is already recorded: ``run_id`` and the body hash it was recorded with."""

    def __init__(self, run_id: int, body_sha256: str, report_dir: str | None) -> None:
        super().__init__(f"run id already recorded as run #{run_id}")
        self.run_id = run_id
        self.body_sha256 = body_sha256
        self.report_dir = report_dir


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
        raise BadInputError("--db", mask_credentials(text), "a SQLAlchemy URL (sqlite:///file, "
                                                         "postgresql+psycopg://...) or a file")
    if "://" not in text:
        return f"sqlite:///{Path(text).expanduser().resolve()}"
    for plain in ("postgresql://", "postgres://"):
        if text.startswith(plain):
            text = "postgresql+psycopg://" + text[len(plain):]
    try:
        make_url(text)
    except Exception as exc:  # noqa: BLE001 - sqlalchemy raises ArgumentError/ValueError for bad URLs
        raise BadInputError("--db", mask_credentials(str(value)),
                            f"a SQLAlchemy URL (sqlite:///file, postgresql+psycopg://...); "
                            f"{mask_credentials(str(exc))}") from None
    return text


def safe_url(url: str) -> str:
    """The URL with its password hidden (for messages), also when it cannot be parsed.

    Masks the raw text (:func:`bsdfcheck.errors.mask_credentials`) rather than a parsed URL: a
    parser that splits a raw ``@`` or ``/`` inside the password differently would show part of it.
    """
    return mask_credentials(str(url))


def _first_line(exc: BaseException) -> str:
    orig = getattr(exc, "orig", None)
    text = str(orig if orig is not None else exc).strip().splitlines()
    return mask_credentials(text[0] if text else type(exc).__name__)


@contextmanager
def database_errors(url: str, what: str) -> Iterator[None]:
    """Turn a driver or SQLAlchemy error into :class:`DatabaseError` naming ``url`` (password masked)."""
    try:
        yield
    except BsdfcheckError:
        raise
    except (sa_exc.SQLAlchemyError, OSError, ValueError) as exc:
        raise DatabaseError(f"cannot {what} {safe_url(url)}: {type(exc).__name__}: {_first_line(exc)}") from None


_ENGINES: dict[str, Engine] = {}


def get_engine(url: str, migrate: bool = True) -> Engine:
    """An engine for ``url`` (cached); the schema is upgraded to the newest revision first."""
    url = normalize_url(url)
    eng = _ENGINES.get(url)
    if eng is None:
        u = make_url(url)
        sqlite = u.get_backend_name() == "sqlite"
        if sqlite and u.database:
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        try:
            kw: dict[str, Any] = {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}} if sqlite else {}
            eng = create_engine(url, **kw)
        except Exception as exc:  # noqa: BLE001 - unknown dialect or driver
            raise BadInputError("--db", safe_url(url),
                                f"a URL of an installed SQLAlchemy driver ({mask_credentials(str(exc))})") from None
        if sqlite:
            _sqlite_transactions(eng)
        if migrate:
            with database_errors(url, "upgrade the schema of"):
                upgrade(eng)
        _ENGINES[url] = eng
    return eng


def _sqlite_transactions(engine: Engine) -> None:
    """Let SQLAlchemy, not the sqlite3 module, begin transactions; writes take the lock at BEGIN.

    The sqlite3 module begins a deferred transaction at the first write, so a writer that read
    first can fail with "database is locked" without waiting (a deferred transaction cannot be
    upgraded while another writer holds the lock). Connections with the execution option
    ``bsdfcheck_write=True`` start with ``BEGIN IMMEDIATE`` instead and wait for the busy timeout
    (the SQLAlchemy documentation's pysqlite "serializable isolation" recipe).
    """

    @event.listens_for(engine, "connect")
    def _connect(dbapi_connection, _record) -> None:
        dbapi_connection.isolation_level = None

    @event.listens_for(engine, "begin")
    def _begin(conn) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.get_execution_options().get("bsdfcheck_write") else "BEGIN")



def _alembic_config(engine_or_conn: Any):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.attributes["connection"] = engine_or_conn
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Run the Alembic migrations up to ``revision`` (in one transaction), one upgrader at a time.

    PostgreSQL: a transaction-level advisory lock (``pg_advisory_xact_lock``) is taken before
    Alembic looks at the schema, so concurrent upgraders (``db upgrade`` or the first writes of
    many CI jobs) wait for each other; the ones after the first find the schema current and
    change nothing. SQLite: the transaction starts with ``BEGIN IMMEDIATE`` (the file's write
    lock), with the same effect.
    """
    from alembic import command
    from sqlalchemy import text

    with engine.connect().execution_options(bsdfcheck_write=True) as conn, conn.begin():
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": UPGRADE_LOCK_KEY})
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


def _no_nul(text: str | None) -> str | None:
    """Text for a PostgreSQL text column: a NUL character (which it refuses) becomes the two characters ``\\0``."""
    return None if text is None else str(text).replace("\x00", "\\0")


def _result_row(run_row: RunRow, check_id: int, r: CheckResult, report_path: str | None) -> ResultRow:
    details = _plain({k: v for k, v in r.details.items() if k not in ("retest",)})
    return ResultRow(
        run=run_row,
        check_id=check_id,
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
        reason=_no_nul(r.reason) or None,
        report_path=_no_nul(report_path),
        baseline_status=(r.details.get("baseline") or {}).get("status"),
        retest=_plain(r.details.get("retest")),
        details=details,
    )


def _check_values(run: RunResult, r: CheckResult) -> dict[str, Any]:
    settings = _settings_for(run, r)
    identity = hashlib.sha256(f"{r.key}\n{json.dumps(settings, sort_keys=True)}".encode()).hexdigest()
    return {
        "identity": identity,
        "key": r.key,
        "adapter": r.adapter,
        "material": r.material_spec or json.dumps(r.material, sort_keys=True),
        "material_params": _plain(r.material),
        "theta_deg": float(r.wi["theta_deg"]),
        "phi_deg": float(r.wi["phi_deg"]),
        "check": r.check,
        "settings": settings,
    }


def _get_or_create_check(session: Session, values: dict[str, Any]) -> int:
    """Id of the ``checks`` row with ``values['identity']``, inserting it unless another run did.

    ``INSERT ... ON CONFLICT (identity) DO NOTHING`` then ``SELECT``: when a concurrent
    transaction inserts the same identity, PostgreSQL waits for it and skips the insert, so both
    runs share the row instead of one failing with a unique violation.
    """
    from sqlalchemy.dialects import postgresql, sqlite

    dialect = session.get_bind().dialect.name
    insert: Callable[..., Any] | None = None  # the dialect's INSERT with ON CONFLICT
    if dialect == "postgresql":
        insert = postgresql.insert
    elif dialect == "sqlite":
        insert = sqlite.insert
    existing = session.scalar(select(CheckRow.id).where(CheckRow.identity == values["identity"]))
    if existing is not None:
        return existing
    if insert is not None:
        session.execute(insert(CheckRow).values(**values).on_conflict_do_nothing(index_elements=["identity"]))
    else:  # another backend: a savepoint around a plain insert; the retry loop handles a lost race
        with session.begin_nested():
            session.add(CheckRow(**values))
    found = session.scalar(select(CheckRow.id).where(CheckRow.identity == values["identity"]))
    if found is None:  # the insert was skipped for a row that is not there: a lost race, retried by the caller
        raise sa_exc.IntegrityError("select checks row", None, Exception("checks row vanished"))
    return found


def _transient(exc: BaseException) -> bool:
    """A conflict that a new try of the whole transaction can get past."""
    if isinstance(exc, sa_exc.IntegrityError):
        return True  # a unique violation of a concurrent insert (the other row now exists)
    if isinstance(exc, sa_exc.OperationalError):
        code = getattr(getattr(exc, "orig", None), "sqlstate", None) or getattr(getattr(exc, "orig", None), "pgcode",
                                                                                 None)
        text = str(getattr(exc, "orig", exc)).lower()
        return code in ("40001", "40P01") or "database is locked" in text or "database table is locked" in text
    return False


def record_run(
    url: str,
    run: RunResult,
    commit: str | None = None,
    branch: str | None = None,
    machine: str | None = None,
    report_path: str | None = None,
    on_row: Callable[[int], None] | None = None,
    gate: dict[str, Any] | None = None,
    project_id: int | None = None,
    commit_message: str | None = None,
    author: str | None = None,
    upload: UploadKey | None = None,
) -> int:
    """Write a run with all its results in one transaction; returns the run's id.

    ``project_id``, ``commit_message``, ``author`` and ``upload`` come from ``bsdfcheck serve``:
    with ``upload``, the upload row is written in the same transaction, and a client run id that
    is already recorded raises :class:`DuplicateUpload` (nothing new is written).

    ``gate`` is the gate's report as plain data (``GateReport.to_dict()``), stored with the run.
    A transaction that hits a transient conflict with a concurrent writer is rolled back and tried
    again, up to :data:`WRITE_TRIES` times. ``on_row(i)`` is called after each result row is added
    (progress; tests use it to interrupt a write half-way and check that nothing was committed).

    Raises
    ------
    DatabaseError
        The run could not be written (the URL in the message has no password); nothing of the
        run is in the database.
    """
    engine = get_engine(url)
    machine = machine or f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cpus)"
    checks = [_check_values(run, r) for r in run.results]
    rng = random.Random()
    with database_errors(url, "record the run in"):
        for attempt in range(1, WRITE_TRIES + 1):
            try:
                return _write_run(engine, run, checks, commit, branch, machine[:255], report_path, gate, on_row,
                                  {"project_id": project_id, "commit_message": _no_nul(commit_message),
                                   "author": (_no_nul(author) or "")[:255] or None}, upload)
            except (sa_exc.IntegrityError, sa_exc.OperationalError) as exc:
                if attempt == WRITE_TRIES or not _transient(exc):
                    raise
            time.sleep(0.05 * 2 ** (attempt - 1) * (1.0 + rng.random()))
    raise AssertionError("unreachable: the last try returns or raises")


def _write_run(engine: Engine, run: RunResult, checks: list[dict[str, Any]], commit: str | None,
               branch: str | None, machine: str, report_path: str | None, gate: Any,
               on_row: Callable[[int], None] | None, extra: dict[str, Any] | None = None,
               upload: UploadKey | None = None) -> int:
    with engine.connect().execution_options(bsdfcheck_write=True) as conn, \
            Session(bind=conn) as session, session.begin():
        if upload is not None:
            prev = session.scalar(select(UploadRow).where(UploadRow.project_id == upload.project_id,
                                                          UploadRow.client_id == upload.client_id))
            if prev is not None:
                raise DuplicateUpload(prev.run_id, prev.body_sha256, prev.report_dir)
        run_row = RunRow(
            **(extra or {}),
            created=_created(run),
            commit=commit,
            branch=branch,
            machine=machine,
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
        if upload is not None:  # first, so that a concurrent upload of the same id conflicts early
            session.flush()
            session.add(UploadRow(project_id=upload.project_id, client_id=upload.client_id,
                                  body_sha256=upload.body_sha256, run_id=run_row.id, report_dir=upload.report_dir,
                                  created=_dt.datetime.now(_dt.UTC)))
            session.flush()
        cache: dict[str, int] = {}
        for i, (r, values) in enumerate(zip(run.results, checks, strict=True)):
            check_id = cache.get(values["identity"])
            if check_id is None:
                check_id = _get_or_create_check(session, values)
                cache[values["identity"]] = check_id
            session.add(_result_row(run_row, check_id, r, report_path))
            session.flush()
            if on_row is not None:
                on_row(i)
        session.flush()
        return run_row.id


# --- values PostgreSQL would refuse --------------------------------------------------------
def _column_limit(column: Any) -> int | None:
    return getattr(column.type, "length", None)


def _check_value(field: str, value: Any, limit: int | None) -> None:
    if value is None:
        return
    text = str(value)
    if "\x00" in text:
        raise BadInputError(field, mask_credentials(text), "text without NUL characters (PostgreSQL text columns "
                                                           "cannot store them)")
    if limit is not None and len(text) > limit:
        raise BadInputError(field, mask_credentials(text[:80]) + ("..." if len(text) > 80 else ""),
                            f"at most {limit} characters (the database column holds {limit}; "
                            f"this one has {len(text)})")


def validate_record_values(commit: str | None = None, branch: str | None = None,
                           plan: dict[str, Any] | None = None, machine: str | None = None) -> None:
    """Refuse, before a run starts, the values its database record could not store.

    Checks what goes into string columns: the commit (``runs.commit``, at most 64 characters),
    the branch and the plan name (255), the machine, and every adapter spec, material spec and
    check name of the plan (``plan`` as :meth:`bsdfcheck.plans.Plan.to_dict` gives it): no NUL
    character anywhere (PostgreSQL text refuses it), no string longer than its ``VARCHAR``.

    Raises
    ------
    BadInputError
        Exit 2; names the field (``--commit``, ``--branch``, ``plan name``, ``adapter``,
        ``material``, ``check``) and the limit.
    """
    cols = RunRow.__table__.c
    _check_value("--commit", commit, _column_limit(cols.commit))
    _check_value("--branch", branch, _column_limit(cols.branch))
    _check_value("machine", machine, _column_limit(cols.machine))
    if plan:
        _check_value("plan name", plan.get("name"), _column_limit(cols.plan_name))
        ccols = CheckRow.__table__.c
        for case in plan.get("cases", []):
            _check_value("adapter", case.get("adapter"), _column_limit(ccols.adapter))
            for m in case.get("materials", []):
                _check_value("material", m, _column_limit(ccols.material))
            for c in case.get("checks", []):
                _check_value("check", c, _column_limit(ccols.check))
            _check_value("options", json.dumps(case.get("options", {}), sort_keys=True), None)


# --- queries -------------------------------------------------------------------------------
def latest_run_id(url: str, branch: str | None = None) -> int | None:
    """Id of the newest recorded run (on ``branch`` when given)."""
    engine = get_engine(url)
    q = select(RunRow.id).order_by(RunRow.created.desc(), RunRow.id.desc()).limit(1)
    if branch:
        q = q.where(RunRow.branch == branch)
    with database_errors(url, "read"), Session(engine) as s:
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
    with database_errors(url, "read the baseline from"), Session(engine) as s:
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


def project_clause(project_id: int, is_default: bool) -> Any:
    """The runs of a project; the default project also holds the runs recorded with ``--db`` (NULL)."""
    from sqlalchemy import or_

    return or_(RunRow.project_id == project_id, RunRow.project_id.is_(None)) if is_default \
        else RunRow.project_id == project_id


def load_history(url: str, limit_runs: int | None = None, project: tuple[int, bool] | None = None,
                 branch: str | None = None, check_id: int | None = None) -> dict[str, Any]:
    """Every run and result as plain data, oldest run first (for the dashboard).

    ``project`` (id, is the default project), ``branch`` and ``check_id`` restrict it (``bsdfcheck
    serve``'s pages per project, branch and check): runs, then their results of that check.
    """
    engine = get_engine(url)
    with database_errors(url, "read the history from"), Session(engine) as s:
        q = select(RunRow).order_by(RunRow.created.desc(), RunRow.id.desc())
        if project is not None:
            q = q.where(project_clause(*project))
        if branch is not None:
            q = q.where(RunRow.branch == branch)
        if check_id is not None:
            q = q.where(RunRow.id.in_(select(ResultRow.run_id).where(ResultRow.check_id == check_id)))
        if limit_runs:
            q = q.limit(limit_runs)
        runs = list(reversed(s.scalars(q).all()))
        ids = [r.id for r in runs]
        rq = select(ResultRow, CheckRow).join(ResultRow.check).where(ResultRow.run_id.in_(ids))
        if check_id is not None:
            rq = rq.where(ResultRow.check_id == check_id)
        rows = s.execute(rq).all() if ids else []
        out_runs = [
            {"id": r.id, "created": r.created.isoformat() if r.created else "", "commit": r.commit,
             "branch": r.branch, "machine": r.machine, "harness_version": r.harness_version,
             "plan_hash": r.plan_hash, "plan_name": r.plan_name, "passed": r.passed, "n_results": r.n_results,
             "alpha": r.alpha, "runtime_s": r.runtime_s, "project_id": r.project_id,
             "commit_message": r.commit_message, "author": r.author}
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
