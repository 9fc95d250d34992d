# Set-up and everyday commands.  `make demo` and `make test` create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
VENV_OLDEST := .venv-oldest
OLDEST_STAMP := $(VENV_OLDEST)/.installed-stamp
# Every module of the package for the API reference (the CLI is documented by `magman --help`).
DOC_MODULES := $(shell cd src && find magman -name '*.py' | sed 's/\.py$$//; s/\/__init__$$//; s/\//./g' \
                 | grep -v '^magman\.commands\|^magman\.cli$$\|^magman\.view\.__main__$$\|^magman\.envs\.' | sort)

.PHONY: install demo test test-oldest test-all lint bench docs clean

install: $(STAMP)

# Installs with pip's own progress, then compiles the numba kernels once with a progress
# bar (otherwise the first run spends about a minute compiling, silently).
$(STAMP): pyproject.toml
	@echo "== creating $(VENV)"
	@$(PY) -m venv $(VENV) 2>/dev/null || { \
	  echo "python3 -m venv unavailable; falling back to virtualenv"; \
	  $(PY) -m pip install --user -q virtualenv && $(PY) -m virtualenv -q $(VENV); }
	@echo "== installing pip, magman and its dependencies (about a minute on a fresh machine)"
	$(BIN)/python -m pip install --progress-bar on --upgrade pip
	$(BIN)/python -m pip install --progress-bar on -e '.[dev]'
	@echo "== compiling the kernels"
	$(BIN)/python -m magman.warmup
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/magman demo --out out

test: $(STAMP)
	$(BIN)/python -m pytest -q -rs

# The same default suite against the LOWEST versions pyproject.toml allows for the direct
# dependencies (their own dependencies resolve to the newest that fit), in a separate venv.
# The resolver is uv's (`--resolution lowest-direct`), installed from PyPI into that venv;
# pip has no such mode.  Its numba keeps its compiled kernels in the venv: numba's cache
# index holds one numba version's entries, so the two venvs sharing __pycache__ would
# throw each other's kernels away and recompile them every time.
$(OLDEST_STAMP) test-oldest: export NUMBA_CACHE_DIR := $(abspath $(VENV_OLDEST))/numba-cache

$(OLDEST_STAMP): pyproject.toml
	@echo "== creating $(VENV_OLDEST)"
	@$(PY) -m venv $(VENV_OLDEST)
	$(VENV_OLDEST)/bin/python -m pip install -q --upgrade pip uv
	$(VENV_OLDEST)/bin/uv pip install --python $(VENV_OLDEST)/bin/python \
	  --resolution lowest-direct -e '.[dev]'
	$(VENV_OLDEST)/bin/python -m magman.warmup
	@touch $(OLDEST_STAMP)

test-oldest: $(OLDEST_STAMP)
	$(VENV_OLDEST)/bin/python -m pytest -q -rs

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ''

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/allocation.py
	$(BIN)/python benchmarks/closed_loop.py

# The API reference from the docstrings (pdoc), into docs/api/ (not committed); any
# warning fails the target.
docs: $(STAMP)
	rm -rf docs/api
	$(BIN)/python -W error -m pdoc --docformat numpy -o docs/api $(DOC_MODULES)
	@echo "API reference: docs/api/index.html"

clean:
	rm -rf $(VENV) $(VENV_OLDEST) out build dist docs/api
