# Every target creates and fills its own virtual environment: only Python 3.11+ and make are needed.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
LINT   := $(wildcard src tests benchmarks scripts)

.PHONY: demo test lint typecheck bench clean help

help:
	@echo "make demo   - registration showcase on built-in data: table + figures in $(OUT)/"
	@echo "make test   - lint (ruff), type check (mypy) and the test suite (pytest)"
	@echo "make lint   - ruff only"
	@echo "make bench  - benchmarks side by side with peers (small_gicp, open3d), tables in benchmarks/results/"

$(BIN)/python:
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "icpslam needs Python 3.11+"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.stamp-core: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[plot]'
	touch $@

$(VENV)/.stamp-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

$(VENV)/.stamp-bench: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test,bench]'
	touch $@

demo: $(VENV)/.stamp-core
	$(BIN)/icpslam demo --out $(OUT)

lint: $(VENV)/.stamp-test
	$(BIN)/ruff check $(LINT)
	$(BIN)/ruff format --check $(LINT)

typecheck: $(VENV)/.stamp-test
	$(BIN)/mypy

test: lint typecheck
	$(BIN)/python -m pytest -q

# Every benchmark script, one after the other; each writes its table to benchmarks/results/.
# (open3d, one of the peers, needs the Debian package libusb-1.0-0.)
bench: $(VENV)/.stamp-bench
	@for script in benchmarks/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
