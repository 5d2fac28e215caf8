"""The regression dashboard: a static, self-contained HTML page built from the results database.

``bsdfcheck dashboard --db URL -o SITE`` writes ``SITE/index.html`` with

- a pass/fail matrix (checks x runs, oldest run left), each cell linked to the check's trends;
  a cell's colour is its status (passed, failed, adapter error, inconclusive, not applicable)
  and its read-out has the reason of anything but a pass;
- per check, trends over the recorded commits: ``-log10 p`` against ``-log10`` of the corrected
  alpha (a point above the line failed), ``statistic / dof`` (about 1 for a correct sampler),
  the minimum detectable effect ``w`` and the runtime;
- a calibration monitor: under the null hypothesis p-values are uniform (docs/math.md 5), so
  the p-values of checks that *passed* (p > alpha) are uniform on (alpha, 1]; after the map
  ``u = (p - alpha) / (1 - alpha)`` they are tested against U(0, 1) with ``scipy.stats.kstest``.

Charts are inline SVG drawn here; a few lines of inline JavaScript add hover read-outs, a
filter box and a "failed at least once" toggle. Nothing is loaded from the network.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import html
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..scipy_modules import load_scipy

if TYPE_CHECKING:  # numpy is imported by the functions that use it: the CLI imports this module
    import numpy as np

P_FLOOR = 1e-300  # -log10 p is drawn at most at 300

COLORS = {"passed": "#2e9d4f", "failed": "#d7301f", "error": "#f08c00", "inconclusive": "#8e6bbf",
          "not_applicable": "#9aa5ad", "absent": "#e6e6e6", "line": "#3a6ea5"}
#: Statuses whose p-values the calibration monitor uses: a decided statistical test (an
#: inconclusive p-value is not trusted by the check itself; a not-applicable check has none).
DECIDED = ("passed", "failed")
LEGEND = (("passed", "pass"), ("failed", "fail"), ("error", "error"), ("inconclusive", "inconclusive"),
          ("not_applicable", "not applicable"), ("absent", "not run"))


@dataclass
class Calibration:
    """Uniformity test of the stored p-values of passing checks.

    Attributes
    ----------
    n : int
        Number of p-values tested.
    ks_statistic, ks_p_value : float or None
        ``scipy.stats.kstest(u, 'uniform')`` of the rescaled p-values (None when n < 2).
    histogram : list of int
        Counts of ``u`` in 10 equal bins of [0, 1].
    observed_failures, expected_false_failures : float
        Statistical failures recorded, and the sum of the corrected alphas (what a correct sampler
        would fail by chance).
    by_check : dict
        The same test per check name.
    """

    n: int = 0
    ks_statistic: float | None = None
    ks_p_value: float | None = None
    histogram: list[int] = field(default_factory=list)
    observed_failures: int = 0
    expected_false_failures: float = 0.0
    by_check: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {
            "n": self.n,
            "ks_statistic": self.ks_statistic,
            "ks_p_value": self.ks_p_value,
            "histogram": self.histogram,
            "observed_failures": self.observed_failures,
            "expected_false_failures": self.expected_false_failures,
            "by_check": self.by_check,
        }


def rescaled_p_values(results: list[dict[str, Any]]) -> np.ndarray:
    """``u = (p - alpha) / (1 - alpha)`` of the passing results that have a p-value."""
    import numpy as np

    # p | (p > alpha) ~ U(alpha, 1] under the null (docs/math.md 5), so u ~ U(0, 1].
    u = [(r["p_value"] - r["alpha"]) / (1.0 - r["alpha"]) for r in results
         if r.get("passed") and r.get("p_value") is not None and r.get("alpha") is not None and r["alpha"] < 1]
    return np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)


def _ks(u: np.ndarray) -> tuple[float | None, float | None]:
    stats = load_scipy("stats")

    if len(u) < 2:
        return None, None
    res = stats.kstest(u, "uniform")
    return float(res.statistic), float(res.pvalue)


def calibration(results: list[dict[str, Any]], checks: dict[int, dict[str, Any]]) -> Calibration:
    """The calibration monitor over all stored results (see :class:`Calibration`)."""
    statistical = [r for r in results if r.get("p_value") is not None
                   and (r.get("status") or ("passed" if r.get("passed") else "failed")) in DECIDED]
    u = rescaled_p_values(statistical)
    d, p = _ks(u)
    import numpy as np

    hist = np.histogram(u, bins=10, range=(0.0, 1.0))[0].tolist() if len(u) else [0] * 10
    cal = Calibration(
        n=len(u), ks_statistic=d, ks_p_value=p, histogram=[int(h) for h in hist],
        observed_failures=sum(1 for r in statistical if not r["passed"]),
        expected_false_failures=float(sum(r["alpha"] for r in statistical)),
    )
    names = sorted({checks[r["check_id"]]["check"] for r in statistical})
    for name in names:
        rs = [r for r in statistical if checks[r["check_id"]]["check"] == name]
        un = rescaled_p_values(rs)
        dn, pn = _ks(un)
        cal.by_check[name] = {"n": len(un), "ks_statistic": dn, "ks_p_value": pn,
                              "failures": sum(1 for r in rs if not r["passed"]),
                              "expected_false_failures": float(sum(r["alpha"] for r in rs))}
    return cal


# --- SVG -----------------------------------------------------------------------------------
def _fmt(v: float | None, spec: str = ".3g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def line_chart(
    values: list[float | None],
    failed: list[bool],
    tips: list[str],
    title: str,
    hline: list[float | None] | None = None,
    hline_label: str = "",
    cap: float | None = None,
    width: int = 232,
    height: int = 130,
    inconclusive: list[bool] | None = None,
) -> str:
    """A small SVG line chart over the runs; ``None`` values leave gaps, failed points are red,
    inconclusive ones (``inconclusive[i]``) purple.

    ``hline`` is a per-run reference value drawn as a dashed line (e.g. ``-log10 alpha``).
    Values above ``cap`` are drawn at the cap as triangles (off scale; the read-out has the value).
    """
    left, right, top, bottom = 38, 8, 18, 18
    w, h = width - left - right, height - top - bottom
    actual = list(values)
    if cap is not None:
        values = [None if v is None else (min(v, cap) if math.isfinite(v) or v > 0 else v) for v in values]
    finite = [v for v in values if v is not None and math.isfinite(v)]
    refs = [v for v in (hline or []) if v is not None and math.isfinite(v)]
    vmax = max(finite + refs + [1e-12]) * 1.12
    vmin = min(finite + refs + [0.0])
    vmin = min(vmin, 0.0)
    n = len(values)

    def x(i: int) -> float:
        return left + (w * (i + 0.5) / max(n, 1))

    def y(v: float) -> float:
        return top + h - h * (v - vmin) / (vmax - vmin if vmax > vmin else 1.0)

    parts = [f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
             f'role="img" aria-label="{html.escape(title)}">',
             f'<text x="{left + 6}" y="12" class="ct">{html.escape(title)}</text>',
             f'<line x1="{left}" y1="{top + h}" x2="{left + w}" y2="{top + h}" class="axis"/>',
             f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + h}" class="axis"/>',
             f'<text x="{left - 3}" y="{top + 4}" class="tick" text-anchor="end">{_fmt(vmax / 1.12, ".2g")}</text>',
             f'<text x="{left - 3}" y="{top + h}" class="tick" text-anchor="end">{_fmt(vmin, ".2g")}</text>']
    if hline:
        pts = [(x(i), y(v)) for i, v in enumerate(hline) if v is not None and math.isfinite(v)]
        if pts:
            d = " ".join(f"{'M' if k == 0 else 'L'}{px:.1f},{py:.1f}" for k, (px, py) in enumerate(pts))
            parts.append(f'<path d="{d}" class="ref"><title>{html.escape(hline_label)}</title></path>')
    seg: list[str] = []
    for i, v in enumerate(values):
        if v is None or not math.isfinite(v):
            if seg:
                parts.append(f'<path d="{" ".join(seg)}" class="series"/>')
            seg = []
            continue
        seg.append(f"{'M' if not seg else 'L'}{x(i):.1f},{y(v):.1f}")
    if seg:
        parts.append(f'<path d="{" ".join(seg)}" class="series"/>')
    for i, v in enumerate(values):
        if v is None or not math.isfinite(v):
            continue
        cls = "pt bad" if failed[i] else ("pt inc" if inconclusive and inconclusive[i] else "pt")
        tip = html.escape(f"{tips[i]}: {title} = {_fmt(actual[i])}" + (" (off scale)" if actual[i] != v else ""))
        if actual[i] != v:  # off scale: a triangle at the cap
            px, py = x(i), y(v)
            parts.append(f'<path d="M{px - 4:.1f},{py + 3:.1f} L{px + 4:.1f},{py + 3:.1f} L{px:.1f},{py - 4:.1f} Z" '
                         f'class="{cls}" data-tip="{tip}"><title>{tip}</title></path>')
            continue
        parts.append(f'<circle cx="{x(i):.1f}" cy="{y(v):.1f}" r="3.2" class="{cls}" data-tip="{tip}">'
                     f"<title>{tip}</title></circle>")
    parts.append("</svg>")
    return "".join(parts)


def histogram_chart(counts: list[int], width: int = 360, height: int = 150) -> str:
    """SVG bar chart of the rescaled p-values with the uniform expectation as a dashed line."""
    left, right, top, bottom = 34, 8, 10, 22
    w, h = width - left - right, height - top - bottom
    total = sum(counts)
    expect = total / len(counts) if counts else 0
    vmax = max(counts + [expect, 1]) * 1.15
    bw = w / max(len(counts), 1)
    parts = [f'<svg class="chart" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
             f'aria-label="p-value histogram">']
    for i, c in enumerate(counts):
        bh = h * c / vmax
        tip = f"u in [{i / len(counts):.1f}, {(i + 1) / len(counts):.1f}): {c} (uniform: {expect:.1f})"
        parts.append(f'<rect x="{left + i * bw + 1:.1f}" y="{top + h - bh:.1f}" width="{bw - 2:.1f}" '
                     f'height="{bh:.1f}" class="bar" data-tip="{html.escape(tip)}"><title>{html.escape(tip)}</title>'
                     "</rect>")
    ye = top + h - h * expect / vmax
    parts += [f'<line x1="{left}" y1="{ye:.1f}" x2="{left + w}" y2="{ye:.1f}" class="ref"/>',
              f'<line x1="{left}" y1="{top + h}" x2="{left + w}" y2="{top + h}" class="axis"/>',
              f'<text x="{left}" y="{height - 6}" class="tick">0</text>',
              f'<text x="{left + w}" y="{height - 6}" class="tick" text-anchor="end">1</text>',
              f'<text x="{left + w / 2}" y="{height - 6}" class="tick" text-anchor="middle">'
              "u = (p - alpha) / (1 - alpha)</text>",
              f'<text x="{left - 3}" y="{top + 8}" class="tick" text-anchor="end">{int(vmax / 1.15)}</text>',
              "</svg>"]
    return "".join(parts)


# --- page ----------------------------------------------------------------------------------
CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;margin:0;color:#222;background:#fafafa}
header{background:#1f3b5a;color:#fff;padding:14px 24px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;opacity:.85}main{padding:12px 24px}
section{background:#fff;border:1px solid #ddd;border-radius:6px;padding:12px 16px;margin:14px 0}
h2{font-size:17px;margin:4px 0 10px}.cards{display:flex;gap:12px;flex-wrap:wrap}
.card{border:1px solid #ddd;border-radius:6px;padding:8px 14px;min-width:150px;background:#fff}
.card b{display:block;font-size:20px}.ok{color:#2e9d4f}.bad{color:#d7301f}
table.matrix{border-collapse:collapse;font-size:12px}table.matrix td,table.matrix th{padding:2px 4px}
table.matrix th.run{writing-mode:vertical-rl;transform:rotate(180deg);font-weight:normal;font-family:monospace}
td.cell{width:16px;height:16px;border:1px solid #fff}td.cell a{display:block;width:100%;height:100%}
td.lbl{font-family:monospace;white-space:nowrap;max-width:560px;overflow:hidden;text-overflow:ellipsis}
.panel{border-top:1px solid #eee;padding:8px 0}.panel h3{font-size:14px;margin:4px 0;font-family:monospace}
.charts{display:flex;flex-wrap:wrap;gap:8px}.chart{background:#fcfcfc;border:1px solid #eee}
.ct{font-size:11px;fill:#333}.tick{font-size:9px;fill:#777}.axis{stroke:#999;stroke-width:1}
.series{fill:none;stroke:#3a6ea5;stroke-width:1.6}.ref{fill:none;stroke:#d7301f;stroke-dasharray:4 3;stroke-width:1.2}
.pt{fill:#3a6ea5}.pt.bad{fill:#d7301f}.pt.inc{fill:#8e6bbf}.bar{fill:#7fa7d1}.bar:hover,.pt:hover{fill:#f08c00}
#tip{position:fixed;pointer-events:none;background:#222;color:#fff;font-size:12px;padding:4px 7px;border-radius:4px;
display:none;z-index:10;max-width:480px}.controls{margin:6px 0 10px}.controls input[type=text]{width:320px}
.legend span{display:inline-block;width:12px;height:12px;margin:0 4px -2px 10px;border-radius:2px}
table.cal{border-collapse:collapse;font-size:13px}table.cal td,table.cal th{border:1px solid #ddd;padding:3px 8px}
.hidden{display:none}
"""

