"""A device whose OpenCL compiler refuses the kernels (docs/adapters.md, "The reference adapter's kernels").

The refusal is planted: the source handed to the compiler gets an ``#error`` line, so pocl's real
compiler refuses it. ``auto`` and ``cpu`` then run the reference on the CPU device's kernels or on
numpy, with one warning line and the same results; a device ``--device`` named exits 2 before any
check runs; the harness's binning kernel falls back to numpy with the same counts.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.errors import EXIT_BAD_INPUT, EXIT_OK, BackendWarning, BadInputError
from bsdfcheck.reference_impl import program_cache
from bsdfcheck.reference_impl.program_cache import KernelBuildError

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

ROOT = Path(__file__).resolve().parents[2]
MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
SPEC = "ggx:alpha_u=0.2,alpha_v=0.05"
WI = np.array([0.5, 0.3, np.sqrt(1.0 - 0.34)])

#: Loaded by every Python process of a CLI run (parent, fork server, workers) through PYTHONPATH:
#: the sampler's source (its builds pass -DREAL=...) gets an #error line, binning.cl is left alone.
PLANT = textwrap.dedent('''
    import bsdfcheck.reference_impl.program_cache as pc

    _build = pc.build_program

    def build_program(cl, ctx, device, source, options):
        if any(str(o).startswith("-DREAL=") for o in options):
            source = source + "\\n#error planted refusal\\n"
        return _build(cl, ctx, device, source, options)

    pc.build_program = build_program
''')


@pytest.fixture
def refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """No sampler program of this process built yet, and every sampler source refused by the compiler."""
    _plant_refusal(tmp_path, monkeypatch)


def _plant_refusal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BSDFCHECK_KERNEL_CACHE_DIR", str(tmp_path / "kernels"))
    monkeypatch.setattr(ob, "_programs", {})
    monkeypatch.setattr(program_cache, "_refused", {})  # no refusal of an earlier test remembered
    source = ob._kernel_source()
    monkeypatch.setattr(ob, "_kernel_source", lambda *a: source + "\n#error planted refusal\n")


def _reference(material: dict, **kw):
    from bsdfcheck.adapters.reference import ReferenceAdapter

    return ReferenceAdapter(material, **kw)


def test_a_refused_source_raises_kernel_build_error_naming_device_and_error(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BSDFCHECK_KERNEL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(program_cache, "_refused", {})
    cl, ctx, _ = ob._context(None)
    device = ob._device_state(None)["device"]
    with pytest.raises(KernelBuildError) as info:
        program_cache.build_program(cl, ctx, device, "#error planted refusal\n__kernel void k(void) {}\n", [])
    message = str(info.value)
    assert device.name.strip() in message and "planted refusal" in message
    assert list(tmp_path.glob("*.bin")) == []  # nothing kept of a refused build


def test_the_refusal_is_kept_so_a_second_sampler_does_not_build_again(refused: None,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import pyopencl as cl

    calls = []  # compilations by the device's compiler
    build = cl.Program.build
    monkeypatch.setattr(cl.Program, "build", lambda self, *a, **k: calls.append(1) or build(self, *a, **k))
    for _ in range(2):
        with pytest.raises(KernelBuildError, match="planted refusal"):
            ob.OpenCLSampler(MATERIAL, "float64")
    assert len(calls) == 1


@pytest.mark.parametrize("device", [None, "auto", "cpu"])
def test_auto_and_cpu_fall_back_to_numpy_with_a_warning(refused: None, device: str | None) -> None:
    from bsdfcheck.domain import sphere_domain

    adapter = _reference(MATERIAL, device=device)
    with pytest.warns(BackendWarning, match="refused the kernels.*planted refusal.*runs on numpy instead"):
        assert adapter.fast_path == "numpy"
    dom = sphere_domain(50, 25)
    counts = adapter.histogram(WI, 50_000, 3, dom)
    assert adapter.last_backend == "numpy"
    assert np.array_equal(counts, _reference({**MATERIAL, "backend": "numpy"}).histogram(WI, 50_000, 3, dom))


def test_auto_falls_back_to_the_cpu_device_where_it_builds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default device refused the kernels (a GPU's compiler, say) and the CPU device builds them:
    the reference runs there. One pocl device here, so the CPU device's sampler is one built before the
    refusal is planted."""
    working = ob.OpenCLSampler(MATERIAL, "float64", device="cpu")
    _plant_refusal(tmp_path, monkeypatch)
    asked = []

    def cpu_sampler(material, precision=None, device=None, **kw):
        if device != "cpu":
            return real(material, precision=precision, device=device, **kw)
        asked.append(device)
        return working

    real = ob.OpenCLSampler
    monkeypatch.setattr(ob, "OpenCLSampler", cpu_sampler)
    adapter = _reference(MATERIAL)
    with pytest.warns(BackendWarning, match="runs on the CPU device's kernels instead"):
        assert adapter.fast_path == "opencl"
    assert asked == ["cpu"] and adapter._opencl() is working


