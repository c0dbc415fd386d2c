# demolearn: `make demo` runs the main job on an embedded default, `make test` runs the tests.
VENV ?= .venv
PYTHON ?= $(shell command -v python3.11 || command -v python3)
PY := $(VENV)/bin/python
STAMP := $(VENV)/.demolearn-installed

.PHONY: setup demo test lint typecheck bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/demolearn demo

test: setup
	$(PY) -m pytest -q

lint: setup
	$(VENV)/bin/ruff check demolearn tests benchmarks

typecheck: setup
	$(VENV)/bin/mypy demolearn

clean:
	rm -rf runs .pytest_cache
