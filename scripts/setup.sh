#!/usr/bin/env bash
# Set up bsdfcheck on a fresh Debian 12 machine: system packages, a virtual environment in .venv,
# and the project with every optional extra. Safe to run again: apt-get runs only for missing
# packages, and pip only when .venv is new or pyproject.toml or this script changed since the last
# successful install (a hash of both in .venv/.bsdfcheck-setup; delete it to force a reinstall).
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

# System packages: libLLVM 19 for Mitsuba 3's LLVM JIT (LLVM 14/15 crash it), Chromium for the
# browser tests of reports and dashboards, PostgreSQL for the database tests, a C compiler for the
# example adapters, EGL/OSMesa for offscreen pyvista rendering, clang 19 for the tests that compile the
# OpenCL kernels for NVIDIA and AMD GPU targets (tests/reference_impl/test_gpu_targets.py).
APT_PACKAGES="libllvm19 chromium postgresql gcc libegl1 libgl1 libosmesa6 libxrender1 clang-19"
missing=""
for p in $APT_PACKAGES; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ] && command -v apt-get >/dev/null 2>&1; then
  echo "setup: apt-get install$missing"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

PY="${PYTHON:-python3}"
STAMP=.venv/.bsdfcheck-setup
want="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)"
if [ -x .venv/bin/python ] && [ "$(cat "$STAMP" 2>/dev/null)" = "$want" ] \
    && .venv/bin/python -c "import importlib.metadata as m; m.version('bsdfcheck')" 2>/dev/null; then
  echo "setup: up to date ($(.venv/bin/python --version); pip skipped, $STAMP matches)"
  exit 0
fi
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
rm -f "$STAMP"
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[all]"
echo "$want" > "$STAMP"
echo "setup: done ($(.venv/bin/python --version), bsdfcheck $(.venv/bin/bsdfcheck --version | cut -d' ' -f2))"
