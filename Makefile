# One-command setup, main job and tests. Every target is idempotent: a re-run with nothing
# changed only checks stamps (seconds).
#   make demo   the main job: a recorded regrasp campaign in the simulated cell, the models
#               fitted on it and the validation report (resumes a campaign that was stopped)
#   make test   the test suite
#   make setup  only the environment (.venv, pinned wheels, interface build, this package)
# The paper-sized campaign: make demo CAMPAIGN=regrasp_paper TRIALS=3304

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMPS := .stamps
export PIP_DISABLE_PIP_VERSION_CHECK := 1
CAMPAIGN ?= regrasp_demo
TRIALS ?= 200

INTERFACE_SRC := $(shell find interfaces -type f -not -path '*/build/*' 2>/dev/null)
PACKAGE_SRC := setup.py setup.cfg package.xml $(wildcard resource/*) \
	$(shell find regrasp_cell grasp_density box_grasping haptic_explore config launch -type f \
	  -not -name '*.pyc' -not -path '*/__pycache__/*' 2>/dev/null)

.PHONY: setup demo test lint bench clean-env

setup: $(STAMPS)/package

$(PY):
	$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] in ((3, 11), (3, 12)) else \
	  "ROS 2 Jazzy wheels need CPython 3.11 or 3.12; set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)

$(STAMPS)/system:
	@mkdir -p $(STAMPS)
	sh tools/system-deps.sh
	@touch $@

$(STAMPS)/deps: requirements.txt $(STAMPS)/system | $(PY)
	$(PY) -m pip install --quiet -r requirements.txt
	@touch $@

$(STAMPS)/interfaces: $(INTERFACE_SRC) $(STAMPS)/deps
	sh tools/build-interfaces.sh $(VENV)
	@touch $@

$(STAMPS)/package: $(PACKAGE_SRC) $(STAMPS)/interfaces
	$(PY) -m pip install --quiet --no-deps --no-build-isolation --force-reinstall .
	$(PY) tools/install_ros_wrappers.py
	@touch $@

demo: setup
	$(VENV)/bin/cell regrasp --set regrasp_runner.campaign=$(CAMPAIGN) \
	  --set regrasp_runner.trials=$(TRIALS) $(ARGS)
	$(VENV)/bin/regrasp_report $(CAMPAIGN) --simulator --save-model bags/models/regrasp

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

lint: setup
	$(VENV)/bin/ruff check .

clean-env:
	rm -rf $(VENV) $(STAMPS) build
