# Two commands do everything on a fresh machine: `make study` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEVSTAMP := $(VENV)/.installed-dev
# make test runs the suite in this many pytest-xdist workers (the tests marked serial then alone)
TEST_WORKERS ?= 2
OUT ?= results

.PHONY: all study scenarios multichannel test test-slow bench lint venv clean colcon-test feedforward

all: test

# the runtime (what make study needs), then the test, lint and benchmark tools on top; pip's
# bytecode compilation is left to the first import (half of a fresh install's time)
PIP := $(PY) -m pip install -q --disable-pip-version-check --no-compile
$(STAMP): requirements.txt setup.py setup.cfg package.xml anc_suite/registry.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) -r requirements.txt
	$(PIP) --no-deps -e .
	$(PY) -m anc_core.kernels --warm
	touch $(STAMP)

# the tests start hundreds of processes: their imports read bytecode (≈ 2 s instead of ≈ 5 s a
# process), which pip did not write (--no-compile) and Python never writes under
# PYTHONDONTWRITEBYTECODE
$(DEVSTAMP): $(STAMP) requirements-dev.txt
	$(PIP) -r requirements-dev.txt
	$(PY) -m compileall -q -j 0 $(VENV)/lib anc_core anc_control anc_compose anc_plants \
		anc_msgs_py anc_suite anc_bench > /dev/null
	touch $(DEVSTAMP)

venv: $(DEVSTAMP)

study: $(STAMP)
	$(VENV)/bin/anc study --out $(OUT)

# beyond the paper: the scenarios x the configurations of config/scenarios.yaml (10 seeds)
scenarios: $(STAMP)
	$(VENV)/bin/anc study --scenarios --out $(OUT)

multichannel: $(STAMP)
	$(VENV)/bin/anc study --multichannel --out $(OUT)

test: $(DEVSTAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m 'not serial' test
	$(PY) -m pytest -q -m serial test

test-slow: $(DEVSTAMP)
	$(PY) -m pytest -q -m slow --run-slow test

# beyond the paper: FxLMS on the duct's reference microphone vs STR, PDC-B (10 seeds, ≈ 20 min)
feedforward: $(STAMP)
	$(PY) -m anc_suite.study.feedforward --json $(OUT)/feedforward.json

bench: $(DEVSTAMP)
	$(VENV)/bin/anc bench --json $(OUT)/bench.json

lint: $(DEVSTAMP)
	$(VENV)/bin/ruff check anc_core anc_control anc_compose anc_plants anc_msgs_py anc_suite anc_bench test scripts
	$(PY) -m mypy

clean:
	rm -rf $(VENV) build *.egg-info
