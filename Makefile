# Quick start:  make run   (set up and run the default simulated autotune)
#               make test  (set up and run the whole test suite)
# The set-up compiles the kernels into numba's cache (autotune precompile), so the first run
# and the test session start warm.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: run test lint clean

$(BIN)/autotune: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	$(BIN)/autotune precompile
	touch $(BIN)/autotune

run: $(BIN)/autotune
	$(BIN)/autotune run

# one test process per core (pytest-xdist), each test file on one of them
test: $(BIN)/autotune
	$(BIN)/python -m pytest -q -n auto --dist loadfile

lint: $(BIN)/autotune
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
