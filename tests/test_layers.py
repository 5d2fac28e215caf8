"""The package's layers, checked statically: every module's imports (``ast``, nothing is imported).

Layers, lowest first (docs/architecture.md draws them). A module may import modules of its own
layer and of the layers listed for it, nothing else; imports inside functions and under
``if TYPE_CHECKING:`` count like the others.

============== ============================================================ ==================================
layer          modules                                                      may import
============== ============================================================ ==================================
foundation     bsdfcheck (``__version__``), bsdfcheck.errors, console,      --
               provenance, scipy_modules, scipy_preload
reference_impl bsdfcheck.reference_impl.*                                   foundation
data           bsdfcheck.results, bsdfcheck.materials                       foundation
adapters       bsdfcheck.adapters.*, bsdfcheck.conventions                  foundation, data, reference_impl
math           domain, lobe_domain, integration, statistics, binning,       foundation, data, reference_impl
               cell_directions
checks         bsdfcheck.checks.*                                           foundation, data, reference_impl,
                                                                            adapters, math
run            executor, dask_executor, plans, runner, worker_env           foundation, data, reference_impl,
                                                                            adapters, math, checks
scene          bsdfcheck.scenes.* (scene readers, directions, budget,       foundation, data, reference_impl,
               plan writer)                                                 adapters, math, run
outputs        budget, gate, db, db_cli, migrations.*, github, junit,       foundation, data, math, checks,
               reports.*                                                    run
service        bsdfcheck.service.* (serve, tokens, jobs, --upload client)   foundation, data, reference_impl,
                                                                            math, checks, run, outputs
compose        cli, cli_args, __main__, entry, calibrate, pytest_plugin,    everything
               demo, new_adapter
============== ============================================================ ==================================

Besides the table:

- the import graph of the modules has no cycle;
- the graph between packages has no cycle, where the packages are ``reference_impl``,
  ``adapters``, ``checks``, ``reports``, ``migrations`` and the top-level modules of ``bsdfcheck``
  split by layer (``bsdfcheck[foundation]``, ``bsdfcheck[math]``, ``bsdfcheck[run]``...);
- only ``bsdfcheck.entry`` (the console script, which ``bsdfcheck.__main__`` calls) imports ``bsdfcheck.cli``
  (the CLI composes; nothing composes it);
- building the parser imports no heavy library (``bsdfcheck --version`` stays fast).
"""

from __future__ import annotations

import ast
import graphlib
import subprocess
import sys
import tomllib
from fnmatch import fnmatch
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: layer -> module patterns (fnmatch on dotted names, relative to ``bsdfcheck``), lowest layer first.
LAYERS: dict[str, tuple[str, ...]] = {
    "foundation": ("bsdfcheck", "bsdfcheck.errors", "bsdfcheck.fileio", "bsdfcheck.safetext",
                   "bsdfcheck.console", "bsdfcheck.provenance", "bsdfcheck.scipy_modules", "bsdfcheck.scipy_preload"),
    "reference_impl": ("bsdfcheck.reference_impl", "bsdfcheck.reference_impl.*"),
    "data": ("bsdfcheck.results", "bsdfcheck.materials"),
    # conventions: which reference BSDF a renderer's material string matches (sample-file adapter, diff check)
    "adapters": ("bsdfcheck.adapters", "bsdfcheck.adapters.*", "bsdfcheck.conventions"),
    # binning: chi2's validation and cells of adapter samples (an OpenCL kernel of reference_impl/kernels, or numpy);
    # cell_directions: the furnace's directions from a cell proposal (a kernel too, or numpy)
    "math": ("bsdfcheck.domain", "bsdfcheck.lobe_domain", "bsdfcheck.slope_domain", "bsdfcheck.integration",
             "bsdfcheck.statistics", "bsdfcheck.binning", "bsdfcheck.cell_directions"),
    "checks": ("bsdfcheck.checks", "bsdfcheck.checks.*"),
    # dask_executor: the executor seam on a Dask cluster (--executor dask); imports Dask inside its functions
    "run": ("bsdfcheck.executor", "bsdfcheck.dask_executor", "bsdfcheck.plans", "bsdfcheck.runner",
            "bsdfcheck.worker_env"),
    # scenes: readers of Mitsuba 3 / pbrt-v4 scenes and the plan they imply (the `scene` command is in compose)
    "scene": ("bsdfcheck.scenes", "bsdfcheck.scenes.*"),
    "outputs": ("bsdfcheck.budget", "bsdfcheck.gate", "bsdfcheck.db", "bsdfcheck.db_cli", "bsdfcheck.migrations",
                "bsdfcheck.migrations.*", "bsdfcheck.github", "bsdfcheck.junit", "bsdfcheck.reports",
                "bsdfcheck.reports.*"),
    # service: bsdfcheck serve (FastAPI app, tokens, jobs, live dashboard) and the --upload client
    "service": ("bsdfcheck.service", "bsdfcheck.service.*"),
    "compose": ("bsdfcheck.cli", "bsdfcheck.cli_args", "bsdfcheck.__main__", "bsdfcheck.entry", "bsdfcheck.calibrate",
                "bsdfcheck.pytest_plugin", "bsdfcheck.demo", "bsdfcheck.new_adapter"),
}

