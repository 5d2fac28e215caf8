"""The cross-process cache of built OpenCL programs (:mod:`bsdfcheck.reference_impl.program_cache`).

A program built from a kept binary gives the same histogram as one built from the source; a
binary the implementation refuses is replaced by a fresh build; the cache can be turned off and
its key follows the source and the options.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bsdfcheck.domain import sphere_domain
from bsdfcheck.reference_impl import program_cache
from bsdfcheck.reference_impl.params import parse_material

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")
if not ob.opencl_available():
    pytest.skip("no OpenCL device", allow_module_level=True)

MATERIAL = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "vndf"}
WI = np.array([0.5, 0.3, np.sqrt(1.0 - 0.34)])


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty binary cache, and no program of this process built yet."""
    monkeypatch.setenv("BSDFCHECK_KERNEL_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("BSDFCHECK_KERNEL_CACHE", raising=False)
    monkeypatch.delenv("PYOPENCL_NO_CACHE", raising=False)
    monkeypatch.setattr(ob, "_programs", {})
    return tmp_path


def _counts() -> np.ndarray:
    return ob.OpenCLSampler(parse_material(MATERIAL), "float64").histogram(WI, 200_000, 5, sphere_domain(50, 100))


def test_a_kept_binary_builds_the_same_program(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from_source = _counts()
    kept = list(cache.glob("*.bin"))
    assert len(kept) == 1 and kept[0].stat().st_size > 0
    stored: list[Path] = []
    monkeypatch.setattr(program_cache, "_store", lambda path, binary: stored.append(path))
    monkeypatch.setattr(ob, "_programs", {})
    from_binary = _counts()
    assert stored == []  # built from the binary: nothing to store again
    assert np.array_equal(from_binary, from_source) and int(from_source.sum()) == 200_000


def test_a_refused_binary_is_rebuilt_from_the_source(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reference = _counts()
    (path,) = cache.glob("*.bin")
    path.write_bytes(b"not a program binary")
    monkeypatch.setattr(ob, "_programs", {})
    assert np.array_equal(_counts(), reference)
    assert path.read_bytes() != b"not a program binary" and path.stat().st_size > 1000


def test_the_cache_can_be_turned_off(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BSDFCHECK_KERNEL_CACHE", "0")
    assert program_cache.cache_dir() is None
    _counts()
    assert list(cache.iterdir()) == []
    monkeypatch.setenv("BSDFCHECK_KERNEL_CACHE", "1")
    monkeypatch.setenv("PYOPENCL_NO_CACHE", "1")
    assert program_cache.cache_dir() is None


def test_the_key_follows_the_source_and_the_options() -> None:
    cl, ctx, _ = ob._context()
    device = ctx.devices[0]
    key = program_cache.cache_key(cl, device, "kernel void k() {}", ["-DA=1"])
    assert key == program_cache.cache_key(cl, device, "kernel void k() {}", ["-DA=1"])
    assert key != program_cache.cache_key(cl, device, "kernel void k() { }", ["-DA=1"])
    assert key != program_cache.cache_key(cl, device, "kernel void k() {}", ["-DA=2"])
    assert key != program_cache.cache_key(cl, device, "kernel void k() {}", ["-DA=1", "-DB=1"])


def test_a_build_that_warns_shows_the_user_no_compiler_warning(cache: Path) -> None:
    """The kernels' own warnings are not the user's to act on (an AVX2 CPU warns about the ABI of 16-lane
    vectors on every run): built from the source and from the kept binary, no CompilerWarning reaches
    the user, and the program runs."""
    import warnings

    import pyopencl as cl

    source = '#warning "planted warning"\n__kernel void twice(__global int *a) { a[get_global_id(0)] *= 2; }\n'
    _cl, ctx, queue = ob._context(None)
    device = ob._device_state(None)["device"]
    for _ in ("source", "binary"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any warning fails the test
            prog = program_cache.build_program(cl, ctx, device, source, [])
        a = np.arange(8, dtype=np.int32)
        buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)
        prog.twice(queue, (8,), None, buf)
        cl.enqueue_copy(queue, a, buf)
        assert np.array_equal(a, 2 * np.arange(8))
    assert len(list(cache.glob("*.bin"))) == 1
