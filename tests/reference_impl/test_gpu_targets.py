"""The OpenCL kernels compile for GPU targets, without a GPU (docs/math.md section 8, "A GPU is not a wide CPU").

The reference's kernels run on pocl's CPU device in every other test. On a GPU the vendor's own
compiler builds them. NVIDIA's and AMD's OpenCL compilers are based on clang, so clang 19 compiles
each program here for ``nvptx64-nvidia-nvcl`` (NVIDIA) and ``amdgcn-amd-amdhsa`` (AMD). It uses
OpenCL C 1.2 and the exact build options the host gives a GPU (``opencl_backend.program_options``
without the vector kernels), for every model, sampling mode and precision. The test requires no
diagnostic at all, and the same kernels as pocl's build of those options. The CPU's program, with
the vector kernels, compiles for these targets too (one test: the source stays portable). That
catches CPU-only code in the source: an x86 intrinsic outside its ``__AVX512F__`` guard, a
pocl-only builtin, a type a GPU target lacks. It cannot show how a vendor's driver schedules the
code, nor its speed (benchmarks/bench_gpu.py does that on a GPU).

clang 19 comes from ``scripts/setup.sh`` (Debian's ``clang-19``); without it these tests are skipped,
except under ``CI=true``, where they fail.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from bsdfcheck.reference_impl import opencl_backend as ob

CLANG = shutil.which("clang-19")
if CLANG is None:
    if os.environ.get("CI", "").lower() == "true":  # CI runs scripts/setup.sh first: a missing clang is a setup bug
        raise RuntimeError("clang-19 is missing (scripts/setup.sh installs it)")
    pytest.skip("clang-19 is not installed (scripts/setup.sh installs it)", allow_module_level=True)

#: clang's target options per GPU vendor, and how the output names a kernel entry point.
TARGETS = {
    "nvidia": (["-target", "nvptx64-nvidia-nvcl"], re.compile(r"^\.entry\s+(\w+)\(", re.MULTILINE)),
    "amd": (["-target", "amdgcn-amd-amdhsa", "-mcpu=gfx90a", "-nogpulib"],
            re.compile(r"^\s*\.amdhsa_kernel\s+(\w+)\s*$", re.MULTILINE)),
}
PROGRAMS = [(model, sampling, precision) for model, sampling in sorted(ob.KERNEL_CALLS)
            for precision in ("float64", "float32")]


def _compile(source: str, options: list[str], target: str, tmp_path: Path) -> set[str]:
    """Compile ``source`` with the host's ``options`` for ``target``; the kernel entry points of the output."""
    flags, entry = TARGETS[target]
    src, out = tmp_path / "program.cl", tmp_path / f"program.{target}.s"
    src.write_text(source)
    r = subprocess.run([CLANG, "-x", "cl", "-cl-std=CL1.2", "-Xclang", "-finclude-default-header", "-O2", "-S",
                        *flags, *options, "-o", str(out), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stderr.strip() == "", f"clang for {target}:\n{r.stderr[-4000:]}"
    return set(entry.findall(out.read_text()))


def _pocl_kernel_names(source: str, options: list[str]) -> set[str]:
    """The kernels of the same program as pocl builds it (empty without an OpenCL device), with the ``-w`` that
    :func:`bsdfcheck.reference_impl.program_cache.build_program` adds."""
    if not ob.opencl_available():
        return set()
    cl, ctx, _ = ob._context(None)
    prog = cl.Program(ctx, source).build(options=[*options, "-w"])
    return set(prog.get_info(cl.program_info.KERNEL_NAMES).split(";")) - {""}


@pytest.mark.parametrize("target", sorted(TARGETS))
@pytest.mark.parametrize(("model", "sampling", "precision"), PROGRAMS)
def test_the_sampler_compiles_for_gpu_targets(tmp_path: Path, target: str, model: str, sampling: str,
                                              precision: str) -> None:
    # a GPU's program: the scalar kernels (OpenCLSampler's default off a CPU), no *_vec kernels
    source, options = ob._kernel_source(), ob.program_options(model, sampling, precision, vector_kernels=False)
    entries = _compile(source, options, target, tmp_path)
    assert not {e for e in entries if e.endswith("_vec")}
    # the kernels a GPU's OpenCLSampler launches (scalar and local counting) and the integration's
    assert {"bin_kernel", "bin_edges_kernel", "count_kernel", "bin_count_local_kernel",
            "bin_edges_count_local_kernel", "sample_kernel", "pdf_kernel", "eval_kernel",
            "pdf_region_kernel"} <= entries
    pocl = _pocl_kernel_names(source, options)
    assert not pocl or entries == pocl


@pytest.mark.parametrize("target", sorted(TARGETS))
@pytest.mark.parametrize(("name", "kernels"), [
    ("binning.cl", {"count_checked_kernel", "count_failed_kernel"}),
    ("cell_directions.cl", {"cell_directions_kernel", "cell_directions_kernel_vec"}),
])
def test_the_harness_kernel_files_compile_for_gpu_targets(tmp_path: Path, target: str, name: str,
                                                          kernels: set[str]) -> None:
    source = ob.KERNEL_PATH.with_name(name).read_text()
    entries = _compile(source, [], target, tmp_path)
    assert kernels <= entries
    pocl = _pocl_kernel_names(source, [])
    assert not pocl or entries == pocl


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_the_cpu_program_with_vector_kernels_compiles_for_gpu_targets(tmp_path: Path, target: str) -> None:
    source, options = ob._kernel_source(), ob.program_options("beckmann", "vndf", "float64")
    entries = _compile(source, options, target, tmp_path)
    assert {"bin_count_kernel_vec", "sample_kernel_vec", "pdf_kernel_vec"} <= entries
