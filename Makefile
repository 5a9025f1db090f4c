# tagorder: the two commands are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test test-deps test-slow lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Reinstall only when the project's metadata changed (idempotent, quick otherwise).
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test,dask]"
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(BIN)/tagorder demo --out demo-output

# The service tests drive a real PostgreSQL and Chromium: installed here when missing.
test-deps:
	bash scripts/test-deps.sh

test: install test-deps
	$(BIN)/python -m ruff check src tests
	$(BIN)/python -m pytest -q

test-slow: install
	$(BIN)/python -m pytest -q -m slow

lint: install
	$(BIN)/python -m ruff check src tests

clean:
	rm -rf $(VENV) demo-output .pytest_cache
