# chairpilot: `make test` and `make report` set up .venv themselves.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# the folders that install as chairpilot.<name> (pyproject's package-dir)
SUBPACKAGES := runtime hw_io simulation design
DEVTREE := build/pkg

.PHONY: test lint static suite test-slow report bench docs clean dev-tree

# --no-compile: pip would compile every installed module to bytecode, one core busy ~20 s while
# the other waits; the suite writes the bytecode of what it imports as it goes (below)
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet --no-compile -e '.[design,hw,dask,docs,test,ros,physics]'
	touch $(STAMP)

# the static checks and the suite side by side (make -j2; the suite's progress shows as it runs):
# mypy on a fresh clone (no cache) takes ~40 s of CPU, which the suite's two workers would
# otherwise wait for; make test fails when either fails.
# The suite (every module's doctests: tests/test_doctests.py) runs on one process more than
# the machine has cores, at most three (pytest-xdist): some ~90 s of the workers' time is spent
# waiting on real-time runs (serial and CAN emulators, signals, real-time simulated runs), which
# a third worker fills on two cores; the tests of one module stay
# on one worker (--dist loadscope), so a module's fixtures are built once; the workers take the
# modules in the order tests/conftest.py gives them, the longest first (--no-loadscope-reorder:
# xdist would otherwise order them by their number of tests), so no long one starts last.
# The suite writes bytecode even where PYTHONDONTWRITEBYTECODE is set (empty is unset): without
# the caches (__pycache__/, ignored by git) every worker compiles the package and rewrites the
# test modules again (collection 16 s of CPU per process, 6.5 s with the caches), and so does
# every subprocess of a test for what it imports. tests/test_layers.py is lint's: the suite
# leaves it out (its import graph, read on collection, cost each worker 1.7 s of CPU again)
CORES := $(shell nproc 2>/dev/null || echo 1)
TEST_WORKERS := -n $(shell [ $(CORES) -ge 2 ] && echo 3 || echo 2) --dist loadscope --no-loadscope-reorder
test: $(STAMP) dev-tree
	$(MAKE) --no-print-directory -j2 static suite

suite: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -q $(TEST_WORKERS) -m "not slow" \
	    --ignore=tests/test_layers.py tests

# ruff, mypy on every package, and the layer contract (imports one way, no cycles)
lint: $(STAMP) dev-tree
	$(MAKE) --no-print-directory static

static: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(PY) -m pytest -q -p no:cacheprovider tests/test_layers.py

# build/pkg/chairpilot: the installed package's tree as symlinks to this checkout's folders.
# mypy reads it (it cannot follow the editable install's import hook), and a second checkout
# (a git worktree sharing one .venv) runs its own code with PYTHONPATH=$$PWD/build/pkg.
dev-tree:
	rm -rf $(DEVTREE) && mkdir -p $(DEVTREE)/chairpilot
	for f in chairpilot/*; do ln -s ../../../$$f $(DEVTREE)/chairpilot/; done
	for d in $(SUBPACKAGES); do ln -s ../../../$$d $(DEVTREE)/chairpilot/$$d; done

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

report: $(STAMP)
	$(VENV)/bin/chairpilot report --out reports/latest

# the reference documentation (warnings are errors); the suite builds it too (tests/test_docs_build.py)
docs: $(STAMP)
	$(PY) -m sphinx -W --keep-going -b html docs/api build/docs/html
	$(PY) -m sphinx -W --keep-going -b doctest docs/api build/docs/doctest

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf build reports/latest .pytest_cache
