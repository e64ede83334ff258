# Two entry points for a fresh clone:
#   make launch   set up .venv from PyPI and run one launch through the ROS nodes
#   make test     set up .venv from PyPI, run ruff and mypy, and the whole test suite
VENV ?= .venv
PY := $(VENV)/bin/python
PIP_VERSION := 26.3

.PHONY: launch test lint setup install bench clean

$(VENV)/.requirements: requirements.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==$(PIP_VERSION)
	$(PY) -m pip install --quiet -r requirements.txt
	touch $@

setup: $(VENV)/.requirements

# A normal (not editable) install: editable installs drop the data_files that
# put the node executables in lib/clutch_ros for 'ros2 run'.
install: setup
	$(PY) -m pip install --quiet --no-deps --no-build-isolation --force-reinstall .

launch: install
	$(VENV)/bin/clutch_ros launch

# The linter and the type checker run first: a finding fails the suite.
test: install
	$(PY) -m ruff check .
	$(PY) -m mypy
	$(PY) -m pytest -q

bench: install
	for b in bench/*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
