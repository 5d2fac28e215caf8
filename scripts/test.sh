#!/usr/bin/env bash
# The whole test suite: lint, then pytest (services the tests need are started by the fixtures).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
bash scripts/typecheck.sh
.venv/bin/python -m pytest -q -ra "$@"
