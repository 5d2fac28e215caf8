"""Project-scoped API tokens: created, listed and revoked on the command line, checked per request.

A token is ``bsdf_<prefix>_<secret>``: the 12 hex digits of the prefix find the row, the whole
token is checked against its argon2id hash (``argon2-cffi``'s :class:`PasswordHasher` defaults,
RFC 9106); only the hash and the prefix are stored, and the token is printed once. Roles are
ordered ``read`` < ``write`` < ``admin``: ``read`` sees the project's runs, ``write`` uploads
them (CI), ``admin`` also runs jobs on the server. A verified token is remembered by the SHA-256
of its text for the life of the :class:`Authenticator` (argon2 is slow on purpose); its row is
still read on every request, so a revocation takes effect at once.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import re
import secrets
import threading
from dataclasses import dataclass
from typing import Any

from ..errors import BadInputError

ROLES = ("read", "write", "admin")
PROJECT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
TOKEN = re.compile(r"^bsdf_([0-9a-f]{12})_([A-Za-z0-9_-]{20,100})$")


def role_allows(role: str, needed: str) -> bool:
    """``role`` is ``needed`` or above it (read < write < admin)."""
    return ROLES.index(role) >= ROLES.index(needed)


def check_project_name(name: str) -> str:
    """A project name: letters, digits, ``.``, ``_``, ``-``; at most 64 characters (exit 2 otherwise)."""
    if not isinstance(name, str) or not PROJECT_NAME.match(name):
        raise BadInputError("--project", name, "a name of letters, digits, '.', '_', '-' (at most 64, "
                                               "starting with a letter or digit)")
    return name


def _now() -> _dt.datetime:
    return _dt.datetime.now(_dt.UTC)


def get_or_create_project(session: Any, name: str) -> Any:
    """The ``projects`` row named ``name``, created (private) when missing."""
    from sqlalchemy import select

    from ..db import ProjectRow

    row = session.scalar(select(ProjectRow).where(ProjectRow.name == name))
    if row is None:
        row = ProjectRow(name=name, public=False, created=_now())
        session.add(row)
        session.flush()
    return row


def create_token(url: str, project: str, role: str, name: str | None = None) -> tuple[str, dict[str, Any]]:
    """Create a token of ``role`` for ``project`` (the project is created when missing).

    Returns the token text (shown once; it is not stored) and the row as :func:`list_tokens` shows it.
    """
    from argon2 import PasswordHasher
    from sqlalchemy.orm import Session

    from .. import db

    check_project_name(project)
    if role not in ROLES:
        raise BadInputError("--role", role, f"one of {', '.join(ROLES)}")
    prefix = secrets.token_hex(6)
    text = f"bsdf_{prefix}_{secrets.token_urlsafe(32)}"
    digest = PasswordHasher().hash(text)
    engine = db.get_engine(url)
    with db.database_errors(url, "create a token in"), \
            engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
        proj = get_or_create_project(s, project)
        row = db.TokenRow(project_id=proj.id, role=role, prefix=prefix, hash=digest, name=name, created=_now())
        s.add(row)
        s.flush()
        info = _token_info(row, proj.name)
    return text, info


def _token_info(row: Any, project: str) -> dict[str, Any]:
    return {"id": row.id, "project": project, "role": row.role, "prefix": row.prefix, "name": row.name,
            "created": row.created.isoformat() if row.created else None,
            "revoked": row.revoked.isoformat() if row.revoked else None}


def list_tokens(url: str, project: str | None = None) -> list[dict[str, Any]]:
    """Every token (of ``project``), oldest first: id, project, role, prefix, name, created, revoked."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from .. import db

    q = select(db.TokenRow, db.ProjectRow.name).join(db.ProjectRow, db.ProjectRow.id == db.TokenRow.project_id)
    if project is not None:
        q = q.where(db.ProjectRow.name == project)
    with db.database_errors(url, "list the tokens of"), Session(db.get_engine(url)) as s:
        return [_token_info(t, p) for t, p in s.execute(q.order_by(db.TokenRow.id)).all()]


#: The largest token id (``tokens.id`` is a 32-bit integer column on PostgreSQL).
TOKEN_ID_MAX = 2**31 - 1


def revoke_token(url: str, ident: str) -> dict[str, Any]:
    """Revoke the token with id or prefix ``ident``; returns its row. Exit 2 when there is none."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from .. import db

    engine = db.get_engine(url)
    with db.database_errors(url, "revoke a token in"), \
            engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
        # The prefix first: 12 hex digits can be all decimal digits, a number beyond the id column's range
        # (PostgreSQL's integer: an error, not a miss); then the id.
        row = s.scalar(select(db.TokenRow).where(db.TokenRow.prefix == ident))
        if row is None and ident.isdigit() and int(ident) <= TOKEN_ID_MAX:
            row = s.get(db.TokenRow, int(ident))
        if row is None:
            raise BadInputError("token", ident, "the id or prefix of a token (bsdfcheck token list)")
        if row.revoked is None:
            row.revoked = _now()
        proj = s.get(db.ProjectRow, row.project_id)
        return _token_info(row, proj.name if proj else "?")


def set_public(url: str, project: str, public: bool) -> None:
    """Make ``project``'s runs and dashboard readable without a token (or private again)."""
    from sqlalchemy.orm import Session

    from .. import db

    check_project_name(project)
    engine = db.get_engine(url)
    with db.database_errors(url, "change the project in"), \
            engine.connect().execution_options(bsdfcheck_write=True) as conn, Session(bind=conn) as s, s.begin():
        get_or_create_project(s, project).public = public


@dataclass(frozen=True)
class Principal:
    """Who a request is: the token's project and role (``token_id`` None: anonymous, public read)."""

    project_id: int
    project: str
    role: str
    token_id: int | None


class Authenticator:
    """Checks tokens against the database; remembers verified ones (see the module docstring)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self._verified: dict[str, int] = {}
        self._lock = threading.Lock()

    def authenticate(self, text: str) -> Principal | None:
        """The principal of a token, or ``None`` (unknown, malformed, revoked or wrong)."""
        from argon2 import PasswordHasher
        from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
        from sqlalchemy import select
        from sqlalchemy.orm import Session

        from .. import db

        m = TOKEN.match(text or "")
        if m is None:
            return None
        key = hashlib.sha256(text.encode()).hexdigest()
        with Session(db.get_engine(self.url)) as s:
            row = s.scalar(select(db.TokenRow).where(db.TokenRow.prefix == m.group(1)))
            if row is None or row.revoked is not None:
                return None
            with self._lock:
                known = self._verified.get(key) == row.id
            if not known:
                try:
                    PasswordHasher().verify(row.hash, text)
                except (VerifyMismatchError, VerificationError, InvalidHashError):
                    return None
                with self._lock:
                    self._verified[key] = row.id
            proj = s.get(db.ProjectRow, row.project_id)
            if proj is None:
                return None
            return Principal(project_id=proj.id, project=proj.name, role=row.role, token_id=row.id)
