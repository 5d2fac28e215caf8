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
everything after parsing. The schema (every key, its type, range, default and meaning) is
:data:`PLAN_KEYS`, :data:`CASE_KEYS` and :data:`CHECK_OPTIONS`; docs/plans.md shows them
(:func:`schema_markdown`). :func:`plan_from_dict` validates a plan before anything runs: an unknown
key or a wrong type is a :class:`~bsdfcheck.errors.BadInputError` (exit 2) naming the key with its
path (``cases[1].samples``), the allowed keys or values, and the closest match.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import BadInputError
from .executor import Task, task_seed
from .materials import MITSUBA_MODEL, material_to_string, parse_material_string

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
    #: Material keys the adapter does not read are an error (exit 2) instead of a warning.
    strict_material: bool = False

    def tasks(self) -> list[Task]:
        """Expand into tasks with Sidak-corrected alpha and per-task seeds."""
        from .statistics import sidak  # numpy: the CLI reads plans before a command needs it

        corrected = sidak(self.alpha, self.n_statistical or 1)
        tasks = []
        for case in self.cases:
            for mat, spec in zip(case.materials, case.material_specs, strict=True):
                for wi in case.wi:
                    for check in case.checks:
                        t = Task(case.adapter, mat, spec, wi, check, case.samples, 0, corrected, dict(case.options))
                        tasks.append(dataclasses.replace(t, seed=task_seed(self.seed, t.seed_key)))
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
            "strict_material": self.strict_material,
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


# --- the schema ----------------------------------------------------------------------
@dataclass(frozen=True)
class PlanKey:
    """One key of a plan file outside ``[options]``: its type, default and meaning."""

    type: str
    default: str
    help: str
    in_cases: bool = False


#: Every top-level key of a plan file (docs/plans.md).
PLAN_KEYS: dict[str, PlanKey] = {
    "name": PlanKey("string", "the file's name without `.toml`", "name of the run (results, reports, database)"),
    "adapter": PlanKey(
        "string", '`"reference"`',
        "what is tested: `reference`, `FILE.py:Class`, `package.module:Class`, `mitsuba[:VARIANT]`, "
        "`exec:PROGRAM`, `lib:LIBRARY.so`, `file:SAMPLES.npz` (docs/adapters.md)", True),
    "materials": PlanKey(
        "array of material strings `\"model:key=value,...\"` or tables with a `model` key (or one of them)",
        "required (here or in every case)", "the materials; each runs with every `wi` and check of its group", True),
    "wi": PlanKey("array of `[theta_deg, phi_deg]`, theta in [0, 180], phi finite", "`[[45, 30]]`",
                  "incident directions in degrees (wi points away from the surface, z is the normal; theta > 90 "
                  "is below the horizon, tested for adapters that declare `transmits` or `two_sided`)", True),
    "checks": PlanKey("array of check names (or one comma-separated string)", '`["chi2"]`',
                      "the checks to run (`bsdfcheck list-checks`)", True),
    "samples": PlanKey("integer in [1, 1e10]; `1e6` and `\"1_000_000\"` are accepted", "`1_000_000`",
                       "samples per check (the command's `--samples` overrides it)", True),
    "seed": PlanKey("integer >= 0", "`1`", "run seed; each check's seed derives from it and the check's identity"),
    "alpha": PlanKey("number in (0, 1)", "`0.01`",
                     "family-wise significance, Sidak-corrected over every statistical test of the run"),
    "strict_material": PlanKey("boolean", "`false`",
                               "material keys the adapter does not read are an error (exit 2) instead of a warning"),
    "options": PlanKey("table", "`{}`", "check options (the `[options]` table below); a case's options override "
                       "the top level's key by key", True),
    "cases": PlanKey("array of tables `[[cases]]`", "none",
                     "further groups; each of their keys overrides the top level's"),
}
#: The keys a ``[[cases]]`` table may hold.
CASE_KEYS: tuple[str, ...] = tuple(k for k, v in PLAN_KEYS.items() if v.in_cases)


