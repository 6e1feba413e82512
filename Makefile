# Quick start: `make demo` runs the dashboard on the embedded default; `make test` runs the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
PIP    := $(BIN)/pip install -c constraints.txt
STAMP  := $(VENV)/.installed
NPM_STAMP := webui/node_modules/.installed

.PHONY: setup demo test test-fast lint bench clean

setup: $(STAMP) $(NPM_STAMP)

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(PIP) -q -e '.[dev]'
	touch $@

$(NPM_STAMP): webui/package.json webui/package-lock.json
	cd webui && npm ci --no-audit --no-fund --loglevel=error
	touch $@

demo: setup
	$(BIN)/exostride demo

# Two pytest-xdist workers, each test file whole on one (its module-scoped servers, its order) and
# with a PostgreSQL test database of its own (tests/helpers/server.py); then the browser tests on
# their own, since chromium's software rendering must not share the two cores with other tests.
test: setup
	$(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile -m "not browser"
	$(BIN)/python -m pytest -q -p no:cacheprovider -m browser

test-fast: setup
	$(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile -m "not browser and not slow"

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	cd webui && npx eslint .

bench: setup
	$(BIN)/exostride bench streaming --json
	$(BIN)/exostride bench training --json
	$(BIN)/exostride bench loop --json

clean:
	rm -rf $(VENV) webui/node_modules