JS = """
(function(){
  var tip=document.getElementById('tip');
  document.addEventListener('mouseover',function(e){
    var t=e.target.closest('[data-tip]');
    if(!t){tip.style.display='none';return;}
    tip.textContent=t.getAttribute('data-tip');tip.style.display='block';
  });
  document.addEventListener('mousemove',function(e){tip.style.left=(e.clientX+12)+'px';tip.style.top=(e.clientY+12)+'px';});
  var box=document.getElementById('filter'), onlyBad=document.getElementById('onlybad');
  function apply(){
    var q=box.value.toLowerCase(), bad=onlyBad.checked, shown=0;
    document.querySelectorAll('[data-key]').forEach(function(el){
      var ok=el.getAttribute('data-key').toLowerCase().indexOf(q)>=0
             && (!bad || el.getAttribute('data-everfailed')==='1');
      el.classList.toggle('hidden',!ok);
      if(ok && el.tagName==='TR'){shown++;}
    });
    document.getElementById('shown').textContent=shown;
  }
  box.addEventListener('input',apply);onlyBad.addEventListener('change',apply);apply();
})();
"""


def _run_label(run: dict[str, Any]) -> str:
    c = run.get("commit") or ""
    return (c[:8] if c else f"run {run['id']}")


def _short_adapter(spec: str) -> str:
    target, sep, cls = spec.rpartition(":")
    return f"{Path(target).name}:{cls}" if sep and target.endswith(".py") else spec


