"""The reports on the command line: ``bsdfcheck report RESULTS -o OUTDIR`` and ``--report OUTDIR``
on ``check`` and ``run`` (:func:`add_report_command`, :func:`add_arguments` and
:func:`write_report_output`, composed by :mod:`bsdfcheck.cli`).

``report`` exits 0 when the report was written and 2 when the results file is missing or not
a bsdfcheck results JSON. ``--report`` never changes the exit code of the run: a report that
cannot be written is a warning on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bsdfcheck.errors import EXIT_OK, BadInputError
from bsdfcheck.results import RunResult
from bsdfcheck.safetext import say


def load_results(path: str | Path) -> dict[str, Any]:
    """Read and validate a results JSON (as ``--json`` writes it).

    Raises
    ------
    BadInputError
        The file is missing, not JSON, or lacks the top-level ``results`` list of check objects.
    """
    p = Path(path)
    allowed = "a results JSON file written by 'bsdfcheck check/run --json'"
    if not p.is_file():
        raise BadInputError("results", str(path), f"{allowed} (no file at {p.resolve()})")
    try:
        run = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BadInputError("results", str(path), f"{allowed} (cannot parse it: {exc})") from None
    results = run.get("results") if isinstance(run, dict) else None
    if not isinstance(results, list) or not all(isinstance(r, dict) and "check" in r for r in results):
        raise BadInputError("results", str(path), f"{allowed} (no top-level 'results' list of check objects)")
    if "passed" not in run:
        raise BadInputError("results", str(path), f"{allowed} (no top-level 'passed')")
    return run


def _cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    run = load_results(args.results)
    out = write_report(run, args.output, with_views=not args.no_3d)
    for w in out.warnings:
        say(f"bsdfcheck: report warning: {w}", file=sys.stderr)
    say(f"bsdfcheck: report written to {out.index} ({len(out.pages)} pages, {out.views} 3D views, "
          f"{out.total_bytes / 1e6:.1f} MB, {out.seconds:.1f}s)")
    return EXIT_OK


def add_report_command(sub: argparse._SubParsersAction) -> None:
    """The ``report`` command."""
    p = sub.add_parser("report", help="write the HTML/Markdown report of a results JSON file")
    p.add_argument("results", help="results JSON written by 'check --json' or 'run --json'")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="report directory (created)")
    p.add_argument("--no-3d", action="store_true", help="skip the 3D lobe views (heatmaps and tables only)")
    p.set_defaults(func=_cmd_report)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``--report`` on ``check`` and ``run``."""
    p.add_argument("--report", metavar="OUTDIR", default=None,
                   help="write an HTML report (index.html, report.md, EXR heatmaps) to OUTDIR")


def write_report_output(run: RunResult, outdir: str | Path) -> Path | None:
    """The ``--report`` output: write the report of ``run``; returns its index page (``None``: not written).

    Never raises: a report that cannot be written is a warning on stderr and leaves the run's
    exit code alone.
    """
    try:
        from .report import write_report

        out = write_report(run.to_dict(), outdir)
        for w in out.warnings:
            say(f"bsdfcheck: report warning: {w}", file=sys.stderr)
        say(f"bsdfcheck: report written to {out.index}", flush=True)
        return Path(out.index)
    except Exception as exc:  # noqa: BLE001 - the report must not change the run's outcome
        say(f"bsdfcheck: report warning: could not write the report to {outdir}: {type(exc).__name__}: {exc}",
              file=sys.stderr)
    return None
