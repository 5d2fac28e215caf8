"""Test plans: which adapter, materials, incident directions, checks, budget and significance.

A plan is a TOML file (``bsdfcheck run plan.toml``)::

    name = "reference samplers"
    adapter = "reference"
    samples = 1_000_000
    seed = 1
    alpha = 0.01                      # family-wise; Sidak-corrected over every test of the run
    checks = ["chi2"]
    materials = ["ggx:alpha_u=0.2,alpha_v=0.05", "blinn:exponent_u=10,exponent_v=100"]
    wi = [[0, 0], [45, 30], [80, 120]]   # [theta_deg, phi_deg]

    [options]                         # passed to every check
    grid = [100, 50]

    [[cases]]                         # optional extra groups; each key overrides the top level
    materials = ["ggx:alpha_u=0.3,alpha_v=0.3,sampling=vndf"]
    wi = [[85, 10]]

The command line builds the same :class:`Plan` from its flags, so ``check`` and ``run`` share
everything after parsing.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import BadInputError
from .executor import Task, task_seed
from .materials import material_to_string, parse_material_string
from .statistics import sidak

MAX_SAMPLES = 10**10


@dataclass
class Case:
    """One group of materials x incident directions x checks with a shared budget."""

    adapter: str
    materials: list[dict[str, Any]]
    material_specs: list[str]
    wi: list[tuple[float, float]]
    checks: list[str]
    samples: int
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class Plan:
    """A validated plan."""

    name: str
    cases: list[Case]
    seed: int = 1
    alpha: float = 0.01
    source: dict[str, Any] = field(default_factory=dict)

    def tasks(self) -> list[Task]:
        """Expand into tasks with Sidak-corrected alpha and per-task seeds."""
        corrected = sidak(self.alpha, self.n_statistical or 1)
        tasks = []
        for case in self.cases:
            for mat, spec in zip(case.materials, case.material_specs, strict=True):
                for wi in case.wi:
                    for check in case.checks:
                        t = Task(case.adapter, mat, spec, wi, check, case.samples, 0, corrected, dict(case.options))
                        tasks.append(dataclasses.replace(t, seed=task_seed(self.seed, t.key)))
        return tasks

    @property
    def n_statistical(self) -> int:
        """Number of statistical tests (the Sidak k)."""
        from .checks import REGISTRY

        return sum(
            len(c.materials) * len(c.wi) * sum(1 for ch in c.checks if REGISTRY[ch].statistical) for c in self.cases
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain data (for results files)."""
        return {
            "name": self.name,
            "seed": self.seed,
            "alpha": self.alpha,
            "cases": [
                {
                    "adapter": c.adapter,
                    "materials": c.material_specs,
                    "wi": [list(w) for w in c.wi],
                    "checks": c.checks,
                    "samples": c.samples,
                    "options": c.options,
                }
                for c in self.cases
            ],
        }


# --- validation helpers (shared with the CLI) -----------------------------------------
def parse_samples(value: Any, name: str = "samples") -> int:
    """An integer sample count in [1, 1e10]; accepts ``1e6`` and ``1_000_000``."""
    try:
        f = float(str(value).replace("_", ""))
    except ValueError:
        raise BadInputError(name, value, f"an integer in [1, {MAX_SAMPLES:.0e}]") from None
    if not math.isfinite(f) or f < 1 or f > MAX_SAMPLES or f != int(f):
        raise BadInputError(name, value, f"an integer in [1, {MAX_SAMPLES:.0e}]")
    return int(f)


#: Fewest samples chi2 accepts: below about 10 no two cells reach the pooled expected count, so
#: it has no degree of freedom and would fail a correct sampler (measured on GGX alpha 1e-4..2 and
#: Blinn 1e7 at theta_i 0 and 80: 8 samples failed, 20 passed); 100 leaves a margin.
MIN_CHI2_SAMPLES = 100


def check_sample_floor(plan: Plan) -> None:
    """Refuse (exit 2) a case that runs chi2 on fewer than :data:`MIN_CHI2_SAMPLES` samples."""
    for i, case in enumerate(plan.cases):
        if "chi2" in case.checks and case.samples < MIN_CHI2_SAMPLES:
            where = "samples" if len(plan.cases) == 1 else f"cases[{i}].samples"
            raise BadInputError(where, case.samples, f"an integer >= {MIN_CHI2_SAMPLES} for chi2 (fewer leave the "
                                                     "test no degree of freedom)")


def parse_alpha(value: Any, name: str = "alpha") -> float:
    """A significance level in (0, 1)."""
    try:
        a = float(value)
    except (TypeError, ValueError):
        raise BadInputError(name, value, "a number in (0, 1)") from None
    if not (0.0 < a < 1.0):
        raise BadInputError(name, value, "a number in (0, 1)")
    return a


def parse_wi(theta: Any, phi: Any, name: str = "wi") -> tuple[float, float]:
    """An incident direction in degrees: theta in [0, 90] (above the horizon), phi finite."""
    try:
        t, p = float(theta), float(phi)
    except (TypeError, ValueError):
        raise BadInputError(name, (theta, phi), "numbers (theta_deg, phi_deg)") from None
    if not math.isfinite(t) or not (0.0 <= t <= 90.0):
        raise BadInputError(f"{name} theta", theta, "[0, 90] degrees (wi above the horizon)")
    if not math.isfinite(p):
        raise BadInputError(f"{name} phi", phi, "a finite angle in degrees")
    return (t, p)