def _check_label(c: dict[str, Any]) -> str:
    return f"{c['check']} {c['material']} wi=({c['theta_deg']:g},{c['phi_deg']:g}) [{_short_adapter(c['adapter'])}]"


@dataclass(frozen=True)
class Links:
    """The live dashboard's hyperlinks (``bsdfcheck serve``); the static dashboard has none.

    ``run(run)`` and ``check(check)`` give the URL of a run's and a check's page (for the dicts of
    :func:`bsdfcheck.db.load_history`); ``nav`` is HTML (built by the caller, escaped there) shown
    under the header. With links the page also lists the runs, newest first, with their commit
    message, author and, where a run dict has a ``report_url``, a link to its report.
    """

    run: Callable[[dict[str, Any]], str]
    check: Callable[[dict[str, Any]], str]
    nav: str = ""


def _runs_table(runs: list[dict[str, Any]], links: Links) -> list[str]:
    esc = html.escape
    out = ["<section id='runs'><h2>Runs</h2><table class='cal'><tr><th>run</th><th>created</th><th>commit</th>"
           "<th>branch</th><th>author</th><th>message</th><th>verdict</th><th>report</th></tr>"]
    for r in reversed(runs):
        verdict = "<span class='ok'>passed</span>" if r.get("passed") else "<span class='bad'>failed</span>"
        report = f"<a href='{esc(r['report_url'])}'>report</a>" if r.get("report_url") else ""
        out.append(f"<tr data-run='{r['id']}'><td><a href='{esc(links.run(r))}'>#{r['id']}</a></td>"
                   f"<td>{esc((r.get('created') or '')[:19])}</td><td><code>{esc((r.get('commit') or '')[:12])}</code>"
                   f"</td><td>{esc(r.get('branch') or '')}</td><td>{esc(r.get('author') or '')}</td>"
                   f"<td>{esc((r.get('commit_message') or '')[:200])}</td><td>{verdict}</td><td>{report}</td></tr>")
    out.append("</table></section>")
    return out


