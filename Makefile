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

# Compile numba's kernels of the default method's per-tag path once before the suite: in a
# fresh clone that takes 80-100 s on a 2-core machine, which would otherwise land inside the
# first service test's wait for its survey to be processed.
test: install test-deps
	$(BIN)/python -m ruff check src tests
	$(BIN)/python -c "from tagorder.pipeline.warm import warm_up; assert warm_up(), 'warm-up failed'"
	$(BIN)/python -m pytest -q

test-slow: install
	$(BIN)/python -m pytest -q -m slow

lint: install
	$(BIN)/python -m ruff check src tests

clean:
	rm -rf $(VENV) demo-output .pytest_cache
