# Two commands do everything: `make demo` (the simulated rig) and `make test` (the whole suite,
# what CI runs). `make test-fast` leaves out the tests marked slow: the loop while editing.
# Both create .venv and install the project into it first; `make test` also installs the
# toolchains the tests need (see tools/ensure-apt.sh) when it runs as root.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast clean firmware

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

test: setup firmware
	$(BIN)/python -m pytest -q

test-fast: setup firmware
	$(BIN)/python -m pytest -q -m "not slow"

# The Arduino bridge: apt toolchain, protocol tables current, host unit tests (g++), the Uno ELF
# and the simavr build; a firmware that does not compile fails `make test`.
firmware:
	tools/ensure-apt.sh
	$(MAKE) -C arduino PYTHON=$(PYTHON)

clean:
	rm -rf $(VENV) demo-out .pytest_cache
	$(MAKE) -C arduino clean
