"""The built wheel, installed (not editable) into a fresh venv beside a toy renderer project.

The toy project has its own top-level ``adapters``, ``reports`` and ``harness`` packages, the
names that bsdfcheck's repository folders carry; installed bsdfcheck must not care. The fresh
venv sees bsdfcheck only through the wheel: its dependencies come from a ``.pth`` that lists
mirrors (folders of symlinks) of this interpreter's site-packages without bsdfcheck's editable
install (its finder, its ``.pth`` and its dist-info). The wheel is built without build isolation,
so no network is needed; that takes setuptools >= 77 (the ``test`` extra): without it the tests
are skipped, or fail under ``CI=true``. ``-s`` prints the time each step took.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
VERSION = PYPROJECT["project"]["version"]
PACKAGE_DIRS: dict[str, str] = PYPROJECT["tool"]["setuptools"]["package-dir"]
OLD_NAMES = ("harness", "adapters", "reports", "reference_impl")  # the folder names: never installed
DEPS_PTH = "_bsdfcheck_test_deps.pth"


def _run(cmd: list[str | Path], *, cwd: Path, env: dict[str, str] | None = None, timeout: float = 300):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return proc


def _ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, f"{proc.args}\nexit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def _source_files() -> list[str]:
    """The repository files of the mapped folders (git's list when this is a git checkout)."""
    folders = sorted(set(PACKAGE_DIRS.values()))
    if (ROOT / ".git").exists() and shutil.which("git"):
        proc = _run(["git", "ls-files", "--", *folders], cwd=ROOT)
        if proc.returncode == 0 and proc.stdout.strip():
            return [f for f in proc.stdout.splitlines() if (ROOT / f).is_file()]
    return [str(p.relative_to(ROOT)) for d in folders for p in (ROOT / d).rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"]


def _installed_path(repo_file: str) -> str:
    """Where a repository file lands in the wheel, by the package-dir mapping."""
    best = max((n for n, d in PACKAGE_DIRS.items() if repo_file.startswith(d + "/")), key=len)
    return best.replace(".", "/") + "/" + repo_file[len(PACKAGE_DIRS[best]) + 1:]


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment for the fresh venv: nothing that points back at the repository."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTEST_ADDOPTS", "PYTEST_PLUGINS",
                        "PYTEST_DISABLE_PLUGIN_AUTOLOAD", "VIRTUAL_ENV", "GITHUB_ACTIONS")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def timing():
    t0 = time.perf_counter()
    marks: dict[str, float] = {}
    yield marks
    marks["total"] = time.perf_counter() - t0
    print("\nwheel install test timing (s): " + ", ".join(f"{k} {v:.1f}" for k, v in marks.items()))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory, timing) -> Path:
    """Build the wheel from a copy of the repository's package files (the checkout stays clean)."""
    probe = _run([sys.executable, "-c", "import setuptools; print(setuptools.__version__)"], cwd=ROOT)
    have = probe.stdout.strip()
    if probe.returncode != 0 or int(have.split(".")[0]) < 77:
        msg = (f"building the wheel without network needs setuptools>=77 (found {have or 'none'}); "
               "scripts/setup.sh installs it with the test extra")
        if os.environ.get("CI") == "true":  # CI runs scripts/setup.sh first: a missing tool is a setup bug
            pytest.fail(msg)
        pytest.skip(msg)
    t0 = time.perf_counter()
    src = tmp_path_factory.mktemp("src")
    for f in _source_files() + ["pyproject.toml", "README.md", "LICENSE"]:
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    out = tmp_path_factory.mktemp("dist")
    _ok(_run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
              "-q", "-w", out, src], cwd=src))
    wheels = sorted(out.glob("bsdfcheck-*.whl"))
    assert [w.name for w in wheels] == [f"bsdfcheck-{VERSION}-py3-none-any.whl"]
    timing["build"] = time.perf_counter() - t0
    return wheels[0]