def test_backend_opencl_without_a_device_that_builds_is_bad_input(refused: None) -> None:
    with pytest.raises(BadInputError, match="backend.*no OpenCL device builds the kernels"):
        _ = _reference({**MATERIAL, "backend": "opencl"}).fast_path


def test_a_named_device_that_refuses_the_kernels_is_bad_input(refused: None) -> None:
    with pytest.raises(BadInputError, match="--device.*a device whose OpenCL compiler builds the reference kernels"):
        _ = _reference(MATERIAL, device=0).fast_path


def test_the_binning_kernel_falls_back_to_numpy_with_the_same_counts(monkeypatch: pytest.MonkeyPatch) -> None:
    from bsdfcheck import binning
    from bsdfcheck.domain import sphere_domain

    def refuse(cl, ctx, device, source, options):
        raise KernelBuildError("the OpenCL compiler of device 'x' refused the kernels: planted")

    monkeypatch.setattr(ob, "_file_programs", {})
    monkeypatch.setattr(program_cache, "build_program", refuse)
    rng = np.random.default_rng(4)
    wo = rng.normal(size=(20_000, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    pdf, weight = rng.uniform(0.0, 2.0, 20_000), np.ones(20_000)
    dom = sphere_domain(50, 25)
    b = binning.Binner(dom)
    assert b.backend == "numpy" and not binning.opencl_started()
    b.add(wo, pdf, weight)
    counts, issues = b.result()
    expected, expected_issues = binning.check_and_bin(dom, wo, pdf, weight)
    assert np.array_equal(counts, expected) and issues == {**dict.fromkeys(binning.ISSUES, 0), **expected_issues}


def _planted_env(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "sitecustomize.py").write_text(PLANT)
    return {"PYTHONPATH": f"{tmp_path / 'plant'}{os.pathsep}{ROOT}",
            "BSDFCHECK_KERNEL_CACHE_DIR": str(tmp_path / "kernels")}


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_cli_auto_runs_on_numpy_with_one_line_warnings(cli, tmp_path: Path, jobs: str) -> None:
    r = cli("check", "--material", SPEC, "--samples", "2e4", "--checks", "chi2,weight", "--wi-theta", "30,60",
            "--no-progress", "--jobs", jobs, env=_planted_env(tmp_path))
    assert r.returncode == EXIT_OK, r.stdout + r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("bsdfcheck: warning:")]
    assert warnings and all("refused the kernels" in w and "planted refusal" in w for w in warnings), r.stderr
    assert len(warnings) <= int(jobs)  # once per process that ran checks
    assert "Traceback" not in r.stderr and "BackendWarning" not in r.stderr
    assert "4/4 checks passed" in r.stdout + r.stderr


def test_cli_named_device_that_refuses_the_kernels_exits_2_before_any_check(cli, tmp_path: Path) -> None:
    r = cli("check", "--material", SPEC, "--samples", "2e4", "--checks", "chi2", "--no-progress", "--device", "0",
            env=_planted_env(tmp_path))
    assert r.returncode == EXIT_BAD_INPUT, r.stdout + r.stderr
    assert "invalid --device = '0'" in r.stderr or "invalid --device = 0" in r.stderr
    assert "refused the kernels" in r.stderr and "planted refusal" in r.stderr
    assert "Traceback" not in r.stderr and "chi2" not in r.stdout


def test_the_device_check_leaves_other_sampler_errors_to_the_checks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only a refused build is bad input before the run; float64 asked of a device without it (here: a device
    patched to have none) is reported by the checks, as before."""
    from bsdfcheck.plans import Case, Plan
    from bsdfcheck.runner import check_devices

    monkeypatch.setattr(ob, "device_has_fp64", lambda device=None: False)
    plan = Plan("p", [Case("reference", [{**MATERIAL, "precision": "float64"}], [SPEC], [(45.0, 30.0)], ["chi2"],
                           1000, {"device": 0})])
    check_devices(plan)
    with pytest.raises(RuntimeError, match="no float64"):
        ob.OpenCLSampler(MATERIAL, "float64", device=0)