@dataclass(frozen=True)
class CheckOption:
    """One key of a plan's ``[options]`` table: a setting some check reads from ``ctx.options``.

    ``kind`` is ``number``, ``integer``, ``bool``, ``choice``, ``grid``, ``device`` or ``callable``; numbers and
    integers lie in ``low .. high`` (``low_inclusive``/``high_inclusive`` say which ends belong).
    """

    kind: str
    default: str
    checks: str
    help: str
    low: float | None = None
    high: float | None = None
    low_inclusive: bool = False
    high_inclusive: bool = True
    choices: tuple[str, ...] = ()
    even_z: bool = False

    @property
    def allowed(self) -> str:
        """The allowed values in words."""
        if self.kind in ("number", "integer"):
            lo = "[" if self.low_inclusive else "("
            hi = "]" if self.high_inclusive else ")"
            article = "a number" if self.kind == "number" else "an integer"
            return f"{article} in {lo}{_num(self.low)}, {_num(self.high)}{hi}"
        if self.kind == "bool":
            return "true | false"
        if self.kind == "choice":
            return " | ".join(self.choices)
        if self.kind == "grid":
            z = "an even n_z in [2, 4096]" if self.even_z else "n_z in [1, 4096]"
            return f"[n_phi, n_z] or 'NPHIxNZ', n_phi in [2, 4096] and {z}"
        if self.kind == "device":
            return DEVICE_ALLOWED
        return "a callable (Python API only, e.g. bsdf_check(options=...))"

    def parse(self, value: Any, name: str) -> Any:
        """The validated value (grids become ``(n_phi, n_z)``); BadInputError naming ``name`` otherwise."""
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise BadInputError(name, value, self.allowed)
            return value
        if self.kind == "choice":
            if not isinstance(value, str) or value.lower() not in self.choices:
                raise BadInputError(name, value, self.allowed + _hint(value, self.choices))
            return value.lower()
        if self.kind == "grid":
            return parse_grid(value, name, even_z=self.even_z)
        if self.kind == "device":
            return parse_device(value, name)
        if self.kind == "callable":
            if not callable(value):
                raise BadInputError(name, value, self.allowed)
            return value
        v = _real(value)
        if v is None or (self.kind == "integer" and v != int(v)):
            raise BadInputError(name, value, self.allowed)
        assert self.low is not None and self.high is not None
        above = v >= self.low if self.low_inclusive else v > self.low
        below = v <= self.high if self.high_inclusive else v < self.high
        if not (above and below):
            raise BadInputError(name, value, self.allowed)
        return int(v) if self.kind == "integer" else v