def parse_checks(names: Any, name: str = "checks") -> list[str]:
    """A non-empty list of registered check names (or a comma-separated string)."""
    from .checks import REGISTRY

    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not names:
        raise BadInputError(name, names, " | ".join(sorted(REGISTRY)))
    for n in names:
        if n not in REGISTRY:
            raise BadInputError(name, n, " | ".join(sorted(REGISTRY)))
    return list(dict.fromkeys(names))


def parse_grid(value: Any, name: str = "grid") -> tuple[int, int]:
    """A histogram resolution ``(n_phi, n_z)`` or ``'100x50'``; each in [2, 4096], n_z even."""
    if isinstance(value, str):
        parts = value.lower().split("x")
    else:
        parts = list(value)
    try:
        n_phi, n_z = (int(p) for p in parts)
    except (TypeError, ValueError):
        raise BadInputError(name, value, "'NPHIxNZ', e.g. 100x50") from None
    if not (2 <= n_phi <= 4096 and 2 <= n_z <= 4096 and n_z % 2 == 0):
        raise BadInputError(name, value, "n_phi in [2, 4096] and an even n_z in [2, 4096]")
    return n_phi, n_z


def validate_options(options: dict[str, Any]) -> dict[str, Any]:
    """Validate the known check options; unknown keys pass through to checks."""
    out = dict(options)
    if "grid" in out:
        out["grid"] = parse_grid(out["grid"], "options.grid")
    if "statistic" in out and out["statistic"] not in ("pearson", "g"):
        raise BadInputError("options.statistic", out["statistic"], "pearson | g")
    if "integration_tau" in out:
        tau = out["integration_tau"]
        if not isinstance(tau, (int, float)) or not (0 < tau <= 100):
            raise BadInputError("options.integration_tau", tau, "a number in (0, 100]")
    return out


def _materials(items: Any, name: str) -> tuple[list[dict[str, Any]], list[str]]:
    if isinstance(items, (str, dict)):
        items = [items]
    if not items:
        raise BadInputError(name, items, "a non-empty list of material strings or tables")
    mats, specs = [], []
    for item in items:
        if isinstance(item, str):
            m = parse_material_string(item)
            mats.append(m)
            specs.append(item)
        elif isinstance(item, dict) and "model" in item:
            mats.append(dict(item))
            specs.append(material_to_string(item))
        else:
            raise BadInputError(name, item, "'model:key=value,...' or a table with a 'model' key")
    return mats, specs


def _wis(items: Any, name: str) -> list[tuple[float, float]]:
    if not items:
        raise BadInputError(name, items, "a list of [theta_deg, phi_deg] pairs")
    out = []
    for w in items:
        if not isinstance(w, (list, tuple)) or len(w) != 2:
            raise BadInputError(name, w, "a [theta_deg, phi_deg] pair")
        out.append(parse_wi(w[0], w[1], name))
    return out


def plan_from_dict(d: dict[str, Any], name: str = "plan") -> Plan:
    """Build and validate a :class:`Plan` from a parsed TOML dict."""
    defaults = {k: d[k] for k in ("adapter", "materials", "wi", "checks", "samples", "options") if k in d}
    groups = d.get("cases") or [{}]
    if not isinstance(groups, list):
        raise BadInputError("cases", groups, "an array of tables ([[cases]])")
    if "cases" in d and ("materials" in d):
        groups = [{}] + groups
    cases = []
    for i, g in enumerate(groups):
        merged = {**defaults, **g}
        where = f"cases[{i}]" if "cases" in d else "plan"
        if "materials" not in merged:
            raise BadInputError(f"{where}.materials", None, "a non-empty list of material strings")
        mats, specs = _materials(merged["materials"], f"{where}.materials")
        opts = {**defaults.get("options", {}), **g.get("options", {})}
        cases.append(
            Case(
                adapter=str(merged.get("adapter", "reference")),
                materials=mats,
                material_specs=specs,
                wi=_wis(merged.get("wi", [[45, 30]]), f"{where}.wi"),
                checks=parse_checks(merged.get("checks", ["chi2"]), f"{where}.checks"),
                samples=parse_samples(merged.get("samples", 1_000_000), f"{where}.samples"),
                options=validate_options(opts),
            )
        )
    seed = d.get("seed", 1)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= 2**64 - 1:
        raise BadInputError("seed", seed, "an integer in 0..2**64-1")
    return Plan(
        name=str(d.get("name", name)),
        cases=cases,
        seed=seed,
        alpha=parse_alpha(d.get("alpha", 0.01)),
        source=d,
    )


def load_plan(path: str | Path) -> Plan:
    """Read and validate a TOML plan file."""
    p = Path(path)
    if not p.is_file():
        raise BadInputError("plan", str(path), "an existing TOML file")
    try:
        d = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise BadInputError("plan", str(path), f"valid TOML ({exc})") from None
    return plan_from_dict(d, name=p.stem)
