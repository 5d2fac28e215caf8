# pre-commit (https://pre-commit.com): `pre-commit install` once, then the hooks run on each commit.
# Local hooks with `language: system` use the tools of the project's .venv (make setup), so they
# need no network and check with the same versions as `make test`.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (scripts/typecheck.py)
        entry: .venv/bin/python scripts/typecheck.py
        language: system
        types: [python]
        pass_filenames: false