#: Every check option, in one place: the checks read these keys from ``ctx.options`` and nothing
#: else (tests/checks/test_validation.py greps the checks to keep it so); docs/plans.md shows them.
CHECK_OPTIONS: dict[str, CheckOption] = {
    "grid": CheckOption("grid", "`[100, 50]`", "chi2, pdf-integral, furnace",
                        "equal-area sphere grid of n_phi x n_z cells (the command's `--grid`)", even_z=True),
    "statistic": CheckOption("choice", '`"pearson"`', "chi2", "Pearson's X^2 or the likelihood-ratio G statistic "
                             "(the command's `--statistic`)", choices=("pearson", "g")),
    "integration_tau": CheckOption("number", "`0.1`", "chi2", "how far the pdf integration error may move the "
                                   "statistic (its standard deviation is sqrt(2 dof))", 0.0, 100.0),
    "pdf_integral_tau": CheckOption("number", "`0.01`", "pdf-integral",
                                    "integration tolerance of the pdf integral", 0.0, 100.0),
    "max_level": CheckOption("integer", "`10`", "chi2, pdf-integral, furnace",
                             "most refinement levels of the adaptive cell integration", 1, 30, low_inclusive=True),
    "lobe_domain": CheckOption("choice", '`"auto"`', "chi2, pdf-integral, furnace", "lobe-adapted domain for narrow "
                               "lobes: when needed, always, or never (docs/checks.md)",
                               choices=("auto", "always", "never")),
    "domain": CheckOption("choice", '`"auto"`', "chi2, pdf-integral", "the chi2 domain: `auto` (the slope chart "
                          "for anisotropy above 20:1 or theta_i above 80 degrees, else `lobe_domain`'s grid), "
                          "`sphere`, `lobe` or `slope` (docs/checks.md)", choices=("auto", "sphere", "lobe", "slope")),
    "slope_grid": CheckOption("grid", "`[64, 48]`", "chi2, pdf-integral",
                              "slope chart resolution `[n_phi, n_s]`"),
    "slope_radial": CheckOption("choice", '`"pareto"`', "chi2, pdf-integral", "radial map of the slope chart",
                                choices=("pareto", "ggx", "gauss")),
    "integration_max_evaluations": CheckOption("integer", "`max(3e7, 0.3 N)`", "chi2, pdf-integral",
                                               "pdf evaluations the integrator may spend before it stops (the "
                                               "result is inconclusive when its bound is not met)", 1e4, 1e10,
                                               low_inclusive=True),
    "no_fast_path": CheckOption("bool", "`false`", "chi2, pdf-integral, furnace",
                                "ignore the adapter's fast paths: sample through `sample()` instead of `histogram`, "
                                "integrate in numpy instead of `integrate_regions` (chi2) and "
                                "`weak_furnace_regions` (furnace's weak white furnace)"),
    "chunk_samples": CheckOption("integer", "none (one stream)", "chi2",
                                 "draw chi2's samples in chunks of this size, each from its own seed (SeedSequence "
                                 "spawn by chunk index), and add the histograms: the same numbers on any executor, "
                                 "and `--executor dask` spreads the chunks (the command's `--chunk-samples`; "
                                 "docs/distributed.md)", 1000, 1e15, low_inclusive=True, high_inclusive=True),
    "keep_histograms": CheckOption("bool", "`true`", "chi2, diff",
                                   "keep the histograms and error maps in the result's `data` (reports draw them)"),
    "weight_rtol": CheckOption("number", "`1e-3`", "weight",
                               "relative tolerance of `weight = f |cos_o| / pdf` and of the sample pdf", 0.0, 10.0),
    "weight_max_violation_share": CheckOption("number", "`0`", "weight", "share of the samples that may exceed "
                                              "`weight_rtol`", 0.0, 1.0, low_inclusive=True),
    "weight_floor": CheckOption("number", "`2^-23` (float32 epsilon)", "weight",
                                "absolute floor relative to the peak pdf and peak `f |cos_o|` of the samples",
                                0.0, 1.0, low_inclusive=True),
    "reciprocity_rtol": CheckOption("number", "`1e-4`", "reciprocity",
                                    "relative tolerance of `eval(wi, wo) == eval(wo, wi)`", 0.0, 10.0),
    "reciprocity_floor": CheckOption("number", "`2^-23` (float32 epsilon)", "reciprocity",
                                     "absolute floor per pair, relative to the larger specular peak of its two "
                                     "directions (docs/checks.md)", 0.0, 1.0, low_inclusive=True),
    "reciprocity_directions": CheckOption("choice", '`"auto"`', "reciprocity", "how reciprocity makes its "
                                          "stratified directions from the Sobol points: `opencl` (one kernel pass, "
                                          "within a few ulps of numpy's), `numpy`, or `auto` (the kernel from 2^19 "
                                          "pairs on)", choices=("auto", "opencl", "numpy")),
    "weak_furnace": CheckOption("bool", "on for `reference` and adapters exposing a distribution", "furnace",
                                "the weak white furnace test; `true` also for other adapters of a reference model, "
                                "`false` turns it off"),
    "furnace_directions": CheckOption("choice", '`"auto"`', "furnace", "how the furnace makes its Monte Carlo "
                                      "directions from the cell proposal: `opencl` (one kernel pass: the same cells, "
                                      "directions within a few ulps), `numpy`, or `auto` (the kernel from 2^19 "
                                      "samples on)", choices=("auto", "opencl", "numpy")),
    "stability_sweep": CheckOption("choice", '`"full"`', "stability", "sweep the model's extreme parameters too "
                                   "(`full`) or only the material itself", choices=("full", "material")),
    "float32_map": CheckOption("bool", "`true`", "stability",
                               "with `reference`: map where the float32 OpenCL sampler runs out of precision"),
    "diff_tolerance": CheckOption("number", "`1e-3`", "diff",
                                  "largest relative error of pdf and eval against the reference", 0.0, 1e6),
    "diff_floor": CheckOption("number", "`1e-6`", "diff", "relative errors are taken against at least this share "
                              "of the largest reference value: `|a - r| / max(|r|, floor max|r|)`", 0.0, 1.0),
    "diff_abs_floor": CheckOption("number", "`2^-23` (float32 epsilon)", "diff",
                                  "absolute floor relative to the reference's peak value", 0.0, 1.0,
                                  low_inclusive=True),
    "diff_samples": CheckOption("integer", "`min(samples, 2e5)`", "diff",
                                "sampled (wi, wo) pairs compared on top of the grid", 1, 1e8, low_inclusive=True),
    "diff_grid": CheckOption("grid", "`[64, 32]`", "diff", "hemisphere grid (n_phi x n_z) of compared directions"),
    "diff_input_precision": CheckOption("choice", "the adapter's `input_precision`, else `\"float64\"`", "diff",
                                        "round the compared pairs to float32 first (float32 renderers)",
                                        choices=("float32", "float64")),
    "delta_unit_tolerance": CheckOption("number", "`1e-5`", "delta",
                                        "tolerance of `| |wo| - 1 |` for delta samples", 0.0, 1.0),
    "progress": CheckOption("callable", "none", "chi2", "called with each sampled chunk's size (progress display)"),
    "binning": CheckOption("choice", '`"auto"`', "chi2", "how chi2 validates and bins an adapter's `sample()` "
                           "directions: `opencl` (one kernel pass, exact), `numpy`, or `auto` (the kernel from 2^22 "
                           "samples on or once OpenCL is up); the counts are the same", choices=("auto", "opencl",
                                                                                                 "numpy")),
    "device": CheckOption("device", '`"auto"`', "reference adapter, stability", "the OpenCL device of the reference "
                          "kernels: `auto` (a float64 device first), `cpu`, `gpu` or an index of `bsdfcheck devices` "
                          "(the command's `--device`; exit 2 when it does not exist)"),
}

