"""The import graph of the console script's entry point: which modules each command line loads.

Start-up time is what a user waits for on every call (CI runs many small ones); the graph, not a
time, is asserted: a fresh interpreter runs :func:`bsdfcheck.entry.main` (the ``bsdfcheck``
script, :mod:`bsdfcheck.__main__`) on a command line and reports ``sys.modules`` at the end.

- ``--version`` loads nothing beyond the standard library and ``bsdfcheck`` / ``bsdfcheck.entry``
  (no numpy, not the CLI);
- parsing ``check`` (``--help``) loads the CLI but no heavy library, numpy included (scipy, pyopencl,
  pyvista, SQLAlchemy, Mitsuba, tqdm); nor does reading the checks of a ``run``'s plan file, which
  comes before a ``--jobs N`` run starts its fork server (so the server's imports do not wait for
  numpy's in the parent);
- a ``check --checks chi2`` run of the reference loads what chi2 needs (scipy.special for the
  p-value and the detectable effect, pyopencl for the in-kernel histogram when a device is there, and
  what the installed SciPy's scipy.special imports itself: SciPy 1.18's loads scipy.linalg):
  not scipy.stats, scipy.optimize or any other check's module, and none of the output libraries;
- naming checks (``bsdfcheck.checks.REGISTRY``, ``plans.parse_checks``) imports no check module.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Imported by a command only when it needs them (docs/architecture.md).
HEAVY = ("numpy", "scipy", "scipy.special", "scipy.stats", "scipy.optimize", "scipy.linalg", "scipy.integrate",
         "pyopencl", "pyvista", "vtk", "sqlalchemy", "alembic",
         "psycopg", "mitsuba", "drjit", "matplotlib", "tqdm", "tomlkit", "plyfile")

DRIVER = """
import json, sys
from bsdfcheck.entry import main
try:
    code = main(sys.argv[2:])
except SystemExit as exc:
    code = exc.code
with open(sys.argv[1], "w") as fh:
    json.dump({"code": code, "modules": sorted(sys.modules)}, fh)