def _mirror_site_packages(dest: Path) -> list[Path]:
    """Symlink mirrors of this interpreter's site-packages folders, without bsdfcheck itself."""
    mirrors = []
    sites = [Path(p) for p in sys.path if Path(p).name in ("site-packages", "dist-packages") and Path(p).is_dir()]
    for i, site in enumerate(dict.fromkeys(sites)):
        mirror = dest / f"site{i}"
        mirror.mkdir(parents=True)
        for entry in site.iterdir():
            name = entry.name.lower()
            if name.startswith(("bsdfcheck", "__editable__")) or name.endswith(".pth") or name == "__pycache__":
                continue
            (mirror / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
        mirrors.append(mirror)
    return mirrors


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory, timing) -> dict[str, Path]:
    """A fresh venv with the wheel installed (not editable) and the dependencies on a .pth."""
    t0 = time.perf_counter()
    base = tmp_path_factory.mktemp("venv")
    root = base / "env"
    _ok(_run([sys.executable, "-m", "venv", "--without-pip", root], cwd=base))
    py = root / "bin" / "python"
    purelib = Path(_ok(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                            cwd=base, env=_clean_env())).stdout.strip())
    mirrors = _mirror_site_packages(base / "deps")
    (purelib / DEPS_PTH).write_text("".join(f"{m}\n" for m in mirrors))
    _ok(_run([py, "-m", "pip", "install", "--no-deps", "--no-index", "--no-compile", "-q", wheel],
             cwd=base, env=_clean_env()))
    timing["venv+install"] = time.perf_counter() - t0
    return {"root": root, "python": py, "bin": root / "bin", "purelib": purelib, "base": base}


