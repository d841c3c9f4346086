# Two commands do everything on a fresh machine: `make study` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# make test runs the suite in this many pytest-xdist workers (the tests marked serial then alone)
TEST_WORKERS ?= 2
OUT ?= results

.PHONY: all study scenarios test test-slow bench lint venv clean colcon-test feedforward

all: test

$(STAMP): requirements.txt requirements-dev.txt setup.py setup.cfg package.xml anc_suite/registry.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements-dev.txt
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	$(PY) -m anc_core.kernels --warm
	touch $(STAMP)

venv: $(STAMP)

study: $(STAMP)
	$(VENV)/bin/anc study --out $(OUT)

# beyond the paper: config/scenarios.yaml x str, pdc-B, fixed, fixed-str, fxlms (5 seeds)
scenarios: $(STAMP)
	$(VENV)/bin/anc study --scenarios --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m 'not serial' test
	$(PY) -m pytest -q -m serial test

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow --run-slow test

# beyond the paper: FxLMS on the duct's reference microphone vs STR, PDC-B (10 seeds, ≈ 20 min)
feedforward: $(STAMP)
	$(PY) -m anc_suite.study.feedforward --json $(OUT)/feedforward.json

bench: $(STAMP)
	$(VENV)/bin/anc bench --json $(OUT)/bench.json

lint: $(STAMP)
	$(VENV)/bin/ruff check anc_core anc_control anc_plants anc_msgs_py anc_suite anc_bench test scripts
	$(PY) -m mypy

clean:
	rm -rf $(VENV) build *.egg-info
