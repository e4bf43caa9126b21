# Two commands do everything on a fresh machine (both idempotent):
#   make demo   set up .venv, run the default 3-seed experiment, write its report
#   make test   set up .venv, lint, run the whole test suite
#   make test-fast   everyday work: the tests not marked slow
#   make docs   build the docs/ site with mkdocs --strict into build/site (what CI checks)
# On demand:
#   make mutate [MODULES="hrl_trpo/core/wgppi.py ..."]   mutation testing (mutmut) of the core
#               modules with the fast tests; prints the mutation score per module
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test test-fast demo lint bench mutate docs clean

# editable_mode=compat: Hydra finds our launchers (hydra_plugins/) by listing the hydra_plugins
# package, which setuptools' default editable install hides behind an import hook.
EDITABLE := --config-settings editable_mode=compat

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "make: installing hrl_trpo with its dev extra into $(VENV) (pip prints each package)"
	$(PY) -m pip install --progress-bar off --disable-pip-version-check $(EDITABLE) -e ".[dev]"
	touch $(STAMP)

# Byte-compiled as pip compiles an installed package (an editable one is not, and where
# PYTHONDONTWRITEBYTECODE is set every process would compile it afresh): only stale files.
setup: $(STAMP)
	$(PY) -m compileall -q hrl_trpo hydra_plugins

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(PY) -m pytest -n 2 -q

test-fast: setup
	$(PY) -m pytest -n 2 -q -m "not slow"

demo: setup
	./reproduce.sh demo

bench: setup
	$(PY) -m pip install --progress-bar off --disable-pip-version-check $(EDITABLE) -e ".[dev,bench]"
	$(PY) benchmarks/targets.py
	$(PY) benchmarks/bench_peer.py
	$(PY) benchmarks/bench_iteration.py
	$(PY) benchmarks/bench_knn.py
	$(PY) benchmarks/bench_sampling.py
	$(PY) benchmarks/bench_one_env.py
	$(PY) benchmarks/bench_groups.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_log.py
	$(PY) benchmarks/profile_group.py

# mutmut's mutant names are module.function__mutmut_N, so a module path is the glob module.*
MODULES      ?=
MUTATE_JOBS  ?= 2
MUTATE_STAMP := $(VENV)/.installed-mutate
MUTANT_GLOBS := $(foreach m,$(MODULES),'$(subst /,.,$(m:.py=)).*')

$(MUTATE_STAMP): $(STAMP)
	$(PY) -m pip install --progress-bar off --disable-pip-version-check $(EDITABLE) -e ".[dev,mutate]"
	touch $(MUTATE_STAMP)

mutate: setup $(MUTATE_STAMP)
	$(VENV)/bin/mutmut run --max-children $(MUTATE_JOBS) $(MUTANT_GLOBS)
	$(PY) tools/mutation_score.py $(MODULES)

DOCS_STAMP := $(VENV)/.installed-docs

$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --disable-pip-version-check $(EDITABLE) -e ".[dev,docs]"
	touch $(DOCS_STAMP)

docs: setup $(DOCS_STAMP)
	$(VENV)/bin/mkdocs build --strict --site-dir build/site

clean:
	rm -rf runs reports mutants