#: The values of ``--device`` and the ``device`` option, in words.
DEVICE_ALLOWED = "auto | cpu | gpu | an OpenCL device index >= 0 (`bsdfcheck devices` lists them)"


def parse_device(value: Any, name: str = "--device") -> str | int:
    """``auto``, ``cpu``, ``gpu`` (lower-cased) or a device index (an int >= 0, also as digits).

    Only the form is checked here; whether the device exists is checked before a run
    (:func:`bsdfcheck.runner.check_devices`), so a plan stays valid on machines without it.
    """
    if isinstance(value, str) and value.strip().lower() in ("auto", "cpu", "gpu"):
        return value.strip().lower()
    if isinstance(value, str) and value.strip().isdigit():
        return int(value.strip())
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return int(value)
    raise BadInputError(name, value, DEVICE_ALLOWED + _hint(value, ("auto", "cpu", "gpu")))


def plan_with_device(plan: Plan, device: str | int) -> Plan:
    """``plan`` with the ``device`` option set in every case (the ``--device`` flag)."""
    return dataclasses.replace(plan, cases=[dataclasses.replace(c, options={**c.options, "device": device})
                                            for c in plan.cases])


def _num(x: float | None) -> str:
    """``1e+06`` -> ``1e6``."""
    return f"{x:g}".replace("e+0", "e").replace("e+", "e")


def _hint(word: Any, choices: Iterable[str]) -> str:
    """``"; did you mean `x`?"`` for the closest choice (difflib), or ``""``."""
    found = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return f"; did you mean `{found[0]}`?" if found else ""


