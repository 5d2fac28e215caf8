"""pytest plugin (entry point ``pytest11``: ``bsdfcheck``): BSDF checks inside a renderer's test suite.

::

    def test_my_ggx(bsdf_check):
        bsdf_check("mypkg.bsdf_adapter:GGXAdapter", "ggx:alpha_u=0.2,alpha_v=0.05",
                   checks=["chi2"], wi=[(45, 30), (80, 120)], samples=200_000)

``bsdf_check`` runs the checks in-process and, when one fails, raises an ordinary pytest failure
whose message lists each failed check with its p-value, alpha and reason, and the path of the
report it wrote (``bsdfcheck.reports.report.write_report`` when the report extras are installed, else the results
JSON). It returns the :class:`~bsdfcheck.results.RunResult` when everything passed.

Options: ``--bsdfcheck-report-dir DIR`` (default: a folder under pytest's temporary directory)
and ``--bsdfcheck-samples N`` (overrides every call's sample count, e.g. for a nightly job).
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    """Register the plugin's command-line options."""
    group = parser.getgroup("bsdfcheck", "statistical BSDF checks")
    group.addoption("--bsdfcheck-report-dir", default=None, metavar="DIR",
                    help="where bsdf_check writes reports (default: under pytest's tmp dir)")
    group.addoption("--bsdfcheck-samples", default=None, metavar="N",
                    help="override the sample count of every bsdf_check call")


def adapter_spec(adapter: Any) -> str:
    """A loader spec for ``adapter``: a spec string as given, a class as ``file.py:Class``."""
    if isinstance(adapter, str):
        return adapter
    if inspect.isclass(adapter):
        try:
            return f"{inspect.getfile(adapter)}:{adapter.__qualname__}"
        except TypeError:
            return f"{adapter.__module__}:{adapter.__qualname__}"
    raise TypeError(f"bsdf_check: adapter must be a spec string or a class, not {type(adapter).__name__}")


def _write_report(run, outdir: Path) -> tuple[Path, str]:
    """Write the HTML report when the report generator is installed, else the JSON."""
    outdir.mkdir(parents=True, exist_ok=True)
    json_path = outdir / "results.json"
    run.write_json(json_path)
    try:
        from bsdfcheck.reports.report import write_report
    except ImportError as exc:  # the report extras (pyvista, matplotlib...) are not installed
        return json_path, f"results JSON (the HTML report needs the 'report' extra: {exc})"
    written = write_report(run.to_dict(), outdir)
    return written.index, "report"


def run_bsdf_check(
    adapter: Any,
    material: str | dict[str, Any],
    checks: Sequence[str] | str = ("chi2",),
    wi: Sequence[Sequence[float]] | Sequence[float] = ((45.0, 30.0),),
    samples: int | str = 200_000,
    seed: int = 1,
    report: str | Path | None = None,
    alpha: float = 0.01,
    options: dict[str, Any] | None = None,
    always_report: bool = False,
):
    """Run checks and raise ``pytest.fail`` with the reasons and the report path on failure.

    Parameters
    ----------
    adapter : str or type
        A loader spec (``reference``, ``file.py:Class``, ``package.module:Class``) or a class.
    material : str or dict
        A material string (``'ggx:alpha_u=0.2,alpha_v=0.05'``) or dict.
    checks : sequence of str or str
        Check names (``bsdfcheck list-checks``).
    wi : sequence of (theta_deg, phi_deg), or one pair
        Incident directions in degrees.
    samples : int or str
        Samples per check.
    seed : int
        Run seed (per-check seeds derive from it).
    report : str or Path, optional
        Folder for the report (written on failure, or always with ``always_report``).
    alpha : float
        Family-wise significance, Sidak-corrected over the checks of this call.
    options : dict, optional
        Check options (``grid``, ``statistic``...), as in a plan's ``[options]``.

    Returns
    -------
    RunResult
        When every check passed.
    """
    from bsdfcheck.errors import AdapterError, BadInputError
    from bsdfcheck.plans import plan_from_dict
    from bsdfcheck.runner import run_plan

    one_pair = len(wi) == 2 and all(isinstance(x, (int, float)) for x in wi)  # one (theta, phi) pair
    pairs = cast("Sequence[Sequence[float]]", [wi] if one_pair else wi)
    try:
        plan = plan_from_dict({
            "name": "pytest",
            "adapter": adapter_spec(adapter),
            "materials": [material],
            "wi": [list(w) for w in pairs],
            "checks": [checks] if isinstance(checks, str) else list(checks),
            "samples": samples,
            "seed": seed,
            "alpha": alpha,
            "options": dict(options or {}),
        })
        # Adapters are constructed first: bad materials and unloadable adapters fail here, with the
        # parameter named; errors of the adapter while checks run become results.
        run = run_plan(plan)
    except BadInputError as exc:
        pytest.fail(f"bsdf_check: bad input: {exc}", pytrace=False)
    except AdapterError as exc:
        pytest.fail(f"bsdf_check: adapter error: {exc}", pytrace=False)
    results = run.results
    if run.passed and not always_report:
        return run
    outdir = Path(report) if report else Path("bsdfcheck-report")
    path, what = _write_report(run, outdir)
    if run.passed:
        return run
    lines = [f"bsdf_check: {sum(not r.passed for r in results)} of {len(results)} checks failed "
             f"for {plan.cases[0].material_specs[0]} with adapter {plan.cases[0].adapter}:"]
    for r in results:
        if r.passed:
            continue
        p = "p = n/a" if r.p_value is None else f"p = {r.p_value:.4g}"
        lines.append(f"  {r.status.upper()} {r.check} wi=({r.wi['theta_deg']:g},{r.wi['phi_deg']:g}) "
                     f"N={r.samples} {p} alpha = {r.alpha:.4g}: {r.reason}")
    lines.append(f"  {what}: {path}")
    pytest.fail("\n".join(lines), pytrace=False)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)[:80] or "test"


@pytest.fixture
def bsdf_check(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Any]:
    """``bsdf_check(adapter, material, checks=..., wi=..., samples=..., seed=..., report=...)``.

    Reports go to ``report`` when given, else ``--bsdfcheck-report-dir``/TEST_NAME, else a
    folder under pytest's temporary directory.
    """
    base = request.config.getoption("bsdfcheck_report_dir")
    override = request.config.getoption("bsdfcheck_samples")
    calls = [0]

    def check(adapter: Any, material: str | dict[str, Any], **kw: Any):
        calls[0] += 1
        if kw.get("report") is None:
            name = _safe(request.node.name) + (f"-{calls[0]}" if calls[0] > 1 else "")
            kw["report"] = (Path(base) / name) if base else tmp_path_factory.mktemp(f"bsdfcheck-{name}", numbered=True)
        if override is not None:
            kw["samples"] = override
        return run_bsdf_check(adapter, material, **kw)

    return check
