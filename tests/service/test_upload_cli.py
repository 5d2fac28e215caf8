"""``--upload URL`` end to end: ``bsdfcheck check`` sending to a real server, a server that is down, retries."""

from __future__ import annotations

import contextlib
import http.server
import json
import threading

import httpx
import pytest

from bsdfcheck import db
from bsdfcheck.service import client
from tests.conftest import run_cli
from tests.gate_helpers import ANISO, FAST, ISO, adapter_file
from tests.service.server import Server, free_port


@pytest.fixture(scope="module")
def sqlite_server(tmp_path_factory):
    s = Server(f"sqlite:///{tmp_path_factory.mktemp('db') / 'results.sqlite'}", tmp_path_factory.mktemp("serve"))
    yield s
    s.stop()
    db.dispose_engines()


@pytest.fixture(scope="module")
def write_token(sqlite_server):
    from bsdfcheck.service.auth import create_token

    return create_token(sqlite_server.db_url, "ci", "write")[0]


def _env(token: str | None, **extra: str) -> dict[str, str]:
    env = {"BSDFCHECK_TOKEN": token or "", "GITHUB_SHA": "", "CI_COMMIT_SHA": "", "BSDFCHECK_UPLOAD_ID": ""}
    env.update(extra)
    return env


def test_check_uploads_the_run_with_its_report(sqlite_server, write_token, tmp_path):
    p = run_cli("check", "--material", ISO, "--wi-theta", "0,45", *FAST, "--json", str(tmp_path / "r.json"),
                "--report", str(tmp_path / "report"), "--upload", sqlite_server.url, "--upload-id", "ci-42-1",
                "--commit", "abc123", "--branch", "main", "--commit-message", "sampler: fix the jacobian",
                "--author", "Grace", env=_env(write_token))
    assert p.returncode == 0, p.stderr
    assert "uploaded run #" in p.stdout
    runs = httpx.get(f"{sqlite_server.url}/api/v1/runs", headers={"Authorization": f"Bearer {write_token}"},
                     timeout=30).json()["runs"]
    mine = [r for r in runs if r["run_id"] == "ci-42-1"]
    assert len(mine) == 1
    r = mine[0]
    assert (r["commit"], r["branch"], r["commit_message"], r["author"], r["passed"], r["n_results"]) == \
        ("abc123", "main", "sampler: fix the jacobian", "Grace", True, 2)
    assert r["report_url"]
    page = httpx.get(f"{sqlite_server.url}{r['report_url']}", headers={"Authorization": f"Bearer {write_token}"},
                     timeout=30)
    assert page.status_code == 200 and page.text == (tmp_path / "report" / "index.html").read_text()
    # the same id again with another run's body: refused (409), exit 2, the verdict lines unchanged
    again = run_cli("check", "--material", ISO, *FAST, "--upload", sqlite_server.url, "--upload-id", "ci-42-1",
                    env=_env(write_token))
    assert again.returncode == 2
    assert "HTTP 409" in again.stderr and "Traceback" not in again.stderr
    assert "1/1 checks passed" in again.stdout


def test_a_failed_check_keeps_exit_1_when_the_upload_works(sqlite_server, write_token, tmp_path):
    spec = adapter_file(tmp_path, planted=True)
    p = run_cli("check", "--adapter", spec, "--material", ANISO, *FAST, "--upload", sqlite_server.url,
                env=_env(write_token))
    assert p.returncode == 1, p.stdout + p.stderr
    assert "uploaded run #" in p.stdout


def test_a_server_that_is_down_exits_2_after_the_other_outputs(tmp_path):
    down = f"http://127.0.0.1:{free_port()}"
    p = run_cli("check", "--material", ISO, *FAST, "--json", str(tmp_path / "r.json"), "--junit",
                str(tmp_path / "j.xml"), "--upload", down, env=_env("bsdf_000000000000_" + "x" * 40,
                                                                    BSDFCHECK_UPLOAD_TRIES="2"))
    assert p.returncode == 2, p.stdout + p.stderr
    assert json.loads((tmp_path / "r.json").read_text())["passed"] is True
    assert (tmp_path / "j.xml").is_file()
    assert "PASS" in p.stdout and "1/1 checks passed" in p.stdout  # the verdict output is unchanged
    assert "the upload output failed: cannot upload to" in p.stderr and "after 2 tries" in p.stderr
    assert "Traceback" not in p.stderr


def test_no_token_and_a_bad_url(tmp_path, sqlite_server):
    p = run_cli("check", "--material", ISO, *FAST, "--json", str(tmp_path / "r.json"), "--upload", sqlite_server.url,
                env=_env(None))
    assert p.returncode == 2 and "BSDFCHECK_TOKEN" in p.stderr and (tmp_path / "r.json").is_file()
    bad = run_cli("check", "--material", ISO, *FAST, "--json", str(tmp_path / "b.json"), "--upload", "ftp://x",
                  env=_env("t"))
    assert bad.returncode == 2 and "--upload" in bad.stderr
    assert not (tmp_path / "b.json").exists()  # refused before the run


@contextlib.contextmanager
def scripted_server(answer):
    """A local HTTP server whose every POST is answered by ``answer(headers) -> (status, body bytes)``;
    yields its URL."""

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 - http.server's name
            self.rfile.read(int(self.headers["Content-Length"]))
            code, body = answer(self.headers)
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    httpd = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{httpd.server_port}"
    finally:
        httpd.shutdown()


def test_network_errors_and_5xx_are_retried_with_backoff():
    answers = [503, 500, 201]
    seen: list[str] = []

    def answer(headers):
        seen.append(headers["Authorization"])
        code = answers.pop(0)
        return code, json.dumps({"id": 7, "created": True} if code == 201 else {"detail": "busy"}).encode()

    waits: list[float] = []
    with scripted_server(answer) as url:
        out = client.upload(b'{"results": []}', url, {"run_id": "r1"}, token="tok", tries=4, sleep=waits.append)
    assert out["id"] == 7 and out["status"] == 201
    assert seen == ["Bearer tok"] * 3
    assert len(waits) == 2 and 0.5 <= waits[0] <= 1.0 and 1.0 <= waits[1] <= 2.0  # doubling, with jitter
    # a refused connection is retried too, then given up with the reason
    waits.clear()
    with pytest.raises(client.UploadError, match="after 3 tries"):
        client.upload(b"{}", f"http://127.0.0.1:{free_port()}", {"run_id": "r2"}, token="tok", tries=3,
                      sleep=waits.append)
    assert len(waits) == 2


def test_a_4xx_answer_is_not_retried():
    calls: list[int] = []

    def answer(_headers):
        calls.append(1)
        return 403, b'{"detail": "this token\'s role is read; write is needed"}'

    with scripted_server(answer) as url, pytest.raises(client.UploadError, match="HTTP 403: this token's role is read"):
        client.upload(b"{}", url + "/", {"run_id": "x"}, token="t", tries=5, sleep=lambda s: None)
    assert len(calls) == 1
