"""Compile the example GGX adapters with the system C compiler.

``python -m bsdfcheck.adapters.examples.build OUT_DIR [--planted-bug]`` builds ``ggx_exec`` (the process
protocol program, for ``--adapter exec:OUT_DIR/ggx_exec``) and ``libggx_example.so`` (the C ABI
library, for ``--adapter lib:OUT_DIR/libggx_example.so``) from the same ``ggx_bsdf.c``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

from bsdfcheck.errors import AdapterError

HERE = Path(__file__).resolve().parent
CFLAGS = ["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror"]


def compiler() -> str:
    """The C compiler: ``$CC``, else ``cc``, else ``gcc``."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return cand
    raise AdapterError("no C compiler found (set CC, or install gcc as scripts/setup.sh does)")


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise AdapterError(f"compiling the example failed: {' '.join(cmd)}\n{proc.stderr}")


def build_exec(out_dir: str | Path, planted_bug: bool = False) -> Path:
    """Build the process-protocol program; returns its path."""
    out = Path(out_dir) / ("ggx_exec_bug" if planted_bug else "ggx_exec")
    out.parent.mkdir(parents=True, exist_ok=True)
    flags = CFLAGS + (["-DPLANTED_BUG"] if planted_bug else [])
    _run([compiler(), *flags, "-I", str(HERE), "-o", str(out), str(HERE / "ggx_exec.c"), str(HERE / "ggx_bsdf.c"),
          "-lm"])
    return out


def build_lib(out_dir: str | Path, planted_bug: bool = False) -> Path:
    """Build the C ABI shared library; returns its path."""
    suffix = ".dylib" if sys.platform == "darwin" else ".so"
    out = Path(out_dir) / (("libggx_example_bug" if planted_bug else "libggx_example") + suffix)
    out.parent.mkdir(parents=True, exist_ok=True)
    flags = CFLAGS + ["-shared", "-fPIC"] + (["-DPLANTED_BUG"] if planted_bug else [])
    _run([compiler(), *flags, "-I", str(HERE), "-o", str(out), str(HERE / "ggx_bsdf.c"), "-lm"])
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: build both examples into a folder and print their adapter specs."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out_dir")
    p.add_argument("--planted-bug", action="store_true", help="build the variant with a wrong pdf")
    a = p.parse_args(argv)
    print(f"exec:{build_exec(a.out_dir, a.planted_bug)}")
    print(f"lib:{build_lib(a.out_dir, a.planted_bug)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
