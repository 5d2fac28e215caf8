"""What a report says about a run, shared by the HTML page and the Markdown summary.

Results come as plain dicts (``CheckResult.to_dict()``, i.e. the JSON that ``--json`` writes),
so the report renders checks it does not know by their ``details`` and ``data``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

#: Report order: failures first, then what is neither passed nor failed, then passes.
STATUS_ORDER = {"error": 0, "failed": 1, "inconclusive": 2, "not_applicable": 3, "passed": 4}
STATUS_LABEL = {"error": "ERROR", "failed": "FAIL", "inconclusive": "INCONCLUSIVE", "not_applicable": "N/A",
                "passed": "PASS"}
#: The statuses that are neither a pass nor a failure (listed after the failures, with their reason).
UNDECIDED = ("inconclusive", "not_applicable")


def status_of(r: dict[str, Any]) -> str:
    """``error``, ``failed``, ``inconclusive``, ``not_applicable`` or ``passed`` (from ``passed``
    for results written before statuses existed)."""
    s = r.get("status") or ("passed" if r.get("passed") else "failed")
    return s if s in STATUS_ORDER else ("passed" if r.get("passed") else "failed")


def material_label(r: dict[str, Any]) -> str:
    """The material as the user wrote it (``material_spec``), else a ``model:k=v`` rendering."""
    if r.get("material_spec"):
        return str(r["material_spec"])
    m = dict(r.get("material") or {})
    model = m.pop("model", "?")
    return f"{model}:" + ",".join(f"{k}={v}" for k, v in sorted(m.items()))


def wi_label(r: dict[str, Any]) -> str:
    """``theta=45 phi=30`` (degrees)."""
    wi = r.get("wi") or {}
    return f"theta={_num(wi.get('theta_deg'))} phi={_num(wi.get('phi_deg'))}"


def _num(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def fmt_value(v: Any) -> str:
    """A compact rendering of a figure: 4 significant digits, ints as they are."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        if len(v) <= 6 and all(not isinstance(x, (list, dict)) for x in v):
            return "[" + ", ".join(fmt_value(x) for x in v) + "]"
        return f"[{len(v)} values]"
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)[:200]
    return str(v)


def reason_text(r: dict[str, Any]) -> str:
    """Why a check failed, or was inconclusive or not applicable (its ``reason``), or in words why
    it passed."""
    st = status_of(r)
    if st in UNDECIDED:
        word = st.replace("_", " ")
        reason = str(r.get("reason") or "").strip()
        if not reason:
            return f"{word} (no reason given)"
        return reason if reason.lower().startswith((word, st)) else f"{word}: {reason}"
    if r.get("reason"):
        return str(r["reason"])
    if st == "error":
        return "adapter error"
    if r.get("hard_failures"):
        return "; ".join(str(x) for x in r["hard_failures"])
    p, a = r.get("p_value"), r.get("alpha")
    if isinstance(p, (int, float)) and isinstance(a, (int, float)):
        return f"p = {p:.3g} {'>' if st == 'passed' else '<='} alpha = {a:.3g}"
    return "all figures within tolerance" if st == "passed" else "failed"


def slug(text: str) -> str:
    """A file- and anchor-safe name."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")
    return s[:80] or "x"


@dataclass
class Entry:
    """One result with its place in the report."""

    result: dict[str, Any]
    index: int
    anchor: str

    @property
    def status(self) -> str:
        """``error``, ``failed`` or ``passed``."""
        return status_of(self.result)

    @property
    def check(self) -> str:
        """The check name."""
        return str(self.result.get("check", "?"))

    @property
    def material(self) -> str:
        """The material label."""
        return material_label(self.result)


@dataclass
class ReportModel:
    """A run ready to render: results ordered failures first, grouped by material."""

    run: dict[str, Any]
    entries: list[Entry] = field(default_factory=list)

    @classmethod
    def from_run_dict(cls, run: dict[str, Any]) -> ReportModel:
        """Order the run's results: errors, then failures, then passes (stable otherwise)."""
        results = list(run.get("results") or [])
        order = sorted(
            range(len(results)),
            key=lambda i: (STATUS_ORDER[status_of(results[i])], material_label(results[i]),
                           (results[i].get("wi") or {}).get("theta_deg") or 0.0,
                           (results[i].get("wi") or {}).get("phi_deg") or 0.0, str(results[i].get("check")), i),
        )
        entries = [Entry(results[i], i, f"r{i}-{slug(str(results[i].get('check', '')))}") for i in order]
        return cls(run=run, entries=entries)

    @property
    def passed(self) -> bool:
        """Whether every result passed (an inconclusive or not applicable result is not a pass)."""
        return all(e.status == "passed" for e in self.entries)

    @property
    def interrupted(self) -> bool:
        """Whether the run was interrupted (SIGINT, SIGTERM) before all its checks finished."""
        return bool(self.run.get("interrupted"))

    @property
    def interrupt_reason(self) -> str:
        """Which signal stopped the run after how many checks (empty when it finished)."""
        return str(self.run.get("interrupt_reason") or ("run interrupted" if self.interrupted else ""))

    def counts(self) -> dict[str, int]:
        """Results by status (every key of :data:`STATUS_ORDER`, zero included)."""
        out = dict.fromkeys(STATUS_ORDER, 0)
        for e in self.entries:
            out[e.status] += 1
        return out

    def verdict(self) -> tuple[str, str]:
        """``(state, words)`` of the run: state ``interrupted``, ``error``, ``failed``,
        ``inconclusive`` (nothing failed, some results inconclusive) or ``passed``; never
        ``passed`` with words that count an inconclusive result as a pass."""
        c = self.counts()
        total = sum(c.values())
        rest = "".join(f", {c[k]} {k.replace('_', ' ')}" for k in UNDECIDED if c[k])
        if self.interrupted:
            return "interrupted", (f"INTERRUPTED: {self.interrupt_reason}; {c['passed']} of {total} finished "
                                   f"checks passed, {c['failed']} failed, {c['error']} errors{rest}")
        if c["error"]:
            return "error", (f"ERROR: {c['error']} adapter errors, {c['failed']} failed, {c['passed']} of {total} "
                             f"passed{rest}")
        if c["failed"]:
            return "failed", f"FAILED: {c['failed']} of {total} checks failed{rest}"
        if c["inconclusive"]:
            return "inconclusive", (f"INCONCLUSIVE: {c['inconclusive']} of {total} checks inconclusive (the "
                                    f"harness could not reach its accuracy), {c['passed']} passed"
                                    + (f", {c['not_applicable']} not applicable" if c["not_applicable"] else ""))
        if c["not_applicable"]:
            return "passed", (f"PASSED: all {c['passed']} applicable checks passed, {c['not_applicable']} of "
                              f"{total} not applicable")
        return "passed", f"PASSED: all {total} checks passed"

    def materials(self) -> list[str]:
        """Materials in report order (a material with a failure comes first)."""
        seen: list[str] = []
        for e in self.entries:
            if e.material not in seen:
                seen.append(e.material)
        return seen

    @property
    def title(self) -> str:
        """The plan's name."""
        return str((self.run.get("plan") or {}).get("name") or "bsdfcheck run")

    def adapters(self) -> list[str]:
        """Distinct adapters."""
        return sorted({str(e.result.get("adapter", "")) for e in self.entries})
