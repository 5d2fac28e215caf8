#!/usr/bin/env bash
# The whole test suite: lint, type check, then pytest (services the tests need are started by the
# fixtures). Arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"`.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check .
# mypy on the package (scripts/typecheck.py, settings in pyproject.toml [tool.mypy]); it becomes a
# gate once the package type-checks without errors: then remove the '#' of the next line.
# .venv/bin/python scripts/typecheck.py
.venv/bin/python -m pytest -q -ra "$@"
