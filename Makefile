# vhr: the two commands of the README.
#   make demo   installs what is missing, then runs the main job (vhr demo) on built-in defaults
#   make test   installs what is missing, then runs the default (fast) test suite
VENV ?= .venv
export VHR_VENV := $(VENV)

.PHONY: setup demo test test-slow bench lint
setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/vhr demo --out vhr-demo

test: setup
	$(VENV)/bin/python -m pytest -q

test-slow: setup
	$(VENV)/bin/python -m pytest -q -m slow

bench: setup
	$(VENV)/bin/python benchmarks/olat_render.py
	$(VENV)/bin/python benchmarks/relight_stack.py
	$(VENV)/bin/python benchmarks/hid_upload.py

lint: setup
	$(VENV)/bin/ruff check .