def render(history: dict[str, Any], title: str = "bsdfcheck dashboard", links: Links | None = None) -> str:
    """The dashboard HTML for :func:`bsdfcheck.db.load_history` data (``links``: see :class:`Links`)."""
    runs = history["runs"]
    checks = {c["id"]: c for c in history["checks"]}
    by_cell = {(r["check_id"], r["run_id"]): r for r in history["results"]}
    run_index = {r["id"]: i for i, r in enumerate(runs)}
    cal = calibration(history["results"], checks)
    latest = runs[-1] if runs else None
    latest_results = [r for r in history["results"] if latest and r["run_id"] == latest["id"]]
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    esc = html.escape

    out = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{esc(title)}</title>",
           f"<meta name='viewport' content='width=device-width,initial-scale=1'><style>{CSS}</style></head><body>",
           f"<header><h1>{esc(title)}</h1><p>{len(runs)} runs, {len(checks)} checks; generated {now}</p></header>",
           "<div id='tip'></div><main>"]
    if links is not None:
        out.append(links.nav)
    # summary cards
    if latest:
        n_ok = sum(r["status"] == "passed" for r in latest_results)  # inconclusive is not a pass
        n_inc = sum(r["status"] == "inconclusive" for r in latest_results)
        n_na = sum(r["status"] == "not_applicable" for r in latest_results)
        cls = "ok" if n_ok + n_na == len(latest_results) else "bad"
        cal_cls = "ok" if cal.ks_p_value is None or cal.ks_p_value > 0.01 else "bad"
        out += ["<section><h2>Latest run</h2><div class='cards'>",
                f"<div class='card'>commit<b>{esc(_run_label(latest))}</b>{esc(latest.get('branch') or '')}</div>",
                f"<div class='card'>checks passed<b class='{cls}'>{n_ok} / {len(latest_results)}</b>"
                f"{esc(latest.get('created', '')[:19])}"
                + (f"<br>{n_na} not applicable" if n_na else "") + "</div>",
                *([f"<div class='card' id='latest-inconclusive'>inconclusive<b style='color:{COLORS['inconclusive']}'>"
                   f"{n_inc}</b>the harness could not reach its accuracy</div>"] if n_inc else []),
                f"<div class='card'>calibration (KS p)<b class='{cal_cls}'>{_fmt(cal.ks_p_value)}</b>"
                f"{cal.n} passing p-values</div>",
                f"<div class='card'>failures recorded<b>{cal.observed_failures}</b>"
                f"{cal.expected_false_failures:.2g} expected by chance</div>",
                "</div></section>"]
    else:
        out.append("<section><h2>No runs recorded yet</h2><p>Record one with <code>bsdfcheck run plan.toml "
                   "--db URL</code>.</p></section>")
    # pass/fail matrix
    ever_failed = {cid: any(not by_cell[(cid, r["id"])]["passed"] for r in runs if (cid, r["id"]) in by_cell)
                   for cid in checks}
    out += ["<section><h2>Pass/fail matrix</h2>",
            "<div class='controls'><input type='text' id='filter' placeholder='filter checks (material, wi, check)'>"
            " <label><input type='checkbox' id='onlybad'> failed at least once</label>"
            " &middot; <span id='shown'></span> checks shown"
            "<span class='legend'>"
            + "".join(f"<span style='background:{COLORS[k]}'></span>{w}" for k, w in LEGEND) + "</span></div>",
            "<div style='overflow-x:auto'><table class='matrix'><thead><tr><th></th>"]
    def run_head(r: dict[str, Any]) -> str:
        label = esc(_run_label(r))
        return f"<a href='{esc(links.run(r))}'>{label}</a>" if links is not None else label

    out += [f"<th class='run' title='{esc(r.get('created', ''))} {esc(r.get('branch') or '')}"
            f"{esc(' ' + r['commit_message'][:200]) if r.get('commit_message') else ''}'>{run_head(r)}</th>"
            for r in runs]
    out.append("</tr></thead><tbody>")
    for cid, c in checks.items():
        label = _check_label(c)
        href = esc(links.check(c)) if links else f"#check-{cid}"
        out.append(f"<tr data-key='{esc(label)}' data-everfailed='{int(ever_failed[cid])}'>"
                   f"<td class='lbl' title='{esc(c['key'])}'><a href='{href}'>"
                   f"{esc(label)}</a></td>")
        for r in runs:
            res = by_cell.get((cid, r["id"]))
            if res is None:
                out.append(f"<td class='cell' style='background:{COLORS['absent']}'></td>")
                continue
            tip = (f"{_run_label(r)}: {res['status']} p={_fmt(res['p_value'])} alpha={_fmt(res['alpha'])} "
                   f"N={res['samples']:.3g}" + (f" [{res['baseline_status']}]" if res.get("baseline_status") else "")
                   + (" (re-tested)" if res.get("retested") else "")
                   + (f" -- {res['reason'][:300]}" if res.get("reason") and res["status"] != "passed" else ""))
            out.append(f"<td class='cell' style='background:{COLORS.get(res['status'], COLORS['failed'])}' "
                       f"data-status='{esc(res['status'])}' data-tip='{esc(tip)}'>"
                       f"<a href='#check-{cid}' aria-label='{esc(tip)}'></a></td>")
        out.append("</tr>")
    out.append("</tbody></table></div></section>")
    if links is not None:
        out += _runs_table(runs, links)
    # calibration
    out += ["<section><h2>Calibration monitor</h2>",
            "<p>Under the null hypothesis p-values are uniform, so the p-values of passing checks are uniform on "
            "(alpha, 1]. Rescaled to <i>u</i> = (p &minus; alpha) / (1 &minus; alpha) they are tested against "
            "U(0, 1) (Kolmogorov&ndash;Smirnov, <code>scipy.stats.kstest</code>). A small KS p-value means the "
            "harness is mis-calibrated (e.g. inaccurate expected counts), not that a sampler is wrong.</p>",
            "<div class='charts'>", histogram_chart(cal.histogram), "<table class='cal'><tr><th>check</th><th>n</th>"
            "<th>KS D</th><th>KS p</th><th>failures</th><th>expected by chance</th></tr>"]
    rows = list(cal.by_check.items()) + [("all", {"n": cal.n, "ks_statistic": cal.ks_statistic,
                                                  "ks_p_value": cal.ks_p_value, "failures": cal.observed_failures,
                                                  "expected_false_failures": cal.expected_false_failures})]
    for name, v in rows:
        out.append(f"<tr><td>{esc(name)}</td><td>{v['n']}</td><td>{_fmt(v['ks_statistic'])}</td>"
                   f"<td>{_fmt(v['ks_p_value'])}</td><td>{v['failures']}</td>"
                   f"<td>{v['expected_false_failures']:.2g}</td></tr>")
    out.append("</table></div></section>")
    # trends
    out.append("<section><h2>Trends per check</h2><p>One point per recorded run (oldest left). "
               "-log10 p above the dashed -log10 alpha line is a failure (red); an inconclusive result is "
               "purple.</p>")
    for cid, c in checks.items():
        seq = [by_cell.get((cid, r["id"])) for r in runs]
        tips = [f"{_run_label(r)} ({r.get('created', '')[:19]})" for r in runs]
        failed = [bool(s is not None and not s["passed"]) for s in seq]
        inconc = [bool(s is not None and s["status"] == "inconclusive") for s in seq]

        def col(f, seq=seq):
            return [None if s is None else f(s) for s in seq]

        logp = col(lambda s: None if s["p_value"] is None else -math.log10(max(s["p_value"], P_FLOOR)))
        loga = col(lambda s: -math.log10(s["alpha"]) if s["alpha"] else None)
        ratio = col(lambda s: s["statistic"] / s["dof"] if s["statistic"] is not None and s["dof"] else None)
        mde = col(lambda s: s["min_detectable_effect"])
        rt = col(lambda s: s["runtime_s"])
        label = _check_label(c)
        out.append(f"<div class='panel' id='check-{cid}' data-key='{esc(label)}' "
                   f"data-everfailed='{int(ever_failed[cid])}'><h3>{esc(label)}</h3><div class='charts'>")
        ref = max([v for v in loga if v is not None] or [2.0])
        out.append(line_chart(logp, failed, tips, "-log10 p", loga, "-log10 corrected alpha", cap=3.0 * ref,
                              inconclusive=inconc))
        out.append(line_chart(ratio, failed, tips, "statistic / dof", [1.0] * len(runs), "1", cap=4.0,
                              inconclusive=inconc))
        out.append(line_chart(mde, failed, tips, "min. detectable effect w", inconclusive=inconc))
        out.append(line_chart(rt, failed, tips, "runtime [s]", inconclusive=inconc))
        out.append("</div></div>")
    out.append("</section>")
    data = {"runs": runs, "calibration": cal.to_dict(), "run_index": run_index}
    blob = json.dumps(data).replace("</", "<\\/")
    out.append(f"<script type='application/json' id='data'>{blob}</script>")
    out.append(f"<script>{JS}</script></main></body></html>")
    return "\n".join(out)


