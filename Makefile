# Two entry points: `make demo` and `make test`. Both do all set-up on a fresh Debian/Ubuntu machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.lidarbench-installed
DATA ?= var
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: setup os-deps demo test lint bench clean

setup: os-deps $(STAMP)

os-deps:
	@bash scripts/install-os-deps.sh

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,baselines]'
	$(PY) -m lidarbench.pipeline.ndt.warm  # numba kernels compiled once here, not in a user's first localize
	$(PY) -m lidarbench.pipeline.mapping.warm  # and the map stages' kernels, not in a first groundtruth
	touch $(STAMP)

demo: setup
	$(VENV)/bin/lidarbench demo --data $(DATA) --host $(HOST) --port $(PORT)

test: setup
	$(VENV)/bin/ruff check .
	$(PY) -m pytest

lint: setup
	$(VENV)/bin/ruff check .

bench: setup
	BENCH=1 bash scripts/install-os-deps.sh
	@for b in bench/*.py bench/*/run.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) $(DATA)
