# The two fresh-machine commands of the README:
#   make main   -> set up, then check the three reference samplers and write a report to out/
#   make test   -> set up, then run the whole test suite (what .ci/run calls)
# On a machine that is already set up, `make setup` takes about a second (scripts/setup.sh).
# PYTEST_ARGS passes arguments to pytest: make test PYTEST_ARGS='-m "not slow"' (docs/testing.md).
.PHONY: setup main test lint typecheck bench

PYTEST_ARGS ?=

setup:
	bash scripts/setup.sh

main: setup
	.venv/bin/bsdfcheck run plans/reference.toml --json out/results.json --report out/report

test: setup
	bash scripts/test.sh $(PYTEST_ARGS)

lint:
	.venv/bin/ruff check .

typecheck:
	bash scripts/typecheck.sh

# Every figure of the speed goals next to its goal and Mitsuba 3's (docs/benchmarks.md); several
# minutes. BENCH_ARGS passes flags: make bench BENCH_ARGS='--skip-1e9 --skip-main --repeat 3'.
BENCH_ARGS ?=

bench: setup
	PYTHONPATH=. .venv/bin/python benchmarks/run_all.py $(BENCH_ARGS)
