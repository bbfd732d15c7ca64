# Set-up, demo and tests on a fresh Debian/Ubuntu machine (see README).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
SYSLIBS := libusb-1.0-0 libgl1 libegl1 libgomp1
# ROS 1 (Debian's packages) for sslnbv.ros and its tests (docs/robot.md)
ROSPKGS := ros-core python3-rospy python3-tf2-ros python3-sensor-msgs python3-geometry-msgs \
           python3-std-msgs python3-rosbag python3-tf2-msgs python3-rostopic

.PHONY: setup demo test check lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@bash scripts/system-deps.sh $(SYSLIBS)
	@bash scripts/system-deps.sh $(ROSPKGS)
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned: its CPU wheel is on disk here; an unpinned torch pulls a CUDA build.
	$(BIN)/pip install -q torch==2.13.0 || $(BIN)/pip install -q torch --index-url https://download.pytorch.org/whl/cpu
	# The ray extra too: the tests of --backend ray start a Ray instance and must run.
	$(BIN)/pip install -q -e '.[dev,ray]'
	touch $(STAMP)

demo: setup
	$(BIN)/sslnbv demo --out demo-out

test: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	# The CLI reference is generated (docs/cli.md); the docs site builds with no broken link.
	$(BIN)/python scripts/cli_reference.py --check
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site
	$(BIN)/pytest

# The inner loop (about a minute): lint, types and the tests not marked slow.
check: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/pytest -m "not slow" -x -q

lint: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy

clean:
	rm -rf $(VENV) demo-out .pytest_cache site