def build_dashboard(url: str, outdir: str | Path, title: str = "bsdfcheck dashboard",
                    last: int | None = None) -> Path:
    """Read the database at ``url`` and write ``outdir/index.html``; returns its path."""
    from bsdfcheck.db import load_history
    from bsdfcheck.fileio import write_text_atomic

    history = load_history(url, limit_runs=last)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    page = out / "index.html"
    write_text_atomic(page, render(history, title))
    write_text_atomic(out / "calibration.json", json.dumps(
        calibration(history["results"], {c["id"]: c for c in history["checks"]}).to_dict(), indent=1))
    return page


def add_dashboard_command(sub: argparse._SubParsersAction) -> None:
    """The ``dashboard`` command."""
    p = sub.add_parser("dashboard", help="build the static regression dashboard from a results database")
    p.add_argument("--db", default="results.sqlite", metavar="URL", help="results database (default results.sqlite)")
    p.add_argument("-o", "--output", required=True, metavar="SITE", help="output folder (index.html goes there)")
    p.add_argument("--title", default="bsdfcheck dashboard", help="page title")
    p.add_argument("--last", type=int, default=None, metavar="N", help="only the newest N runs")
    p.set_defaults(func=_cmd_dashboard)


def _cmd_dashboard(args: argparse.Namespace) -> int:
    from bsdfcheck.db import normalize_url
    from bsdfcheck.errors import BadInputError

    if args.last is not None and args.last < 1:
        raise BadInputError("--last", args.last, "an integer >= 1")
    url = normalize_url(args.db)
    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///"):]).is_file():
        raise BadInputError("--db", args.db, "an existing results database (record runs with --db first)")
    page = build_dashboard(url, args.output, args.title, args.last)
    from bsdfcheck.safetext import say

    say(f"bsdfcheck: dashboard written to {page}")
    return 0