def _real(value: Any) -> float | None:
    """A finite real number (not a bool), or None."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def _check_keys(table: dict[str, Any], allowed: Iterable[str], where: str, what: str) -> None:
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            top = f"; `{key}` is a top-level key" if key in PLAN_KEYS else ""
            raise BadInputError(f"{what} key `{where}{key}`", table[key],
                                f"{', '.join(allowed)} (docs/plans.md){top or _hint(key, allowed)}")


def schema_markdown() -> str:
    """The schema tables of docs/plans.md (top-level keys, ``[[cases]]`` keys, ``[options]``)."""
    def row(*cells: str) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    lines = [row("key", "type", "default", "meaning"), "|---|---|---|---|"]
    for k, v in PLAN_KEYS.items():
        lines.append(row(f"`{k}`", v.type, v.default, v.help))
    lines += ["", "A `[[cases]]` table may hold " + ", ".join(f"`{k}`" for k in CASE_KEYS) + ".", "",
              row("option", "type and range", "default", "read by", "meaning"), "|---|---|---|---|---|"]
    for k, o in CHECK_OPTIONS.items():
        lines.append(row(f"`{k}`", o.allowed, o.default, o.checks, o.help))
    return "\n".join(lines) + "\n"


# --- validation helpers (shared with the CLI) -----------------------------------------
def parse_samples(value: Any, name: str = "samples") -> int:
    """An integer sample count in [1, 1e10]; accepts ``1e6`` and ``1_000_000``."""
    allowed = f"an integer in [1, {MAX_SAMPLES:.0e}]"
    if isinstance(value, bool) or not isinstance(value, (str, numbers.Real)):
        raise BadInputError(name, value, allowed)
    try:
        f = float(str(value).replace("_", ""))
    except ValueError:
        raise BadInputError(name, value, allowed) from None
    if not math.isfinite(f) or f < 1 or f > MAX_SAMPLES or f != int(f):
        raise BadInputError(name, value, allowed)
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
    if isinstance(value, bool):
        raise BadInputError(name, value, "a number in (0, 1)")
    try:
        a = float(value)
    except (TypeError, ValueError):
        raise BadInputError(name, value, "a number in (0, 1)") from None
    if not (0.0 < a < 1.0):
        raise BadInputError(name, value, "a number in (0, 1)")
    return a


def parse_wi(theta: Any, phi: Any, name: str = "wi") -> tuple[float, float]:
    """An incident direction in degrees: theta in [0, 180], phi finite.

    theta > 90 is below the horizon: the checks test it for an adapter that declares ``transmits``
    or ``two_sided`` and answer ``not_applicable`` for a one-sided one (docs/math.md 10).
    """
    if isinstance(theta, bool) or isinstance(phi, bool):
        raise BadInputError(name, (theta, phi), "numbers (theta_deg, phi_deg)")
    try:
        t, p = float(theta), float(phi)
    except (TypeError, ValueError):
        raise BadInputError(name, (theta, phi), "numbers (theta_deg, phi_deg)") from None
    if not math.isfinite(t) or not (0.0 <= t <= 180.0):
        raise BadInputError(f"{name} theta", theta, "[0, 180] degrees (above 90: wi below the horizon)")
    if not math.isfinite(p):
        raise BadInputError(f"{name} phi", phi, "a finite angle in degrees")
    return (t, p)


def parse_checks(names: Any, name: str = "checks") -> list[str]:
    """A non-empty list of registered check names (or a comma-separated string)."""
    from .checks import REGISTRY

    known = sorted(REGISTRY)
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    if not isinstance(names, (list, tuple)) or not names:
        raise BadInputError(name, names, "a non-empty list of check names: " + " | ".join(known))
    for n in names:
        if not isinstance(n, str) or n not in REGISTRY:
            raise BadInputError(name, n, " | ".join(known) + _hint(n, known))
    return list(dict.fromkeys(names))


def parse_grid(value: Any, name: str = "grid", even_z: bool = True) -> tuple[int, int]:
    """A histogram resolution ``(n_phi, n_z)`` or ``'100x50'``; each in [2, 4096], n_z even.

    With ``even_z=False`` (the diff check's hemisphere grid) ``n_z`` may be any integer in [1, 4096].
    """
    z_range = "an even n_z in [2, 4096]" if even_z else "n_z in [1, 4096]"
    if isinstance(value, str):
        parts: list[Any] = value.lower().split("x")
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        raise BadInputError(name, value, "'NPHIxNZ', e.g. 100x50, or [n_phi, n_z]")
    if len(parts) != 2 or any(isinstance(p, (bool, float)) for p in parts):
        raise BadInputError(name, value, "'NPHIxNZ', e.g. 100x50, or [n_phi, n_z]")
    try:
        n_phi, n_z = (int(p) for p in parts)
    except (TypeError, ValueError):
        raise BadInputError(name, value, "'NPHIxNZ', e.g. 100x50, or [n_phi, n_z]") from None
    ok_z = 2 <= n_z <= 4096 and n_z % 2 == 0 if even_z else 1 <= n_z <= 4096
    if not (2 <= n_phi <= 4096 and ok_z):
        raise BadInputError(name, value, f"n_phi in [2, 4096] and {z_range}")
    return n_phi, n_z


def validate_options(options: Any, where: str = "options.") -> dict[str, Any]:
    """Validate check options against :data:`CHECK_OPTIONS`; an unknown key is an error.

    ``where`` prefixes the key in messages (``cases[1].options.``).
    """
    if not isinstance(options, dict):
        raise BadInputError(where.rstrip("."), options, "a table of check options ([options])")
    out = {}
    for key, value in options.items():
        spec = CHECK_OPTIONS.get(key)
        if spec is None:
            raise BadInputError(f"check option `{where}{key}`", value,
                                f"{', '.join(CHECK_OPTIONS)} (docs/plans.md){_hint(key, CHECK_OPTIONS)}")
        out[key] = spec.parse(value, f"{where}{key}")
    return out


def _material_table(item: dict[str, Any], name: str) -> dict[str, Any]:
    model = item.get("model")
    if not isinstance(model, str) or not model.strip():
        raise BadInputError(f"{name}.model", model, "a model name string, e.g. 'ggx'")
    # Mitsuba plugin parameters may be booleans (sample_visible = false); other models' keys may not.
    bools = model == MITSUBA_MODEL
    for k, v in item.items():
        if (isinstance(v, bool) and not bools) or not isinstance(v, (str, numbers.Real)):
            raise BadInputError(f"{name}.{k}", v, "a number, a boolean (mitsuba only) or a string" if bools
                                else "a number or a string")
    return dict(item)


def _materials(items: Any, name: str, base_dir: str | Path | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """Materials of a plan or ``--material``; ``@file.xml`` paths are relative to ``base_dir``
    (the plan's directory; None: the current directory)."""
    if isinstance(items, (str, dict)):
        items = [items]
    if not isinstance(items, (list, tuple)) or not items:
        raise BadInputError(name, items, "a non-empty list of material strings or tables")
    mats, specs = [], []
    for j, item in enumerate(items):
        if isinstance(item, str):
            m = parse_material_string(item, f"{name}[{j}]", base_dir)
            mats.append(m)
            specs.append(item)
        elif isinstance(item, dict) and "model" in item:
            m = _material_table(item, f"{name}[{j}]")
            mats.append(m)
            specs.append(material_to_string(m))
        else:
            raise BadInputError(f"{name}[{j}]", item, "'model:key=value,...' or a table with a 'model' key")
    return mats, specs


def _wis(items: Any, name: str) -> list[tuple[float, float]]:
    if not isinstance(items, (list, tuple)) or not items:
        raise BadInputError(name, items, "a non-empty list of [theta_deg, phi_deg] pairs")
    out = []
    for j, w in enumerate(items):
        if not isinstance(w, (list, tuple)) or len(w) != 2:
            raise BadInputError(f"{name}[{j}]", w, "a [theta_deg, phi_deg] pair")
        out.append(parse_wi(w[0], w[1], f"{name}[{j}]"))
    return out


def _string(value: Any, name: str, allowed: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise BadInputError(name, value, allowed)
    return value


#: How each key of a group (the top level or a ``[[cases]]`` table) is validated.
_GROUP_PARSERS: dict[str, Callable[[Any, str], Any]] = {
    "adapter": lambda v, n: _string(v, n, "an adapter spec string, e.g. 'reference' or 'my_bsdf.py:MyBSDF'"),
    "materials": _materials,
    "wi": _wis,
    "checks": parse_checks,
    "samples": parse_samples,
    "options": lambda v, n: validate_options(v, n + "."),
}


def _group(table: dict[str, Any], where: str, base_dir: str | Path | None = None) -> dict[str, Any]:
    """The validated group keys of ``table`` (``where`` prefixes the names in messages; ``base_dir``:
    the directory ``@file.xml`` materials are relative to)."""
    return {k: (_materials(table[k], f"{where}{k}", base_dir) if k == "materials"
                else _GROUP_PARSERS[k](table[k], f"{where}{k}")) for k in CASE_KEYS if k in table}


def plan_from_dict(d: dict[str, Any], name: str = "plan", base_dir: str | Path | None = None) -> Plan:
    """Build and validate a :class:`Plan` from a parsed TOML dict (the schema: :data:`PLAN_KEYS`).

    ``base_dir`` is the directory ``@file.xml`` materials are relative to (a plan file's directory;
    None: the current directory).

    Raises
    ------
    BadInputError
        For an unknown key (with the allowed keys and the closest one) or a value of the wrong type
        or range; the message names the key with its path, e.g. ``cases[1].samples``.
    """
    if not isinstance(d, dict):
        raise BadInputError("plan", d, "a table of plan keys (docs/plans.md)")
    _check_keys(d, PLAN_KEYS, "", "plan")
    top = _group(d, "", base_dir)
    raw_cases = d.get("cases", [])
    if not isinstance(raw_cases, list):
        raise BadInputError("cases", raw_cases, "an array of tables ([[cases]])")
    groups: list[tuple[str, dict[str, Any]]] = []
    for i, g in enumerate(raw_cases):
        if not isinstance(g, dict):
            raise BadInputError(f"cases[{i}]", g, "a table ([[cases]])")
        _check_keys(g, CASE_KEYS, f"cases[{i}].", "[[cases]]")
        groups.append((f"cases[{i}].", _group(g, f"cases[{i}].", base_dir)))
    if not groups or "materials" in top:
        groups.insert(0, ("", {}))
    cases = []
    for where, g in groups:
        merged = {**top, **g}
        if "materials" not in merged:
            raise BadInputError(f"{where}materials", None, "a non-empty list of material strings (here or at the top)")
        mats, specs = merged["materials"]
        cases.append(
            Case(
                adapter=str(merged.get("adapter", "reference")),
                materials=[dict(m) for m in mats],
                material_specs=list(specs),
                wi=list(merged.get("wi", [(45.0, 30.0)])),
                checks=list(merged.get("checks", ["chi2"])),
                samples=merged.get("samples", 1_000_000),
                options={**top.get("options", {}), **g.get("options", {})},
            )
        )
    seed = d.get("seed", 1)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**64 - 1:
        raise BadInputError("seed", seed, "an integer in 0..2**64-1")
    alpha = d.get("alpha", 0.01)
    if _real(alpha) is None:
        raise BadInputError("alpha", alpha, "a number in (0, 1)")
    strict = d.get("strict_material", False)
    if not isinstance(strict, bool):
        raise BadInputError("strict_material", strict, "true | false")
    return Plan(
        name=_string(d["name"], "name", "a string") if "name" in d else name,
        cases=cases,
        seed=seed,
        alpha=parse_alpha(alpha),
        source=d,
        strict_material=strict,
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
    return plan_from_dict(d, name=p.stem, base_dir=p.resolve().parent)
