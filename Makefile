# Two commands do everything: `make demo` (the simulated rig) and `make test` (lint, then the
# whole suite: what CI runs). `make test-fast` leaves out the tests marked slow: the loop while
# editing, as a normal user; it builds no firmware, and the firmware tests skip, naming the tools,
# where the arduino/ toolchain is missing. All create .venv and install the project into it
# first; `make test` also installs the toolchains the tests need (see tools/ensure-apt.sh) when it
# runs as root, and there a firmware test that cannot build fails (RIG_REQUIRE_FIRMWARE).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo lint lint-baseline test test-fast clean firmware

setup: $(STAMP)

# pip names each package as it goes (no --quiet): minutes of silence look like a hang.
$(STAMP): pyproject.toml
	@echo "setting up $(VENV): the project and its dependencies, a few minutes and about 0.8 GB the first time"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --progress-bar off -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/vlp-rig demo --out demo-out

# ruff and mypy, each finding checked against tools/lint-baseline.txt: a new one fails, and what
# is left to fix is listed. After a fix (or a file moved), `make lint-baseline` writes it anew.
lint: setup
	$(BIN)/python tools/lint_baseline.py check

lint-baseline: setup
	$(BIN)/python tools/lint_baseline.py update

test: setup lint firmware
	RIG_REQUIRE_FIRMWARE=1 $(BIN)/python -m pytest -q

test-fast: setup
	$(BIN)/python -m pytest -q -m "not slow"

# The Arduino bridge: apt toolchain, protocol tables current, host unit tests (g++), the Uno ELF
# and the simavr build; a firmware that does not compile fails `make test`.
firmware:
	tools/ensure-apt.sh
	$(MAKE) -C arduino PYTHON=$(PYTHON)

clean:
	rm -rf $(VENV) demo-out .pytest_cache
	$(MAKE) -C arduino clean