#: layer -> the other layers it may import (its own is always allowed).
MAY_IMPORT: dict[str, set[str]] = {
    "foundation": set(),
    "reference_impl": {"foundation"},
    "data": {"foundation"},
    "adapters": {"foundation", "data", "reference_impl"},
    "math": {"foundation", "data", "reference_impl"},
    "checks": {"foundation", "data", "reference_impl", "adapters", "math"},
    "run": {"foundation", "data", "reference_impl", "adapters", "math", "checks"},
    "scene": {"foundation", "data", "reference_impl", "adapters", "math", "run"},
    "outputs": {"foundation", "data", "reference_impl", "math", "checks", "run"},
    "service": {"foundation", "data", "reference_impl", "math", "checks", "run", "outputs"},
    "compose": {"foundation", "data", "reference_impl", "adapters", "math", "checks", "run", "scene", "outputs",
                "service"},
}

SUBPACKAGES = ("bsdfcheck.reference_impl", "bsdfcheck.adapters", "bsdfcheck.checks", "bsdfcheck.reports",
               "bsdfcheck.migrations", "bsdfcheck.scenes", "bsdfcheck.service")
HEAVY = ("sqlalchemy", "pyvista", "vtk", "scipy.stats", "pyopencl", "mitsuba", "matplotlib", "fastapi", "uvicorn",
         "argon2", "starlette", "dask", "distributed")


def _modules() -> dict[str, Path]:
    """Every module of the installed package: dotted name -> source file (from pyproject's package-dir)."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    package_dir = cfg["tool"]["setuptools"]["package-dir"]
    mods: dict[str, Path] = {}
    for pkg, folder in package_dir.items():
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            mods[".".join([pkg, *parts])] = path
    return mods


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if _is_package(module) else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _known(name: str) -> str | None:
    """The longest prefix of ``name`` that is a module of the package."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in MODULES:
            return ".".join(parts)
        parts.pop()
    return None


