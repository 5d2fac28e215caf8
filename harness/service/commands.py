"""The service on the command line: ``serve``, ``token``, ``project`` and the ``--upload`` output.

Building the parser imports nothing heavy; each command imports FastAPI, uvicorn, SQLAlchemy or
argon2 when it runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import uuid
from typing import Any

from ..results import RunResult
from ..safetext import say

DEFAULT_PORT = 8765


# --- --upload ------------------------------------------------------------------------------
def add_upload_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--upload`` flags of ``check``, ``run`` and ``scene``."""
    g = p.add_argument_group("verification service")
    g.add_argument("--upload", default=None, metavar="URL",
                   help="send the run to `bsdfcheck serve` at URL (token: $BSDFCHECK_TOKEN); a failed upload "
                        "exits 2 after the other outputs")
    g.add_argument("--upload-id", default=None, metavar="ID",
                   help="the run's id for the server (default: $BSDFCHECK_UPLOAD_ID, else a new UUID); an upload "
                        "sent twice with the same id is recorded once")
    g.add_argument("--commit-message", default=None, help="commit message to send (default: $CI_COMMIT_TITLE, git)")
    g.add_argument("--author", default=None, help="commit author to send (default: $CI_COMMIT_AUTHOR, git)")


def check_upload_before_run(args: argparse.Namespace) -> None:
    """A malformed ``--upload`` URL is refused before the run (exit 2)."""
    if getattr(args, "upload", None):
        from .client import check_url

        check_url(args.upload)


def upload_output(run: RunResult, args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``--upload`` output: the run, with the report folder when ``--report`` wrote one.

    An incomplete (interrupted) run is not uploaded, as ``--db`` does not record it.
    """
    if not getattr(args, "upload", None):
        return None
    from ..errors import mask_credentials
    from ..provenance import detect_author, detect_branch, detect_commit, detect_commit_message
    from .client import upload

    where = mask_credentials(args.upload)
    if run.interrupted:
        say(f"bsdfcheck: run interrupted: not uploaded to {where}", flush=True)
        return None
    meta = {"run_id": args.upload_id or os.environ.get("BSDFCHECK_UPLOAD_ID") or uuid.uuid4().hex,
            "commit": detect_commit(getattr(args, "commit", None)),
            "branch": detect_branch(getattr(args, "branch", None)),
            "commit_message": detect_commit_message(args.commit_message), "author": detect_author(args.author)}
    body = json.dumps(run.to_dict(), indent=1, allow_nan=False).encode()
    answer = upload(body, args.upload, meta, report_dir=getattr(args, "report", None))
    again = "" if answer.get("created", True) else " (uploaded before: the same run)"
    say(f"bsdfcheck: uploaded run #{answer.get('id')} to {where}{again}", flush=True)
    return answer


# --- serve ---------------------------------------------------------------------------------
def add_serve_command(sub: argparse._SubParsersAction) -> None:
    """``bsdfcheck serve --db URL [--host H] [--port P] [--config serve.toml]``."""
    p = sub.add_parser("serve", help="the verification service: REST API, live dashboard, jobs (docs/service.md)")
    p.add_argument("--db", default="results.sqlite", metavar="URL",
                   help="results database (default results.sqlite; postgresql+psycopg://... for a team)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT})")
    p.add_argument("--config", default=None, metavar="TOML", help="serve.toml: limits, adapters of jobs")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Run the service until interrupted."""
    import uvicorn

    from .. import db
    from ..errors import BadInputError
    from .app import create_app
    from .config import load_config

    if not 0 <= args.port <= 65535:
        raise BadInputError("--port", args.port, "0..65535")
    cfg = load_config(args.config)
    app = create_app(db.normalize_url(args.db), cfg)
    say(f"bsdfcheck serve: {db.safe_url(db.normalize_url(args.db))} on http://{args.host}:{args.port}", flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, proxy_headers=True,
                server_header=False)
    return 0


# --- token, project ------------------------------------------------------------------------
def add_token_command(sub: argparse._SubParsersAction) -> None:
    """``bsdfcheck token create|list|revoke``."""
    p = sub.add_parser("token", help="API tokens of the verification service")
    tsub = p.add_subparsers(dest="token_command", metavar="ACTION", required=True)
    c = tsub.add_parser("create", help="create a token (printed once)")
    c.add_argument("--db", required=True, metavar="URL")
    c.add_argument("--project", required=True)
    c.add_argument("--role", required=True, choices=("read", "write", "admin"))
    c.add_argument("--name", default=None, help="a note: who or what uses it")
    c.set_defaults(func=cmd_token_create)
    ls = tsub.add_parser("list", help="list tokens (prefixes, never the tokens)")
    ls.add_argument("--db", required=True, metavar="URL")
    ls.add_argument("--project", default=None)
    ls.add_argument("--json", action="store_true", help="as JSON")
    ls.set_defaults(func=cmd_token_list)
    r = tsub.add_parser("revoke", help="revoke a token at once")
    r.add_argument("token", metavar="ID_OR_PREFIX")
    r.add_argument("--db", required=True, metavar="URL")
    r.set_defaults(func=cmd_token_revoke)


def cmd_token_create(args: argparse.Namespace) -> int:
    """Create a token; print it (stdout) and what it is (stderr)."""
    from .auth import create_token

    text, info = create_token(args.db, args.project, args.role, args.name)
    say(f"bsdfcheck: token #{info['id']} for project {info['project']} ({info['role']}); it is shown only now:",
        file=sys.stderr)
    say(text)
    return 0


def cmd_token_list(args: argparse.Namespace) -> int:
    """List the tokens."""
    from .auth import list_tokens

    rows = list_tokens(args.db, args.project)
    if args.json:
        say(json.dumps(rows, indent=1))
        return 0
    for r in rows:
        state = f"revoked {r['revoked'][:19]}" if r["revoked"] else "active"
        say(f"{r['id']:>4} {r['prefix']} {r['project']:20s} {r['role']:6s} {state:28s} {r['name'] or ''}")
    return 0


def cmd_token_revoke(args: argparse.Namespace) -> int:
    """Revoke a token."""
    from .auth import revoke_token

    info = revoke_token(args.db, args.token)
    say(f"bsdfcheck: token #{info['id']} ({info['prefix']}, project {info['project']}) revoked")
    return 0


def add_project_command(sub: argparse._SubParsersAction) -> None:
    """``bsdfcheck project set-public NAME [--private]``."""
    p = sub.add_parser("project", help="projects of the verification service")
    psub = p.add_subparsers(dest="project_command", metavar="ACTION", required=True)
    s = psub.add_parser("set-public", help="let anyone read the project's runs and dashboard (--private: undo)")
    s.add_argument("project")
    s.add_argument("--db", required=True, metavar="URL")
    s.add_argument("--private", action="store_true", help="make it private again")
    s.set_defaults(func=cmd_project_set_public)


def cmd_project_set_public(args: argparse.Namespace) -> int:
    """Make a project public (or private)."""
    from .auth import set_public

    set_public(args.db, args.project, not args.private)
    say(f"bsdfcheck: project {args.project} is {'private' if args.private else 'public (read-only without a token)'}")
    return 0
