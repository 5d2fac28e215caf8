#!/usr/bin/env bash
# Type check the package with mypy (configuration: [tool.mypy] in pyproject.toml).
#
# The repository's folders install as one import name through setuptools' package-dir
# (harness/ -> bsdfcheck, adapters/ -> bsdfcheck.adapters, reports/ -> bsdfcheck.reports,
# reference_impl/ -> bsdfcheck.reference_impl). mypy follows neither that mapping nor the editable
# install's import hook, so this script lays the package out as it is installed, as a farm of
# symbolic links under build/typecheck/bsdfcheck, and checks that tree.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
farm=build/typecheck
rm -rf "$farm"
mkdir -p "$farm/bsdfcheck"
for entry in harness/*; do
    name=$(basename "$entry")
    [ "$name" = "__pycache__" ] && continue
    ln -s "$root/$entry" "$farm/bsdfcheck/$name"
done
for sub in adapters reports reference_impl; do
    ln -s "$root/$sub" "$farm/bsdfcheck/$sub"
done
# Run from the farm, so that ``bsdfcheck.*`` resolves to it; messages name the repository's files
# (bsdfcheck/adapters/x.py -> adapters/x.py, bsdfcheck/x.py -> harness/x.py).
cd "$farm"
"$root/.venv/bin/python" -m mypy --config-file "$root/pyproject.toml" --cache-dir "$root/build/mypy_cache" \
    "$@" -p bsdfcheck 2>&1 \
    | sed -E -e 's#^bsdfcheck/(adapters|reports|reference_impl)/#\1/#' -e 's#^bsdfcheck/#harness/#'
