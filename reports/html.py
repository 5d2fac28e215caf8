"""The self-contained HTML page of a report.

Everything the page shows is inside the file (images as ``data:`` URIs, 3D scenes as base64
blobs) except the EXR downloads next to it; it makes no network request. The vtk.js viewer
(the OfflineLocalView module of pyvista's trame export) is embedded once per page as inert text;
:data:`LOADER_JS` starts each 3D view in its own ``about:blank`` frame by running that text as
a module there, with the view's scene. Each frame gets its own vtk.js instance, so the views do
not share vtk.js's global synchronizer context; views start when scrolled into sight, one at a
time, and at most :data:`MAX_LIVE_VIEWS` keep a WebGL context. Without WebGL (or JavaScript) the
offscreen PNG of the same scene stays in place.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable

from .sections import Section, Table
from .summary import STATUS_LABEL, Entry, ReportModel, fmt_value, reason_text, wi_label

MAX_LIVE_VIEWS = 6
VIEWER_ID = "bsdfcheck-vtkjs"

CSS = """
:root { --fail:#c0392b; --pass:#1e8449; --err:#8e44ad; --inc:#b9770e; --na:#7f8c8d; --line:#d9d9d9; }
body { font: 14px/1.4 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0 auto; padding: 12px 20px;
       max-width: 1260px; color: #222; background: #fafafa; }
h1 { font-size: 22px; margin: 4px 0 2px; } h2 { font-size: 18px; margin: 18px 0 6px; }
h3 { font-size: 15px; margin: 0 0 4px; }
.meta { color: #555; font-size: 12px; }
.banner { padding: 8px 12px; border-radius: 4px; color: #fff; font-weight: 600; margin: 8px 0; }
.banner.passed { background: var(--pass); } .banner.failed { background: var(--fail); }
.banner.error { background: var(--err); } .banner.inconclusive { background: var(--inc); }
.banner.interrupted { background: #34495e; }
.failures { border-left: 4px solid var(--fail); background: #fff; padding: 6px 12px; margin: 8px 0; }
.failures.inconclusive { border-left-color: var(--inc); } .failures.not_applicable { border-left-color: var(--na); }
.failures li { margin: 2px 0; }
table { border-collapse: collapse; background: #fff; font-size: 13px; }
th, td { border: 1px solid var(--line); padding: 3px 6px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.failed td, tr.error td, tr.bad td { background: #fdecea; } tr.inconclusive td { background: #fdf2e0; }
tr.not_applicable td { color: #666; }
.badge { display: inline-block; min-width: 38px; text-align: center; color: #fff; border-radius: 3px;
         font-size: 12px; font-weight: 700; padding: 0 4px; }
.badge.passed { background: var(--pass); } .badge.failed { background: var(--fail); }
.badge.error { background: var(--err); } .badge.inconclusive { background: var(--inc); }
.badge.not_applicable { background: var(--na); }
.card { background: #fff; border: 1px solid var(--line); border-radius: 4px; padding: 10px 12px; margin: 12px 0; }
.card.failed, .card.error { border-left: 5px solid var(--fail); }
.card.inconclusive { border-left: 5px solid var(--inc); } .card.not_applicable { border-left: 5px solid var(--na); }
.reason { margin: 2px 0 8px; } .card.failed .reason, .card.error .reason { color: var(--fail); font-weight: 600; }
.card.inconclusive .reason { color: var(--inc); font-weight: 600; }
.chi2 { display: flex; flex-wrap: wrap; gap: 10px; align-items: flex-start; }
.view3d { position: relative; width: 480px; height: 360px; margin: 0; border: 1px solid var(--line); background: #fff; }
.view3d > img, .view3d > iframe { position: absolute; inset: 0; width: 100%; height: 100%; border: 0;
                                  object-fit: contain; }
.viewcap { width: 480px; font-size: 12px; color: #555; }
.heatmaps { display: grid; grid-template-columns: repeat(2, auto); gap: 4px; }
.heatmaps img, .figs img { display: block; max-width: 100%; }
.figs { display: flex; flex-wrap: wrap; gap: 8px; margin: 6px 0; }
details { margin: 6px 0; } summary { cursor: pointer; color: #444; }
.figures td:first-child { color: #555; }
a { color: #1f5fbf; }
"""

LOADER_JS = """
(function () {
  "use strict";
  var MAX_LIVE = %(max_live)d, live = [], queue = [], busy = false;
  var codePromise = null;
  function viewerCode() {
    if (codePromise === null) {
      var el = document.getElementById("%(viewer_id)s");
      var text = el.textContent.trim();
      if (el.dataset.encoding === "gzip+base64") {
        var bin = atob(text), bytes = new Uint8Array(bin.length);
        for (var i = 0; i < bin.length; i++) { bytes[i] = bin.charCodeAt(i); }
        var stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
        codePromise = new Response(stream).text();
      } else { codePromise = Promise.resolve(text); }
    }
    return codePromise;
  }
  function webglOk() {
    try { var c = document.createElement("canvas"); return !!(c.getContext("webgl2") || c.getContext("webgl")); }
    catch (e) { return false; }
  }
  var hasGL = webglOk() && typeof DecompressionStream === "function";
  function showImage(el, why) {
    var f = el.querySelector("iframe"); if (f) { f.remove(); }
    el.querySelector("img").style.visibility = "visible";
    el.dataset.state = why ? "image" : "";
    if (why) { console.warn("bsdfcheck: 3D view " + el.id + " shows its static image: " + why); }
  }
  function evict() {
    while (live.length > MAX_LIVE) {
      var old = live.shift();
      showImage(old, "");
    }
  }
  function next() {
    if (busy || !queue.length) { return; }
    var el = queue.shift();
    if (el.dataset.state) { next(); return; }
    busy = true;
    start(el, function () { busy = false; next(); });
  }
  function start(el, done) {
    el.dataset.state = "loading";
    viewerCode().then(function (code) { launch(el, code, done); },
                      function (err) { showImage(el, "cannot unpack the viewer: " + err); done(); });
  }
  function launch(el, code, done) {
    var scene = document.getElementById(el.dataset.scene).textContent.trim();
    var frame = document.createElement("iframe");
    frame.title = "interactive 3D lobe view";
    el.appendChild(frame);
    var win = frame.contentWindow, doc = frame.contentDocument;
    doc.open();
    doc.write('<!doctype html><html><head><meta charset="utf-8"><style>html,body{margin:0;height:100%%;' +
              'overflow:hidden;background:#fff}</style></head><body></body></html>');
    doc.close();
    win.global = win.global || {};
    win.loadDataSet = function () { win.OfflineLocalView.load(doc.body, { base64Str: scene }); };
    var s = doc.createElement("script");
    s.type = "module";
    s.textContent = code;
    doc.body.appendChild(s);
    var t0 = Date.now();
    (function poll() {
      var n = 0;
      try {
        var rw = win.global && win.global.renderWindow;
        var rens = (rw && rw.getRenderers) ? rw.getRenderers() : [];
        for (var i = 0; i < rens.length; i++) { n += rens[i].getActors().length; }
      } catch (e) { n = 0; }
      if (n > 0 && doc.querySelector("canvas")) {
        el.dataset.state = "interactive";
        el.querySelector("img").style.visibility = "hidden";
        live.push(el);
        evict();
        var r = el.getBoundingClientRect();
        console.log("bsdfcheck: 3D view ready " + JSON.stringify({ id: el.id, actors: n,
          x: Math.round(r.left + window.scrollX), y: Math.round(r.top + window.scrollY),
          w: Math.round(r.width), h: Math.round(r.height) }));
        done();
      } else if (Date.now() - t0 > 20000) {
        showImage(el, "the 3D viewer did not start");
        done();
      } else { setTimeout(poll, 50); }
    })();
  }
  var views = Array.prototype.slice.call(document.querySelectorAll(".view3d[data-scene]"));
  if (!hasGL) { views.forEach(function (el) { el.dataset.state = "image"; }); return; }
  if (!("IntersectionObserver" in window)) {
    views.slice(0, MAX_LIVE).forEach(function (el) { queue.push(el); });
    next();
    return;
  }
  var io = new IntersectionObserver(function (items) {
    items.forEach(function (it) {
      if (it.isIntersecting && !it.target.dataset.state) { queue.push(it.target); }
    });
    next();
  }, { rootMargin: "300px" });
  views.forEach(function (el) { io.observe(el); });
})();
"""


def esc(text: object) -> str:
    """HTML-escape."""
    return html.escape(str(text), quote=True)


def data_uri(png: bytes) -> str:
    """A ``data:image/png;base64`` URI."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def badge(status: str) -> str:
    """A PASS/FAIL/ERROR/INCONCLUSIVE/N/A badge."""
    return f'<span class="badge {esc(status)}">{STATUS_LABEL.get(status, status.upper())}</span>'


def summary_table(entries: Iterable[Entry], href) -> str:
    """The summary table: one row per result, in report order (failures first)."""
    head = ("<tr><th>status</th><th>check</th><th>material</th><th>wi (deg)</th><th>p-value</th>"
            "<th>statistic / dof</th><th>min. detectable effect</th><th>samples</th><th>runtime (s)</th>"
            "<th>reason</th></tr>")
    rows = []
    for e in entries:
        r = e.result
        stat = "-" if r.get("statistic") is None else f"{fmt_value(r.get('statistic'))} / {fmt_value(r.get('dof'))}"
        rows.append(
            f'<tr class="{e.status}"><td>{badge(e.status)}</td>'
            f'<td><a href="{esc(href(e))}">{esc(e.check)}</a></td><td>{esc(e.material)}</td>'
            f'<td>{esc(wi_label(r))}</td><td class="num">{esc(fmt_value(r.get("p_value")))}</td>'
            f'<td class="num">{esc(stat)}</td><td class="num">{esc(fmt_value(r.get("min_detectable_effect")))}</td>'
            f'<td class="num">{esc(fmt_value(r.get("samples")))}</td>'
            f'<td class="num">{esc(fmt_value(r.get("runtime_s")))}</td><td>{esc(reason_text(r))}</td></tr>'
        )
    return f'<table class="summary">{head}{"".join(rows)}</table>'


def kv_table(pairs: list[tuple[str, str]]) -> str:
    """A two-column table of key figures."""
    if not pairs:
        return ""
    body = "".join(f"<tr><td>{esc(k)}</td><td class='num'>{esc(v)}</td></tr>" for k, v in pairs)
    return f'<table class="figures">{body}</table>'


def table_html(t: Table) -> str:
    """A records table (failing rows highlighted)."""
    head = "".join(f"<th>{esc(c)}</th>" for c in t.columns)
    rows = "".join(
        f'<tr class="{"bad" if (t.bad and t.bad[i]) else ""}">' + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>"
        for i, row in enumerate(t.rows)
    )
    more = f"<p class='meta'>{t.truncated} more rows in results.json</p>" if t.truncated else ""
    return f"<h4>{esc(t.title)}</h4><table><tr>{head}</tr>{rows}</table>{more}"


def _stat_line(r: dict) -> str:
    bits = []
    if r.get("p_value") is not None:
        bits.append(f"p = {fmt_value(r.get('p_value'))}")
    if r.get("statistic") is not None:
        bits.append(f"statistic {fmt_value(r.get('statistic'))} on {fmt_value(r.get('dof'))} dof")
    bits.append(f"alpha (corrected) {fmt_value(r.get('alpha'))}")
    bits.append(f"N = {fmt_value(r.get('samples'))}")
    bits.append(f"adapter {r.get('adapter', '')}")
    if r.get("seed") is not None:
        bits.append(f"seed {r.get('seed')}")
    return ", ".join(bits)


def card_html(e: Entry, section: Section, chi2: dict | None, page_blobs: list[str]) -> str:
    """One result's card: header, reason, figures (3D view, heatmaps), key figures, tables."""
    r = e.result
    parts = [
        f'<section class="card {e.status}" id="{esc(e.anchor)}">',
        f"<h3>{badge(e.status)} {esc(e.check)} &mdash; {esc(e.material)} &mdash; {esc(wi_label(r))}</h3>",
        f'<p class="reason">{esc(reason_text(r))}</p>',
        f'<p class="meta">{esc(_stat_line(r))}</p>',
    ]
    hard = r.get("hard_failures") or []
    if hard:
        parts.append("<ul class='failures'>" + "".join(f"<li>{esc(h)}</li>" for h in hard) + "</ul>")
    if chi2 is not None:
        parts.append('<div class="chi2">')
        if chi2.get("view") is not None:
            view = chi2["view"]
            blob_id = f"scene-{e.anchor}"
            page_blobs.append(
                f'<script type="application/octet-stream" id="{esc(blob_id)}">'
                f'{base64.b64encode(view.scene_zip).decode("ascii")}</script>'
            )
            parts.append(
                f'<div><figure class="view3d" id="view-{esc(e.anchor)}" data-scene="{esc(blob_id)}">'
                f'<img src="{data_uri(view.png)}" alt="3D lobe view of {esc(e.material)} (static image)"></figure>'
                f'<p class="viewcap">Surface: the pdf lobe (radius = mean pdf per cell, scaled to 1), coloured by '
                f'the residual (blue: fewer samples than expected, red: more). Dots: the sampled histogram. '
                f'Blue arrow: wi; green arrow: mirror direction. Drag to rotate, scroll to zoom.</p></div>'
            )
        elif chi2.get("view_error"):
            parts.append(f"<p class='meta'>3D view unavailable: {esc(chi2['view_error'])}</p>")
        parts.append('<div class="heatmaps">')
        for cap, png in chi2["heatmaps"]:
            parts.append(f'<img src="{data_uri(png)}" alt="{esc(cap)} heatmap" title="{esc(cap)}">')
        parts.append("</div></div>")
        if chi2.get("exr"):
            links = ", ".join(f'<a href="{esc(p)}">{esc(q)}</a>' for q, p in chi2["exr"])
            parts.append(f"<p class='meta'>Float EXR (OpenImageIO, metadata: material, wi, N, p-value): {links}</p>")
    if section.figures:
        parts.append('<div class="figs">' + "".join(
            f'<img src="{data_uri(png)}" alt="{esc(cap)}" title="{esc(cap)}">' for cap, png in section.figures
        ) + "</div>")
    for t in section.tables:
        parts.append(table_html(t))
    if section.key_figures:
        parts.append(f"<details{' open' if chi2 is None else ''}><summary>key figures</summary>"
                     f"{kv_table(section.key_figures)}</details>")
    parts.append("</section>")
    return "\n".join(parts)


def page_html(model: ReportModel, title: str, body: str, blobs: list[str], viewer_code: str | None) -> str:
    """A full page; the viewer and loader are included only when the page has 3D views.

    ``viewer_code`` is the base64 of the gzip-compressed vtk.js viewer module (unpacked in the
    browser with ``DecompressionStream``).
    """
    viewer = ""
    if blobs and viewer_code:
        viewer = (
            f'<script type="application/octet-stream" id="{VIEWER_ID}" data-encoding="gzip+base64">'
            f"{viewer_code}</script>\n"
            f"<script>{LOADER_JS % {'max_live': MAX_LIVE_VIEWS, 'viewer_id': VIEWER_ID}}</script>"
        )
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>{esc(title)}</title><style>{CSS}</style></head><body>\n{body}\n"
        + "\n".join(blobs) + "\n" + viewer + "\n</body></html>\n"
    )


def header_html(model: ReportModel, heading: str, extra: str = "") -> str:
    """Title, overall verdict (:meth:`ReportModel.verdict`) and the run's figures."""
    status, verdict = model.verdict()
    run = model.run
    meta = (f"created {esc(run.get('created', ''))} &middot; bsdfcheck {esc(run.get('harness_version', ''))} &middot; "
            f"adapter {esc(', '.join(model.adapters()))} &middot; alpha {esc(fmt_value(run.get('alpha')))} "
            f"Sidak-corrected over {esc(run.get('n_tests', ''))} tests &middot; "
            f"run time {esc(fmt_value(run.get('runtime_s')))} s")
    out = [f"<h1>{esc(heading)}</h1>", f"<p class='meta'>{meta}</p>", extra,
           f"<div class='banner {status}' id='verdict'>{esc(verdict)}</div>"]
    return "\n".join(out)


def _items(entries: list[Entry], href) -> str:
    return "".join(
        f"<li>{badge(e.status)} <a href='{esc(href(e))}'>{esc(e.check)} &mdash; {esc(e.material)} &mdash; "
        f"{esc(wi_label(e.result))}</a>: {esc(reason_text(e.result))}</li>"
        for e in entries
    )


def failures_html(entries: list[Entry], href) -> str:
    """The failed checks with their reasons, then the inconclusive and the not applicable ones
    with theirs, each in its own list (empty when all passed)."""
    parts = []
    bad = [e for e in entries if e.status in ("error", "failed")]
    if bad:
        parts.append(f"<div class='failures' id='failures'><h2>Failures</h2><ul>{_items(bad, href)}</ul></div>")
    for status, title in (("inconclusive", "Inconclusive (the harness could not reach its accuracy)"),
                          ("not_applicable", "Not applicable")):
        these = [e for e in entries if e.status == status]
        if these:
            parts.append(f"<div class='failures {status}' id='{status}'><h2>{esc(title)}</h2>"
                         f"<ul>{_items(these, href)}</ul></div>")
    return "\n".join(parts)
