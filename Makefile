# hullsplat — `make demo` and `make test` do all the set-up on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Test processes (pytest-xdist). A fresh clone spends most of the suite compiling numba
# kernels, one at a time per process: two processes use CI's two cores for it.
TEST_JOBS ?= 2

.PHONY: demo test test-fast bench lint format clean browser

# The report test opens report.html in headless Chromium (Debian's package). Installed here
# when missing and apt-get can (as root); without it that one test skips and says why.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  { echo "installing Debian's chromium for the report test"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null 2>&1 || \
	    echo "chromium could not be installed: the report test will skip"; }; } || true

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hullsplat demo

test: $(STAMP) browser
	$(PY) -m pytest -q -n $(TEST_JOBS)

test-fast: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS) -m "not slow"

bench: $(STAMP)
	$(VENV)/bin/hullsplat bench all --json out/bench.json

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf out .pytest_cache