"""


def loaded(tmp_path: Path, *argv: str) -> tuple[int, set[str]]:
    """Exit code and ``sys.modules`` after ``bsdfcheck ARGV`` in a fresh interpreter."""
    out = tmp_path / "modules.json"
    proc = subprocess.run([sys.executable, "-c", DRIVER, str(out), *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert out.exists(), proc.stderr
    data = json.loads(out.read_text())
    return data["code"], set(data["modules"])


def script_output(script: str):
    """The JSON that ``script`` prints, run in a fresh interpreter from the repository root."""
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def heavy(modules: set[str]) -> set[str]:
    return {m for m in HEAVY if m in modules}


def scipy_special_loads() -> set[str]:
    """The :data:`HEAVY` modules that ``import scipy.special`` alone loads in a fresh interpreter (numpy, scipy,
    scipy.special, and whatever the installed SciPy's scipy.special imports itself)."""
    return heavy(set(script_output("import json, sys\nimport scipy.special\nprint(json.dumps(sorted(sys.modules)))\n")))


def test_version_loads_no_numpy_and_not_the_cli(tmp_path):
    code, modules = loaded(tmp_path, "--version")
    assert code == 0
    assert heavy(modules) == set()
    ours = {m for m in modules if m == "bsdfcheck" or m.startswith("bsdfcheck.")}
    assert ours == {"bsdfcheck", "bsdfcheck.entry"}


def test_version_line_is_the_parsers(capsys):
    from bsdfcheck.cli import build_parser
    from bsdfcheck.entry import main

    assert main(["--version"]) == 0
    fast = capsys.readouterr().out
    try:
        build_parser().parse_args(["--version"])
    except SystemExit:
        pass
    assert capsys.readouterr().out == fast == f"bsdfcheck {__import__('bsdfcheck').__version__}\n"


def test_parsing_check_loads_no_heavy_library(tmp_path):
    code, modules = loaded(tmp_path, "check", "--checks", "chi2", "--help")
    assert code == 0
    assert "bsdfcheck.cli" in modules
    assert heavy(modules) == set()
    # nothing of a check, an adapter or the reference implementation before a run needs it
    assert not {m for m in modules if m.startswith(("bsdfcheck.checks", "bsdfcheck.reference_impl",
                                                    "bsdfcheck.adapters."))}


def test_reading_a_runs_checks_loads_no_heavy_library():
    # bsdfcheck.cli.run_command starts the fork server of a --jobs N run right after parsing, with the
    # plan's checks (planned_checks): what comes before it is on the path to the first task.
    script = (
        "import json, sys\n"
        "from bsdfcheck.cli import build_parser, planned_checks\n"
        "args = build_parser().parse_args(['run', 'benchmarks/plans/jobs30.toml', '--jobs', '2'])\n"
        "print(json.dumps([sorted(planned_checks(args)), sorted(sys.modules)]))\n"
    )
    checks, modules = script_output(script)
    assert checks == ["chi2", "weight"]
    assert heavy(set(modules)) == set()


def test_chi2_run_loads_only_what_chi2_needs(tmp_path):
    code, modules = loaded(tmp_path, "check", "--adapter", "reference", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
                           "--samples", "20000", "--checks", "chi2", "--no-progress", "--quiet")
    assert code == 0
    # the p-value and the detectable effect come from scipy.special's ufuncs: no scipy.stats, no scipy.optimize;
    # beyond what scipy.special's own import loads (SciPy 1.18's, for Python >= 3.12, loads scipy.linalg too)
    assert heavy(modules) - {"pyopencl"} == {"numpy", "scipy", "scipy.special"} | scipy_special_loads()
    assert not {m for m in modules if m.startswith(("scipy.stats", "scipy.optimize", "scipy.integrate"))}
    # numpy's tooling that SciPy's import touches is registered but never executed (bsdfcheck.scipy_modules)
    assert {"numpy.f2py", "numpy.testing"} <= modules
    assert not {m for m in modules if m.startswith(("numpy.f2py.", "numpy.testing."))}
    # of the outputs only the modules that add their commands to the parser
    reports = {m for m in modules if m.startswith("bsdfcheck.reports")}
    assert reports == {"bsdfcheck.reports", "bsdfcheck.reports.cli", "bsdfcheck.reports.dashboard"}
    assert "bsdfcheck.db" not in modules and not {m for m in modules if m.startswith("bsdfcheck.scenes")}
    # of the checks only chi2 (and the helpers it imports); the renderer conventions of diff are not loaded
    assert "bsdfcheck.checks.chi2" in modules
    other = {f"bsdfcheck.checks.{m}" for m in ("delta", "diff", "furnace", "pdf_integral", "reciprocity", "stability",
                                                "weight")}
    assert not other & modules
    assert "bsdfcheck.conventions" not in modules


def test_naming_checks_imports_no_check_module():
    script = (
        "import json, sys\n"
        "from bsdfcheck.checks import REGISTRY\n"
        "from bsdfcheck.plans import parse_checks\n"
        "names = parse_checks('chi2,furnace')\n"
        "stat = sorted(n for n, s in REGISTRY.items() if s.statistical)\n"
        "print(json.dumps([names, stat, sorted(sys.modules)]))\n"
    )
    names, stat, modules = script_output(script)
    assert names == ["chi2", "furnace"] and stat == ["chi2", "delta", "furnace", "pdf-integral"]
    assert {m for m in modules if m.startswith("bsdfcheck.checks.")} == {"bsdfcheck.checks.base"}
    assert not {m for m in modules if m == "scipy" or m.startswith("scipy.")}


def test_registry_functions_import_their_module_when_called():
    from bsdfcheck import checks
    from bsdfcheck.checks.chi2 import run_chi2

    spec = checks.REGISTRY["chi2"]
    assert callable(spec.fn) and spec.fn.load() is run_chi2
    assert checks.furnace.run_furnace is checks.REGISTRY["furnace"].fn.load()  # modules reachable as attributes


def test_the_process_shutdown_prints_nothing(tmp_path):
    # A failing run's report loads libraries with nanobind bindings; a shutdown that leaves objects
    # uncollected (gc.freeze at exit) makes them print leak warnings on stderr.
    from tests.report_fixtures import write_swapped_adapter

    spec = write_swapped_adapter(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--adapter", spec,
                           "--material", "ggx:alpha_u=0.3,alpha_v=0.3", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
                           "--samples", "1e5", "--checks", "chi2", "--no-progress", "--quiet",
                           "--report", str(tmp_path / "report")],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr
    assert "leaked" not in proc.stderr and "nanobind" not in proc.stderr, proc.stderr


def test_outputs_and_exit_codes_of_a_process(tmp_path):
    out = tmp_path / "run.json"
    proc = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--material", "ggx:alpha_u=0.2,alpha_v=0.05",
                           "--samples", "20000", "--checks", "chi2", "--no-progress", "--quiet", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert [r["check"] for r in json.loads(out.read_text())["results"]] == ["chi2"]
    bad = subprocess.run([sys.executable, "-m", "bsdfcheck", "check", "--material", "ggx:alpha_u=0.2",
                          "--checks", "no-such-check"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no-such-check" in bad.stderr


def test_scipy_without_numpy_tooling_keeps_that_tooling_working():
    # SciPy imported through load_scipy runs neither numpy.f2py nor numpy.testing; each still works on first use
    script = (
        "import json, sys\n"
        "from bsdfcheck.scipy_modules import load_scipy\n"
        "special = load_scipy('special')\n"
        "stats = load_scipy('stats')\n"
        "ran = sorted(m for m in sys.modules if m.startswith(('numpy.f2py.', 'numpy.testing.')))\n"
        "p = [float(special.chdtrc(3, 2.0)), float(stats.chi2.sf(2.0, 3))]\n"
        "import numpy as np\n"
        "from numpy.testing import assert_array_equal\n"
        "assert_array_equal(np.arange(3), [0, 1, 2])\n"
        "np.testing.assert_allclose(1.0, 1.0)\n"
        "import numpy.f2py\n"
        "tooling = [type(np.testing).__name__, callable(np.f2py.run_main), np.f2py.__name__]\n"
        "print(json.dumps([ran, p, tooling, 'numpy.f2py.crackfortran' in sys.modules]))\n"
    )
    ran, p, tooling, f2py_ran = script_output(script)
    assert ran == []
    assert p[0] == p[1] and abs(p[0] - 0.5724067044708798) < 1e-15  # Q(3/2, 1): the same ufunc both ways
    assert tooling == ["module", True, "numpy.f2py"] and f2py_ran


def test_scipy_modules_leaves_loaded_numpy_tooling_as_it_is():
    import numpy as np
    import numpy.testing

    from bsdfcheck.scipy_modules import defer_numpy_tooling

    before = sys.modules["numpy.testing"]
    defer_numpy_tooling()
    assert sys.modules["numpy.testing"] is before is np.testing is numpy.testing
