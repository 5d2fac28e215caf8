#!/usr/bin/env bash
# One command: record five CI runs of a small plan (a planted regression at commit 4, fixed at
# commit 5) into a SQLite database and build the regression dashboard.
#   bash scripts/demo_dashboard.sh [OUTPUT_DIR]      (default: out/demo)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
[ -x "$PY" ] || PY=python3
OUT="${1:-out/demo}"
PYTHONPATH=. "$PY" -m bsdfcheck.demo -o "$OUT"
echo "open $OUT/site/index.html"
