# The two fresh-machine commands of the README:
#   make main   -> set up, then check the three reference samplers and write a report to out/
#   make test   -> set up, then run the whole test suite (what .ci/run calls)
.PHONY: setup main test lint bench

setup:
	bash scripts/setup.sh

main: setup
	.venv/bin/bsdfcheck run plans/reference.toml --json out/results.json --report out/report

test: setup
	bash scripts/test.sh

lint:
	.venv/bin/ruff check .
