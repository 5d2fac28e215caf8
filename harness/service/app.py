"""The ``bsdfcheck serve`` application: REST API v1, the live dashboard and uploaded reports.

:func:`create_app` builds a FastAPI app on a results database (the schema and migrations of
``--db``). Who may do what (:mod:`.auth`): a request without a token may only read a public
project (401 otherwise), a token reads and writes only its own project (another project's runs,
checks and jobs are 404: they are not there for it), and a role below the one an endpoint needs
is 403. Every request body is read through :class:`BodyLimit` (413 above
``max_request_bytes``).
"""


import datetime as _dt
import hashlib
import json
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from .auth import Authenticator, Principal, role_allows
from .config import ServiceConfig

CLIENT_ID = re.compile(r"^[A-Za-z0-9._:@-]{1,128}$")
#: Metadata of an upload (query parameters, or fields of a multipart request).
UPLOAD_FIELDS = ("run_id", "commit", "branch", "commit_message", "author")
SECURITY_HEADERS = ((b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
                    (b"x-frame-options", b"DENY"))


class BodyLimit:
    """ASGI middleware: reads the request body (at most ``max_bytes``) before the app sees it.

    A larger body (by ``Content-Length`` or by what arrives) is answered 413; the rest of it is
    read and dropped (up to 4x the limit) so the client sees the answer instead of a reset
    connection. Adds :data:`SECURITY_HEADERS` to every response.
    """

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def _refuse(self, receive: Any, send: Any, more: bool, seen: int) -> None:
        while more and seen <= 4 * self.max_bytes:
            msg = await receive()
            if msg["type"] != "http.request":
                break
            seen += len(msg.get("body", b""))
            more = msg.get("more_body", False)
        body = json.dumps({"detail": f"request larger than {self.max_bytes} bytes"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"connection", b"close"),
                                (b"content-length", str(len(body)).encode()), *SECURITY_HEADERS]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await self._refuse(receive, send, True, 0)
            return
        chunks: list[bytes] = []
        size, more = 0, True
        while more:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            size += len(chunk)
            chunks.append(chunk)
            more = msg.get("more_body", False)
            if size > self.max_bytes:
                await self._refuse(receive, send, more, size)
                return
        body, replayed = b"".join(chunks), False

        async def replay() -> dict[str, Any]:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        async def send_with_headers(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                names = {k.lower() for k, _ in message.get("headers", [])}
                message = {**message, "headers": [*message.get("headers", []),
                                                  *(h for h in SECURITY_HEADERS if h[0] not in names)]}
            await send(message)

        await self.app(scope, replay, send_with_headers)


@dataclass(frozen=True)
class Project:
    """A project row as plain values."""

    id: int
    name: str
    public: bool

    @property
    def key(self) -> tuple[int, bool]:
        """``(id, is the default project)`` for :func:`bsdfcheck.db.load_history`."""
        from ..db import DEFAULT_PROJECT

        return self.id, self.name == DEFAULT_PROJECT


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


def create_app(db_url: str, config: ServiceConfig | None = None) -> Any:
    """The FastAPI application serving the database at ``db_url`` (upgraded to the newest schema).

    Parameters
    ----------
    db_url : str
        A SQLAlchemy URL or a SQLite file, as ``--db`` takes it.
    config : ServiceConfig, optional
        Limits, the reports folder and the adapters of jobs (default: :class:`ServiceConfig`).
    """
    from fastapi import FastAPI, HTTPException, Request
    from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
    from sqlalchemy import func, select
    from sqlalchemy.orm import Session
    from starlette.concurrency import run_in_threadpool

    from .. import db
    from ..errors import BsdfcheckError
    from ..results import RunResult
    from . import pages
    from .archive import ArchiveRefused, extract_report
    from .jobs import STATUSES, JobCancelError, JobRequestError, JobRunner, parse_job_request

    cfg = config or ServiceConfig()
    url = db.normalize_url(db_url)
    engine = db.get_engine(url)
    auth = Authenticator(url)
    reports_root = Path(cfg.reports_dir).resolve()
    jobs = JobRunner(url, cfg)
    jobs.fail_abandoned()

    from contextlib import asynccontextmanager

    @asynccontextmanager
    async def lifespan(_app: Any) -> Any:
        yield
        jobs.shutdown()

    app = FastAPI(title="bsdfcheck", version=__version__, description="bsdfcheck verification service: runs, "
                  "checks, jobs (docs/service.md)", openapi_url="/api/v1/openapi.json", docs_url="/api/v1/docs",
                  redoc_url=None, lifespan=lifespan)

    # --- who is asking ------------------------------------------------------------------
    def token_of(request: Request) -> str | None:
        header = request.headers.get("authorization") or ""
        scheme, _, value = header.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
        if scheme.lower() == "basic" and value.strip():  # a browser: any user name, the token as password
            import base64
            import binascii

            try:
                return base64.b64decode(value.strip()).decode("utf-8", "replace").partition(":")[2] or None
            except (binascii.Error, ValueError):
                return None
        return None

    def unauthorized(html_page: bool) -> HTTPException:
        challenge = 'Basic realm="bsdfcheck", charset="UTF-8"' if html_page else "Bearer"
        return HTTPException(401, "a token is needed (Authorization: Bearer TOKEN)", {"WWW-Authenticate": challenge})

    def project_by_name(s: Session, name: str | None) -> Project | None:
        if name is None:
            return None
        row = s.scalar(select(db.ProjectRow).where(db.ProjectRow.name == name))
        return None if row is None else Project(row.id, row.name, bool(row.public))

    def project_by_id(s: Session, pid: int | None) -> Project | None:
        row = s.get(db.ProjectRow, pid) if pid is not None else \
            s.scalar(select(db.ProjectRow).where(db.ProjectRow.name == db.DEFAULT_PROJECT))
        return None if row is None else Project(row.id, row.name, bool(row.public))

    def who(request: Request, need: str, project: Project | None, html_page: bool = False,
            named: str | None = None) -> tuple[Principal, Project]:
        """Authorize ``need`` on ``project`` (None: the token's own project; ``named``: asked-for name).

        Never call it inside an open session: the token is looked up on a connection of its own, and on
        SQLite a read transaction still open on another connection of the same thread keeps the shared
        lock that a committing writer (a job's progress) waits for, while the lookup waits for that
        writer: both stall for the busy timeout (docs/service.md, "Jobs").
        """
        text = token_of(request)
        if text:
            p = auth.authenticate(text)
            if p is None:
                raise unauthorized(html_page)
            if (project is not None and project.id != p.project_id) or (named is not None and named != p.project):
                raise HTTPException(404, "not found")
            if not role_allows(p.role, need):
                raise HTTPException(403, f"this token's role is {p.role}; {need} is needed")
            return p, project or Project(p.project_id, p.project, False)
        if need == "read" and project is not None and project.public:
            return Principal(project.id, project.name, "read", None), project
        raise unauthorized(html_page)

    def read_project(request: Request, name: str | None, html_page: bool = False) -> Project:
        with Session(engine) as s:
            proj = project_by_name(s, name)
        if name is not None and proj is None:
            if token_of(request):
                who(request, "read", None, html_page)  # a bad token is 401; a good one: no such project
                raise HTTPException(404, "not found")
            raise unauthorized(html_page)
        return who(request, "read", proj, html_page)[1]

    # --- API ----------------------------------------------------------------------------
    @app.get("/api/v1/health", tags=["service"])
    def health() -> dict[str, Any]:
        """Liveness and the database's schema revision (no token needed)."""
        try:
            revision = db.current_revision(engine)
        except Exception as exc:  # noqa: BLE001 - the answer says the database is unreachable
            return JSONResponse({"status": "error", "database": type(exc).__name__}, status_code=503)  # type: ignore[return-value]
        return {"status": "ok", "version": __version__, "schema_revision": revision,
                "database": engine.dialect.name}

    def run_summary(r: Any, project: str, up: Any) -> dict[str, Any]:
        return {"id": r.id, "run_id": up.client_id if up else None, "project": project,
                "created": r.created.isoformat() if r.created else None, "commit": r.commit, "branch": r.branch,
                "commit_message": r.commit_message, "author": r.author, "plan_name": r.plan_name,
                "plan_hash": r.plan_hash, "passed": r.passed, "n_results": r.n_results, "alpha": r.alpha,
                "runtime_s": r.runtime_s, "harness_version": r.harness_version,
                "url": pages.run_url(project, r.id),
                "report_url": pages.report_url(project, r.id) if up is not None and up.report_dir else None}

    @app.get("/api/v1/runs", tags=["runs"])
    def list_runs(request: Request, project: str | None = None, branch: str | None = None, limit: int = 50,
                  offset: int = 0) -> dict[str, Any]:
        """The project's runs, newest first (``project``: needed without a token, for a public project)."""
        proj = read_project(request, project) if project is not None else who(request, "read", None)[1]
        limit = max(1, min(limit, 1000))
        with Session(engine) as s:
            q = select(db.RunRow, db.UploadRow).outerjoin(db.UploadRow, db.UploadRow.run_id == db.RunRow.id) \
                .where(db.project_clause(*proj.key))
            cq = select(func.count()).select_from(db.RunRow).where(db.project_clause(*proj.key))
            if branch is not None:
                q, cq = q.where(db.RunRow.branch == branch), cq.where(db.RunRow.branch == branch)
            rows = s.execute(q.order_by(db.RunRow.created.desc(), db.RunRow.id.desc()).limit(limit)
                             .offset(max(offset, 0))).all()
            total = s.scalar(cq) or 0
        return {"project": proj.name, "total": total, "runs": [run_summary(r, proj.name, u) for r, u in rows]}

    def load_run(request: Request, run_id: int, html_page: bool = False, project: str | None = None
                 ) -> tuple[Project, dict[str, Any], list[dict[str, Any]], Any]:
        with Session(engine) as s:
            r = s.get(db.RunRow, run_id)
            proj = project_by_id(s, r.project_id) if r is not None else None
        # authorized with no session open (see who)
        if proj is None:
            who(request, "read", None, html_page)  # 401 without a (good) token; then: not there
            raise HTTPException(404, "not found")
        who(request, "read", proj, html_page, named=project)
        if project is not None and project != proj.name:
            raise HTTPException(404, "not found")
        with Session(engine) as s:
            r = s.get(db.RunRow, run_id)
            if r is None:
                raise HTTPException(404, "not found")
            up = s.scalar(select(db.UploadRow).where(db.UploadRow.run_id == r.id))
            summary = run_summary(r, proj.name, up)
            summary["machine"], summary["gate"], summary["plan"] = r.machine, r.gate, r.plan
            results = [{"key": c.key, "check": c.check, "adapter": c.adapter, "material": c.material,
                        "theta_deg": c.theta_deg, "phi_deg": c.phi_deg, "status": x.status, "passed": x.passed,
                        "statistic": x.statistic, "dof": x.dof, "p_value": x.p_value, "alpha": x.alpha,
                        "samples": x.samples, "min_detectable_effect": x.min_detectable_effect,
                        "runtime_s": x.runtime_s, "seed": x.seed, "reason": x.reason,
                        "baseline_status": x.baseline_status, "check_id": c.id}
                       for x, c in s.execute(select(db.ResultRow, db.CheckRow).join(db.ResultRow.check)
                                             .where(db.ResultRow.run_id == r.id).order_by(db.ResultRow.id)).all()]
        return proj, summary, results, up

    @app.get("/api/v1/runs/{run_id}", tags=["runs"])
    def get_run(request: Request, run_id: int) -> dict[str, Any]:
        """A run with its results."""
        _, summary, results, _ = load_run(request, run_id)
        return {**summary, "results": results}

    @app.get("/api/v1/checks/{key:path}/history", tags=["checks"])
    def check_history(request: Request, key: str, project: str | None = None, branch: str | None = None,
                      limit: int = 200) -> dict[str, Any]:
        """One check's results over the project's runs (``key``: a result's ``key`` in the JSON), oldest first."""
        proj = read_project(request, project) if project is not None else who(request, "read", None)[1]
        with Session(engine) as s:
            q = select(db.ResultRow, db.RunRow, db.CheckRow).join(db.ResultRow.check).join(db.ResultRow.run) \
                .where(db.CheckRow.key == key, db.project_clause(*proj.key))
            if branch is not None:
                q = q.where(db.RunRow.branch == branch)
            rows = s.execute(q.order_by(db.RunRow.created.desc(), db.RunRow.id.desc())
                             .limit(max(1, min(limit, 5000)))).all()
        if not rows:
            raise HTTPException(404, "no result of this check in the project")
        return {"project": proj.name, "key": key, "history": [
            {"run": r.id, "created": r.created.isoformat() if r.created else None, "commit": r.commit,
             "branch": r.branch, "status": x.status, "passed": x.passed, "p_value": x.p_value,
             "statistic": x.statistic, "dof": x.dof, "alpha": x.alpha, "samples": x.samples,
             "min_detectable_effect": x.min_detectable_effect, "runtime_s": x.runtime_s, "check_id": c.id}
            for x, r, c in reversed(rows)]}

    def record_upload(p: Principal, meta: dict[str, str | None], results_bytes: bytes, report: bytes | None
                      ) -> tuple[int, int]:
        """Record an upload (in a worker thread); returns (status code, run id)."""
        digest = hashlib.sha256()
        for part in (results_bytes, report or b"", json.dumps([meta.get(k) for k in UPLOAD_FIELDS]).encode()):
            digest.update(hashlib.sha256(part).digest())
        body_sha = digest.hexdigest()
        client_id = meta["run_id"] or uuid.uuid4().hex
        with Session(engine) as s:
            prev = s.scalar(select(db.UploadRow).where(db.UploadRow.project_id == p.project_id,
                                                       db.UploadRow.client_id == client_id))
        if prev is not None:
            if prev.body_sha256 != body_sha:
                raise HTTPException(409, f"run id {client_id!r} was uploaded before with a different body")
            return 200, prev.run_id
        try:
            data = json.loads(results_bytes)
            if not isinstance(data, dict) or not isinstance(data.get("results"), list):
                raise ValueError("not a results JSON (no 'results' list)")
            run = RunResult.from_dict(data)
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            raise HTTPException(422, f"the results: {type(exc).__name__}: {str(exc)[:300]}") from None
        if run.interrupted:
            raise HTTPException(422, "an interrupted run is not recorded (as with --db)")
        try:
            db.validate_record_values(commit=meta["commit"], branch=meta["branch"], plan=run.plan)
        except BsdfcheckError as exc:
            raise HTTPException(422, str(exc)) from None
        report_dir = None
        if report:
            report_dir = f"{p.project_id}/{uuid.uuid4().hex}"
            try:
                extract_report(report, reports_root / report_dir, cfg.max_archive_files, cfg.max_archive_bytes)
            except ArchiveRefused as exc:
                raise HTTPException(413 if exc.too_large else 400, f"report archive refused: {exc}") from None
        try:
            rid = db.record_run(url, run, commit=meta["commit"], branch=meta["branch"], machine=None,
                                gate=None, project_id=p.project_id, commit_message=meta["commit_message"],
                                author=meta["author"],
                                upload=db.UploadKey(p.project_id, client_id, body_sha, report_dir))
        except db.DuplicateUpload as dup:  # a concurrent upload of the same id won
            if report_dir:
                shutil.rmtree(reports_root / report_dir, ignore_errors=True)
            if dup.body_sha256 != body_sha:
                raise HTTPException(409, f"run id {client_id!r} was uploaded before with a different body") from None
            return 200, dup.run_id
        except BaseException:
            if report_dir:
                shutil.rmtree(reports_root / report_dir, ignore_errors=True)
            raise
        return 201, rid

    @app.post("/api/v1/runs", tags=["runs"], status_code=201, responses={
        200: {"description": "the same run id and body were uploaded before: that run"},
        409: {"description": "the run id was uploaded before with a different body"},
        413: {"description": "request or report archive too large"}})
    async def upload_run(request: Request, run_id: str | None = None, commit: str | None = None,
                         branch: str | None = None, commit_message: str | None = None,
                         author: str | None = None) -> Any:
        """Record a run: the body is a results JSON exactly as ``--json`` writes it, or multipart with the
        parts ``results`` (that JSON) and ``report`` (the ``--report`` folder as a .tar.gz) and the metadata
        as fields. ``run_id`` (chosen by the client) makes the upload idempotent."""
        p, _ = await run_in_threadpool(who, request, "write", None)
        meta: dict[str, str | None] = {"run_id": run_id, "commit": commit, "branch": branch,
                                       "commit_message": commit_message, "author": author}
        ctype = request.headers.get("content-type", "")
        report: bytes | None = None
        if ctype.startswith("multipart/form-data"):
            form = await request.form(max_files=2, max_fields=len(UPLOAD_FIELDS) + 2,
                                      max_part_size=cfg.max_request_bytes)
            part = form.get("results")
            if part is None:
                raise HTTPException(422, "a multipart upload needs a 'results' part (the --json file)")
            results_bytes = part.encode() if isinstance(part, str) else await part.read()
            rep = form.get("report")
            if rep is not None:
                report = rep.encode() if isinstance(rep, str) else await rep.read()
            for k in UPLOAD_FIELDS:
                v = form.get(k)
                if isinstance(v, str) and v:
                    meta[k] = v
        else:
            results_bytes = await request.body()
        if meta["run_id"] is not None and not CLIENT_ID.match(meta["run_id"]):
            raise HTTPException(422, "run_id: 1 to 128 of A-Z a-z 0-9 . _ : @ -")
        status, rid = await run_in_threadpool(record_upload, p, meta, results_bytes, report)
        return JSONResponse({"id": rid, "run_id": meta["run_id"], "created": status == 201,
                             "url": pages.run_url(p.project, rid)}, status_code=status)

    # --- jobs ---------------------------------------------------------------------------
    @app.post("/api/v1/jobs", tags=["jobs"], status_code=202)
    async def submit_job(request: Request) -> Any:
        """Run a plan on the server (admin): ``{"adapter": NAME from the server's configuration,
        "materials": [...], "wi": [[theta, phi], ...], "checks": [...], "samples": N, "seed": S,
        "alpha": A, "options": {...}, "branch": B}``; never code or a path."""
        p, _ = await run_in_threadpool(who, request, "admin", None)
        try:
            body = json.loads(await request.body())
            req = parse_job_request(body, cfg)
        except (ValueError, JobRequestError) as exc:
            raise HTTPException(422, str(exc)) from None
        job_id = await run_in_threadpool(jobs.submit, p.project_id, req)
        return JSONResponse({"id": job_id, "status": "queued", "url": f"/api/v1/jobs/{job_id}"}, status_code=202)

    def job_json(j: Any, project: str, cancels: frozenset[int]) -> dict[str, Any]:
        """A job row as JSON; ``cancels``: :meth:`JobRunner.cancels_requested`, taken before the row was read."""
        return {"id": j.id, "project": project, "status": j.status, "done": j.done, "total": j.total,
                "run": j.run_id, "run_url": pages.run_url(project, j.run_id) if j.run_id else None,
                "error": j.error, "request": j.request, "created": j.created.isoformat() if j.created else None,
                "started": j.started.isoformat() if j.started else None,
                "finished": j.finished.isoformat() if j.finished else None,
                "cancel_requested": j.status == "running" and j.id in cancels,
                "url": f"/api/v1/jobs/{j.id}"}

    def load_job(request: Request, job_id: int, need: str) -> tuple[Principal, Project]:
        """Authorize ``need`` on the job's project (404: no such job, or another project's)."""
        with Session(engine) as s:
            j = s.get(db.JobRow, job_id)
            proj = project_by_id(s, j.project_id) if j is not None else None
        # authorized with no session open (see who)
        if proj is None:
            who(request, "read", None)
            raise HTTPException(404, "not found")
        return who(request, need, proj)

    @app.get("/api/v1/jobs", tags=["jobs"])
    def list_jobs(request: Request, project: str | None = None, status: str | None = None, limit: int = 50,
                  offset: int = 0) -> dict[str, Any]:
        """The project's jobs, newest first; ``status``: one or several (comma-separated) of queued,
        running, done, failed, cancelled. ``limit``/``offset`` and ``project`` as for ``/api/v1/runs``."""
        wanted = None if status is None else sorted({x.strip() for x in status.split(",") if x.strip()})
        if wanted is not None and (not wanted or set(wanted) - set(STATUSES)):
            raise HTTPException(422, f"status {status!r}: one or several (comma-separated) of {', '.join(STATUSES)}")
        proj = read_project(request, project) if project is not None else who(request, "read", None)[1]
        limit = max(1, min(limit, 1000))
        where = [db.JobRow.project_id == proj.id]
        if wanted is not None:
            where.append(db.JobRow.status.in_(wanted))
        cancels = jobs.cancels_requested()  # before the rows (JobRunner.cancels_requested)
        with Session(engine) as s:
            rows = s.scalars(select(db.JobRow).where(*where).order_by(db.JobRow.created.desc(), db.JobRow.id.desc())
                             .limit(limit).offset(max(offset, 0))).all()
            total = s.scalar(select(func.count()).select_from(db.JobRow).where(*where)) or 0
            listed = [job_json(j, proj.name, cancels) for j in rows]
        return {"project": proj.name, "total": total, "jobs": listed}

    def job_now(job_id: int, project: str) -> dict[str, Any]:
        """:func:`job_json` of the job's row as it is now (404 if it is gone)."""
        cancels = jobs.cancels_requested()  # before the row (JobRunner.cancels_requested)
        with Session(engine) as s:
            j = s.get(db.JobRow, job_id)
            job = None if j is None else job_json(j, project, cancels)
        if job is None:
            raise HTTPException(404, "not found")
        return job

    @app.get("/api/v1/jobs/{job_id}", tags=["jobs"])
    def get_job(request: Request, job_id: int) -> dict[str, Any]:
        """A job's status (queued, running, done, failed, cancelled), progress and, when done, its run."""
        _, proj = load_job(request, job_id, "read")
        return job_now(job_id, proj.name)

    @app.post("/api/v1/jobs/{job_id}/cancel", tags=["jobs"], responses={
        200: {"description": "the job was queued: it is cancelled and never runs"},
        202: {"description": "the job is running: it stops at its next check boundary and becomes cancelled"},
        409: {"description": "the job has ended (done, failed or cancelled)"}})
    def cancel_job(request: Request, job_id: int) -> Any:
        """Cancel a job (admin): a queued job becomes ``cancelled`` at once; a running one stops at its next
        check boundary (``cancel_requested`` meanwhile), keeps its ``done`` count and records no run."""
        _, proj = load_job(request, job_id, "admin")
        try:
            now = jobs.cancel(job_id)
        except JobCancelError as exc:
            raise HTTPException(409, str(exc)) from None
        except KeyError:
            raise HTTPException(404, "not found") from None
        return JSONResponse(job_now(job_id, proj.name), status_code=200 if now == "cancelled" else 202)

    # --- pages --------------------------------------------------------------------------
    def html(text: str, csp: str | None = None) -> HTMLResponse:
        return HTMLResponse(text, headers={"Content-Security-Policy": csp or pages.dashboard_csp(),
                                           "Cache-Control": "no-store"})

    @app.get("/", include_in_schema=False)
    def index(request: Request) -> HTMLResponse:
        mine: Principal | None = auth.authenticate(token_of(request) or "") if token_of(request) else None
        with Session(engine) as s:
            rows = s.execute(select(db.ProjectRow.name, db.ProjectRow.public, db.ProjectRow.id)
                             .order_by(db.ProjectRow.name)).all()
        shown = [(n, bool(pub)) for n, pub, pid in rows if pub or (mine is not None and mine.project_id == pid)]
        return html(pages.index_page(shown))

    def branches_of(proj: Project) -> list[str]:
        with Session(engine) as s:
            return sorted(b for b in s.scalars(select(db.RunRow.branch).where(db.project_clause(*proj.key))
                                               .distinct()) if b)

    @app.get("/p/{project}/", include_in_schema=False)
    def project_dashboard(request: Request, project: str, branch: str | None = None,
                          last: int | None = None) -> HTMLResponse:
        proj = read_project(request, project, html_page=True)
        history = db.load_history(url, limit_runs=last or 200, project=proj.key, branch=branch)
        with_reports(history, proj)
        return html(pages.project_page(proj.name, history, branches_of(proj), branch))

    def with_reports(history: dict[str, Any], proj: Project) -> None:
        ids = [r["id"] for r in history["runs"]]
        if not ids:
            return
        with Session(engine) as s:
            have = set(s.scalars(select(db.UploadRow.run_id).where(db.UploadRow.run_id.in_(ids),
                                                                   db.UploadRow.report_dir.is_not(None))))
        for r in history["runs"]:
            if r["id"] in have:
                r["report_url"] = pages.report_url(proj.name, r["id"])

    @app.get("/p/{project}/checks/{check_id}", include_in_schema=False)
    def check_dashboard(request: Request, project: str, check_id: int) -> HTMLResponse:
        proj = read_project(request, project, html_page=True)
        history = db.load_history(url, limit_runs=500, project=proj.key, check_id=check_id)
        if not history["runs"]:
            raise HTTPException(404, "not found")
        with_reports(history, proj)
        return html(pages.check_page(proj.name, history, branches_of(proj)))

    @app.get("/p/{project}/runs/{run_id}", include_in_schema=False)
    def run_view(request: Request, project: str, run_id: int) -> HTMLResponse:
        proj, summary, results, up = load_run(request, run_id, html_page=True, project=project)
        return html(pages.run_page(proj.name, summary, results, bool(up and up.report_dir)))

    @app.get("/p/{project}/runs/{run_id}/report/{path:path}", include_in_schema=False)
    def report_file(request: Request, project: str, run_id: int, path: str = "") -> Any:
        _, _, _, up = load_run(request, run_id, html_page=True, project=project)
        if up is None or not up.report_dir:
            raise HTTPException(404, "this run has no uploaded report")
        root = (reports_root / up.report_dir).resolve()
        target = (root / (path or "index.html")).resolve()
        if target.is_dir():
            target = target / "index.html"
        if not target.is_relative_to(root) or not target.is_file():
            raise HTTPException(404, "not found")
        return FileResponse(target, headers={"Content-Security-Policy": pages.REPORT_CSP,
                                             "Cache-Control": "no-store"})

    app.add_middleware(BodyLimit, max_bytes=cfg.max_request_bytes)
    return app
