# flightctl: the two commands a user needs. Both create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

# crazyflow (utiasDSL's system-identified Crazyflie, the plant of tests/independent) needs
# scipy >= 1.17 and jax; cflib pins scipy ~= 1.14, so it gets an environment of its own.
CF_VENV := .venv-crazyflow
CF_STAMP := $(CF_VENV)/.installed
CRAZYFLOW := crazyflow==0.4.0

# cfclient (the official GUI, driven offscreen by tests/integration/test_cfclient.py) pins its
# own numpy and scipy: an environment of its own too.
CFC_VENV := .venv-cfclient
CFC_STAMP := $(CFC_VENV)/.installed
CFCLIENT := cfclient==2026.8.1

.PHONY: demo test test-fast lint clean crazyflow cfclient

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev,bench,dask,mocap]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/flightctl demo

$(CF_STAMP):
	test -x $(CF_VENV)/bin/python || $(PYTHON) -m venv $(CF_VENV)
	$(CF_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(CF_VENV)/bin/python -m pip install --quiet '$(CRAZYFLOW)'
	touch $(CF_STAMP)

crazyflow: $(CF_STAMP)

$(CFC_STAMP):
	test -x $(CFC_VENV)/bin/python || $(PYTHON) -m venv $(CFC_VENV)
	$(CFC_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(CFC_VENV)/bin/python -m pip install --quiet '$(CFCLIENT)'
	touch $(CFC_STAMP)

cfclient: $(CFC_STAMP)

# The real-time (sitl) tier and the rest run side by side where the worlds get SCHED_FIFO
# (tools/test_tiers.py; FLIGHTCTL_TEST_SERIAL=1 runs one session).
test: $(STAMP) $(CF_STAMP) $(CFC_STAMP)
	$(BIN)/python tools/test_tiers.py

# The quick check: no real-time worlds, no lock-step batches (make test runs everything).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not sitl and not slow"

lint: $(STAMP)
	$(BIN)/ruff check flightctl sim tests tools
	$(BIN)/mypy
	$(BIN)/python -m pytest -q tests/unit/test_import_boundaries.py

clean:
	rm -rf $(VENV) $(CF_VENV) $(CFC_VENV) out .pytest_cache .mypy_cache .ruff_cache
