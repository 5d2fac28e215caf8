"""The Markdown summary of a run (``report.md``): for CI step summaries and PR comments."""

from __future__ import annotations

from bsdfcheck.safetext import code_span

from .summary import STATUS_LABEL, ReportModel, fmt_value, reason_text, wi_label

#: The lists before the table: failures, then the results that are neither passed nor failed.
_LISTS = (("Failures", ("error", "failed")),
          ("Inconclusive (the harness could not reach its accuracy)", ("inconclusive",)),
          ("Not applicable", ("not_applicable",)))


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown_summary(model: ReportModel, html_name: str = "index.html") -> str:
    """Verdict, counts and one table row per result, failures first with the reason in words, then
    the inconclusive and not applicable results with theirs; an interrupted run says so first."""
    c = model.counts()
    total = sum(c.values())
    state, words = model.verdict()
    verdict = {"interrupted": "INTERRUPTED", "error": "ERROR", "failed": "FAILED", "inconclusive": "INCONCLUSIVE",
               "passed": "PASSED"}[state]
    rest = "".join(f", {c[k]} {k.replace('_', ' ')}" for k in ("inconclusive", "not_applicable") if c[k])
    run = model.run
    lines = [
        f"## bsdfcheck: {verdict} ({c['passed']}/{total} checks passed{rest}) — {_cell(model.title)}",
        "",
        f"alpha {fmt_value(run.get('alpha'))} Sidak-corrected over {run.get('n_tests', '')} tests · "
        f"adapter {', '.join(model.adapters())} · bsdfcheck {run.get('harness_version', '')} · "
        f"run time {fmt_value(run.get('runtime_s'))} s · {run.get('created', '')}",
        "",
    ]
    if model.interrupted:
        lines += [f"**Interrupted**: {_cell(model.interrupt_reason)}; only the checks that finished are listed.", ""]
    for title, statuses in _LISTS:
        these = [e for e in model.entries if e.status in statuses]
        if not these:
            continue
        lines.append(f"**{title}**")
        lines.append("")
        for e in these:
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
