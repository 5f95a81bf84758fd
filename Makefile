# Two commands do everything: `make demo` (the simulated rig) and `make test` (the whole suite).
# Both create .venv and install the project into it first; `make test` also installs the
# toolchains the tests need (see tools/ensure-apt.sh) when it runs as root.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: setup
	$(BIN)/vlp-rig demo --out demo-out

test: setup
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) demo-out .pytest_cache