def test_wheel_has_one_top_level_name_and_every_package_file(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    dist_info = f"bsdfcheck-{VERSION}.dist-info"
    assert {n.split("/")[0] for n in names} == {"bsdfcheck", dist_info}
    expected = {_installed_path(f) for f in _source_files()}
    packaged = {n for n in names if not n.startswith(dist_info + "/")}
    assert packaged == expected  # every .py and data file (kernels, migrations, C examples), nothing else
    for data in ("bsdfcheck/reference_impl/kernels/sampler.cl", "bsdfcheck/migrations/script.py.mako",
                 "bsdfcheck/migrations/versions/0001_initial.py", "bsdfcheck/adapters/examples/bsdfcheck.h",
                 "bsdfcheck/adapters/examples/ggx_bsdf.c"):
        assert data in packaged
    assert f"{dist_info}/licenses/LICENSE" in names
    entry_points = zipfile.ZipFile(wheel).read(f"{dist_info}/entry_points.txt").decode()
    assert "bsdfcheck = bsdfcheck.entry:console_main" in entry_points  # --version without the CLI imports (entry.py)
    assert "[pytest11]\nbsdfcheck = bsdfcheck.pytest_plugin" in entry_points


def test_site_packages_holds_only_bsdfcheck(venv):
    listing = {p.name for p in venv["purelib"].iterdir()} - {DEPS_PTH}
    assert listing == {"bsdfcheck", f"bsdfcheck-{VERSION}.dist-info"}
    # No folder name of the repository is importable from the fresh venv (outside any project).
    proc = _ok(_run([venv["python"], "-c",
                     "import importlib.util as u, bsdfcheck; "
                     f"print(bsdfcheck.__file__); print([n for n in {OLD_NAMES!r} if u.find_spec(n)])"],
                    cwd=venv["base"], env=_clean_env()))
    file, found = proc.stdout.splitlines()
    assert Path(file).resolve().is_relative_to(venv["purelib"].resolve())
    assert found == "[]"
    assert _ok(_run([venv["python"], "-m", "bsdfcheck", "--version"], cwd=venv["base"],
                    env=_clean_env())).stdout.strip() == f"bsdfcheck {VERSION}"


# --- the toy renderer project --------------------------------------------------------------------

LAMBERT = '''\
"""A Lambertian BRDF written without bsdfcheck: cosine-weighted hemisphere sampling."""

import numpy as np

from harness.frames import cosine_hemisphere  # the renderer's own ``harness`` package


class MyBSDF:
    """``lambert:albedo=A``: f = A / pi, pdf = cos(theta_o) / pi (Pharr et al., PBRT 4, 13.6.3)."""

    PDF_SCALE = 1.0  # the planted bug in adapters/buggy.py changes it

    def __init__(self, material):
        self.albedo = float(material["albedo"])

    def sample(self, wi, u):
        wo = cosine_hemisphere(u)
        up = wi[:, 2] > 0
        pdf = np.where(up, wo[:, 2] / np.pi, 0.0)
        return wo, pdf * self.PDF_SCALE, np.where(up, self.albedo, 0.0)

    def pdf(self, wi, wo):
        return np.where((wi[:, 2] > 0) & (wo[:, 2] > 0), wo[:, 2] / np.pi, 0.0) * self.PDF_SCALE

    def eval(self, wi, wo):
        return np.where((wi[:, 2] > 0) & (wo[:, 2] > 0), self.albedo / np.pi, 0.0)
'''

FRAMES = '''\
"""The renderer's sampling helpers."""

import numpy as np


def cosine_hemisphere(u):
    """Malley's method: a uniform disk sample lifted to the hemisphere (PBRT 4, 13.6.3)."""
    r = np.sqrt(u[:, 0])
    phi = 2.0 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u[:, 0]))], axis=1)
'''

BUGGY = '''\
from adapters.my_bsdf import MyBSDF


class BuggyBSDF(MyBSDF):
    """pdf() and the sample pdf 20 % too high: the sample weight no longer equals f cos / pdf."""

    PDF_SCALE = 1.2
'''

# The renderer's own ``adapters.reference`` (bsdfcheck's old module path): it must win over
# bsdfcheck's reference adapter. It knows only the ``lambert`` model, which bsdfcheck's rejects.
OWN_REFERENCE = '''\
from adapters.my_bsdf import MyBSDF


class ReferenceAdapter(MyBSDF):
    """The renderer's reference Lambertian."""
'''

TOY_TESTS = '''\
import importlib.metadata
import os
from pathlib import Path

import pytest

import adapters
import bsdfcheck
import harness
import reports


def test_lambert_passes(bsdf_check):
    run = bsdf_check("adapters.my_bsdf:MyBSDF", "lambert:albedo=0.7", checks=["chi2", "weight", "reciprocity"],
                     wi=[(30, 0), (70, 45)], samples=100_000, seed=3)
    assert run.passed
    assert [r.check for r in run.results] == ["chi2", "weight", "reciprocity"] * 2


def test_class_spec(bsdf_check):
    from adapters.my_bsdf import MyBSDF

    assert bsdf_check(MyBSDF, "lambert:albedo=0.5", checks=["chi2"], samples=50_000).passed


def test_planted_bug_fails(bsdf_check, tmp_path):
    with pytest.raises(pytest.fail.Exception, match="1 of 1 checks failed"):
        bsdf_check("adapters.buggy:BuggyBSDF", "lambert:albedo=0.7", checks=["weight"], samples=20_000,
                   report=tmp_path / "report")


def test_reference_kernel_from_the_wheel(bsdf_check):
    from bsdfcheck.reference_impl.opencl_backend import opencl_available

    if not opencl_available():
        pytest.skip("no OpenCL device")
    assert bsdf_check("reference", "ggx:alpha_u=0.3,alpha_v=0.2,backend=opencl", checks=["chi2"],
                      samples=200_000).passed


def test_own_packages_win():
    from bsdfcheck.adapters.loader import load_class

    from adapters.reference import ReferenceAdapter

    assert (adapters.RENDERER, harness.RENDERER, reports.RENDERER) == ("toy", "toy", "toy")
    assert load_class("adapters.reference:ReferenceAdapter") is ReferenceAdapter


def test_bsdfcheck_is_the_wheel():
    site = Path(os.environ["TOY_SITE_PACKAGES"]).resolve()
    assert Path(bsdfcheck.__file__).resolve().is_relative_to(site)
    dists = [d for d in importlib.metadata.distributions() if d.metadata["Name"] == "bsdfcheck"]
    assert len(dists) == 1
    assert "bsdfcheck.pytest_plugin" in [ep.value for ep in dists[0].entry_points if ep.group == "pytest11"]
'''


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> Path:
    """A renderer repository with its own adapters/, reports/, harness/ and tests/."""
    root = tmp_path_factory.mktemp("renderer")
    files = {
        "adapters/__init__.py": 'RENDERER = "toy"\n',
        "adapters/my_bsdf.py": LAMBERT,
        "adapters/buggy.py": BUGGY,
        "adapters/reference.py": OWN_REFERENCE,
        "harness/__init__.py": 'RENDERER = "toy"\n',
        "harness/frames.py": FRAMES,
        "reports/__init__.py": 'RENDERER = "toy"\n',
        "tests/test_bsdf.py": TOY_TESTS,
        "pytest.ini": "[pytest]\npythonpath = .\ntestpaths = tests\n",
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(textwrap.dedent(text))
    return root


CHECKS = "chi2,weight,pdf-integral,reciprocity,furnace"


def _cli(venv, how: str, toy: Path) -> tuple[list[Path | str], dict[str, str]]:
    """The command that runs the installed CLI, and its environment."""
    if how == "console-script":  # the console script does not put the working directory on sys.path
        return [venv["bin"] / "bsdfcheck"], _clean_env(PYTHONPATH=str(toy))
    return [venv["python"], "-m", "bsdfcheck"], _clean_env()


@pytest.mark.parametrize("how", ["console-script", "python-m"])
def test_cli_beside_the_renderer(venv, toy, timing, how):
    t0 = time.perf_counter()
    out = toy / "out" / how
    cmd, env = _cli(venv, how, toy)
    _ok(_run([*cmd, "check", "--adapter", "adapters.my_bsdf:MyBSDF", "--material", "lambert:albedo=0.7",
              "--wi-theta", "30,70", "--samples", "100000", "--checks", CHECKS, "--json", out / "results.json",
              "--db", f"sqlite:///{out / 'results.sqlite'}", "--commit", "abc123", "--branch", "main",
              "--quiet", "--no-progress"], cwd=toy, env=env))
    data = json.loads((out / "results.json").read_text())
    assert data["passed"] is True
    assert sorted(r["check"] for r in data["results"]) == sorted(CHECKS.split(",") * 2)
    assert all(r["passed"] for r in data["results"])
    assert (out / "results.sqlite").stat().st_size > 0  # the migrations shipped in the wheel ran
    timing[f"cli ({how})"] = time.perf_counter() - t0


def test_cli_loads_the_renderers_modules(venv, toy, timing):
    t0 = time.perf_counter()
    cmd, env = _cli(venv, "python-m", toy)
    # The renderer's adapters.reference, not bsdfcheck's (which rejects the 'lambert' model: exit 2).
    _ok(_run([*cmd, "check", "--adapter", "adapters.reference:ReferenceAdapter", "--material",
              "lambert:albedo=0.5", "--samples", "50000", "--quiet", "--no-progress"], cwd=toy, env=env))
    # A planted bug fails (exit 1): the checks really ran on the renderer's class.
    bug = _run([*cmd, "check", "--adapter", "adapters.buggy:BuggyBSDF", "--material", "lambert:albedo=0.7",
                "--samples", "20000", "--checks", "weight", "--quiet", "--no-progress"], cwd=toy, env=env)
    assert bug.returncode == 1, bug.stdout + bug.stderr
    timing["cli (own modules)"] = time.perf_counter() - t0


def test_renderer_pytest_suite_uses_the_fixture(venv, toy, timing):
    t0 = time.perf_counter()
    proc = _run([venv["python"], "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs"], cwd=toy,
                env=_clean_env(TOY_SITE_PACKAGES=str(venv["purelib"])), timeout=600)
    _ok(proc)
    summary = proc.stdout.strip().splitlines()[-1]
    assert "failed" not in summary and "error" not in summary
    from bsdfcheck.reference_impl.opencl_backend import opencl_available

    # With an OpenCL device the reference test runs too, with the kernel source from the wheel.
    assert summary.startswith("6 passed" if opencl_available() else "5 passed, 1 skipped"), proc.stdout
    timing["renderer pytest"] = time.perf_counter() - t0
