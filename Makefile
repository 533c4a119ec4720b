# Every target creates and fills its own virtual environment: only Python 3.11+ and make are needed.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
LINT   := $(wildcard src tests benchmarks scripts examples)

.PHONY: demo test lint typecheck browser bench clean help

help:
	@echo "make demo   - the three systems on built-in simulated data: summary table, run folders and report.html in $(OUT)/"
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
	$(BIN)/icpslam demo --out $(OUT) --overwrite

lint: $(VENV)/.stamp-test
	$(BIN)/ruff check $(LINT)
	$(BIN)/ruff format --check $(LINT)

typecheck: $(VENV)/.stamp-test
	$(BIN)/mypy

test: lint typecheck browser
	$(BIN)/python -m pytest -q

# The HTML report's browser test drives Debian's chromium through chromedriver: installed here only when missing.
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
	  echo "installing Debian's chromium and chromium-driver (browser test of the HTML report)"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  { $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium chromium-driver; } \
	    || echo "warning: chromium not installed: the browser test skips (fails with ICPSLAM_REQUIRE_DATA=1)"; \
	fi

# Every benchmark script, one after the other; each writes its table to benchmarks/results/.
# (open3d, one of the peers, needs the Debian package libusb-1.0-0.)
bench: $(VENV)/.stamp-bench
	@for script in benchmarks/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
