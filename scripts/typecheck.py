"""Type-check the package with mypy, under the import name the code uses.

The repository folders ``harness/``, ``adapters/``, ``reports/`` and ``reference_impl/`` install as
``bsdfcheck``, ``bsdfcheck.adapters``, ... (``[tool.setuptools.package-dir]`` in pyproject.toml).
mypy derives module names from folder names and cannot follow the editable install's import hook,
so this script links the folders into ``build/typecheck/bsdfcheck/`` by that same mapping, runs
``python -m mypy`` (settings from ``[tool.mypy]``: ``mypy_path`` points there, ``packages =
["bsdfcheck"]``) and prints the errors with the repository paths (``adapters/loader.py:12``).

Usage: ``python scripts/typecheck.py [MYPY_ARGS...]``; exits with mypy's status.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "build" / "typecheck"


def package_dirs(pyproject: Path = ROOT / "pyproject.toml") -> dict[str, str]:
    """The ``package-dir`` mapping: import name -> folder, longest (innermost) names first."""
    mapping = tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["package-dir"]
    return dict(sorted(mapping.items(), key=lambda kv: -kv[0].count(".")))


def build_tree(mapping: dict[str, str], root: Path = ROOT, tree: Path = TREE) -> dict[Path, Path]:
    """Link each mapped folder's entries under ``tree`` at its import path.

    Returns
    -------
    dict
        Link folder in the tree -> repository folder, to translate mypy's paths back.
    """
    if tree.exists():
        shutil.rmtree(tree)
    links: dict[Path, Path] = {}
    inner = set(mapping)
    for name, folder in sorted(mapping.items()):  # outer packages first: their folder is created
        dest = tree.joinpath(*name.split("."))
        dest.mkdir(parents=True, exist_ok=True)
        src = root / folder
        # Entries that another mapping provides (a mapped subpackage) are left to that mapping.
        taken = {n.rsplit(".", 1)[1] for n in inner if n.rpartition(".")[0] == name}
        for entry in sorted(src.iterdir()):
            if entry.name in taken or entry.name == "__pycache__":
                continue
            os.symlink(entry, dest / entry.name, target_is_directory=entry.is_dir())
        links[dest] = src
    return links


def to_repo_path(line: str, links: dict[Path, Path], root: Path = ROOT) -> str:
    """Rewrite a ``build/typecheck/bsdfcheck/...`` path at the start of a mypy line."""
    for dest, src in sorted(links.items(), key=lambda kv: -len(str(kv[0]))):
        for prefix in (str(dest) + os.sep, os.path.relpath(dest, root) + os.sep):
            if line.startswith(prefix):
                return os.path.relpath(src, root) + os.sep + line[len(prefix):]
    return line


def main(argv: list[str]) -> int:
    """Build the link tree, run mypy from the repository root, print its output with repo paths."""
    links = build_tree(package_dirs())
    proc = subprocess.run([sys.executable, "-m", "mypy", *argv], cwd=ROOT, capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        print(to_repo_path(line, links))
    sys.stderr.write(proc.stderr)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
