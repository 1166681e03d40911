# chairpilot: `make test` and `make report` set up .venv themselves.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
PACKAGES := runtime hw_io simulation design chairpilot

.PHONY: test lint test-slow report bench docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[design,hw,dask,docs,test,ros,physics]'
	touch $(STAMP)

# the static checks first (fast), then the suite with every module's doctests
test: $(STAMP) lint
	$(PY) -m pytest -q -m "not slow" --doctest-modules tests $(PACKAGES)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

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