def imports_of(module: str) -> set[str]:
    """The package's modules that ``module`` imports (anywhere in the file)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"), filename=str(MODULES[module]))
    out: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        for t in targets:
            k = _known(t)
            if k is not None and k != module:
                out.add(k)
    return out


GRAPH = {m: imports_of(m) for m in MODULES}


def layer_of(module: str) -> str:
    """The layer of a module (exactly one)."""
    hits = [layer for layer, pats in LAYERS.items() if any(fnmatch(module, p) for p in pats)]
    assert len(hits) == 1, f"{module} is in {hits or 'no layer'}: add it to LAYERS in tests/test_layers.py"
    return hits[0]


def package_of(module: str) -> str:
    """The package node of a module for the package graph."""
    for sub in SUBPACKAGES:
        if module == sub or module.startswith(sub + "."):
            return sub
    return f"bsdfcheck[{layer_of(module)}]"


def test_the_scan_sees_the_package():
    # the scan must find the modules and their imports, or every test below would pass vacuously
    assert {"bsdfcheck.cli", "bsdfcheck.gate", "bsdfcheck.db", "bsdfcheck.reference_impl.bsdf",
            "bsdfcheck.adapters.loader", "bsdfcheck.reports.dashboard", "bsdfcheck.checks.chi2"} <= set(MODULES)
    assert "bsdfcheck.checks.base" in GRAPH["bsdfcheck.checks.chi2"]  # from .base import ...
    assert "bsdfcheck.adapters.loader" in GRAPH["bsdfcheck.executor"]  # an import inside a function
    assert "bsdfcheck.gate" in GRAPH["bsdfcheck.cli"]  # from . import gate


def test_every_module_has_one_layer():
    for m in MODULES:
        layer_of(m)


def test_layers_import_only_what_the_table_allows():
    bad = []
    for m, targets in GRAPH.items():
        lm = layer_of(m)
        for t in sorted(targets):
            lt = layer_of(t)
            if lt != lm and lt not in MAY_IMPORT[lm] and t != "bsdfcheck":
                bad.append(f"{m} ({lm}) imports {t} ({lt})")
    assert not bad, "layer violations:\n" + "\n".join(bad)


def test_reference_impl_needs_only_errors():
    # The oracle stands alone: besides itself only the version, the errors, the atomic file
    # writes (the kernel binary cache, reference_impl/program_cache.py) and SciPy's import without
    # numpy's tooling (bsdfcheck.scipy_modules), all standard library.
    for m, targets in GRAPH.items():
        if layer_of(m) == "reference_impl":
            outside = {t for t in targets if layer_of(t) != "reference_impl"}
            assert outside <= {"bsdfcheck", "bsdfcheck.errors", "bsdfcheck.fileio", "bsdfcheck.scipy_modules"}, (
                m, outside)


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def test_module_imports_are_acyclic():
    assert _cycle(GRAPH) is None, f"import cycle: {' -> '.join(_cycle(GRAPH) or [])}"


def test_packages_are_acyclic():
    pkgs: dict[str, set[str]] = {}
    for m, targets in GRAPH.items():
        pm = package_of(m)
        pkgs.setdefault(pm, set()).update(package_of(t) for t in targets if package_of(t) != pm)
    assert len(pkgs) >= 8
    assert _cycle(pkgs) is None, f"package cycle: {' -> '.join(_cycle(pkgs) or [])}"


def test_the_cycle_detector_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) is not None
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_only_the_entry_point_imports_the_cli():
    users = sorted(m for m, targets in GRAPH.items() if "bsdfcheck.cli" in targets)
    assert users == ["bsdfcheck.entry"]
    assert "bsdfcheck.entry" in GRAPH["bsdfcheck.__main__"]


def _called_name(node: ast.expr) -> str:
    """The name a call or a decorator calls (``register`` for ``@register(...)``, ``x.register``)."""
    f = node.func if isinstance(node, ast.Call) else node
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")


def _registers(name: str) -> bool:
    return name in ("append", "insert", "add", "update", "setdefault") or name.startswith("register")


def test_no_module_registers_itself_at_import():
    # No module-level call of a register*()/hook function, no registering decorator, no item
    # assignment into a module-level table, and no SINKS/COMMAND_HOOKS/PLAN_HOOKS lists.
    for m, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
                name = _called_name(node.value)
                assert not _registers(name), f"{m}: module-level {name}() call"
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                for deco in node.decorator_list:
                    name = _called_name(deco)
                    assert not name.startswith("register"), f"{m}: {node.name} is registered by @{name}"
            if isinstance(node, ast.Assign):
                for t in node.targets:
                    assert not isinstance(t, ast.Subscript), f"{m}: module-level item assignment {ast.unparse(t)}"
            if isinstance(node, (ast.Assign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    assert getattr(t, "id", "") not in ("SINKS", "COMMAND_HOOKS", "PLAN_HOOKS"), m
    assert not (ROOT / "harness" / "cli_extensions.py").exists()


def test_the_registration_detector_sees_decorators_and_calls():
    source = "@register('x')\ndef f(): pass\n@checks.register_check\ndef g(): pass\nregister_scheme('a', f)\n"
    tree = ast.parse(source)
    assert [_called_name(d) for n in tree.body[:2] for d in n.decorator_list] == ["register", "register_check"]
    assert _registers(_called_name(tree.body[2].value)) and not _registers("print")


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["check", "--help"], ["run", "--help"]])
def test_building_the_parser_imports_no_heavy_library(argv):
    code = (
        "import sys, contextlib, io\n"
        "from bsdfcheck.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        f"        main({argv!r})\n"
        "    except SystemExit:\n"
        "        pass\n"
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout


def test_db_cli_default_matches_db():
    from bsdfcheck import db, db_cli

    assert db_cli.DEFAULT_DB == db.DEFAULT_DB
