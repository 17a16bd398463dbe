# Atlas walking (Feng et al. 2013) -- every target bootstraps what it needs on a fresh machine.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
GEN := build/lcmgen
STAMP_VENV := $(VENV)/.installed
STAMP_TYPES := $(GEN)/.generated
STAMP_KERNELS := build/.kernels
KERNEL_SRC := services/controller/kernels.py services/estimator/fast.py services/planner/kernels.py
LCM_FILES := $(wildcard lcmtypes/*.lcm)
NAME ?= stand_pd
ARGS ?=
OUT ?=

.PHONY: help venv constraints types kernels jar test test-fast lint run-sim scenario scenarios model-check bench plan-demo spy replay replay-check analyze clean

help:
	@echo "make run-sim      run the default scenario headless and print a summary (GUI=1 for a window,"
	@echo "                  VIEW=1 for the browser viewer, its URL printed)"
	@echo "make test         create .venv, install, generate LCM types, run the test suite"
	@echo "make scenario NAME=<name> ARGS='--opt v' OUT=report.json"
	@echo "make model-check  pinocchio vs PyBullet agreement of the Atlas model (JSON)"
	@echo "make bench        timing benchmarks (p50/p99/max)"
	@echo "make lint         ruff"
	@echo "make view         browser viewer of a running stack (LCM_URL=..., PORT=7000); LOG=runs/<run>/lcm.log replays"
	@echo "make view-snapshot LOG=... T=<sim s> OUT=shot.png   the viewer's page at T, headless Chromium"
	@echo "make scenario NAME=operator   the stack standing by; then make walk-to LCM_URL=... X= Y= YAW="
	@echo "                  or make teleop LCM_URL=... (keyboard velocity commands)"

# constraints.txt pins every package to the version `make test` last passed with (make constraints).
$(STAMP_VENV): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e ".[test]"
	touch $@

# After `pip install -U <pkg>` in .venv and a passing `make test`: record the venv's versions.
constraints: $(STAMP_VENV)
	{ echo "# Versions make test passed with; regenerate with make constraints (README)."; \
	  $(PY) -m pip freeze --exclude-editable; } > constraints.txt
	touch $(STAMP_VENV)

venv: $(STAMP_VENV)

# LCM types: Python modules (package atlas_lcm) under build/lcmgen/python, put on the venv's path by a .pth;
# Java classes in build/lcmgen/atlas_lcm.jar when a JDK is present (for lcm-spy).
$(STAMP_TYPES): $(STAMP_VENV) $(LCM_FILES) tools/gen_lcm_types.sh
	VENV=$(VENV) GEN=$(GEN) bash tools/gen_lcm_types.sh
	touch $@

types: $(STAMP_TYPES)

# numba kernels compiled once into their __pycache__ (not git), so no service compiles at start-up.
$(STAMP_KERNELS): $(STAMP_TYPES) $(KERNEL_SRC)
	$(PY) -m services.common.warm_kernels
	touch $@

kernels: $(STAMP_KERNELS)

test: $(STAMP_KERNELS)
	$(PY) -m pytest -q --durations=20 $(PYTEST_ARGS)

test-fast: $(STAMP_KERNELS)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

lint: $(STAMP_VENV)
	$(VENV)/bin/ruff check .

run-sim: $(STAMP_KERNELS)
	$(PY) -m services.scenario run-sim $(if $(GUI),--gui) $(if $(REALTIME),--realtime) \
		$(if $(VIEW),--view $(if $(VIEW_PORT),--view-port $(VIEW_PORT))) $(ARGS)

scenario: $(STAMP_KERNELS)
	$(PY) -m services.scenario $(NAME) $(if $(OUT),--out $(OUT)) $(if $(GUI),--gui) \
		$(if $(VIEW),--view $(if $(VIEW_PORT),--view-port $(VIEW_PORT))) $(ARGS)

scenarios: $(STAMP_KERNELS)
	$(PY) -m services.scenario all $(ARGS)

model-check: $(STAMP_TYPES)
	@$(PY) -m services.common.model_check

bench: $(STAMP_KERNELS)
	$(PY) -m services.bench $(ARGS)

plan-demo: $(STAMP_TYPES)
	$(PY) -m services.planner.demo $(ARGS)

clean:
	rm -rf build runs .pytest_cache

# Targets owned by individual services (spy, replay, analyze, ...): one fragment each.
-include mk/*.mk
