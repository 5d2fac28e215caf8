"""Generic report sections for any check, rendered from its ``details`` and ``data``.

The checks (pdf-integral, weight, reciprocity, furnace, stability, calibrate, diff, ...) need
no report code of their own: scalar figures become a table; list-valued fields become
histograms (error distributions, p-values), or curves against an x-like field such as
``cos_theta_i`` (furnace albedo); 2D lists become heatmaps; lists of records (a stability
sweep) become tables with the failing rows first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypeGuard

from . import images
from .chi2data import has_histogram
from .summary import fmt_value

CHI2_DATA_KEYS = {"shape", "phi_edges", "z_edges", "observed", "expected", "absorbed_observed", "absorbed_expected",
                  "frame"}
X_KEYS = ("cos_theta_i", "cos_theta", "cos_theta_o", "theta_deg", "theta_i_deg", "alpha", "roughness", "x")
TOLERANCE_KEYS = ("tolerance", "rtol", "atol", "threshold", "max_rel_error_allowed")
MAX_TABLE_ROWS = 200
MAX_FIGURES = 8


@dataclass
class Table:
    """A table: a title, column names, rows of strings; ``bad`` marks failing rows."""

    title: str
    columns: list[str]
    rows: list[list[str]]
    bad: list[bool] = field(default_factory=list)
    truncated: int = 0


@dataclass
class Section:
    """What a result shows beyond the summary row."""

    figures: list[tuple[str, bytes]] = field(default_factory=list)
    key_figures: list[tuple[str, str]] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)


def _is_number(v: Any) -> TypeGuard[int | float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numeric_list(v: Any) -> bool:
    return isinstance(v, list) and len(v) >= 2 and all(_is_number(x) or x is None for x in v) and any(
        _is_number(x) for x in v)


def _matrix(v: Any) -> bool:
    return (isinstance(v, list) and len(v) >= 2 and all(isinstance(r, list) and r for r in v)
            and len({len(r) for r in v}) == 1 and all(_is_number(x) or x is None for r in v for x in r))


def _records(v: Any) -> bool:
    return isinstance(v, list) and len(v) >= 1 and all(isinstance(x, dict) for x in v)


def flatten(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted key, value)`` of the scalars and short lists in a nested dict."""
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(flatten(v, key + "."))
        elif isinstance(v, list) and (len(v) > 6 or any(isinstance(x, (list, dict)) for x in v)):
            continue
        else:
            out.append((key, v))
    return out


def _row_bad(rec: dict[str, Any]) -> bool:
    if rec.get("passed") is False or rec.get("failed") is True or rec.get("ok") is False:
        return True
    st = rec.get("status")
    return isinstance(st, str) and st.lower() not in ("passed", "ok", "pass")


def records_table(title: str, recs: list[dict[str, Any]]) -> Table:
    """A table of records, failing ones first."""
    cols: list[str] = []
    for r in recs:
        for k in r:
            if k not in cols:
                cols.append(k)
    cols = cols[:10]
    order = sorted(range(len(recs)), key=lambda i: (not _row_bad(recs[i]), i))
    shown = order[:MAX_TABLE_ROWS]
    rows = [[fmt_value(recs[i].get(c)) for c in cols] for i in shown]
    return Table(title, cols, rows, [_row_bad(recs[i]) for i in shown], max(0, len(recs) - len(shown)))


def _tolerance(details: dict[str, Any]) -> float | None:
    for k in TOLERANCE_KEYS:
        v = details.get(k)
        if _is_number(v) and v > 0:
            return float(v)
    return None


def _log_scale(name: str, values: list[Any]) -> bool:
    if "p_value" in name or name.startswith("p_") or name.endswith("_p"):
        return False
    pos = [abs(x) for x in values if _is_number(x) and x != 0 and math.isfinite(x)]
    return bool(pos) and ("err" in name or "diff" in name) and max(pos) / min(pos) > 100.0


def build_section(result: dict[str, Any]) -> Section:
    """The generic section of any result: key figures, tables and figures from details/data."""
    details = dict(result.get("details") or {})
    data = dict(result.get("data") or {})
    sec = Section()
    sec.key_figures = [(k, fmt_value(v)) for k, v in flatten(details)]
    if result.get("min_detectable_effect") is not None:
        sec.key_figures.insert(0, ("min_detectable_effect", fmt_value(result["min_detectable_effect"])))
    for k, v in flatten(result.get("detectable") or {}, "detectable."):
        sec.key_figures.append((k, fmt_value(v)))
    tol = _tolerance(details)
    skip = CHI2_DATA_KEYS if has_histogram(result) else set()
    fields = {**{f"details.{k}": v for k, v in details.items()}, **{k: v for k, v in data.items() if k not in skip}}
    x_key = next((k for k in X_KEYS if _numeric_list(data.get(k))), None)
    used: set[str] = set()
    if x_key is not None:
        n = len(data[x_key])
        ys = {k: v for k, v in data.items() if k != x_key and k not in skip and _numeric_list(v) and len(v) == n}
        if ys:
            ref = 1.0 if any("albedo" in k or "energy" in k for k in ys) else None
            sec.figures.append((f"{', '.join(ys)} against {x_key}",
                                images.line_png(data[x_key], ys, f"{', '.join(ys)} vs {x_key}", x_key, ref)))
            used |= set(ys) | {x_key}
    for name, v in fields.items():
        if name in used or len(sec.figures) >= MAX_FIGURES:
            continue
        short = name.removeprefix("details.")
        if _matrix(v):
            sec.figures.append((short, images.matrix_png(v, short)))
        elif _numeric_list(v) and len(v) >= 8:
            is_p = "p_value" in short
            title = f"{short}: histogram" + (" (uniform if calibrated)" if is_p else "")
            sec.figures.append((title, images.histogram_png(v, title, short, _log_scale(short, v),
                                                            None if is_p else tol)))
        elif _records(v):
            sec.tables.append(records_table(short, v))
        elif isinstance(v, dict) and name in data and v and all(not isinstance(x, (dict, list)) for x in v.values()):
            sec.tables.append(Table(short, ["key", "value"], [[str(a), fmt_value(b)] for a, b in v.items()]))
    return sec
