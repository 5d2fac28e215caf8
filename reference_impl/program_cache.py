"""Compiled OpenCL programs cached across processes, as device binaries.

pyopencl hands pocl (and NVIDIA's driver) the source and relies on their own caches; on pocl's CPU
device a build that hits pocl's cache still costs ~40-50 ms per process (the source is hashed and
the cached LLVM module loaded again), a large part of a short ``bsdfcheck check`` run. Here the
built program's binary (``CL_PROGRAM_BINARIES``) is kept in a file named by a SHA-256 of
everything the build depends on (the source, the build options, the platform and device names and
versions, the driver and pyopencl versions), and a later process builds from that binary
(~5-10 ms on pocl). A binary that is missing, unreadable or refused by the implementation is
rebuilt from the source and stored again; the cache never changes what a program computes.

The directory is ``$BSDFCHECK_KERNEL_CACHE_DIR``, else ``$XDG_CACHE_HOME/bsdfcheck/kernels``, else
``~/.cache/bsdfcheck/kernels``. ``BSDFCHECK_KERNEL_CACHE=0`` (or ``PYOPENCL_NO_CACHE=1``) turns it
off. Files are written to a temporary name and renamed, so concurrent workers (``--jobs N``) never
read a partial binary; a directory that cannot be written just means the next process builds
from the source again.

Every build gets OpenCL's ``-w`` (no warnings): pyopencl shows a non-empty build log as a
``CompilerWarning`` on each run, and the kernels' own warnings are not the user's to act on (clang's
note that a 16-lane vector argument changes the ABI without AVX-512 came on every run of an AVX2 CPU).
Errors still refuse the build.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Bumped when the file format or the key changes.
FORMAT = "1"
#: The builds of this process that a device's compiler refused, by :func:`cache_key`: their messages. A
#: refused program is not compiled again (every sampler and Binner of a run would otherwise try).
_refused: dict[str, str] = {}


class KernelBuildError(RuntimeError):
    """A device's OpenCL compiler refused a program's source: the message names the device and
    quotes the first error of the build log. A limit of that device's compiler, not of the BSDF under
    test; the callers fall back to another device or to numpy, or exit 2 when ``--device`` named it
    (docs/adapters.md, "The reference adapter's kernels")."""


def first_error(log: str) -> str:
    """The first line of a compiler's build log that reports an error (else its first non-empty line)."""
    lines = [line.strip() for line in str(log).splitlines() if line.strip()]
    for line in lines:
        if "error" in line.lower() and not line.lower().startswith("clbuildprogram failed"):
            return line
    return lines[0] if lines else "no build log"


def cache_dir() -> Path | None:
    """The binary cache's directory, or ``None`` when the cache is turned off."""
    if os.environ.get("BSDFCHECK_KERNEL_CACHE", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if os.environ.get("PYOPENCL_NO_CACHE", "").strip().lower() not in ("", "0", "false", "no"):
        return None
    explicit = os.environ.get("BSDFCHECK_KERNEL_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "bsdfcheck" / "kernels"


def cache_key(cl: Any, device: Any, source: str, options: Sequence[str]) -> str:
    """SHA-256 (hex) of the source, the options and the identity of the device, driver and pyopencl."""
    h = hashlib.sha256()
    platform = device.platform
    for part in (FORMAT, str(getattr(cl, "VERSION_TEXT", "")), platform.name, platform.version, device.name,
                 device.version, device.driver_version, device.vendor, *options, source):
        h.update(str(part).encode("utf-8", "surrogatepass"))
        h.update(b"\0")
    return h.hexdigest()


def _store(path: Path, binary: bytes) -> None:
    """Write ``binary`` to ``path`` atomically (:func:`bsdfcheck.fileio.write_bytes_atomic`); errors are
    ignored: a binary that cannot be kept is built from source again next time."""
    from bsdfcheck.fileio import write_bytes_atomic

    try:
        write_bytes_atomic(path, binary)
    except OSError:  # fileio's OutputWriteError is an OSError
        pass


def build_program(cl: Any, ctx: Any, device: Any, source: str, options: Sequence[str]) -> Any:
    """``cl.Program(ctx, source).build(options)`` for one device, from the binary cache when it can.

    Parameters
    ----------
    cl : module
        pyopencl.
    ctx : pyopencl.Context
        A context of ``device`` alone.
    device : pyopencl.Device
        The device to build for.
    source : str
        The program's source.
    options : sequence of str
        Build options.

    Returns
    -------
    pyopencl.Program
        The built program (the same kernels as a source build).

    Raises
    ------
    KernelBuildError
        The device's compiler refused the source, then or earlier in this process (the refusal is kept).
    """
    # "-w": no warnings in the build log (module docstring)
    options = [*options, "-w"] if "-w" not in options else list(options)
    key = cache_key(cl, device, source, options)
    refused = _refused.get(key)
    if refused is not None:
        raise KernelBuildError(refused)
    directory = cache_dir()
    path = None if directory is None else directory / f"{key}.bin"
    if path is not None:
        try:
            binary = path.read_bytes()
        except OSError:
            binary = b""
        if binary:
            try:
                return cl.Program(ctx, [device], [binary]).build(options=options)
            except Exception:  # noqa: BLE001 - a stale or foreign binary: build from the source below
                pass
    try:
        prog = cl.Program(ctx, source).build(options=options)
    except cl.Error as exc:  # BUILD_PROGRAM_FAILURE and the like, with the build log in the message
        name = str(getattr(device, "name", "?")).strip()
        refused = f"the OpenCL compiler of device '{name}' refused the kernels: {first_error(str(exc))}"
        _refused[key] = refused
        raise KernelBuildError(refused) from None
    if path is not None:
        try:
            binaries = prog.get_info(cl.program_info.BINARIES)
        except Exception:  # noqa: BLE001 - an implementation without binaries: nothing to keep
            binaries = []
        if binaries and binaries[0]:
            _store(path, bytes(binaries[0]))
    return prog
