# Two commands do everything on a fresh machine (both idempotent):
#   make demo   set up .venv, run the default 3-seed experiment, write its report
#   make test   set up .venv, lint, run the whole test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test demo lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(PY) -m pytest -n 2 -q

demo: setup
	./reproduce.sh demo

bench: setup
	$(PY) benchmarks/bench_iteration.py

clean:
	rm -rf runs reports
