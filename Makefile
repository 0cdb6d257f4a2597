# Two commands on a fresh machine with only Python: `make run` and `make test`.
# Both install exactly what the lock files name (requirements-dev.txt, hashes checked);
# `make lock` refreshes the locks after a change to pyproject.toml's dependencies.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-dev
LOCK := requirements-dev.txt
# pip-compile's options for both locks: hashes of every file, pip and setuptools included
# (they build the package), and no index or find-links lines (the machine's pip config says
# where packages come from).
LOCK_FLAGS := --quiet --generate-hashes --allow-unsafe --strip-extras --all-build-deps \
	--no-emit-index-url --no-emit-find-links

.PHONY: run test lint format bench clean install lock

$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

install: $(STAMP)

# Runtime (the container's) and runtime + dev (make's); versions already in a lock are kept
# unless a changed requirement needs another (pip-compile --upgrade moves them all).
lock: $(STAMP)
	$(BIN)/pip-compile $(LOCK_FLAGS) --extra postgres -o requirements.txt pyproject.toml
	$(BIN)/pip-compile $(LOCK_FLAGS) --extra postgres --extra dev -o $(LOCK) pyproject.toml

# The service on its embedded defaults: migrates ./data/polishcell.sqlite3, creates the first
# admin (password printed once) and serves http://127.0.0.1:8000.
run: $(STAMP)
	$(BIN)/polishcell serve --host 127.0.0.1 --port 8000 --data-dir ./data

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

test: lint
	$(BIN)/pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_plan.py
	$(BIN)/python benchmarks/bench_sim.py
	$(BIN)/python benchmarks/bench_api.py
	$(BIN)/python benchmarks/bench_loop.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis
