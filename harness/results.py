"""Result objects: plain dataclasses with ``to_dict()``; JSON is the interchange format.

A run's JSON has a top-level ``passed`` (bool) and ``results``: one object per
(material, wi, check) with at least ``check``, ``material``, ``wi``, ``passed``, ``p_value``,
``statistic``, ``dof``, ``samples``, ``alpha`` (the corrected significance) and ``runtime_s``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SCHEMA_VERSION = 1


def _plain(value: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats into JSON-safe values."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if math.isnan(f):
            return None
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return value


@dataclass
class IncidentDirection:
    """An incident direction given in degrees; ``vector`` is the unit vector in the local frame."""

    theta_deg: float
    phi_deg: float

    @property
    def vector(self) -> np.ndarray:
        """Unit vector (x, y, z)."""
        t, p = math.radians(self.theta_deg), math.radians(self.phi_deg)
        return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])

    def to_dict(self) -> dict[str, Any]:
        """Plain data."""
        return {"theta_deg": self.theta_deg, "phi_deg": self.phi_deg, "vector": self.vector.tolist()}


@dataclass
class CheckResult:
    """Outcome of one check for one (material, incident direction).

    ``status`` is ``passed``, ``failed`` or ``error`` (the adapter broke the protocol);
    ``reason`` says in words why a check failed. ``details`` holds check-specific figures,
    ``data`` bulky arrays for reports (histograms), ``detectable`` what the check could detect.
    """

    check: str
    material: dict[str, Any]
    wi: dict[str, Any]
    passed: bool
    p_value: float | None
    statistic: float | None
    dof: int | None
    samples: int
    alpha: float
    runtime_s: float
    adapter: str = "reference"
    seed: int | None = None
    status: str = ""
    reason: str = ""
    min_detectable_effect: float | None = None
    detectable: dict[str, Any] = field(default_factory=dict)
    hard_failures: list[str] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    material_spec: str = ""

    def __post_init__(self):
        if not self.status:
            self.status = "passed" if self.passed else "failed"

    @property
    def key(self) -> str:
        """Stable identity of the check across runs (adapter, material, wi, check)."""
        m = self.material_spec or json.dumps(self.material, sort_keys=True)
        return f"{self.adapter}|{m}|theta={self.wi.get('theta_deg')},phi={self.wi.get('phi_deg')}|{self.check}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = _plain(asdict(self))
        d["key"] = self.key
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CheckResult:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in names})


@dataclass
class RunResult:
    """All results of one ``check`` or ``run`` invocation."""

    results: list[CheckResult]
    alpha: float
    n_tests: int
    plan: dict[str, Any] = field(default_factory=dict)
    harness_version: str = ""
    runtime_s: float = 0.0
    created: str = ""

    @property
    def passed(self) -> bool:
        """True when every result passed."""
        return all(r.passed for r in self.results)

    @property
    def has_error(self) -> bool:
        """True when some result is an adapter error."""
        return any(r.status == "error" for r in self.results)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the top-level ``passed`` and ``results``."""
        return {
            "schema_version": SCHEMA_VERSION,
            "passed": self.passed,
            "alpha": self.alpha,
            "n_tests": self.n_tests,
            "harness_version": self.harness_version,
            "created": self.created,
            "runtime_s": self.runtime_s,
            "plan": _plain(self.plan),
            "summary": {
                "total": len(self.results),
                "passed": sum(r.passed for r in self.results),
                "failed": sum((not r.passed) and r.status != "error" for r in self.results),
                "errors": sum(r.status == "error" for r in self.results),
            },
            "results": [r.to_dict() for r in self.results],
        }

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON, atomically (:func:`bsdfcheck.fileio.write_text_atomic`).

        Raises
        ------
        bsdfcheck.fileio.OutputWriteError
            The file could not be written (path and OS reason named); a previous file is unchanged.
        """
        from .fileio import write_text_atomic

        write_text_atomic(path, json.dumps(self.to_dict(), indent=1, allow_nan=False))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunResult:
        """Inverse of :meth:`to_dict`."""
        return cls(
            results=[CheckResult.from_dict(r) for r in d.get("results", [])],
            alpha=d.get("alpha", 0.01),
            n_tests=d.get("n_tests", len(d.get("results", []))),
            plan=d.get("plan", {}),
            harness_version=d.get("harness_version", ""),
            runtime_s=d.get("runtime_s", 0.0),
            created=d.get("created", ""),
        )

    @classmethod
    def read_json(cls, path: str | Path) -> RunResult:
        """Load a results file written by :meth:`write_json`."""
        return cls.from_dict(json.loads(Path(path).read_text()))
