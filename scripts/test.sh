#!/usr/bin/env bash
# The whole test suite: lint, type check, then pytest (services the tests need are started by the
# fixtures). Arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"`.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
bash scripts/typecheck.sh
.venv/bin/python -m pytest -q -ra "$@"
