# Set-up and everyday commands.  `make demo` and `make test` create .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
CORE := $(VENV)/.core-stamp
DEV := $(VENV)/.dev-stamp
VENV_OLDEST := .venv-oldest
OLDEST_STAMP := $(VENV_OLDEST)/.installed-stamp
# Every module of the package for the API reference (the CLI is documented by `magman --help`).
DOC_MODULES := $(shell cd src && find magman -name '*.py' | sed 's/\.py$$//; s/\/__init__$$//; s/\//./g' \
                 | grep -v '^magman\.commands\|^magman\.cli$$\|^magman\.view\.__main__$$\|^magman\.envs\.' | sort)

.PHONY: install install-dev demo test test-oldest test-all lint bench readme docs warmup clean

install: $(CORE)
install-dev: $(DEV)

# Two stamps: the demo needs only the package and its run-time dependencies (about 45 s
# from a fresh 2-core machine); the tests also need the dev extras.  No numba kernel is
# compiled here: each run compiles the kernels it calls on first use (the demo's in about
# 35 s, once) and caches them; `make warmup` compiles every shipped scenario's ahead of time.
$(VENV)/bin/python:
	@$(PY) -m venv $(VENV) 2>/dev/null || { \
	  echo "python3 -m venv unavailable; falling back to virtualenv"; \
	  $(PY) -m pip install --user -q virtualenv && $(PY) -m virtualenv -q $(VENV); }

# pip byte-compiles every installed file one after the other (25 of the 54 s of a fresh
# install on a 2-core machine); compileall does the same work on every core (11 s).  A file
# it cannot compile is no error (pip ignores those too): Python reads its source instead.
$(CORE): pyproject.toml | $(VENV)/bin/python
	@$(BIN)/python tools/quiet.py "installing magman and its dependencies into $(VENV)" -- \
	  $(BIN)/python -m pip install -q --disable-pip-version-check --no-compile -e .
	@$(BIN)/python tools/quiet.py "byte-compiling them on every core" -- sh -c \
	  '$(BIN)/python -m compileall -q -j 0 "$$($(BIN)/python -c "import sysconfig; print(sysconfig.get_path(\"purelib\"))")" || true'
	@touch $(CORE)

$(DEV): pyproject.toml $(CORE)
	@$(BIN)/python tools/quiet.py "installing the test and development extras" -- \
	  $(BIN)/python -m pip install -q --disable-pip-version-check -e '.[dev]'
	@touch $(DEV)

demo: $(CORE)
	$(BIN)/magman demo --out out

# The default suite in two runs (tools/run_tests.py): the tests that do not read the wall
# clock on every core, then those that do (pytest -m realtime) one at a time, alone.
test: $(DEV)
	$(BIN)/python tools/run_tests.py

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
	@touch $(OLDEST_STAMP)

test-oldest: $(OLDEST_STAMP)
	$(VENV_OLDEST)/bin/python tools/run_tests.py

test-all: $(DEV)
	$(BIN)/python -m pytest -q -m ''

lint: $(DEV)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports  # the layers of docs/architecture.md (pyproject.toml [tool.importlinter])

# Every figure of the README: runs each benchmark, writes benchmarks/results.json (date, CPU,
# cores, package versions) and regenerates the README's tables from it (tests check they agree).
bench: $(DEV)
	$(BIN)/python benchmarks/run_all.py --out benchmarks/results.json --readme README.md

# Regenerate the README's tables from benchmarks/results.json alone (no measuring).
readme: $(DEV)
	$(BIN)/python benchmarks/readme.py benchmarks/results.json README.md

# Compile and cache the kernels of every shipped scenario now instead of on first use.
warmup: $(CORE)
	$(BIN)/python -m magman.warmup

# The API reference from the docstrings (pdoc), into docs/api/ (not committed); any
# warning fails the target.
docs: $(DEV)
	rm -rf docs/api
	$(BIN)/python -W error -m pdoc --docformat numpy -o docs/api $(DOC_MODULES)
	@echo "API reference: docs/api/index.html"

# Mutation testing of the safety and physics core (cosmic-ray 8; scope, operators and each
# target's tests in tools/mutation.toml, see docs/testing.md): prints the kill ratio and every
# survivor; about 15-20 min on 2 cores.  TEST_PY=... CR_PY=... use existing interpreters
# (the project's dependencies / cosmic-ray) instead of $(VENV).
.PHONY: mutation
mutation: $(if $(TEST_PY),,$(DEV))
	@$(or $(CR_PY),$(BIN)/python) -c "import cosmic_ray" 2>/dev/null || \
	  $(or $(CR_PY),$(BIN)/python) -m pip install -q --disable-pip-version-check 'cosmic-ray>=8,<9'
	$(or $(CR_PY),$(BIN)/python) tools/mutation.py --python $(or $(TEST_PY),$(BIN)/python)

clean:
	rm -rf $(VENV) $(VENV_OLDEST) out build dist docs/api
