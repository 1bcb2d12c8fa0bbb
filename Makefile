# vhr: the two commands of the README.
#   make demo   installs what is missing, then runs the main job (vhr demo) on built-in defaults
#   make test   installs what is missing, then runs the default (fast) test suite
VENV ?= .venv
export VHR_VENV := $(VENV)
# pytest-xdist processes for `make test` (test files, not tests, are shared out, so a
# module's fixtures are built once); TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= 2

.PHONY: setup demo test test-slow bench lint
setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/vhr demo --out vhr-demo

test: setup
	$(VENV)/bin/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-slow: setup
	$(VENV)/bin/python -m pytest -q -m slow

# every script in benchmarks/ (each prints a ratio against a baseline measured in the same run)
BENCHMARKS := $(sort $(filter-out benchmarks/_%,$(wildcard benchmarks/*.py)))
bench: setup
	@set -e; for b in $(BENCHMARKS); do echo "== $$b"; $(VENV)/bin/python $$b; done

lint: setup
	$(VENV)/bin/ruff check .
