# Two entry points for a fresh machine with Python 3.11:
#   make main   set up .venv, build the FMUs, run the paper experiment (results/)
#   make test   set up .venv, run the test suite
#   make test-fast  the quick tier: the suite without the tests marked slow
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: main test test-fast setup clean

setup: $(STAMP)

# torch is pinned first so pip takes the CPU wheel; the project's own range is then satisfied.
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

main: $(STAMP)
	$(BIN)/sdmrac build
	$(BIN)/sdmrac paper --out results/paper

test: $(STAMP)
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -n 2 --durations=15

clean:
	rm -rf build results
