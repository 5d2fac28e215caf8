"""The Markdown summary of a run (``report.md``): for CI step summaries and PR comments."""

from __future__ import annotations

from bsdfcheck.safetext import code_span

from .summary import STATUS_LABEL, ReportModel, fmt_value, reason_text, wi_label


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_summary(model: ReportModel, html_name: str = "index.html") -> str:
    """Verdict, counts and one table row per result, failures first with the reason in words."""
    c = model.counts()
    total = sum(c.values())
    verdict = "PASSED" if model.passed else ("ERROR" if c["error"] else "FAILED")
    run = model.run
    lines = [
        f"## bsdfcheck: {verdict} ({c['passed']}/{total} checks passed) — {_cell(model.title)}",
        "",
        f"alpha {fmt_value(run.get('alpha'))} Sidak-corrected over {run.get('n_tests', '')} tests · "
        f"adapter {', '.join(model.adapters())} · bsdfcheck {run.get('harness_version', '')} · "
        f"run time {fmt_value(run.get('runtime_s'))} s · {run.get('created', '')}",
        "",
    ]
    bad = [e for e in model.entries if e.status != "passed"]
    if bad:
        lines.append("**Failures**")
        lines.append("")
        for e in bad:
            lines.append(f"- **{STATUS_LABEL[e.status]}** {code_span(e.check)} {_cell(e.material)} "
                         f"({wi_label(e.result)}): {_cell(reason_text(e.result))}")
        lines.append("")
    lines += [
        "| status | check | material | wi (deg) | p-value | statistic / dof | min. detectable effect | samples "
        "| runtime (s) | reason |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for e in model.entries:
        r = e.result
        stat = "-" if r.get("statistic") is None else f"{fmt_value(r.get('statistic'))} / {fmt_value(r.get('dof'))}"
        lines.append(
            f"| {STATUS_LABEL[e.status]} | {_cell(e.check)} | {_cell(e.material)} | {_cell(wi_label(r))} "
            f"| {fmt_value(r.get('p_value'))} | {stat} | {fmt_value(r.get('min_detectable_effect'))} "
            f"| {fmt_value(r.get('samples'))} | {fmt_value(r.get('runtime_s'))} | {_cell(reason_text(r))} |"
        )
    lines += ["", f"Full report with heatmaps and 3D lobe views: {code_span(html_name)} (in the report directory).", ""]
    return "\n".join(lines)
