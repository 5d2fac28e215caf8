"""The live dashboard's HTML: the pages of ``bsdfcheck dashboard``, rendered from the database per request.

:func:`bsdfcheck.reports.dashboard.render` draws the project page (per branch) and a check's
history page (the same page restricted to one check); this module adds the navigation, the run
page and the project index. Every value from the database is escaped here.
"""

from __future__ import annotations

import base64
import hashlib
import html
from typing import Any
from urllib.parse import quote

from ..reports import dashboard

esc = html.escape


def dashboard_csp() -> str:
    """The Content-Security-Policy of the dashboard pages: only the dashboard's own inline script runs."""
    digest = base64.b64encode(hashlib.sha256(dashboard.JS.encode()).digest()).decode()
    return ("default-src 'none'; style-src 'unsafe-inline'; img-src data:; "
            f"script-src 'sha256-{digest}'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


#: Uploaded reports are the uploader's HTML: a sandbox (an opaque origin: no cookies, no access to
#: the dashboard's origin), nothing fetched from the network, never framed.
REPORT_CSP = ("sandbox allow-scripts; default-src 'none'; script-src 'self' 'unsafe-inline' blob:; "
              "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
              "connect-src data: blob:; worker-src blob:; media-src 'self' data: blob:; base-uri 'none'; "
              "form-action 'none'; frame-ancestors 'none'")


def project_base(project: str) -> str:
    """The URL path of a project's dashboard."""
    return f"/p/{quote(project, safe='')}"


def run_url(project: str, run_id: int) -> str:
    """The URL path of a run's page."""
    return f"{project_base(project)}/runs/{run_id}"


def report_url(project: str, run_id: int) -> str:
    """The URL path of a run's uploaded report."""
    return f"{run_url(project, run_id)}/report/"


def _nav(project: str, branches: list[str], branch: str | None) -> str:
    base = project_base(project)
    items = [f"<a href='{base}/'>{'<b>all branches</b>' if branch is None else 'all branches'}</a>"]
    for b in branches:
        label = f"<b>{esc(b)}</b>" if b == branch else esc(b)
        items.append(f"<a href='{base}/?branch={quote(b, safe='')}'>{label}</a>")
    return (f"<nav style='padding:8px 24px;background:#eef2f6'><a href='/'>projects</a> &rsaquo; "
            f"<b>{esc(project)}</b> &middot; branch: " + " | ".join(items) + "</nav>")


def _links(project: str, nav: str) -> dashboard.Links:
    base = project_base(project)
    return dashboard.Links(run=lambda r: run_url(project, r["id"]), check=lambda c: f"{base}/checks/{c['id']}",
                           nav=nav)


def project_page(project: str, history: dict[str, Any], branches: list[str], branch: str | None) -> str:
    """A project's dashboard (every run, or the runs of ``branch``)."""
    title = f"bsdfcheck: {project}" + (f" ({branch})" if branch else "")
    return dashboard.render(history, title, links=_links(project, _nav(project, branches, branch)))


def check_page(project: str, history: dict[str, Any], branches: list[str]) -> str:
    """A check's history: the dashboard of the runs that ran it, with its trends."""
    label = dashboard._check_label(history["checks"][0]) if history["checks"] else "check"
    return dashboard.render(history, f"bsdfcheck: {project}: {label}", links=_links(project, _nav(project, branches,
                                                                                                     None)))


def _page(title: str, body: str) -> str:
    return (f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>"
            f"<style>{dashboard.CSS}</style></head><body><header><h1>{esc(title)}</h1></header>"
            f"<main>{body}</main></body></html>")


def run_page(project: str, run: dict[str, Any], results: list[dict[str, Any]], has_report: bool) -> str:
    """A run: its provenance (commit, message, author, branch), verdict, results and report link."""
    rows = "".join(
        f"<tr><td>{esc(r['check'])}</td><td><code>{esc(r['key'])}</code></td><td>{esc(r['status'])}</td>"
        f"<td>{'' if r['p_value'] is None else format(r['p_value'], '.3g')}</td><td>{r['samples']:.3g}</td>"
        f"<td>{esc((r.get('reason') or '')[:300])}</td></tr>" for r in results)
    verdict = "<b class='ok'>passed</b>" if run["passed"] else "<b class='bad'>failed</b>"
    meta = "".join(f"<tr><th>{k}</th><td>{esc(str(v))}</td></tr>" for k, v in (
        ("commit", run.get("commit") or ""), ("message", run.get("commit_message") or ""),
        ("author", run.get("author") or ""), ("branch", run.get("branch") or ""),
        ("created", run.get("created") or ""), ("plan", run.get("plan_name") or ""),
        ("machine", run.get("machine") or ""), ("upload id", run.get("client_id") or "")))
    report = f"<p><a id='report' href='{report_url(project, run['id'])}'>open the report</a></p>" if has_report else ""
    body = (f"<nav><a href='/'>projects</a> &rsaquo; <a href='{project_base(project)}/'>{esc(project)}</a></nav>"
            f"<section><h2>Run #{run['id']}: {verdict}</h2><table class='cal'>{meta}</table>{report}</section>"
            f"<section><h2>Results</h2><table class='cal'><tr><th>check</th><th>key</th><th>status</th><th>p</th>"
            f"<th>N</th><th>reason</th></tr>{rows}</table></section>")
    return _page(f"bsdfcheck: {project}: run #{run['id']}", body)


def index_page(projects: list[tuple[str, bool]]) -> str:
    """The projects this request may read (public ones, and the token's)."""
    items = "".join(f"<li><a href='{project_base(p)}/'>{esc(p)}</a>{' (public)' if public else ''}</li>"
                    for p, public in projects)
    body = ("<section><h2>Projects</h2>" + (f"<ul>{items}</ul>" if items else
            "<p>No project is readable without a token.</p>") + "<p>API: <a href='/api/v1/docs'>/api/v1/docs</a>"
            "</p></section>")
    return _page("bsdfcheck", body)
