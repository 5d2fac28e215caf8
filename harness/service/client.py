"""The ``--upload URL`` client: sends a finished run to ``bsdfcheck serve`` (standard library only).

``POST URL/api/v1/runs`` as multipart: the results JSON (what ``--json`` writes), the ``--report``
folder as a ``.tar.gz`` when there is one, and the commit, branch, commit message, author and a
run id chosen here (``--upload-id``, else ``$BSDFCHECK_UPLOAD_ID``, else a fresh UUID), so a retried
upload is recorded once. The token is ``$BSDFCHECK_TOKEN``. Network errors, timeouts, 429 and 5xx
answers are retried with exponential backoff (0.5 s, doubling, with jitter; :data:`TRIES` tries,
``$BSDFCHECK_UPLOAD_TRIES``);
any other answer is final. Failing raises :class:`UploadError` (exit 2, after the other outputs).
"""

from __future__ import annotations

import io
import json
import os
import random
import tarfile
import time
import urllib.error
import urllib.request
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlencode, urlsplit

from ..errors import EXIT_BAD_INPUT, BadInputError, BsdfcheckError, mask_credentials

TRIES = 5
TIMEOUT_S = 60.0
TOKEN_ENV = "BSDFCHECK_TOKEN"
#: Environment variable overriding :data:`TRIES` (an integer >= 1).
TRIES_ENV = "BSDFCHECK_UPLOAD_TRIES"


def tries_from_env() -> int:
    """``$BSDFCHECK_UPLOAD_TRIES``, else :data:`TRIES` (exit 2 for a value that is not an integer >= 1)."""
    text = os.environ.get(TRIES_ENV, "").strip()
    if not text:
        return TRIES
    if not text.isdigit() or int(text) < 1:
        raise UploadError(f"invalid ${TRIES_ENV} = {text!r}; allowed: an integer >= 1")
    return int(text)


class UploadError(BsdfcheckError):
    """The run could not be uploaded (exit 2; the gate's verdict is unchanged)."""

    exit_code = EXIT_BAD_INPUT


def check_url(url: str) -> str:
    """An ``http(s)://`` base URL of the service (exit 2 otherwise)."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise BadInputError("--upload", mask_credentials(url), "the service's http:// or https:// URL")
    return url


def runs_endpoint(url: str) -> str:
    """``URL/api/v1/runs`` (``URL`` may already end with it)."""
    base = check_url(url).rstrip("/")
    return base if base.endswith("/api/v1/runs") else f"{base}/api/v1/runs"


def tar_report(folder: str | Path) -> bytes:
    """The report folder as ``.tar.gz`` bytes: regular files and folders only (links are left out)."""
    root = Path(folder)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for path in sorted(root.rglob("*")):
            if path.is_symlink() or not (path.is_file() or path.is_dir()):
                continue
            tf.add(path, arcname=path.relative_to(root).as_posix(), recursive=False)
    return buf.getvalue()


def multipart(fields: dict[str, str], files: dict[str, tuple[str, bytes, str]]) -> tuple[bytes, str]:
    """A ``multipart/form-data`` body and its content type (RFC 7578)."""
    boundary = f"bsdfcheck-{uuid.uuid4().hex}"
    out = io.BytesIO()
    for name, value in fields.items():
        out.write(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n".encode())
        out.write(value.encode("utf-8") + b"\r\n")
    for name, (filename, data, ctype) in files.items():
        out.write(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{filename}\"\r\n"
                  f"Content-Type: {ctype}\r\n\r\n".encode())
        out.write(data + b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


def _detail(body: bytes) -> str:
    try:
        d = json.loads(body).get("detail")
    except (ValueError, AttributeError):
        d = None
    text = d if isinstance(d, str) else body.decode("utf-8", "replace")
    return " ".join(text.split())[:300]


def post(url: str, body: bytes, content_type: str, token: str, tries: int = TRIES, timeout: float = TIMEOUT_S,
         sleep: Callable[[float], None] = time.sleep) -> tuple[int, dict[str, Any]]:
    """POST with retries; returns the final status and the decoded JSON answer.

    Raises
    ------
    UploadError
        Every try failed on the network or with 429/5xx, or the server refused the request (4xx).
    """
    rng = random.Random()
    where = mask_credentials(url)
    last = ""
    for attempt in range(1, tries + 1):
        req = urllib.request.Request(url, data=body, method="POST", headers={
            "Content-Type": content_type, "Authorization": f"Bearer {token}", "Accept": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=timeout) as resp:  # noqa: S310 - http(s) checked above
                payload = resp.read()
                return resp.status, json.loads(payload or b"{}")
        except urllib.error.HTTPError as exc:
            payload = exc.read()
            if exc.code != 429 and exc.code < 500:
                raise UploadError(f"cannot upload to {where}: HTTP {exc.code}: {_detail(payload)}") from None
            last = f"HTTP {exc.code}: {_detail(payload)}"
        except (urllib.error.URLError, OSError, ValueError) as exc:  # refused, reset, timeout, bad answer
            reason = getattr(exc, "reason", exc)
            last = f"{type(reason).__name__}: {reason}" if not isinstance(reason, str) else reason
        if attempt < tries:
            sleep(0.5 * 2 ** (attempt - 1) * (1.0 + rng.random()))
    raise UploadError(f"cannot upload to {where} after {tries} tries: {last}")


def upload(results_json: bytes, url: str, meta: dict[str, str | None], report_dir: str | Path | None = None,
           token: str | None = None, tries: int | None = None, timeout: float = TIMEOUT_S,
           sleep: Callable[[float], None] = time.sleep) -> dict[str, Any]:
    """Upload a run (``results_json``: the ``--json`` text); returns the server's answer.

    ``meta`` holds ``run_id``, ``commit``, ``branch``, ``commit_message``, ``author`` (None: not sent).
    """
    token = token if token is not None else os.environ.get(TOKEN_ENV, "")
    if not token.strip():
        raise UploadError(f"cannot upload to {mask_credentials(url)}: no token (set ${TOKEN_ENV} to a token "
                          "with the write role: bsdfcheck token create)")
    endpoint = runs_endpoint(url)
    files = {"results": ("results.json", results_json, "application/json")}
    if report_dir is not None and Path(report_dir).is_dir():
        files["report"] = ("report.tar.gz", tar_report(report_dir), "application/gzip")
    fields = {k: v for k, v in meta.items() if v}
    body, ctype = multipart(fields, files)
    query = urlencode({"run_id": meta["run_id"]}) if meta.get("run_id") else ""
    status, answer = post(f"{endpoint}?{query}" if query else endpoint, body, ctype, token.strip(),
                          tries_from_env() if tries is None else tries, timeout, sleep)
    answer["status"] = status
    return answer
