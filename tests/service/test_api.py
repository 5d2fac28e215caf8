"""The REST API of a real ``bsdfcheck serve`` process, on SQLite and on PostgreSQL: auth, uploads, jobs."""

from __future__ import annotations

import io
import json
import tarfile
import threading
import time
from pathlib import Path

import httpx
import pytest


def _auth(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def _upload(server, token, body: bytes, run_id: str | None = None, **params) -> httpx.Response:
    q = {k: v for k, v in {"run_id": run_id, **params}.items() if v is not None}
    return httpx.post(f"{server.url}/api/v1/runs", content=body, params=q, timeout=60,
                      headers={**_auth(token), "Content-Type": "application/json"})


def _total(server, token, project=None) -> int:
    r = httpx.get(f"{server.url}/api/v1/runs", params={"project": project} if project else {},
                  headers=_auth(token), timeout=30)
    assert r.status_code == 200, r.text
    return r.json()["total"]


def _tar(members: list[tuple[str, bytes]]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def test_health_and_openapi_need_no_token(server):
    h = httpx.get(f"{server.url}/api/v1/health", timeout=30)
    assert h.status_code == 200 and h.json()["schema_revision"] == "0002"
    spec = httpx.get(f"{server.url}/api/v1/openapi.json", timeout=30).json()
    assert {"/api/v1/runs", "/api/v1/runs/{run_id}", "/api/v1/checks/{key}/history", "/api/v1/health",
            "/api/v1/jobs", "/api/v1/jobs/{job_id}"} <= set(spec["paths"])
    assert h.headers["x-content-type-options"] == "nosniff"


def test_auth_matrix(server, tokens, results_json):
    up = _upload(server, tokens["write"], results_json, run_id="matrix-1", commit="c0ffee", branch="main",
                 commit_message="fix the sampler", author="Ada")
    assert up.status_code == 201, up.text
    rid = up.json()["id"]
    # no token: 401 (API: a Bearer challenge; pages: Basic, so a browser asks)
    r = httpx.get(f"{server.url}/api/v1/runs", timeout=30)
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert httpx.get(f"{server.url}/api/v1/runs/{rid}", timeout=30).status_code == 401
    page = httpx.get(f"{server.url}/p/alpha/", timeout=30)
    assert page.status_code == 401 and page.headers["www-authenticate"].startswith("Basic")
    assert _upload(server, None, results_json, run_id="matrix-x").status_code == 401
    # a malformed, an unknown and a revoked token: 401
    for bad in ("nonsense", "bsdf_000000000000_" + "x" * 40, tokens["revoked"]):
        assert httpx.get(f"{server.url}/api/v1/runs", headers=_auth(bad), timeout=30).status_code == 401
        assert _upload(server, bad, results_json, run_id="matrix-y").status_code == 401
    # a wrong role: 403
    assert _upload(server, tokens["read"], results_json, run_id="matrix-z").status_code == 403
    job = httpx.post(f"{server.url}/api/v1/jobs", json={"materials": ["lambert"]}, headers=_auth(tokens["write"]),
                     timeout=30)
    assert job.status_code == 403
    # the right project: the run with its provenance
    got = httpx.get(f"{server.url}/api/v1/runs/{rid}", headers=_auth(tokens["read"]), timeout=30)
    assert got.status_code == 200
    assert (got.json()["commit"], got.json()["commit_message"], got.json()["author"], got.json()["branch"]) == \
        ("c0ffee", "fix the sampler", "Ada", "main")
    assert len(got.json()["results"]) == 2
    # another project's data: 404 (also when named)
    assert httpx.get(f"{server.url}/api/v1/runs/{rid}", headers=_auth(tokens["beta"]), timeout=30).status_code == 404
    assert httpx.get(f"{server.url}/api/v1/runs", params={"project": "alpha"}, headers=_auth(tokens["beta"]),
                     timeout=30).status_code == 404
    assert httpx.get(f"{server.url}/p/alpha/", headers=_auth(tokens["beta"]), timeout=30).status_code == 404
    assert httpx.get(f"{server.url}/p/alpha/runs/{rid}", headers=_auth(tokens["beta"]), timeout=30).status_code == 404
    key = got.json()["results"][0]["key"]
    assert httpx.get(f"{server.url}/api/v1/checks/{key}/history", headers=_auth(tokens["beta"]),
                     timeout=30).status_code == 404  # beta has no such check
    assert httpx.get(f"{server.url}/api/v1/runs", headers=_auth(tokens["beta"]), timeout=30).json()["total"] == 0


def test_public_project_is_readable_without_a_token_but_not_writable(server, tokens, results_json):
    up = _upload(server, tokens["pub"], results_json, run_id="pub-1", branch="main")
    assert up.status_code == 201, up.text
    rid = up.json()["id"]
    listed = httpx.get(f"{server.url}/api/v1/runs", params={"project": "pub"}, timeout=30)
    assert listed.status_code == 200 and [r["id"] for r in listed.json()["runs"]] == [rid]
    assert httpx.get(f"{server.url}/api/v1/runs/{rid}", timeout=30).status_code == 200
    page = httpx.get(f"{server.url}/p/pub/", timeout=30)
    assert page.status_code == 200 and f"data-run='{rid}'" in page.text
    assert "script-src 'sha256-" in page.headers["content-security-policy"]
    assert _upload(server, None, results_json, run_id="pub-2").status_code == 401
    # a private project stays private, and its name is not confirmed
    assert httpx.get(f"{server.url}/api/v1/runs", params={"project": "alpha"}, timeout=30).status_code == 401
    assert httpx.get(f"{server.url}/api/v1/runs", params={"project": "nosuch"}, timeout=30).status_code == 401
    index = httpx.get(f"{server.url}/", timeout=30).text
    assert "/p/pub/" in index and "/p/alpha/" not in index


def test_uploads_are_idempotent_on_the_client_run_id(server, tokens, results_json):
    before = _total(server, tokens["read"])
    first = _upload(server, tokens["write"], results_json, run_id="idem-1")
    again = _upload(server, tokens["write"], results_json, run_id="idem-1")
    assert (first.status_code, again.status_code) == (201, 200)
    assert first.json()["id"] == again.json()["id"] and again.json()["created"] is False
    assert _total(server, tokens["read"]) == before + 1
    other = json.loads(results_json)
    other["runtime_s"] = 123.0
    conflict = _upload(server, tokens["write"], json.dumps(other).encode(), run_id="idem-1")
    assert conflict.status_code == 409
    assert _upload(server, tokens["write"], results_json, run_id="idem-1", branch="other").status_code == 409
    assert _total(server, tokens["read"]) == before + 1
    # the id is the project's: the same id in another project is another run
    assert _upload(server, tokens["beta"], results_json, run_id="idem-1").status_code == 201


def test_concurrent_uploads_of_one_run_id_record_one_run(server, tokens, results_json):
    before = _total(server, tokens["read"])
    answers: list[httpx.Response] = []

    def send() -> None:
        answers.append(_upload(server, tokens["write"], results_json, run_id="race-1"))

    threads = [threading.Thread(target=send) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(a.status_code for a in answers) == [200] * 5 + [201]
    assert len({a.json()["id"] for a in answers}) == 1
    assert _total(server, tokens["read"]) == before + 1


def test_bad_bodies_and_size_limit(server, tokens, results_json):
    w = tokens["write"]
    assert _upload(server, w, b"{not json").status_code == 422
    assert _upload(server, w, b'{"results": 3}').status_code == 422
    assert _upload(server, w, results_json, run_id="bad id with spaces").status_code == 422
    interrupted = json.loads(results_json)
    interrupted["interrupted"] = True
    assert _upload(server, w, json.dumps(interrupted).encode(), run_id="intr").status_code == 422
    big = b" " * (3 << 20) + results_json  # valid JSON, over the 2 MiB limit of the test config
    before = _total(server, tokens["read"])
    r = _upload(server, w, big, run_id="big")
    assert r.status_code == 413
    assert _total(server, tokens["read"]) == before


def test_report_archive_is_served_with_a_strict_csp(server, tokens, results_json):
    archive = _tar([("index.html", b"<html><body>report page</body></html>"), ("img/a.txt", b"hello")])
    r = httpx.post(f"{server.url}/api/v1/runs", headers=_auth(tokens["write"]), timeout=60,
                   files={"results": ("results.json", results_json, "application/json"),
                          "report": ("report.tar.gz", archive, "application/gzip")},
                   data={"run_id": "with-report", "branch": "main"})
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    got = httpx.get(f"{server.url}/api/v1/runs/{rid}", headers=_auth(tokens["read"]), timeout=30).json()
    assert got["run_id"] == "with-report" and got["report_url"] == f"/p/alpha/runs/{rid}/report/"
    page = httpx.get(f"{server.url}{got['report_url']}", headers=_auth(tokens["read"]), timeout=30)
    assert page.status_code == 200 and "report page" in page.text
    csp = page.headers["content-security-policy"]
    assert csp.startswith("sandbox") and "default-src 'none'" in csp and "frame-ancestors 'none'" in csp
    assert httpx.get(f"{server.url}{got['report_url']}img/a.txt", headers=_auth(tokens["read"]),
                     timeout=30).text == "hello"
    for escape in ("../../serve.toml", "..%2F..%2Fserve.toml", "%2Fetc%2Fpasswd", "..%2F..%2F..%2F..%2Fserve.toml"):
        out = httpx.get(f"{server.url}{got['report_url']}{escape}", headers=_auth(tokens["read"]), timeout=30)
        assert out.status_code in (404, 422) and "max_request_bytes" not in out.text and "root:" not in out.text
    assert httpx.get(f"{server.url}{got['report_url']}", headers=_auth(tokens["beta"]), timeout=30).status_code == 404


def _symlink_tar() -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        info = tarfile.TarInfo("index.html")
        info.type = tarfile.SYMTYPE
        info.linkname = "/etc/passwd"
        tf.addfile(info)
    return buf.getvalue()


@pytest.mark.parametrize("attack, code", [
    ("absolute", 400), ("dotdot", 400), ("symlink", 400), ("too_many", 413), ("too_big", 413), ("not_tar", 400)])
def test_a_refused_archive_records_nothing(server, tokens, results_json, attack, code):
    archives = {
        "absolute": lambda: _tar([("/tmp/evil.html", b"x")]),
        "dotdot": lambda: _tar([("a/../../evil.html", b"x")]),
        "symlink": _symlink_tar,
        "too_many": lambda: _tar([(f"f{i}.txt", b"x") for i in range(21)]),
        "too_big": lambda: _tar([("big.bin", b"\0" * 200001)]),
        "not_tar": lambda: b"plain bytes",
    }
    before = _total(server, tokens["read"])
    r = httpx.post(f"{server.url}/api/v1/runs", headers=_auth(tokens["write"]), timeout=60,
                   files={"results": ("results.json", results_json, "application/json"),
                          "report": ("report.tar.gz", archives[attack](), "application/gzip")},
                   data={"run_id": f"attack-{attack}"})
    assert r.status_code == code, r.text
    assert _total(server, tokens["read"]) == before
    reports = Path(server.workdir) / "reports"
    leftovers = [p for p in reports.rglob("*") if p.is_file() and "evil" in p.name] if reports.exists() else []
    assert not leftovers and not Path("/tmp/evil.html").exists()


def test_check_history_lists_the_check_over_runs(server, tokens, results_json):
    a = _upload(server, tokens["write"], results_json, run_id="hist-1", branch="feature")
    b = _upload(server, tokens["write"], results_json.replace(b'"runtime_s"', b'"runtime_s" ', 1),
                run_id="hist-2", branch="feature")
    assert (a.status_code, b.status_code) == (201, 201)
    key = json.loads(results_json)["results"][0]["key"]
    h = httpx.get(f"{server.url}/api/v1/checks/{key}/history", params={"branch": "feature"},
                  headers=_auth(tokens["read"]), timeout=30)
    assert h.status_code == 200, h.text
    assert [e["run"] for e in h.json()["history"]] == [a.json()["id"], b.json()["id"]]
    cid = h.json()["history"][0]["check_id"]
    page = httpx.get(f"{server.url}/p/alpha/checks/{cid}", headers=_auth(tokens["read"]), timeout=30)
    assert page.status_code == 200 and f"data-run='{a.json()['id']}'" in page.text
    branch_page = httpx.get(f"{server.url}/p/alpha/", params={"branch": "feature"}, headers=_auth(tokens["read"]),
                            timeout=30).text
    assert f"data-run='{b.json()['id']}'" in branch_page and "data-run='1'" not in branch_page


def _wait_job(server, token, job_id, timeout=180.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        j = httpx.get(f"{server.url}/api/v1/jobs/{job_id}", headers=_auth(token), timeout=30).json()
        if j["status"] in ("done", "failed"):
            return j
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not finish")


def test_jobs_run_configured_adapters_only_and_record_the_run(server, tokens):
    admin = tokens["admin"]
    req = {"adapter": "reference", "materials": ["ggx:alpha_u=0.3,alpha_v=0.3"], "wi": [[30, 0]],
           "checks": ["chi2", "pdf-integral"], "samples": 20000, "seed": 3, "options": {"grid": "12x6"},
           "branch": "jobs"}
    r = httpx.post(f"{server.url}/api/v1/jobs", json=req, headers=_auth(admin), timeout=30)
    assert r.status_code == 202, r.text
    job = _wait_job(server, admin, r.json()["id"])
    assert job["status"] == "done", job
    assert (job["done"], job["total"]) == (2, 2)
    run = httpx.get(f"{server.url}/api/v1/runs/{job['run']}", headers=_auth(tokens["read"]), timeout=30).json()
    assert run["branch"] == "jobs" and {x["check"] for x in run["results"]} == {"chi2", "pdf-integral"}
    assert all(x["adapter"] == "reference" for x in run["results"])
    assert httpx.get(f"{server.url}/api/v1/jobs/{job['id']}", headers=_auth(tokens["beta"]),
                     timeout=30).status_code == 404
    for bad in ({**req, "adapter": "python:/tmp/evil.py:Evil"}, {**req, "adapter": "tests/planted_bugs.py:Swap"},
                {**req, "materials": ["@/etc/bsdf.xml"]}, {**req, "samples": 10**7},
                {**req, "code": "import os"}, {**req, "checks": ["nosuch"]}, ["not", "an", "object"]):
        refused = httpx.post(f"{server.url}/api/v1/jobs", json=bad, headers=_auth(admin), timeout=30)
        assert refused.status_code == 422, (bad, refused.text)


def test_a_token_is_revoked_by_an_all_digit_prefix_or_by_its_id(backend_url):
    """A prefix (12 hex digits) may be all decimal digits, beyond the id column's range: it is looked up as a
    prefix (on PostgreSQL the number used to go into an integer comparison: a DataError); an id still works."""
    from sqlalchemy import update
    from sqlalchemy.orm import Session

    from bsdfcheck import db
    from bsdfcheck.service.auth import create_token, revoke_token

    url = db.normalize_url(backend_url)
    _, info = create_token(url, "digits", "read", name="digits")
    with Session(db.get_engine(url)) as s, s.begin():
        s.execute(update(db.TokenRow).where(db.TokenRow.id == info["id"]).values(prefix="987654321098"))
    assert revoke_token(url, "987654321098")["revoked"] is not None
    _, other = create_token(url, "digits", "read", name="by-id")
    assert revoke_token(url, str(other["id"]))["prefix"] == other["prefix"]
