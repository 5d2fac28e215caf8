"""The live dashboard opened in headless Chromium: the uploaded run is listed and the page's script runs
under its Content-Security-Policy."""

from __future__ import annotations

import re
import subprocess

import httpx
import pytest

from bsdfcheck import db
from bsdfcheck.reports.browser import find_chromium
from tests.service.server import Server


def _dump_dom(chromium: str, url: str) -> str:
    p = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000",
                        "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout


def test_the_live_dashboard_lists_the_uploaded_run(tmp_path, results_json):
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium not installed")
    from bsdfcheck.service.auth import create_token, set_public

    server = Server(f"sqlite:///{tmp_path / 'results.sqlite'}", tmp_path / "serve")
    try:
        token = create_token(server.db_url, "team", "write")[0]
        set_public(server.db_url, "team", True)
        up = httpx.post(f"{server.url}/api/v1/runs", content=results_json, timeout=60,
                        params={"run_id": "browser-1", "branch": "main", "commit": "feedface1234",
                                "commit_message": "GGX: clamp the VNDF", "author": "Lin"},
                        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
        assert up.status_code == 201, up.text
        rid = up.json()["id"]
        dom = _dump_dom(chromium, f"{server.url}/p/team/")
        assert f'data-run="{rid}"' in dom
        assert "GGX: clamp the VNDF" in dom and "Lin" in dom and "feedface" in dom
        # the dashboard's inline script ran (allowed by its hash): it filled in the count of shown checks
        assert re.search(r'<span id="shown">2</span>', dom), dom[:2000]
        run_dom = _dump_dom(chromium, f"{server.url}/p/team/runs/{rid}")
        assert "Run #" in run_dom and "GGX: clamp the VNDF" in run_dom
    finally:
        server.stop()
        db.dispose_engines()
