# The two commands of the README:  `make run` (main job) and `make test` (whole test suite).
# Each creates or refreshes the virtual environment .venv first, so both work on a fresh clone
# with nothing but Python >= 3.11 and pip.

PYTHON ?= $(shell for p in python3 python3.12 python3.11 python3.13; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info[:2] < (3, 11) or sys.version_info[:2] > (3, 13))' 2>/dev/null \
	&& echo $$p && break; done)
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: run test lint coverage env clean

$(STAMP): setup.py setup.cfg pyproject.toml package.xml Makefile
	@test -n "$(PYTHON)" || { echo "error: need CPython 3.11, 3.12 or 3.13 (ROS 2 Jazzy wheels)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip 'setuptools<80' wheel
	$(BIN)/python -m pip install --quiet -e '.[ros,bag,plot,live,test]'
	$(BIN)/python -c 'from tractor_hosm_ros.core.engine import warm_up; warm_up()'
	@touch $@

env: $(STAMP)

# The main job: the paper scenario over the ROS 2 graph (1 kHz lockstep, HOSM, perturbed
# plant) on an isolated, localhost-only DDS domain, recorded to MCAP and analysed; bag,
# figures, report and metrics in one folder $(OUT)/paper_<date>_<time>/ (printed at the end).
run: $(STAMP)
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-77} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	$(BIN)/tractor-hosm paper --out $(OUT)

# The whole suite, after the lint step (CI runs this target), on two pytest workers, each
# module on one (doc/testing.md). PYTEST_ARGS replaces that: PYTEST_ARGS= runs it serially,
# PYTEST_ARGS='-m "not ros"' the fast tier serially.
PYTEST_ARGS ?= -n 2 --dist loadscope
test: lint
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# Line coverage of the whole suite, node subprocesses included (pyproject.toml
# [tool.coverage.run]), serially (COVERAGE_ARGS: pytest options); the before/after figures
# in doc/testing.md come from this target.
coverage: $(STAMP)
	$(BIN)/python -m coverage erase
	$(BIN)/python -m coverage run -m pytest $(COVERAGE_ARGS); status=$$?; \
	$(BIN)/python -m coverage combine --quiet && $(BIN)/python -m coverage report; exit $$status

# ruff (lint and format check) and mypy over the whole package, configured in pyproject.toml.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

clean:
	rm -rf $(VENV) $(OUT) build install log
