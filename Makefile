# Every target creates and fills its own virtual environment: only Python 3.11+ and make are needed.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
LINT   := $(wildcard src tests benchmarks scripts examples)

.PHONY: demo test lint typecheck browser ros bench clean help

help:
	@echo "make demo   - the three systems on built-in simulated data: summary table, run folders and report.html in $(OUT)/"
	@echo "make test   - lint (ruff), type check (mypy) and the test suite (pytest)"
	@echo "make lint   - ruff only"
	@echo "make bench  - benchmarks side by side with peers (small_gicp, open3d), tables in benchmarks/results/"
	@echo "make ros    - Debian's ROS 1 (rosmaster, rospy, message packages) for \`icpslam ros\` and its tests"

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

test: lint typecheck browser ros
	$(BIN)/python -m pytest -q

# The HTML report's browser test drives Debian's chromium through chromedriver: installed here only when missing.
browser:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
	  echo "installing Debian's chromium and chromium-driver (browser test of the HTML report)"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  { $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium chromium-driver; } \
	    || echo "warning: chromium not installed: the browser test skips (fails with ICPSLAM_REQUIRE_DATA=1)"; \
	fi

# The ROS nodes (`icpslam ros ...`) and their test against a real rosmaster use Debian's ROS 1, built for Debian's
# Python 3.11: installed here only when missing. The venv does not see Debian's packages; the nodes append
# /usr/lib/python3/dist-packages to their path when rospy is not importable otherwise (src/icpslam/ros/ros1.py).
ROS_DEBS := ros-core python3-rospy python3-rosmaster python3-rosgraph python3-tf2-ros python3-tf2-msgs \
	python3-std-msgs python3-std-srvs python3-geometry-msgs python3-sensor-msgs python3-nav-msgs \
	python3-visualization-msgs
ros:
	@if [ ! -x /usr/bin/rosmaster ] || ! /usr/bin/python3 -c 'import rospy, std_srvs.srv, nav_msgs.msg, sensor_msgs.msg, tf2_msgs.msg, visualization_msgs.msg' 2>/dev/null; then \
	  echo "installing Debian's ROS 1 packages (icpslam ros and its tests): $(ROS_DEBS)"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  { $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $(ROS_DEBS); } \
	    || echo "warning: ROS 1 not installed: the ROS node tests skip (fail with ICPSLAM_REQUIRE_DATA=1)"; \
	fi

# Every benchmark script, one after the other; each writes its table to benchmarks/results/.
# open3d, one of the peers, needs the Debian package libusb-1.0-0: installed here only when missing.
bench: $(VENV)/.stamp-bench
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing Debian's libusb-1.0-0 (open3d, a benchmark peer, loads it)"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  { $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq libusb-1.0-0; } \
	    || echo "warning: libusb-1.0-0 not installed: the registration benchmark stops at Open3D"; \
	fi
	@for script in benchmarks/*.py; do echo "== $$script"; $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .mypy_cache .ruff_cache
