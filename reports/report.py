"""Build a report directory from a run: ``index.html`` (+ one page per material when there are
several), ``report.md``, ``results.json`` and ``exr/*.exr``.

Usage: ``bsdfcheck report results.json -o OUTDIR`` or ``--report OUTDIR`` on ``check``/``run``
(reports/cli.py), or :func:`write_report` from Python.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.fileio import write_text_atomic

from . import html as page
from . import images
from .chi2data import chi2_grids, has_histogram
from .markdown import markdown_summary
from .sections import build_section
from .summary import STATUS_ORDER, Entry, ReportModel, material_label, slug, status_of, wi_label


@dataclass
class ReportOutput:
    """What :func:`write_report` wrote."""

    outdir: Path
    index: Path
    pages: list[Path] = field(default_factory=list)
    markdown: Path | None = None
    exr: list[Path] = field(default_factory=list)
    views: int = 0
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def total_bytes(self) -> int:
        """Size of everything in the report directory."""
        return sum(p.stat().st_size for p in self.outdir.rglob("*") if p.is_file())


def _exr_metadata(r: dict[str, Any], quantity: str, grids) -> dict[str, Any]:
    wi = r.get("wi") or {}
    return {
        "ImageDescription": f"bsdfcheck {r.get('check')} {quantity}: {material_label(r)} {wi_label(r)}",
        "bsdfcheck:check": str(r.get("check")),
        "bsdfcheck:quantity": quantity,
        "bsdfcheck:material": material_label(r),
        "bsdfcheck:material_json": json.dumps(r.get("material") or {}, sort_keys=True),
        "bsdfcheck:adapter": str(r.get("adapter", "")),
        "bsdfcheck:wi_theta_deg": wi.get("theta_deg"),
        "bsdfcheck:wi_phi_deg": wi.get("phi_deg"),
        "bsdfcheck:wi": wi.get("vector"),
        "bsdfcheck:N": int(r.get("samples") or 0),
        "bsdfcheck:p_value": r.get("p_value") if r.get("p_value") is not None else float("nan"),
        "bsdfcheck:statistic": r.get("statistic"),
        "bsdfcheck:dof": r.get("dof"),
        "bsdfcheck:passed": int(bool(r.get("passed"))),
        "bsdfcheck:status": status_of(r),
        "bsdfcheck:rows": "row 0 = band nearest z=+1; columns = phi cells from 0",
        "bsdfcheck:z_edges": grids.z_edges.tolist()[::-1],
        "bsdfcheck:phi_edges": grids.phi_edges.tolist(),
    }


def _chi2_parts(e: Entry, outdir: Path, out: ReportOutput, with_views: bool) -> dict[str, Any]:
    r = e.result
    grids = chi2_grids(r)
    p = r.get("p_value")
    ptxt = "p = n/a" if p is None else f"p = {p:.3g}"
    heatmaps = [
        ("observed", images.heatmap_png(grids, "observed", f"observed (N = {grids.samples:g})")),
        ("expected", images.heatmap_png(grids, "expected", "expected: N x integral of pdf")),
        ("residual", images.heatmap_png(grids, "residual", f"residual, {ptxt}")),
    ]
    exr = []
    base = f"{slug(material_label(r))}_{slug(wi_label(r))}_{slug(str(r.get('check')))}_{e.index}"
    for q, img in images.chi2_exr_images(grids).items():
        path = images.write_exr(outdir / "exr" / f"{base}_{q}.exr", img, _exr_metadata(r, q, grids))
        out.exr.append(path)
        exr.append((q, path.relative_to(outdir).as_posix()))
    parts: dict[str, Any] = {"heatmaps": heatmaps, "exr": exr, "view": None}
    if with_views:
        try:
            from .lobe3d import render_view

            wi = np.asarray((r.get("wi") or {}).get("vector") or [0.0, 0.0, 1.0], dtype=np.float64)
            parts["view"] = render_view(grids, wi, f"{material_label(r)} {wi_label(r)}")
            out.views += 1
        except Exception as exc:  # noqa: BLE001 - a report without 3D views beats no report
            parts["view_error"] = f"{type(exc).__name__}: {exc}"
            out.warnings.append(f"3D view of {e.anchor}: {parts['view_error']}")
    return parts


def _page(model: ReportModel, entries: list[Entry], heading: str, outdir: Path, out: ReportOutput,
          href, back: str = "", with_views: bool = True) -> str:
    blobs: list[str] = []
    cards = []
    for e in entries:
        chi2 = _chi2_parts(e, outdir, out, with_views) if has_histogram(e.result) else None
        cards.append(page.card_html(e, build_section(e.result), chi2, blobs))
    sub = ReportModel(run=model.run, entries=entries)
    body = "\n".join([
        page.header_html(sub, heading, back),
        page.failures_html(entries, href),
        "<h2>Summary</h2>",
        page.summary_table(entries, href),
        "<h2>Details</h2>",
        *cards,
    ])
    viewer = None
    if blobs:
        import base64

        from .lobe3d import viewer_module_gzip

        viewer = base64.b64encode(viewer_module_gzip()).decode("ascii")
    return page.page_html(sub, heading, body, blobs, viewer)


def write_report(run: dict[str, Any], outdir: str | Path, with_views: bool = True) -> ReportOutput:
    """Write the report of a run (the dict of ``RunResult.to_dict()`` / the ``--json`` file).

    Parameters
    ----------
    run : dict
        The run; its ``results`` are rendered failures first.
    outdir : str or Path
        The report directory (created).
    with_views : bool
        Render the 3D lobe views (pyvista); without them the page has the heatmaps only.
    """
    t0 = time.perf_counter()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    model = ReportModel.from_run_dict(run)
    out = ReportOutput(outdir=outdir, index=outdir / "index.html")
    write_text_atomic(outdir / "results.json", json.dumps(run, indent=1, allow_nan=False))
    materials = model.materials()
    if len(materials) <= 1:
        html = _page(model, model.entries, f"bsdfcheck report: {model.title}", outdir, out,
                     lambda e: f"#{e.anchor}", with_views=with_views)
        write_text_atomic(out.index, html)
        out.pages.append(out.index)
    else:
        page_of = {m: f"material-{i + 1:02d}-{slug(m)}.html" for i, m in enumerate(materials)}
        for m in materials:
            entries = [e for e in model.entries if e.material == m]
            back = "<p><a href='index.html'>&larr; all materials</a></p>"
            html = _page(model, entries, f"{m}", outdir, out, lambda e: f"#{e.anchor}", back, with_views)
            path = outdir / page_of[m]
            write_text_atomic(path, html)
            out.pages.append(path)
        write_text_atomic(out.index, _index_html(model, page_of))
        out.pages.insert(0, out.index)
    out.markdown = outdir / "report.md"
    write_text_atomic(out.markdown, markdown_summary(model, "index.html"))
    out.seconds = time.perf_counter() - t0
    return out


def _index_html(model: ReportModel, page_of: dict[str, str]) -> str:
    def href(e: Entry) -> str:
        return f"{page_of[e.material]}#{e.anchor}"

    rows = []
    for m in model.materials():
        es = [e for e in model.entries if e.material == m]
        n_pass = sum(e.status == "passed" for e in es)
        status = min((e.status for e in es), key=lambda st: STATUS_ORDER[st])  # the worst: error, failed, ...
        rows.append(f"<tr class='{status}'><td>{page.badge(status)}</td><td><a href='{page.esc(page_of[m])}'>"
                    f"{page.esc(m)}</a></td><td class='num'>{n_pass}/{len(es)}</td></tr>")
    body = "\n".join([
        page.header_html(model, f"bsdfcheck report: {model.title}"),
        page.failures_html(model.entries, href),
        "<h2>Materials</h2>",
        "<table><tr><th>status</th><th>material (page with heatmaps and 3D views)</th><th>passed</th></tr>"
        + "".join(rows) + "</table>",
        "<h2>Summary</h2>",
        page.summary_table(model.entries, href),
    ])
    return page.page_html(model, f"bsdfcheck report: {model.title}", body, [], None)


def link_scene_view(outdir: str | Path, href: str = "scene.html") -> bool:
    """Add a link to the scene view (``bsdfcheck scene --run --report``) to an existing report's
    ``index.html``, above its materials table (below its heading for a one-material report);
    returns whether the index links to it now."""
    index = Path(outdir) / "index.html"
    if not index.is_file():
        return False
    text = index.read_text(encoding="utf-8")
    link = (f"<h2>Scene</h2>\n<p><a href='{page.esc(href)}'>Scene view</a>: the first-hit image, each "
            "pixel coloured by the verdict of the BSDF it rests on.</p>\n")
    if link in text:
        return True
    # above the materials table (several materials), else right after the report's heading block
    anchor = "<h2>Materials</h2>" if "<h2>Materials</h2>" in text else "</h1>"
    if anchor not in text:
        return False
    at = text.index(anchor) + (0 if anchor.startswith("<h2>") else len(anchor))
    write_text_atomic(index, text[:at] + ("" if anchor.startswith("<h2>") else "\n") + link + text[at:])
    return True

