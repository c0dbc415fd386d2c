# demolearn: `make demo` runs the main job on an embedded default, `make test` runs the tests.
VENV ?= .venv
PYTHON ?= $(shell command -v python3.11 || command -v python3)
PY := $(VENV)/bin/python
STAMP := $(VENV)/.demolearn-installed

BROWSERS := chromium-headless-shell chromium chromium-browser google-chrome

.PHONY: setup browser xserver demo test lint format typecheck clean

setup: $(STAMP) browser xserver

# The report test opens the HTML report in a real headless browser. As root with apt (CI), install
# one; elsewhere, or if apt fails, say so and go on: that test then skips its browser checks.
browser:
	@for b in $(BROWSERS); do command -v $$b >/dev/null 2>&1 && exit 0; done; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing chromium-headless-shell (apt) for tests/study/test_report.py"; \
	  { apt-get update -qq && { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	      chromium-headless-shell || DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      --no-install-recommends chromium; }; } >/dev/null \
	    || echo "warning: could not install a headless browser; the report test will skip its browser checks"; \
	else \
	  echo "note: no headless browser (as root: apt-get install chromium-headless-shell); the report test skips it"; \
	fi

# tests/demos/test_collect_keyboard.py runs `demolearn collect --device keyboard` on a virtual X
# server, typing with xdotool. As root with apt (CI), install both; elsewhere that test skips.
xserver:
	@command -v Xvfb >/dev/null 2>&1 && command -v xdotool >/dev/null 2>&1 && exit 0; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing xvfb and xdotool (apt) for tests/demos/test_collect_keyboard.py"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	      xvfb xdotool; } >/dev/null \
	    || echo "warning: could not install xvfb / xdotool; the keyboard collection test will skip"; \
	else \
	  echo "note: no Xvfb / xdotool (as root: apt-get install xvfb xdotool); the keyboard collection test skips"; \
	fi

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@echo "compiling the env's control loop (demolearn/envs/fast_step.py; once, cached by numba)"
	@$(PY) -W ignore -c "import numpy as np; from demolearn.envs.robosuite_env import RobosuiteEnv; \
	  e = RobosuiteEnv.for_task('lift'); e.reset(); e.step(np.zeros(e.action_dim))" 2>/dev/null
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/demolearn demo

test: setup
	$(PY) -m pytest -q --durations=25

LINTED := demolearn tests benchmarks diagnostics

lint: setup
	$(VENV)/bin/ruff format --check $(LINTED)
	$(VENV)/bin/ruff check $(LINTED)

format: setup
	$(VENV)/bin/ruff format $(LINTED)
	$(VENV)/bin/ruff check --fix $(LINTED)

typecheck: setup
	$(VENV)/bin/mypy demolearn

clean:
	rm -rf runs .pytest_cache
