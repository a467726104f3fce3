# The two set-up commands: `make demo` (main job) and `make test` (the test suite).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
HOST_VENV ?= $(CURDIR)/.venv-host

.PHONY: install demo test test-fast test-host install-host bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install -q -e '.[test]'

demo: install
	$(BIN)/opencood-radar demo --out demo_out

# one pytest-xdist worker per core (at most 4); work stealing keeps both cores busy until the long tests end
XDIST := -n auto --maxprocesses 4 --dist worksteal

test: install
	$(BIN)/python -m pytest -q $(XDIST)

test-fast: install
	$(BIN)/python -m pytest -q $(XDIST) -m "not slow"

install-host:
	bash scripts/install_opencood_host.sh $(HOST_VENV)

test-host: install-host
	$(HOST_VENV)/bin/python -m pytest -q -m host tests/test_host

bench: install
	$(BIN)/opencood-radar bench

clean:
	rm -rf demo_out reproduce_out opencood_radar_logs .pytest_cache
